"""JSON Schemas for the recording, generated from pymavlink's own message definitions.

Every MAVLink message class pymavlink generates carries its field names, C types, array lengths,
units, enum names and display hints; ``mavlink_schema(cls)`` turns one class into a JSON Schema
(draft 2020-12), so every message type of every dialect is covered without a hand-written
schema.  Type mapping:

    float, double             {"type": ["number", "null"]}   (null: a non-finite value, see below)
    int8_t ... uint64_t       {"type": "integer", "minimum": ..., "maximum": ...}
    char[N]                   {"type": "string", "maxLength": N}
    T[N] (any other T)        {"type": "array", "items": <T>, "minItems": N, "maxItems": N}

Each property's description names the C type, the unit and the enum (with its values' names),
e.g. ``"xacc: float [m/s/s]"`` or ``"type: uint8_t, enum MAV_TYPE"``.

Non-finite floats: JSON has no NaN or Infinity, and a file holding them is unreadable to most
JSON parsers.  ``encode_json`` writes every NaN, +Inf and -Inf as ``null``; that is why float
properties allow null.  (MAVLink uses NaN for "not available" in many fields, so this is the
common case, not an error.)

Also here: the schema of ``/controller/state`` and the fast JSON encoders the recorder process uses
(from a decoded message, and straight from a raw packet: ``raw_encoder``).
"""
from __future__ import annotations

import json
import math
from functools import lru_cache

_INT_RANGES = {
    "int8_t": (-(2 ** 7), 2 ** 7 - 1),
    "uint8_t": (0, 2 ** 8 - 1),
    "int16_t": (-(2 ** 15), 2 ** 15 - 1),
    "uint16_t": (0, 2 ** 16 - 1),
    "int32_t": (-(2 ** 31), 2 ** 31 - 1),
    "uint32_t": (0, 2 ** 32 - 1),
    "int64_t": (-(2 ** 63), 2 ** 63 - 1),
    "uint64_t": (0, 2 ** 64 - 1),
    "uint8_t_mavlink_version": (0, 2 ** 8 - 1),
}
_FLOAT_TYPES = ("float", "double")
JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

# The encoder: allow_nan=True is the fast C path; its output is checked for non-finite values.
_dumps = json.JSONEncoder(ensure_ascii=False, separators=(",", ":"), allow_nan=True).encode


def _scalar_schema(c_type: str) -> dict:
    if c_type in _FLOAT_TYPES:
        return {"type": ["number", "null"]}
    if c_type in _INT_RANGES:
        lo, hi = _INT_RANGES[c_type]
        return {"type": "integer", "minimum": lo, "maximum": hi}
    raise ValueError(f"unknown MAVLink field type {c_type!r}")


def _enum_text(module, enum_name: str, limit: int = 40) -> str:
    enums = getattr(module, "enums", {}) or {}
    entries = enums.get(enum_name)
    if not entries:
        return f"enum {enum_name}"
    names = [f"{value}={entry.name}" for value, entry in sorted(entries.items())
             if not entry.name.endswith("_ENUM_END")]
    more = "" if len(names) <= limit else f", ... ({len(names)} values)"
    return f"enum {enum_name} ({', '.join(names[:limit])}{more})"


def mavlink_field_specs(cls) -> list[tuple[str, str, int]]:
    """(name, C type, array length; 0 = scalar) for each field, in the XML (to_dict) order."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    return [(name, c_type, lengths.get(name, 0)) for name, c_type in zip(cls.fieldnames, cls.fieldtypes)]


@lru_cache(maxsize=None)
def mavlink_schema(cls) -> dict:
    """The JSON Schema of one pymavlink message class (e.g. ``MAVLink_highres_imu_message``)."""
    import sys

    module = sys.modules.get(cls.__module__)
    units = getattr(cls, "fieldunits_by_name", {}) or {}
    enums = getattr(cls, "fieldenums_by_name", {}) or {}
    displays = getattr(cls, "fielddisplays_by_name", {}) or {}
    props: dict = {
        "mavpackettype": {"const": cls.msgname, "description": "MAVLink message name"},
    }
    for name, c_type, n in mavlink_field_specs(cls):
        desc = f"{name}: {c_type}" + (f"[{n}]" if n else "")
        if name in units:
            desc += f" [{units[name]}]"
        if name in enums:
            desc += ", " + (_enum_text(module, enums[name]) if module else f"enum {enums[name]}")
        if displays.get(name) == "bitmask":
            desc += ", bitmask"
        if c_type == "char":
            prop = {"type": "string", "maxLength": max(n, 1)}
        elif n:
            prop = {"type": "array", "items": _scalar_schema(c_type), "minItems": n, "maxItems": n}
        else:
            prop = _scalar_schema(c_type)
        prop["description"] = desc
        props[name] = prop
    doc = " ".join((cls.__doc__ or "").split())
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": f"mavlink.{cls.msgname}",
        "description": f"MAVLink {cls.msgname} (id {cls.id}): {doc}  Non-finite floats are null.",
        "type": "object",
        "properties": props,
        "required": ["mavpackettype"] + list(cls.fieldnames),
        "additionalProperties": False,
    }


def mavlink_values(msg) -> dict:
    """The message's fields as a JSON-ready dict (pymavlink's ``to_dict`` shape, char[] as str)."""
    return msg.to_dict()


class _Encoder:
    """A per-class JSON encoder for pymavlink messages, 3-4x faster than json on ``to_dict``.

    One attrgetter fetches every field; a %-template built from the message definition writes
    the JSON: integers with %d, float fields with %.9g (exact for MAVLink's float32; %.17g for
    double), char[] as JSON strings decoded the way pymavlink's ``format_attr`` does.  A sum over
    the float values (nan and inf propagate through it) sends a message holding a non-finite
    value to the slow path of ``encode_json``, which writes null; so does any surprise (a value
    of an unexpected type), so the output always equals the generic encoding's meaning.
    """

    __slots__ = ("keys", "get", "single", "template", "plan", "floats", "simple", )

    def __init__(self, cls):
        import operator

        specs = mavlink_field_specs(cls)
        names = [name for name, _, _ in specs]
        self.keys = ("mavpackettype", *names)
        self.get = operator.attrgetter(*names)
        self.single = len(names) == 1
        parts = ['{"mavpackettype":%s' % _dumps(cls.msgname).replace("%", "%%")]
        plan = []      # per field: 0 scalar, 1 char, n>1 (or -n for float arrays) array length
        floats = []    # indices (in field order) of scalar float fields
        for i, (name, c_type, n) in enumerate(specs):
            key = _dumps(name).replace("%", "%%")
            if c_type == "char":
                code, kind = "%s", 1
            elif c_type in _FLOAT_TYPES:
                code = "%.9g" if c_type == "float" else "%.17g"
                kind = -n if n else 0
                if not n:
                    floats.append(i)
            else:
                code, kind = "%d", n
            if n and c_type != "char":
                parts.append(f",{key}:[" + ",".join([code] * n) + "]")
            else:
                parts.append(f",{key}:{code}")
            plan.append(kind)
        parts.append("}")
        self.template = "".join(parts)
        self.plan = tuple(plan)
        self.floats = tuple(floats)
        # only numeric scalars (most high-rate messages: HIGHRES_IMU, LOCAL_POSITION_NED, ...):
        # the attrgetter tuple is the template's argument as it is, and one sum checks it
        self.simple = not self.single and all(kind == 0 for kind in plan)

    def encode(self, msg) -> bytes:
        if self.simple:
            got = self.get(msg)
            try:
                total = sum(got)
                if total - total == 0.0:  # no nan, no inf (ints add exactly; a finite overflow goes slow)
                    return (self.template % got).encode()
            except (TypeError, ValueError, OverflowError):
                pass
            return self.general(msg)
        return self.general(msg)

    def general(self, msg) -> bytes:
        got = self.get(msg)
        if self.single:
            got = (got,)
        try:
            total = 0.0
            for i in self.floats:
                total += got[i]
            flat = []
            for kind, v in zip(self.plan, got):
                if kind == 0:
                    flat.append(v)
                elif kind == 1:
                    if isinstance(v, bytes):
                        v = v.decode(errors="backslashreplace").rstrip("\x00")
                    flat.append(_dumps(v))
                else:
                    if len(v) != abs(kind):
                        raise ValueError("array length")
                    if kind < 0:
                        total += sum(v)
                    flat.extend(v)
            if total - total == 0.0:  # no nan, no inf (a finite overflow also goes slow: fine)
                return (self.template % tuple(flat)).encode("utf-8")
        except (TypeError, ValueError):
            pass
        return encode_json(dict(zip(self.keys, (msg._type, *got))))


_ENCODERS: dict = {}


def _generic(msg) -> bytes:
    return encode_json(msg.to_dict())


def mavlink_encoder(cls):
    """The function ``msg -> JSON bytes`` for one pymavlink class (cached)."""
    enc = _ENCODERS.get(cls)
    if enc is None:
        try:
            e = _Encoder(cls)
            enc = e.encode if e.simple else e.general
        except Exception:  # noqa: BLE001 - an unusual class: the generic path
            enc = _generic
        _ENCODERS[cls] = enc
    return enc


def encode_mavlink(msg) -> bytes:
    """JSON of a pymavlink message: the values of ``encode_json(msg.to_dict())``, faster."""
    enc = _ENCODERS.get(type(msg))
    if enc is None:
        enc = mavlink_encoder(type(msg))
    return enc(msg)


# --- /controller/state ------------------------------------------------------------------------

def _vec(desc: str, n: int = 3) -> dict:
    return {"type": ["array", "null"], "items": {"type": ["number", "null"]}, "minItems": n,
            "maxItems": n, "description": desc + " (null: not available)"}


def _num(desc: str) -> dict:
    return {"type": ["number", "null"], "description": desc}


CONTROLLER_STATE_FIELDS: dict = {
    "p": _vec("position p, NED [m]"),
    "p_ref": _vec("reference p_ref, NED [m]"),
    "target": _vec("the mission target the shaped reference is heading to, NED [m]"),
    "e_p": _vec("position error e_p = p - p_ref, NED [m]"),
    "v": _vec("velocity v the law used, NED [m/s]: the estimate's, blended with its position's derivative (velocity.py)"),
    "v_est": _vec("the estimate's own velocity (LOCAL_POSITION_NED / GLOBAL_POSITION_INT), NED [m/s]"),
    "b1": _vec("magnetometer b1, FRD [gauss]"),
    "b2": _vec("accelerometer specific force b2, FRD [m/s^2]"),
    "mu_d": _vec("desired acceleration mu_d (26), NED [m/s^2]"),
    "u_t": _num("thrust u_t = T/m (19) [m/s^2]"),
    "thrust": _num("normalised thrust sent in SET_ATTITUDE_TARGET [0..1]"),
    "omega": _vec("commanded body rate omega (34), FRD [rad/s]"),
    "q_d": _vec("desired attitude Q_d (eta_d, q_d1, q_d2, q_d3), MAVLink [w,x,y,z] body->NED", 4),
    "v_hat": _vec("adaptive state v_hat (36) after the step, NED [m/s]"),
    "v_tilde": _vec("v - v_hat, NED [m/s]"),
    "beta": _vec("correction term beta (35), FRD [rad/s]"),
    "sat_thrust": {"type": ["boolean", "null"], "description": "normalised thrust clipped to 0..1 this step"},
    "sat_rate": {"type": ["boolean", "null"], "description": "a body rate clipped to its limit this step"},
    "dt": _num("sample interval integrated by this step (from the IMU's time_usec) [s]"),
    "latency": _num("control-step latency: IMU sample received -> command sent [s]"),
    "imu_time_usec": {"type": ["integer", "null"], "minimum": 0,
                      "description": "time_usec of the HIGHRES_IMU sample this step used [us]"},
    "eta_e": _num("attitude error eta_e = scalar part of Q (.) Q_d^-1 against the truth "
                  "(HIL_STATE_QUATERNION); filled in by the recorder when truth is in the log"),
    "phase": {"type": ["string", "null"], "description": "flight phase of the daemon"},
    "v_ref": _vec("reference velocity v_r (trajectory feedforward, 26'), NED [m/s]"),
    "a_ref": _vec("reference acceleration a_r fed forward (26'), NED [m/s^2]"),
    "j_ref": _vec("reference jerk j_r (33'), NED [m/s^3]"),
    "chi_ref": _num("heading reference chi the law steers to (Y2), NED [rad]: 0 north, pi/2 east"),
    "chi_dot_ref": _num("its rate, fed forward into omega (34'') [rad/s]"),
    "heading_goal": _num("the heading chi turns to (--yaw, a waypoint's yaw, travel) [rad]"),
    "e_v": _vec("velocity error e_v = v - v_r, NED [m/s]"),
    "zeta": _vec("integral state zeta of (26') used by the step, NED"),
    "mu_i": _vec("the integral's part of mu_d, -ki_bound h(zeta), NED [m/s^2]"),
    "integrate": {"type": ["boolean", "null"], "description": "the integral advanced on this step"},
    "a_ff": _vec("the acceleration the law fed forward: a_r + a_delta after the tilt and norm guards "
                 "(controller.py), NED [m/s^2]"),
    "a_delta": _vec("the disturbance feedforward c v_r - b (D4), NED [m/s^2]"),
    "drag_c": _num("the linear drag c learned in cruise (D3) [1/s]"),
    "dist_b": _vec("the steady push b learned at rest (D3), north and east [m/s^2]", 2),
    "hover_thrust": _num("hover throttle of the thrust map learned in flight [0..1]"),
    "thrust_map_rel_std": _num("relative standard deviation of the learned thrust map"),
}


def controller_state_schema() -> dict:
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": "vtol_offboard.ControllerState",
        "description": "Internals of one step of the observer-free law (Roberts & Tayebi). "
                       "Non-finite floats are null; extra keys are allowed.",
        "type": "object",
        "properties": dict(CONTROLLER_STATE_FIELDS),
        "additionalProperties": True,
    }


# --- encoding ---------------------------------------------------------------------------------

def _sanitise(x):
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _sanitise(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_sanitise(v) for v in x]
    if isinstance(x, (bytes, bytearray)):
        return x.decode(errors="backslashreplace")
    if hasattr(x, "tolist"):  # numpy scalar or array
        return _sanitise(x.tolist())
    if x is None or isinstance(x, (bool, int, str)):
        return x
    import dataclasses

    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _sanitise(dataclasses.asdict(x))
    return str(x)


def encode_json(obj) -> bytes:
    """UTF-8 JSON with every non-finite float written as null (see the module docstring)."""
    try:
        text = _dumps(obj)
    except TypeError:
        text = _dumps(_sanitise(obj))
    else:
        # The C encoder writes NaN / Infinity / -Infinity bare; these tokens can only occur
        # inside a string otherwise, so their absence proves the text is strict JSON.
        if "NaN" in text or "Infinity" in text:
            text = _dumps(_sanitise(obj))
    return text.encode("utf-8")


# --- compact encoding of /controller/state ------------------------------------------------------

_KEY_PREFIX: dict = {}
_F9 = "%.9g"


def _float_token(x) -> str:
    return _F9 % x if x - x == 0.0 else "null"


def encode_state(fields: dict) -> bytes:
    """JSON of one ``/controller/state`` step, floats with 9 significant digits.

    9 digits round-trip every float32 exactly (the MAVLink inputs p, v, b1, b2 and the command
    sent are float32 on the wire) and keep the law's float64 internals to 1e-9 relative, far
    below anything a review or a replay can see; ``repr`` would write 17 digits (about twice
    the bytes).  Non-finite floats are null; values of other types (bool, int, str, None, numpy,
    nested dicts) go through ``encode_json``.
    """
    parts = []
    append = parts.append
    for k, v in fields.items():
        pre = _KEY_PREFIX.get(k)
        if pre is None:
            pre = _KEY_PREFIX[k] = _dumps(str(k)) + ":"
        t = type(v)
        if t is float:
            append(pre + (_F9 % v if v - v == 0.0 else "null"))
        elif t is tuple or t is list:
            try:  # numbers (an int or a numpy float formats as well); anything else: TypeError
                append(pre + "[" + ",".join([_F9 % x if x - x == 0.0 else "null" for x in v]) + "]")
            except TypeError:
                append(pre + encode_json(v).decode())
        elif t is bool or v is None or t is int or t is str:
            append(pre + _dumps(v))
        else:
            append(pre + encode_json(v).decode())
    return ("{" + ",".join(parts) + "}").encode()


# --- raw packets straight to JSON (the recorder process: no pymavlink decode) -------------------

_V2_HEADER, _V1_HEADER = 10, 6


class _RawEncoder:
    """The plan of ``raw_encoder``: raw MAVLink packet -> the JSON ``encode_mavlink`` writes
    for the decoded message.

    For classes whose fields are all numbers (scalars or arrays; no char[]): the payload is
    unpacked with the class's own ``struct`` (zero-padded as pymavlink pads a trimmed v2
    payload), the values are put in the definition's (to_dict) order by one itemgetter and go
    through the same %-template as ``_Encoder``; so the bytes equal those of decode + encode,
    at a third of the cost (no CRC, no message object).  A non-finite value returns None: the
    caller then decodes the packet and takes the general path (which writes null).
    """

    __slots__ = ("size", "template", "get", "single")

    def __init__(self, cls):
        import operator

        specs = mavlink_field_specs(cls)
        if any(c_type == "char" for _, c_type, _ in specs):
            raise ValueError("char fields need the general path")
        offsets, i = {}, 0
        for name, n in zip(cls.ordered_fieldnames, cls.array_lengths):   # the wire order
            offsets[name] = i
            i += max(n, 1)
        index = [j for name, _, n in specs for j in range(offsets[name], offsets[name] + max(n, 1))]
        if i != len(cls.unpacker.unpack(bytes(cls.unpacker.size))):
            raise ValueError("unexpected unpacker shape")
        self.size = cls.unpacker.size
        self.template = _Encoder(cls).template
        self.single = len(index) == 1
        self.get = operator.itemgetter(*index)


def raw_encoder(cls):
    """``buf -> JSON bytes or None`` for one pymavlink class, or None when the class has char
    fields (or anything unexpected): those go through a decoded message."""
    try:
        enc = _RawEncoder(cls)
    except Exception:  # noqa: BLE001 - an unusual class: the general path
        return None
    unpack = cls.unpacker.unpack
    # a bytes template (the names are ASCII): bytes %-formatting skips the str -> bytes encode
    size, template, get, single = enc.size, enc.template.encode(), enc.get, enc.single

    def encode(buf) -> bytes | None:
        h = _V2_HEADER if buf[0] == 0xFD else _V1_HEADER
        n = buf[1]
        if n == size:
            values = get(unpack(buf[h:h + n]))
        elif n < size:
            values = get(unpack(bytes(buf[h:h + n]) + bytes(size - n)))
        else:
            values = get(unpack(buf[h:h + size]))
        if single:
            values = (values,)
        try:
            total = sum(values)
            if total - total == 0.0:   # no nan, no inf
                return template % values
        except (TypeError, ValueError, OverflowError):
            pass
        return None

    return encode
