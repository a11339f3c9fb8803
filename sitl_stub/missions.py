"""Missions stored the way the stacks store them, served with the MAVLink mission protocol on
every link (the GCS's and the companion's alike).

PX4 (mavlink_mission.cpp): upload (MISSION_COUNT -> MISSION_REQUEST_INT 0..n-1, each answered
by MISSION_ITEM_INT or MISSION_ITEM -> MISSION_ACK accepted), download (MISSION_REQUEST_LIST ->
MISSION_COUNT -> MISSION_REQUEST_INT / MISSION_REQUEST k -> MISSION_ITEM_INT / MISSION_ITEM k
-> the client's MISSION_ACK), clear (MISSION_CLEAR_ALL -> MISSION_ACK).  Every item is stored
as sent.  MISSION_CURRENT carries ``total`` and ``mission_id`` (a CRC32 of the items; the
extension is newer than pymavlink's common dialect, so it is packed here by hand).
Mission types other than 0 (fence, rally) are stored apart and never flown.

ArduCopter (AP_Mission): item 0 is the home; MISSION_CURRENT has ``total`` (the home left out)
but no ``mission_id``, and its "Flight plan received" goes only to the uploading link.  A download always starts with it (the home as
set, MAV_FRAME_GLOBAL, altitude AMSL; 0, 0, 0 before the home is set), so an empty mission
has a MISSION_COUNT of 1; an uploaded item 0 takes the home's place and is not flown.

Not modelled: the autopilot flying the mission itself (AUTO / MISSION mode), the server-side
retries of a request (the client retries), a second transfer refused while one runs.
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

from pymavlink.dialects.v20 import common as mavlink

from .fastpack import Prepacked

MISSION_ACCEPTED = 0
MISSION_ERROR = 1
MISSION_INVALID_SEQUENCE = 13
NAV_WAYPOINT = 16
FRAME_GLOBAL = 0

Item = Tuple   # (frame, command, current, autocontinue, p1, p2, p3, p4, x int, y int, z float)


def item_of(m) -> Item:
    """A MISSION_ITEM_INT or MISSION_ITEM as stored (x, y as MISSION_ITEM_INT carries them)."""
    x, y = m.x, m.y
    if m.get_type() == "MISSION_ITEM":
        scale = 1e4 if int(m.frame) == 1 else 1e7
        x, y = int(round(x * scale)), int(round(y * scale))
    return (int(m.frame), int(m.command), int(m.current), int(m.autocontinue), float(m.param1), float(m.param2),
            float(m.param3), float(m.param4), int(x), int(y), float(m.z))


def load_wpl(path: str) -> List[Item]:
    """A QGC WPL 110 plan file (what QGroundControl and MAVProxy's ``wp save`` write)."""
    with open(path) as f:
        return parse_wpl(f.read())


def parse_wpl(text: str) -> List[Item]:
    """QGC WPL 110 text: a header line, then per item ``seq current frame command p1 p2 p3 p4
    lat lon alt autocontinue``."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    if not lines or lines[0] != "QGC WPL 110":
        raise ValueError("not a QGC WPL 110 file (its first line must be 'QGC WPL 110')")
    items = []
    for k, ln in enumerate(lines[1:]):
        a = ln.split()
        if len(a) != 12:
            raise ValueError(f"line {k + 2}: {len(a)} values, 12 expected")
        if int(a[0]) != k:
            raise ValueError(f"line {k + 2}: sequence {a[0]}, {k} expected")
        frame = int(a[2])
        scale = 1e4 if frame == 1 else 1e7
        items.append((frame, int(a[3]), int(a[1]), int(a[11]), float(a[4]), float(a[5]), float(a[6]), float(a[7]),
                      int(round(float(a[8]) * scale)), int(round(float(a[9]) * scale)), float(a[10])))
    return items


@dataclass
class _Upload:
    peer: Tuple[int, int]
    mission_type: int
    count: int
    items: List[Item] = field(default_factory=list)


class MissionStore:
    """The missions and the transfers in progress, per link.  ``handle(link_key, msg, home_geo)``
    returns the messages (pymavlink encodes from ``mav``) to send back on that link."""

    def __init__(self, ardupilot: bool = False):
        self.ardupilot = ardupilot
        self.stored: Dict[int, List[Item]] = {0: []}
        self.uploads: Dict[object, _Upload] = {}
        self.current = 0
        self.counters = {"uploads": 0, "downloads": 0, "clears": 0, "items_sent": 0}

    # ----- what is stored
    def items(self, mission_type: int = 0, home_geo=None) -> List[Item]:
        items = list(self.stored.get(mission_type, []))
        if self.ardupilot and mission_type == 0:
            lat, lon, alt = home_geo if home_geo is not None else (0.0, 0.0, 0.0)
            home = (FRAME_GLOBAL, NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0, int(round(lat * 1e7)),
                    int(round(lon * 1e7)), float(alt))
            items = [home] + items[1:]
        return items

    @property
    def mission_id(self) -> int:
        """A CRC32 of the stored mission (PX4 reports such an id; 0 for no mission)."""
        items = self.stored.get(0, [])
        if not items:
            return 0
        return zlib.crc32(repr(items).encode()) or 1

    def total(self) -> int:
        n = len(self.stored.get(0, []))
        return max(0, n - 1) if self.ardupilot else n   # ArduPilot leaves the home out

    # ----- the protocol
    def handle(self, key, m, mav, home_geo=None) -> list:
        typ = m.get_type()
        src = (m.get_srcSystem(), m.get_srcComponent())
        mtype = int(getattr(m, "mission_type", 0))
        out = []

        def ack(result):
            out.append(mav.mission_ack_encode(src[0], src[1], result, mtype))

        if typ == "MISSION_REQUEST_LIST":
            self.counters["downloads"] += 1
            out.append(mav.mission_count_encode(src[0], src[1], len(self.items(mtype, home_geo)), mtype))
        elif typ in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self.items(mtype, home_geo)
            if not 0 <= m.seq < len(items):
                ack(MISSION_INVALID_SEQUENCE)
            else:
                self.counters["items_sent"] += 1
                f, c, cur, ac, p1, p2, p3, p4, x, y, z = items[m.seq]
                if typ == "MISSION_REQUEST_INT":
                    out.append(mav.mission_item_int_encode(src[0], src[1], m.seq, f, c, cur, ac, p1, p2, p3, p4,
                                                           x, y, z, mtype))
                else:
                    scale = 1e-4 if f == 1 else 1e-7
                    out.append(mav.mission_item_encode(src[0], src[1], m.seq, f, c, cur, ac, p1, p2, p3, p4,
                                                       x * scale, y * scale, z, mtype))
        elif typ == "MISSION_COUNT":
            if m.count == 0:
                self.stored[mtype] = []
                ack(MISSION_ACCEPTED)
            else:
                self.uploads[key] = _Upload(src, mtype, int(m.count))
                out.append(mav.mission_request_int_encode(src[0], src[1], 0, mtype))
        elif typ in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            up = self.uploads.get(key)
            if up is None or up.peer != src or up.mission_type != mtype:
                ack(MISSION_ERROR)
            elif m.seq != len(up.items):
                # a repeat of the previous item (our request was lost): ask again for the one due
                out.append(mav.mission_request_int_encode(src[0], src[1], len(up.items), mtype))
            else:
                up.items.append(item_of(m))
                if len(up.items) < up.count:
                    out.append(mav.mission_request_int_encode(src[0], src[1], len(up.items), mtype))
                else:
                    self.stored[mtype] = up.items
                    del self.uploads[key]
                    self.counters["uploads"] += 1
                    if mtype == 0:
                        self.current = 0
                    ack(MISSION_ACCEPTED)
        elif typ == "MISSION_CLEAR_ALL":
            for t in ((0, 1, 2) if mtype == 255 else (mtype,)):
                self.stored[t] = []
            self.counters["clears"] += 1
            ack(MISSION_ACCEPTED)
        return out


def mission_current(mav, seq: int, total: int, state: int, mission_id: int, signed: bool = False):
    """MISSION_CURRENT with ``mission_id`` (payload bytes 6..10), packed by hand: pymavlink's
    common dialect here stops at ``mission_mode``.  Signed links get the plain message."""
    msg = mav.mission_current_encode(seq, total, state, 0)
    if signed or not mission_id:
        return msg
    buf = bytearray(msg.pack(mav))
    payload = struct.pack("<HHBBIII", seq, total, state, 0, mission_id, 0, 0).rstrip(b"\x00") or b"\x00"
    head = bytearray(buf[:10])
    head[1] = len(payload)
    crc = mavlink.x25crc(bytes(head[1:]) + payload)
    crc.accumulate(bytes((mavlink.MAVLink_mission_current_message.crc_extra,)))
    return Prepacked(bytes(head) + payload + struct.pack("<H", crc.crc))
