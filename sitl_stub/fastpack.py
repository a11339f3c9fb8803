"""Packing MAVLink 2 messages without building pymavlink message objects (lockstep speed).

``packer(cls)`` returns ``pack(mav, *values) -> bytes`` that gives exactly the bytes
``cls(*values).pack(mav)`` gives (``values`` in the order of ``cls.fieldnames``, which is the
order of the ``*_encode`` arguments): one ``struct`` call for the payload, MAVLink 2's
trailing-zero truncation, the header and the CRC (fastcrc's CRC-16/MCRF4XX, the one pymavlink
itself uses).  Like pymavlink's ``pack`` it uses ``mav.seq`` and does not advance it.  A
message object costs ~1.5 us to build and ~4 us to pack; this is under 1 us.

It is used only when it proves itself at import (same bytes as pymavlink on sample values) and
only for unsigned links; ``pack`` returns None otherwise and the caller uses pymavlink.
``Prepacked(buf)`` wraps bytes for code that calls ``msg.pack(mav)``.
"""
from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink

try:
    from fastcrc.crc16 import mcrf4xx as _crc
except ImportError:  # pragma: no cover - pymavlink's own dependency; without it: pymavlink
    _crc = None

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class Prepacked:
    """Bytes standing in for a message whose ``pack(mav)`` returns them."""

    __slots__ = ("buf",)

    def __init__(self, buf: bytes):
        self.buf = buf

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        return self.buf


def _make(cls):
    fields = list(cls.fieldnames)
    wire = list(cls.ordered_fieldnames)
    if any(n > 1 for n in getattr(cls, "array_lengths", [])) or any(t == "char" for t in cls.fieldtypes):
        return None  # arrays and strings: not needed here, pymavlink packs them
    order = [fields.index(name) for name in wire]
    identity = order == list(range(len(fields)))
    st = cls.unpacker
    extra = bytes((cls.crc_extra,))
    msgid = cls.id
    lo, hi = msgid & 0xFFFF, msgid >> 16
    hpack, cpack, spack = _HEADER.pack, _CRC.pack, st.pack

    def pack(mav, *values):
        if mav.signing.sign_outgoing:
            return None
        payload = spack(*values) if identity else spack(*[values[i] for i in order])
        payload = payload.rstrip(b"\0") or payload[:1]
        body = hpack(0xFD, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, lo, hi)[1:] + payload
        return b"\xfd" + body + cpack(_crc(body + extra, 0xFFFF))

    return pack


def _proves(cls, pack) -> bool:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    samples = []
    for k in range(3):
        vals = []
        for c_type in cls.fieldtypes:
            if c_type in ("float", "double"):
                vals.append([0.0, -1.25e-3, 12345.678][k])
            else:
                vals.append([0, 1, 7][k])
        samples.append(vals)
    for seq, vals in zip((0, 17, 255), samples):
        mav.seq = seq
        if pack(mav, *vals) != cls(*vals).pack(mav):
            return False
    return True


_CACHE: dict = {}


def packer(cls):
    """``pack(mav, *values) -> bytes | None`` for a pymavlink class, or None if unavailable."""
    if cls in _CACHE:
        return _CACHE[cls]
    fn = None
    if _crc is not None and float(mavlink.WIRE_PROTOCOL_VERSION) == 2.0:
        try:
            fn = _make(cls)
            if fn is not None and not _proves(cls, fn):
                fn = None
        except Exception:  # noqa: BLE001 - any surprise: pymavlink packs
            fn = None
    _CACHE[cls] = fn
    return fn


def parse_datagram(parser, data):
    """``[message]`` for a datagram holding exactly one unsigned MAVLink 2 packet, decoded by
    pymavlink's own ``decode`` (CRC and all) without the byte-stream parser around it (~40 % of
    the receive cost); None for anything else (several packets, signed, v1, a partial buffer,
    a bad CRC), which the caller gives to ``parse_buffer`` as before."""
    n = len(data)
    if (n < 12 or data[0] != 0xFD or data[2] != 0 or n != data[1] + 12 or parser.buf_len() != 0
            or parser.signing.secret_key is not None or getattr(parser, "callback", None) is not None):
        return None
    try:
        m = parser.decode(bytearray(data))
    except Exception:  # noqa: BLE001 - the stream parser reports it its own way
        return None
    parser.total_bytes_received += n
    parser.total_packets_received += 1
    return [m]
