"""Telemetry logs (.tlog) as MAVProxy writes them.

A tlog is a plain sequence of records, each an 8-byte big-endian timestamp in microseconds
since the Unix epoch followed by one raw MAVLink packet (v1 or v2, as on the wire).  MAVProxy,
QGroundControl, Mission Planner and pymavlink (``mavutil.mavlink_connection("x.tlog")``,
``mavlogdump.py``) replay it.  There is no header and no index, so a crash loses at most the
record being written.
"""
from __future__ import annotations

import struct
from typing import BinaryIO, Iterator

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Appends (timestamp, packet) records to a .tlog file; not thread-safe (one writer)."""

    def __init__(self, path: str):
        self.path = str(path)
        self._f: BinaryIO | None = open(self.path, "ab")
        self.count = 0

    def write(self, t_us: int, packet: bytes) -> None:
        if self._f is None:
            raise ValueError(f"tlog {self.path} is closed")
        self._f.write(_STAMP.pack(max(int(t_us), 0)) + bytes(packet))
        self.count += 1

    def stamped_writer(self):
        """A faster ``write(t_us, packet)`` for one hot loop (no checks; t_us >= 0)."""
        write = self._f.write
        pack = _STAMP.pack

        def write_stamped(t_us: int, packet) -> None:
            write(pack(t_us) + packet)

        return write_stamped

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def packet_length(buf: bytes, i: int = 0) -> int:
    """Length of the MAVLink packet starting at buf[i] (0 when it is not a packet start)."""
    if i + 3 > len(buf):
        return 0
    stx = buf[i]
    if stx == 0xFD:  # v2: stx len incompat compat seq sys comp msgid(3) payload crc(2) [sig(13)]
        return 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
    if stx == 0xFE:  # v1: stx len seq sys comp msgid payload crc(2)
        return 8 + buf[i + 1]
    return 0


def iter_tlog(path: str) -> Iterator[tuple[int, bytes]]:
    """(t_us, packet) for each complete record of a tlog (a truncated tail is ignored)."""
    with open(path, "rb") as f:
        data = f.read()
    i, n = 0, len(data)
    while i + 8 < n:
        (t_us,) = _STAMP.unpack_from(data, i)
        length = packet_length(data, i + 8)
        if length == 0 or i + 8 + length > n:
            break
        yield t_us, data[i + 8:i + 8 + length]
        i += 8 + length


def packet_header(packet: bytes) -> tuple[int, int, int, int] | None:
    """(seq, sysid, compid, msgid) of a raw packet, or None when it is not MAVLink."""
    if len(packet) >= 10 and packet[0] == 0xFD:
        return packet[4], packet[5], packet[6], packet[7] | (packet[8] << 8) | (packet[9] << 16)
    if len(packet) >= 6 and packet[0] == 0xFE:
        return packet[2], packet[3], packet[4], packet[5]
    return None
