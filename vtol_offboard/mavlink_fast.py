"""The per-sample MAVLink path without pymavlink's byte-at-a-time parser (issue 21 item 1).

Pure and I/O-free: bytes in, pymavlink message objects out (and the reverse for one message).

- ``FastParser(mav, names).parse(datagram)`` returns the messages of one UDP datagram: the
  list ``mav.parse_buffer(datagram)`` returns from a fresh parser state (what ``Link.read``
  gives it), equal attribute for attribute, in a third of the time.  The datagram is cut into MAVLink 2 frames by the rule pymavlink's
  stream parser uses (length byte, signed flag); a complete, unsigned frame of one of the
  ``names`` (default ``HOT_MESSAGES``) has its CRC (CRC-16/MCRF4XX with the message's CRC_EXTRA) checked and its payload
  unpacked by the class's own ``struct`` (a MAVLink 2 zero-truncated payload padded back, a
  longer one cut, as ``MAVLink.decode`` does), and becomes an instance of pymavlink's own class
  with the very attributes ``decode`` sets (fields, ``_header``, ``_msgbuf``, ``_payload``,
  ``_crc``, ``_signed``...), so the service, ``Link.accept`` and the recorder
  (``get_msgbuf``, ``__class__``, ``to_dict``) cannot tell the difference.  Anything else
  goes to pymavlink unchanged: another message id, a signed frame, a bad CRC (pymavlink's
  BAD_DATA, counted by ``Link.read`` as before), a v1 frame, garbage, a truncated tail, and
  every frame whenever the parser has a signing key or a callback, or MAV_IGNORE_CRC is set.
  pymavlink's receive counters (``total_packets_received``, ``total_bytes_received``) are
  kept as its parser keeps them.
- ``AttitudeTargetPacker(mav)`` builds a SET_ATTITUDE_TARGET and its packet bytes, the bytes
  ``msg.pack(mav)`` gives (the same header, ``mav.seq``, zero truncation, CRC); unsigned links
  only (``pack`` returns None when ``mav.signing.sign_outgoing``: the caller uses pymavlink).

Each decoder and the packer prove themselves when built (a sample packed by pymavlink must
come back field for field, and the packer's bytes must be pymavlink's); one that does not is
not used, so a pymavlink upgrade changing a class can only make things slower, never wrong.
"""
from __future__ import annotations

import binascii
import keyword
import math
import struct
import sys

try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx   # what pymavlink itself uses when present
except ImportError:  # pragma: no cover - exercised by the tests through _crc_hqx
    _mcrf4xx = None

_REV8 = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def _crc_hqx(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's x25) by the C CRC-CCITT of ``binascii``: MCRF4XX is the same
    polynomial bit-reflected, so reflect the bytes in, the initial value and the result."""
    r = binascii.crc_hqx(data.translate(_REV8), (_REV8[crc & 0xFF] << 8) | _REV8[crc >> 8])
    return (_REV8[r & 0xFF] << 8) | _REV8[r >> 8]


x25 = _mcrf4xx if _mcrf4xx is not None else _crc_hqx

_new = object.__new__
HEADER_V2 = struct.Struct("<BBBBBBBHB")     # magic, len, incompat, compat, seq, sys, comp, id lo, id hi
_CRC16 = struct.Struct("<H")
SIGNED = 0x01
SIGNATURE_LEN = 13

# what the loop reads at rate (the stubs and the real stacks' streams); the rest is rare enough
# for pymavlink.  SET_POSITION_TARGET_LOCAL_NED: a GCS's live target, at its rate.
HOT_MESSAGES = ("HIGHRES_IMU", "LOCAL_POSITION_NED", "ATTITUDE", "ATTITUDE_QUATERNION", "GPS_RAW_INT",
                "GLOBAL_POSITION_INT", "HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME", "TIMESYNC",
                "SCALED_PRESSURE", "SCALED_IMU", "RAW_IMU", "VFR_HUD", "ESTIMATOR_STATUS",
                "EXTENDED_SYS_STATE", "BATTERY_STATUS", "ALTITUDE", "ATTITUDE_TARGET",
                "POSITION_TARGET_LOCAL_NED", "HOME_POSITION", "VIBRATION", "ODOMETRY",
                "SERVO_OUTPUT_RAW", "HIL_STATE_QUATERNION", "SIM_STATE", "SET_POSITION_TARGET_LOCAL_NED")


def _field_exprs(cls) -> list:
    """For each field in ``cls.fieldnames`` order, its value as an expression of the unpacked
    wire tuple ``t``, by the rule of ``MAVLink.decode``: wire order to XML order, an array as a
    list, a char[] as one bytes value with its trailing NULs stripped."""
    len_map = cls.lengths
    exprs = []
    for order, c_type in zip(cls.orders, cls.fieldtypes):
        n = len_map[order]
        tip = sum(len_map[:order])
        if c_type == "char":
            exprs.append(f"t[{tip}].rstrip(NUL)")
        elif n == 1:
            exprs.append(f"t[{tip}]")
        else:
            exprs.append(f"list(t[{tip}:{tip + n}])")
    return exprs


def _builder(cls, params: str, field_exprs, payload_expr: str):
    """A function ``build(<params>)`` returning a ``cls`` object with the attributes pymavlink
    leaves on it after ``decode`` or ``pack`` (the header's values, ``_msgbuf``, ``_crc``,
    ``_payload`` = ``payload_expr``, the fields = ``field_exprs``) stored one by one in the
    order ``__init__`` stores them: several times cheaper than ``__init__`` and the decode's or
    pack's stores after it, and the same object.  ``params`` must include msgbuf, crc, mlen,
    incompat, compat, seq, sysid, compid, msgid."""
    names = list(cls.fieldnames)
    if not all(n.isidentifier() and not keyword.iskeyword(n) and not n.startswith("_") for n in names):
        raise ValueError(f"{cls.msgname}: a field name that is not an attribute name")
    inst = cls(*sample_values(cls, 0))      # the attributes __init__ sets, in its order
    consts = {}
    body = [f"def build({params}):",
            "    h = new(Header)", "    h.mlen = mlen", "    h.seq = seq", "    h.srcSystem = sysid",
            "    h.srcComponent = compid", "    h.msgId = msgid", "    h.incompat_flags = incompat",
            "    h.compat_flags = compat", "    m = new(Cls)"]
    special = {"_header": "h", "_msgbuf": "msgbuf", "_payload": payload_expr, "_crc": "crc"}
    for k, v in inst.__dict__.items():
        if k in names:
            continue
        if k in special:
            body.append(f"    m.{k} = {special[k]}")
        elif k.isidentifier() and not keyword.iskeyword(k):
            name = f"c{len(consts)}"
            consts[name] = v
            body.append(f"    m.{k} = {name}")
        else:
            raise ValueError(f"{cls.msgname}: attribute {k!r}")
    body += [f"    m.{name} = {expr}" for name, expr in zip(names, field_exprs)]
    body.append("    return m")
    ns = {"new": _new, "Header": sys.modules[cls.__module__].MAVLink_header, "Cls": cls, "NUL": b"\x00", **consts}
    exec("\n".join(body), ns)  # noqa: S102 - generated from the class's own field tables
    return ns["build"]


class _Decoder:
    """One message class's decode: its struct, then the object ``decode`` leaves (``_builder``)."""

    __slots__ = ("cls", "unpack", "size", "extra", "pad", "build")

    def __init__(self, cls):
        self.cls = cls
        self.unpack = cls.unpacker.unpack
        self.size = cls.unpacker.size
        self.pad = bytes(self.size)
        self.extra = bytes((cls.crc_extra,))
        # sic: decode's _payload slice starts at 6 (the v1 header length) for v2 too
        self.build = _builder(cls, "t, msgbuf, crc, mlen, incompat, compat, seq, sysid, compid, msgid",
                              _field_exprs(cls), "msgbuf[6:-2]")

    def message(self, frame: bytes, header: tuple, crc: int):
        """The pymavlink message of one complete, unsigned, CRC-checked frame."""
        plen = header[1]
        payload = frame[10:10 + plen]
        size = self.size
        if plen < size:
            payload += self.pad[plen:]
        elif plen > size:
            payload = payload[:size]
        return self.build(self.unpack(payload), bytearray(frame), crc, plen, header[2], header[3], header[4],
                          header[5], header[6], header[7] | (header[8] << 16))




def _same(a, b) -> bool:
    """Two pymavlink messages equal in every attribute and its type (NaN equal to NaN)."""
    da, db = dict(vars(a)), dict(vars(b))
    ha, hb = da.pop("_header"), db.pop("_header")
    if vars(ha) != vars(hb) or list(da) != list(db):
        return False
    return type(a) is type(b) and all(_eq(da[k], db[k]) for k in da)


def _eq(x, y) -> bool:
    if type(x) is not type(y):
        return False
    if isinstance(x, list):
        return len(x) == len(y) and all(_eq(u, v) for u, v in zip(x, y))
    return x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))


def sample_values(cls, k: int = 1) -> list:
    """Deterministic field values for ``cls`` (k = 0: all zero, which truncates the payload to
    one byte; k > 0: non-zero values)."""
    vals = []
    for c_type, n in zip(cls.fieldtypes, (dict(zip(cls.ordered_fieldnames, cls.array_lengths))[f]
                                          for f in cls.fieldnames)):
        if c_type == "char":
            v = (b"ab" * 64)[:max(n, 1) - (1 if n > 2 else 0)] if k else b""
        elif c_type in ("float", "double"):
            v = [0.0, -1.25e-3, 12345.678][k % 3]
        else:
            v = [0, 1, 7][k % 3]
        vals.append([v] * n if n and c_type != "char" else v)
    return vals


_PROVEN: dict = {}     # class -> its _Decoder, or None: decoders are stateless, proved once


def _proven_decoder(mod, cls):
    if cls not in _PROVEN:
        try:
            dec = _Decoder(cls)
        except Exception:  # noqa: BLE001 - e.g. an __init__ that converts its fields
            dec = None
        _PROVEN[cls] = dec if dec is not None and FastParser._proves(mod, cls, dec) else None
    return _PROVEN[cls]


class FastParser:
    """``parse(datagram) -> [messages]`` equal to ``mav.parse_buffer`` on a fresh state; see the
    module doc.  ``mav`` is the link's pymavlink ``MAVLink`` (its counters are kept)."""

    def __init__(self, mav, names=HOT_MESSAGES):
        mod = sys.modules[type(mav).__module__]
        self.mav = mav
        self.ignore_crc = bool(getattr(mod, "MAVLINK_IGNORE_CRC", 0))
        self.decoders: dict = {}
        self.disproved: list = []
        by_name = {cls.msgname: cls for cls in mod.mavlink_map.values()}
        for name in names:
            cls = by_name.get(name)
            if cls is None:
                continue
            dec = _proven_decoder(mod, cls)
            if dec is not None:
                self.decoders[cls.id] = dec
            else:
                self.disproved.append(name)
        self.stats = {"fast": 0, "pymavlink": 0}

    @staticmethod
    def _proves(mod, cls, dec) -> bool:
        """Decoding samples packed by pymavlink gives pymavlink's own decode, attribute for
        attribute (a full payload and a zero-truncated one)."""
        try:
            for k, seq in ((1, 17), (0, 255)):
                tx = mod.MAVLink(None, srcSystem=3, srcComponent=7)
                tx.seq = seq
                buf = cls(*sample_values(cls, k)).pack(tx)
                rx = mod.MAVLink(None)
                ref = rx.decode(bytearray(buf))
                h = HEADER_V2.unpack_from(buf)
                if not _same(dec.message(buf, h, _CRC16.unpack_from(buf, len(buf) - 2)[0]), ref):
                    return False
            return True
        except Exception:  # noqa: BLE001 - a class this cannot handle: pymavlink decodes it
            return False

    def _slow(self, data) -> list:
        """pymavlink's own parse of ``data`` (whole frames or a tail), from a fresh state."""
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = 8
        self.stats["pymavlink"] += 1
        return mav.parse_buffer(data) or []

    def parse(self, data: bytes) -> list:
        mav = self.mav
        if mav.signing.secret_key is not None or mav.callback is not None or self.ignore_crc:
            return self._slow(data)
        decoders = self.decoders
        unpack_header = HEADER_V2.unpack_from
        out = []
        n = len(data)
        i = 0
        nfast = fast_bytes = 0
        while i < n:
            if n - i < 12 or data[i] != 0xFD:
                out += self._slow(data[i:])    # garbage, v1, a truncated tail: pymavlink's way
                break
            flags = data[i + 2]
            end = i + 12 + data[i + 1] + (SIGNATURE_LEN if flags & SIGNED else 0)
            if end > n:
                out += self._slow(data[i:])
                break
            frame = data[i:end]
            start, i = i, end
            h = unpack_header(frame)
            msgid = h[7] | (h[8] << 16)
            dec = decoders.get(msgid) if flags == 0 else None
            if dec is not None:
                crc = frame[-2] | (frame[-1] << 8)
                if x25(dec.extra, x25(frame[1:-2], 0xFFFF)) == crc:
                    # Decoder.message, inlined: this is the per-sample line
                    plen, size = h[1], dec.size
                    payload = frame[10:-2]
                    if plen != size:
                        payload = payload + dec.pad[plen:] if plen < size else payload[:size]
                    out.append(dec.build(dec.unpack(payload), bytearray(frame), crc, plen, 0, h[3], h[4], h[5],
                                         h[6], msgid))
                    nfast += 1
                    fast_bytes += end - start
                    continue
            out += self._slow(frame)      # another id, signed, bad flags or CRC: pymavlink decides
        if nfast:
            mav.total_packets_received += nfast
            mav.total_bytes_received += fast_bytes
            self.stats["fast"] += nfast
        return out


class AttitudeTargetPacker:
    """SET_ATTITUDE_TARGET without pymavlink's generic ``_pack``: ``pack(*encode_args)`` gives
    ``(message, packet bytes)``, the message as ``set_attitude_target_encode(...)`` after
    ``pack(mav)`` and the bytes that ``pack`` returns; None on a signing link (pymavlink signs).
    Like ``pack`` it uses ``mav.seq`` and leaves advancing it to the sender.  ``ok`` is False
    when the packer failed its proof against pymavlink (then ``pack`` is never to be used)."""

    FIELDS = ["time_boot_ms", "target_system", "target_component", "type_mask", "q",
              "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust"]
    WIRE = ["time_boot_ms", "q", "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust",
            "target_system", "target_component", "type_mask"]

    def __init__(self, mav):
        mod = sys.modules[type(mav).__module__]
        self.mav = mav
        cls = self.cls = mod.MAVLink_set_attitude_target_message
        self._spack = cls.unpacker.pack
        self._extra = bytes((cls.crc_extra,))
        self._lo, self._hi = cls.id & 0xFFFF, cls.id >> 16
        self.ok = False
        if list(cls.fieldnames) == self.FIELDS and list(cls.ordered_fieldnames) == self.WIRE:
            self._build = _builder(cls, "msgbuf, crc, mlen, incompat, compat, seq, sysid, compid, msgid, payload, "
                                   + ", ".join(self.FIELDS), self.FIELDS, "payload")
            self.ok = self._proves(mod)

    def pack(self, time_boot_ms, target_system, target_component, type_mask, q, roll, pitch, yaw, thrust):
        mav = self.mav
        if mav.signing.sign_outgoing:
            return None
        payload = self._spack(time_boot_ms, q[0], q[1], q[2], q[3], roll, pitch, yaw, thrust,
                              target_system, target_component, type_mask)
        payload = payload.rstrip(b"\0") or payload[:1]     # MAVLink 2 truncation, one byte kept
        plen, seq, sysid, compid = len(payload), mav.seq, mav.srcSystem, mav.srcComponent
        body = HEADER_V2.pack(0xFD, plen, 0, 0, seq, sysid, compid, self._lo, self._hi)[1:] + payload
        crc = x25(self._extra, x25(body, 0xFFFF))
        buf = b"\xfd" + body + _CRC16.pack(crc)
        m = self._build(bytearray(buf), crc, plen, 0, 0, seq, sysid, compid, self.cls.id, payload,
                        time_boot_ms, target_system, target_component, type_mask, q, roll, pitch, yaw, thrust)
        return m, buf

    def _proves(self, mod) -> bool:
        try:
            saved = self.mav
            for seq, vals in ((0, (0, 0, 0, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0)),
                              (255, (4294967295, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], -0.1, 2.5, 1e-9, 0.61))):
                tx = mod.MAVLink(None, srcSystem=1, srcComponent=191)
                tx.seq = seq
                self.mav = tx
                m, buf = self.pack(*vals)
                ref = self.cls(*vals)
                if ref.pack(tx) != buf or not _same(m, ref):
                    return False
            return True
        except Exception:  # noqa: BLE001 - pymavlink packs
            return False
        finally:
            self.mav = saved
