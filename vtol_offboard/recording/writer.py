"""``McapWriter``: the records of a flight -> the MCAP file and the tlog (the recorder process's work).

This module owns everything the recording writes and how: schemas and channels (registered on
first use), the JSON of every message, the raw packets, the derived Foxglove messages (pose,
tf, fix, /log), the controller state, the log_time (``clock.LogClock``, applied in record
order), the chunk flushes and the summary metadata.  It runs in the recorder process
(``process.py``), fed by ``apply_all(records)`` with the records ``recorder.FlightRecorder`` packs
(the tuples below); it does no reading of its own and knows nothing of the ring.

Records (the contract between ``recorder.pack_batch`` and ``apply_all``; ``ref`` is a message: a
``(class_id, packet bytes)`` pair, or the pymavlink message itself when it had no bytes)::

    (IN | OUT, t_ns, vehicle_s, ref)
    (STATE, t_ns, vehicle_s, fields, cmd)              cmd: CMD_FIELDS values, a dict, or None
    (STEP, t_ns, vehicle_s, imu_ref, out_ref, cmd, extra, t_out_ns)
    (EVENT, t_ns, vehicle_s, level, text)
    (META, 0, None, name, data)
    (SYNC, 0, None, seq)                               flush, then report seq
    (CLASS, 0, None, class_id, module, class name)     before the first ref of that class
    (CLOSE, 0, None, dropped)                          the producer's drop count; the last record
"""
from __future__ import annotations

import collections
import importlib
import json
import math
import platform

from . import foxglove as fx
from ._fastmcap import fast_mcap
from .clock import LogClock
from .schemas import (controller_state_schema, encode_json, encode_state, mavlink_encoder, mavlink_schema,
                      raw_encoder)
from .tlog import TlogWriter

IN, OUT, STATE, EVENT, META, SYNC, STEP, CLASS, CLOSE = range(9)
_TIMED = (True, True, True, True, False, False, True, False, False)   # kinds that get a log_time
_DIRECTIONS = ("in", "out")
# received messages from which the writer derives more (Foxglove pose, fix, vehicle identity)
_DERIVED_IN = frozenset({"ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED", "HIL_STATE_QUATERNION",
                         "GLOBAL_POSITION_INT", "GPS_RAW_INT", "HEARTBEAT", "AUTOPILOT_VERSION"})
# (state key, ControlCommand attribute): the producer sends the attributes' values in this order
CMD_FIELDS = (("mu_d", "mu_d"), ("u_t", "thrust"), ("omega", "body_rate"), ("q_d", "q_d"),
              ("v_hat", "v_hat"), ("v_tilde", "v_tilde"), ("beta", "beta"), ("e_p", "e_p"), ("dt", "dt"),
              ("e_v", "e_v"), ("zeta", "zeta"), ("mu_i", "mu_i"), ("a_ff", "a_ref"))
_CMD_KEYS = tuple(k for k, _ in CMD_FIELDS)
_NON_VEHICLE_TYPES = {6, 18, 26, 27}  # GCS, ONBOARD_CONTROLLER, GIMBAL, ADSB
_MAV_AUTOPILOT_INVALID = 8
_RAW_ONLY_CLASSES = ("MAVLink_bad_data", "MAVLink_unknown")


def versions() -> dict:
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("vtol_offboard", "pymavlink", "mcap", "numpy"):
        try:
            from importlib.metadata import version

            dist = {"vtol_offboard": "vtol-offboard"}.get(name, name)
            out[name] = version(dist)
        except Exception:  # noqa: BLE001 - a missing version is not worth failing a flight
            out[name] = "unknown"
    return out


def meta_str(value) -> str:
    """A metadata value: MCAP metadata maps str -> str, so anything else is JSON-encoded."""
    return value if isinstance(value, str) else encode_json(value).decode()


def _euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


class _Class:
    """What the writer keeps per pymavlink class: the class, a decoder for the rare full decode,
    the raw-packet JSON encoder (None: decode first), and per direction its channels."""

    __slots__ = ("cls", "name", "parser", "raw_json", "entry", "fast")

    def __init__(self, cls):
        self.cls = cls
        self.name = getattr(cls, "msgname", None) or cls.__name__
        mod = importlib.import_module(cls.__module__)
        self.parser = mod.MAVLink(None) if hasattr(mod, "MAVLink") else None
        raw_only = cls.__name__ in _RAW_ONLY_CLASSES
        special = self.name == "STATUSTEXT" or self.name in _DERIVED_IN
        self.raw_json = None if (raw_only or special) else raw_encoder(cls)
        self.entry = [None, None]
        self.fast = [None, None]   # per direction (raw channel, JSON channel, raw_json), once known


class McapWriter:
    """Writes one flight: ``apply_all(records)`` in record order, ``flush()`` now and then,
    ``finish(dropped)`` once.  Counters: ``written`` (messages added), ``flushed`` (in complete
    chunks), ``errors`` / ``last_error`` (a bad record is counted, never fatal)."""

    def __init__(self, path: str, tlog_path: str | None, *, chunk_size: int = 1024 * 1024,
                 compression: str = "zstd"):
        from mcap.writer import CompressionType, Writer

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[str(compression).lower()]
        self.path = path
        self.written = 0
        self.flushed = 0
        self.errors = 0
        self.last_error: str | None = None
        self.synced = 0
        self.closed_by_producer = False
        self.dropped = 0
        self._file = open(path, "wb")
        writer = Writer(self._file, chunk_size=chunk_size, compression=comp)
        writer.start(profile="", library="vtol-offboard recording (mcap python)")
        self._file.flush()
        self._w = fast_mcap(writer)    # the writer's interface used here, faster (_fastmcap.py)
        self._tlog = TlogWriter(tlog_path) if tlog_path else None
        self._add_record = self._w.add
        self._add_pair = self._w.add_pair
        self._tlog_write = self._tlog.stamped_writer() if self._tlog is not None else None
        self._schemas: dict[str, int] = {}
        self._channels: dict = {}
        self._classes: dict[int, _Class] = {}
        self._decoded_entries: dict = {}   # (class, name, direction) -> entry, for message objects
        self._json_counts: collections.Counter = collections.Counter()  # cid -> messages
        self._att = (1.0, 0.0, 0.0, 0.0)
        self._truth_att: tuple | None = None
        self._last_ref_pose_ns = 0
        self._last_world_tf_ns = -10 ** 18
        self._vehicle: dict | None = None
        self._state_cid: int | None = None
        self.clock = LogClock()
        self._handlers = (self._on_in, self._on_out, self._on_state, self._on_event, self._on_meta,
                          self._on_sync, self._on_step, self._on_class, self._on_close)

    # ---- records ------------------------------------------------------------------------------

    def apply_all(self, records) -> None:
        """``apply`` for each record.  The recorder process's hot path: a message of a class
        whose packet encodes straight to JSON (``_Class.fast``) is written here, inline."""
        handlers, log_ns, timed = self._handlers, self.clock.log_ns, _TIMED
        classes, add_pair, tlog, counts = self._classes, self._add_pair, self._tlog_write, self._json_counts
        fast_written = 0
        for record in records:
            kind = record[0]
            try:
                t = log_ns(record[1], record[2]) if timed[kind] else 0
                if kind < 2:                        # IN, OUT
                    class_id, payload = record[3]
                    c = classes.get(class_id)
                    fast = c.fast[kind] if c is not None else None
                    if fast is not None:
                        data = fast[2](payload)
                        if data is not None:
                            add_pair(fast[0], fast[1], t, record[1], payload, data)
                            if tlog is not None:
                                tlog(t // 1000, payload)
                            counts[fast[1]] += 1
                            fast_written += 2
                            continue
                if fast_written:             # the handler may flush: ``flushed`` needs the count
                    self.written += fast_written
                    fast_written = 0
                handlers[kind](record, t, record[1])
            except Exception as exc:  # noqa: BLE001 - one bad record must not stop the log
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
        self.written += fast_written

    def flush(self) -> None:
        try:
            self._w.flush()
            if self._tlog is not None:
                self._tlog.flush()
            self.flushed = self.written
        except Exception as exc:  # noqa: BLE001
            self.errors += 1
            self.last_error = f"flush: {type(exc).__name__}: {exc}"

    def finish(self, note: str = "") -> None:
        """The "recorder" metadata, the summary and the footer; closes both files."""
        try:
            topics = {cid: topic for topic, cid in self._channels.items()}
            counts = {topics[cid]: n for cid, n in self._json_counts.items()}
            if note and not self.last_error:
                self.last_error = note
            stats = {"written": str(self.written), "dropped": str(self.dropped),
                     "errors": str(self.errors), "last_error": self.last_error or "",
                     "stream_counts": json.dumps(counts),
                     # log_time: the vehicle clock from this wall time on (clock.LogClock)
                     "log_time": "vehicle clock" if self.clock.anchor_ns is not None else "wall clock",
                     "log_time_anchor_ns": str(self.clock.anchor_ns or ""),
                     "log_time_anchor_vehicle_s": "" if self.clock.anchor_vehicle_s is None
                     else repr(self.clock.anchor_vehicle_s),
                     "log_time_clamped": str(self.clock.clamped)}
            self._w.add_metadata("recorder", stats)
            self._w.finish()
            self.flushed = self.written
        except Exception as exc:  # noqa: BLE001
            self.errors += 1
            self.last_error = f"finish: {type(exc).__name__}: {exc}"
        finally:
            try:
                self._file.close()
            finally:
                if self._tlog is not None:
                    self._tlog.close()

    # ---- schemas and channels -----------------------------------------------------------------

    def _schema_id(self, name: str, make) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            encoding, data = make()
            sid = self._w.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = sid
        return sid

    def _channel(self, topic: str, schema_name: str, make_schema, encoding: str = "json",
                 metadata: dict | None = None) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schema_id(schema_name, make_schema)
            cid = self._w.register_channel(topic=topic, message_encoding=encoding, schema_id=sid,
                                           metadata=metadata or {})
            self._channels[topic] = cid
        return cid

    def _add(self, cid: int, data: bytes, t_ns: int, pub: int) -> None:
        self._add_record(cid, t_ns, pub, data)
        self.written += 1

    def _json_channel(self, topic: str, schema_name: str, schema_fn) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._channel(topic, schema_name,
                                lambda: ("jsonschema", json.dumps(schema_fn()).encode()))
        return cid

    def _mav_entry(self, cls, name: str, d: int) -> tuple:
        """(raw channel, JSON channel or 0, encoder, special name) for one class in one direction."""
        direction = _DIRECTIONS[d]
        raw_topic = "/mavlink/raw/" + direction
        raw_cid = self._channels.get(raw_topic)
        if raw_cid is None:
            module = cls.__module__.rsplit(".", 1)[-1]
            raw_cid = self._channel(raw_topic, f"mavlink.{module}",
                                    lambda: ("mavlink", module.encode()), encoding="mavlink",
                                    metadata={"format": "one MAVLink v1/v2 packet per message, as "
                                                        "on the wire", "dialect": module})
        cid, enc = 0, None
        if not (name == "BAD_DATA" or name.startswith("UNKNOWN_") or cls.__name__ in _RAW_ONLY_CLASSES):
            topic = f"/mavlink/{direction}/{name}"
            cid = self._channels.get(topic)
            if cid is None:
                cid = self._channel(topic, f"mavlink.{name}",
                                    lambda: ("jsonschema", json.dumps(mavlink_schema(cls)).encode()),
                                    metadata={"msgid": str(cls.id), "direction": direction,
                                              "dialect": cls.__module__.rsplit(".", 1)[-1],
                                              "nonfinite_floats": "null"})
            enc = mavlink_encoder(cls)
        special = name if (name == "STATUSTEXT" or (d == 0 and name in _DERIVED_IN)) else None
        return raw_cid, cid, enc, special

    # ---- messages -----------------------------------------------------------------------------

    def _message(self, ref, t_ns: int, pub: int, d: int):
        """Raw + tlog + JSON records of one message ref; returns (special name, message) when
        more derives from it, else None."""
        cid_or_flag, payload = ref
        if cid_or_flag < 0:           # a message object (it had no bytes): the general path
            return self._decoded(payload, t_ns, pub, d)
        c = self._classes[cid_or_flag]
        entry = c.entry[d]
        if entry is None:
            entry = c.entry[d] = self._mav_entry(c.cls, c.name, d)
            if c.raw_json is not None and entry[1] and entry[3] is None:
                c.fast[d] = (entry[0], entry[1], c.raw_json)
        raw_cid, cid, enc, special = entry
        self._add_record(raw_cid, t_ns, pub, payload)
        if self._tlog_write is not None:
            self._tlog_write(t_ns // 1000, payload)
        self.written += 1
        if not cid and special is None:
            return None
        data = c.raw_json(payload) if (c.raw_json is not None and special is None) else None
        msg = None
        if data is None:              # decode: a derived type, char fields or a non-finite value
            msg = c.parser.decode(bytearray(payload))
            if cid:
                data = enc(msg)
        if cid:
            self._add_record(cid, t_ns, pub, data)
            self._json_counts[cid] += 1
            self.written += 1
        return self._statustext(special, msg, t_ns, pub, d)

    def _decoded(self, msg, t_ns: int, pub: int, d: int):
        """A pymavlink message object (the producer had no packet bytes for it)."""
        cls = msg.__class__
        name = msg.get_type()
        key = (cls, name, d)
        entry = self._decoded_entries.get(key)
        if entry is None:
            entry = self._decoded_entries[key] = self._mav_entry(cls, name, d)
        raw_cid, cid, enc, special = entry
        buf = msg.get_msgbuf()
        if buf:
            self._add_record(raw_cid, t_ns, pub, buf)
            if self._tlog_write is not None:
                self._tlog_write(t_ns // 1000, buf)
            self.written += 1
        if cid:
            self._add_record(cid, t_ns, pub, enc(msg))
            self._json_counts[cid] += 1
            self.written += 1
        return self._statustext(special, msg, t_ns, pub, d)

    def _statustext(self, special, msg, t_ns: int, pub: int, d: int):
        if special == "STATUSTEXT" and d == 0:
            # the autopilot's words become /log entries; the daemon's own STATUSTEXTs are already
            # there whole, as the events they carry (``event``), and in /mavlink/out/STATUSTEXT as
            # sent (in 50-character chunks): a /log copy of each chunk only said everything twice
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            self._log(t_ns, pub, fx.severity_level(msg.severity), text.rstrip("\x00"), "autopilot")
        return None if special is None else (special, msg)

    def _log(self, t_ns: int, pub: int, level, text: str, name: str) -> None:
        cid = self._json_channel("/log", "foxglove.Log", fx.log_schema)
        self._add(cid, encode_json(fx.log_message(t_ns, level, text, name=name)), t_ns, pub)

    def _on_in(self, record, t_ns: int, pub: int) -> None:
        self._received(record[3], t_ns, pub)

    def _received(self, ref, t_ns: int, pub: int) -> None:
        derived = self._message(ref, t_ns, pub, 0)
        if derived is None:
            return
        name, msg = derived
        if name == "ATTITUDE_QUATERNION":
            self._att = (msg.q1, msg.q2, msg.q3, msg.q4)
        elif name == "ATTITUDE":
            self._att = _euler_to_quat(msg.roll, msg.pitch, msg.yaw)
        elif name == "LOCAL_POSITION_NED":
            p = (msg.x, msg.y, msg.z)
            cid = self._json_channel("/vehicle/pose", "foxglove.PoseInFrame", fx.pose_in_frame_schema)
            self._add(cid, encode_json(fx.pose_in_frame(t_ns, p, self._att)), t_ns, pub)
            self._tf(t_ns, pub, p, self._att)
        elif name == "HIL_STATE_QUATERNION":
            self._truth_att = tuple(msg.attitude_quaternion)
        elif name == "GLOBAL_POSITION_INT":
            cid = self._json_channel("/vehicle/fix", "foxglove.LocationFix", fx.location_fix_schema)
            self._add(cid, encode_json(fx.location_fix(t_ns, msg.lat * 1e-7, msg.lon * 1e-7,
                                                       msg.alt * 1e-3, frame_id="vehicle")), t_ns, pub)
        elif name == "GPS_RAW_INT":
            h = getattr(msg, "h_acc", 0) or 0
            v = getattr(msg, "v_acc", 0) or 0
            cid = self._json_channel("/vehicle/gps", "foxglove.LocationFix", fx.location_fix_schema)
            self._add(cid, encode_json(fx.location_fix(
                t_ns, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                h * 1e-3 if h else None, v * 1e-3 if v else None)), t_ns, pub)
        elif name == "HEARTBEAT" and self._vehicle is None:
            if msg.autopilot != _MAV_AUTOPILOT_INVALID and msg.type not in _NON_VEHICLE_TYPES:
                self._vehicle = {"sysid": str(msg.get_srcSystem()), "compid": str(msg.get_srcComponent()),
                                 "type": str(msg.type), "autopilot": str(msg.autopilot),
                                 "mavlink_version": str(msg.mavlink_version)}
                try:
                    from pymavlink import mavutil

                    self._vehicle["type_name"] = mavutil.mavlink.enums["MAV_TYPE"][msg.type].name
                    self._vehicle["autopilot_name"] = mavutil.mavlink.enums["MAV_AUTOPILOT"][msg.autopilot].name
                except Exception:  # noqa: BLE001
                    pass
                self._w.add_metadata("vehicle", self._vehicle)
        elif name == "AUTOPILOT_VERSION":
            d = {k: str(v) for k, v in msg.to_dict().items() if k != "mavpackettype"}
            self._w.add_metadata("autopilot_version", d)

    def _tf(self, t_ns: int, pub: int, p, att) -> None:
        cid = self._json_channel("/tf", "foxglove.FrameTransform", fx.frame_transform_schema)
        if t_ns - self._last_world_tf_ns >= 1_000_000_000:
            self._last_world_tf_ns = t_ns
            self._add(cid, encode_json(fx.frame_transform(t_ns, "world", "ned", (0, 0, 0),
                                                          fx.WORLD_TO_NED_WXYZ)), t_ns, pub)
        self._add(cid, encode_json(fx.frame_transform(t_ns, "ned", "base_link", p, att)), t_ns, pub)

    def _on_out(self, record, t_ns: int, pub: int) -> None:
        self._message(record[3], t_ns, pub, 1)

    def _on_step(self, record, t_ns: int, pub: int) -> None:
        _, _, _, imu, out, cmd, extra, t_out = record
        if imu is not None:
            self._received(imu, t_ns, pub)
        if out is not None:   # sent in the same step: the step's log_time, its own send time
            self._message(out, t_ns, pub if t_out is None else t_out, 1)
        self._state(dict(extra) if extra else {}, cmd, t_ns, pub)

    def _on_state(self, record, t_ns: int, pub: int) -> None:
        self._state(dict(record[3]), record[4], t_ns, pub)

    def _state(self, d: dict, cmd, t_ns: int, pub: int) -> None:
        if cmd is not None:
            items = zip(_CMD_KEYS, cmd) if type(cmd) is tuple else cmd.items()
            for key, value in items:
                if key not in d:
                    d[key] = value
        if "p_ref" not in d and "p" in d and "e_p" in d:
            d["p_ref"] = [a - b for a, b in zip(d["p"], d["e_p"])]
        if "eta_e" not in d and self._truth_att is not None and "q_d" in d:
            w, x, y, z = self._truth_att
            wd, xd, yd, zd = d["q_d"]
            d["eta_e"] = w * wd + x * xd + y * yd + z * zd
        cid = self._state_cid
        if cid is None:
            cid = self._state_cid = self._json_channel("/controller/state", "vtol_offboard.ControllerState",
                                                       controller_state_schema)
        self._add(cid, encode_state(d), t_ns, pub)
        if "p_ref" in d and t_ns - self._last_ref_pose_ns >= 50_000_000:
            self._last_ref_pose_ns = t_ns
            cid = self._json_channel("/vehicle/reference", "foxglove.PoseInFrame",
                                     fx.pose_in_frame_schema)
            self._add(cid, encode_json(fx.pose_in_frame(t_ns, d["p_ref"], d.get("q_d", (1, 0, 0, 0)))),
                      t_ns, pub)

    def _on_event(self, record, t_ns: int, pub: int) -> None:
        self._log(t_ns, pub, record[3], record[4], "vtol-offboard")

    def _on_sync(self, record, t_ns: int, pub: int) -> None:
        self.flush()
        self.synced = record[3]

    def _on_meta(self, record, t_ns: int, pub: int) -> None:
        name, data = record[3], record[4]
        self._w.add_metadata(name, {k: meta_str(v) for k, v in data.items()})

    def _on_class(self, record, t_ns: int, pub: int) -> None:
        _, _, _, class_id, module, name = record
        self._classes[class_id] = _Class(getattr(importlib.import_module(module), name))

    def _on_close(self, record, t_ns: int, pub: int) -> None:
        self.dropped = record[3]
        self.closed_by_producer = True
