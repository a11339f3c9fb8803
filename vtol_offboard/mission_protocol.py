"""Missions planned in the ground station: the MAVLink mission protocol as the daemon speaks it
(a client, as QGroundControl is) and the conversion of mission items into waypoints.  Pure: no
sockets, no clock; the service feeds messages and times in and sends what comes out.

Download (mavlink.io "Mission Protocol", what QGroundControl does)::

    daemon                          autopilot
      MISSION_REQUEST_LIST  ->
                            <-  MISSION_COUNT (n)
      MISSION_REQUEST_INT 0 ->
                            <-  MISSION_ITEM_INT 0
      ...                           ...
      MISSION_ACK (accepted) ->

Every request is sent again after ``timeout_s`` (1.5 s, the protocol's default) without its
answer, at most ``retries`` (5) times; then the download fails with the step it waited for.  A
MISSION_ACK with an error from the autopilot ends it too.  MISSION_ITEM (the float form) is
taken like MISSION_ITEM_INT (ArduPilot answers either).

Conversion (``plan_from_items``): NAV_TAKEOFF, NAV_WAYPOINT (param1 hold s, param2 acceptance
radius m, param4 yaw deg), DO_CHANGE_SPEED (param2 m/s for the legs after it), NAV_LAND (the
last item), NAV_RETURN_TO_LAUNCH, in MAV_FRAME_GLOBAL(_INT) (altitude AMSL),
GLOBAL_RELATIVE_ALT(_INT) (above home) or LOCAL_NED.  Geodetic positions become NED about the
home (``home.py``'s decision), placed in the daemon's frame at ``home_local`` (where the vehicle
stands on the ground before take-off: the home both stacks set).  ArduPilot's item 0 is the home
itself and is skipped.  Anything else is refused with its sequence number and the reason, all of
them at once, before anything is armed.

Progress (``MissionProgress``): MISSION_CURRENT (the item flown now) and MISSION_ITEM_REACHED
(each navigation item done) from the daemon's flight state.  ``MissionWatch`` notices the
mission on the autopilot changing after the download (MISSION_CURRENT's ``total`` or
``mission_id``, a GCS's MISSION_COUNT or MISSION_CLEAR_ALL seen through the autopilot, or, where
MISSION_CURRENT has no ``mission_id`` (ArduCopter), the mission downloaded again every 5 s in
flight (vehicle clock) and compared): the flight goes on with the mission downloaded, the service says so.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from .reference import MAX_CRUISE_SPEED, Waypoint

# MAV_CMD
NAV_WAYPOINT = 16
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_CHANGE_SPEED = 178
CMD_NAMES = {NAV_WAYPOINT: "NAV_WAYPOINT", NAV_RETURN_TO_LAUNCH: "NAV_RETURN_TO_LAUNCH", NAV_LAND: "NAV_LAND",
             NAV_TAKEOFF: "NAV_TAKEOFF", DO_CHANGE_SPEED: "DO_CHANGE_SPEED", 17: "NAV_LOITER_UNLIM",
             18: "NAV_LOITER_TURNS", 19: "NAV_LOITER_TIME", 82: "NAV_SPLINE_WAYPOINT", 93: "NAV_DELAY",
             112: "CONDITION_DELAY", 177: "DO_JUMP", 183: "DO_SET_SERVO", 201: "DO_SET_ROI",
             206: "DO_SET_CAM_TRIGG_DIST", 2000: "IMAGE_START_CAPTURE", 84: "NAV_VTOL_TAKEOFF",
             85: "NAV_VTOL_LAND", 115: "CONDITION_YAW"}

# MAV_FRAME
FRAME_GLOBAL = 0
FRAME_LOCAL_NED = 1
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
FRAME_NAMES = {0: "GLOBAL", 1: "LOCAL_NED", 2: "MISSION", 3: "GLOBAL_RELATIVE_ALT", 4: "LOCAL_ENU",
               5: "GLOBAL_INT", 6: "GLOBAL_RELATIVE_ALT_INT", 7: "LOCAL_OFFSET_NED", 8: "BODY_NED",
               9: "BODY_OFFSET_NED", 10: "GLOBAL_TERRAIN_ALT", 11: "GLOBAL_TERRAIN_ALT_INT"}
GLOBAL_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_INT)
RELATIVE_FRAMES = (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT)
POSITION_FRAMES = GLOBAL_FRAMES + RELATIVE_FRAMES + (FRAME_LOCAL_NED,)

# MAV_MISSION_RESULT
MISSION_ACCEPTED = 0
MISSION_RESULTS = {0: "accepted", 1: "error", 2: "unsupported frame", 3: "unsupported command",
                   4: "no space", 5: "invalid", 6: "invalid param1", 7: "invalid param2",
                   8: "invalid param3", 9: "invalid param4", 10: "invalid x", 11: "invalid y",
                   12: "invalid z", 13: "invalid sequence", 14: "denied", 15: "cancelled"}
MISSION_TYPE_MISSION = 0

TIMEOUT_S = 1.5     # the mission protocol's default item timeout (mavlink.io)
RETRIES = 5


def cmd_name(cmd: int) -> str:
    return CMD_NAMES.get(int(cmd), f"MAV_CMD {int(cmd)}")


def frame_name(frame: int) -> str:
    return FRAME_NAMES.get(int(frame), f"frame {int(frame)}")


@dataclass(frozen=True)
class MissionItem:
    """One item as MISSION_ITEM_INT carries it: x, y integers (degrees x 1e7, or metres x 1e4
    in a local frame), z a float (metres)."""

    seq: int
    frame: int
    command: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1

    @classmethod
    def from_msg(cls, msg) -> "MissionItem":
        """From a MISSION_ITEM_INT, or a MISSION_ITEM (x, y floats: degrees, or metres locally)."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            scale = 1e4 if int(msg.frame) == FRAME_LOCAL_NED else 1e7
            x = int(round(x * scale)) if math.isfinite(x) else 0
            y = int(round(y * scale)) if math.isfinite(y) else 0
        return cls(int(msg.seq), int(msg.frame), int(msg.command), float(msg.param1), float(msg.param2),
                   float(msg.param3), float(msg.param4), int(x), int(y), float(msg.z), int(msg.current),
                   int(msg.autocontinue))

    def describe(self) -> str:
        return f"item {self.seq} ({cmd_name(self.command)})"


# ---------------------------------------------------------------------------- the download
@dataclass(frozen=True)
class Send:
    """A message for the autopilot: ``kind`` "request_list" | "request_int" (``seq``) | "ack"
    (``result``); or a broadcast the autopilot forwards to the GCS: "current" (MISSION_CURRENT
    ``seq`` of ``total``) | "reached" (MISSION_ITEM_REACHED ``seq``)."""

    kind: str
    seq: int = 0
    result: int = MISSION_ACCEPTED
    total: int = 0


class MissionDownload:
    """The client side of a mission download.  ``start(t)``, then feed ``on_count`` /
    ``on_item`` / ``on_ack`` and call ``tick(t)``; each returns the ``Send``s due.  ``done``
    with ``items`` (in sequence order), or ``error`` (a sentence) once it failed."""

    def __init__(self, timeout_s: float = TIMEOUT_S, retries: int = RETRIES):
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.count: int | None = None
        self.items: list[MissionItem] = []
        self.done = False
        self.error = ""
        self.started = False
        self.resent = 0                 # requests sent again (lost answers)
        self._next = 0
        self._sent_at = -math.inf
        self._tries = 0
        self._t0 = None

    @property
    def active(self) -> bool:
        return self.started and not self.done and not self.error

    @property
    def progress(self) -> str:
        if self.count is None:
            return "waiting for MISSION_COUNT"
        return f"item {self._next}/{self.count}"

    def start(self, t: float) -> list:
        self.started = True
        self._t0 = t
        return self._send(t, Send("request_list"))

    def _send(self, t, s: Send) -> list:
        self._sent_at = t
        self._tries += 1
        if self._tries > 1:
            self.resent += 1
        return [s]

    def _request(self) -> Send:
        return Send("request_list") if self.count is None else Send("request_int", self._next)

    def on_count(self, t: float, count: int) -> list:
        if not self.active or self.count is not None:
            return []
        self.count = int(count)
        self._tries = 0
        if self.count == 0:
            self.done = True
            return []    # nothing to acknowledge: the transaction ends with the count (mavlink.io)
        return self._send(t, self._request())

    def on_item(self, t: float, item: MissionItem) -> list:
        if not self.active or self.count is None or item.seq != self._next:
            return []    # a duplicate or out-of-order answer: the pending request stands
        self.items.append(item)
        self._next += 1
        self._tries = 0
        if self._next >= self.count:
            self.done = True
            return [Send("ack", result=MISSION_ACCEPTED)]
        return self._send(t, self._request())

    def on_ack(self, t: float, result: int) -> list:
        """A MISSION_ACK from the autopilot during the download: an error ends it."""
        if self.active and int(result) != MISSION_ACCEPTED:
            self.error = (f"the autopilot ended the mission download at {self.progress} with MISSION_ACK "
                          f"{MISSION_RESULTS.get(int(result), int(result))}")
        return []

    def tick(self, t: float) -> list:
        if not self.active or t - self._sent_at < self.timeout_s:
            return []
        if self._tries > self.retries:
            what = "MISSION_COUNT" if self.count is None else f"MISSION_ITEM_INT {self._next}"
            asked = "MISSION_REQUEST_LIST" if self.count is None else f"MISSION_REQUEST_INT {self._next}"
            self.error = (f"mission download timed out: no {what} after {self._tries} x {asked} "
                          f"({self.timeout_s:g} s apart, {t - self._t0:.1f} s in all)")
            return []
        return self._send(t, self._request())


# ---------------------------------------------------------------------------- the conversion
@dataclass(frozen=True)
class Refusal:
    seq: int
    reason: str

    def __str__(self) -> str:
        return f"item {self.seq}: {self.reason}"


class MissionRefused(ValueError):
    """Items the daemon cannot fly; ``refusals`` says which and why."""

    def __init__(self, refusals):
        self.refusals = list(refusals)
        super().__init__("mission refused: " + "; ".join(str(r) for r in self.refusals))


@dataclass
class Plan:
    """What the sequencer flies: ``waypoints`` (in the daemon's NED frame), for each the item
    flown then (``current``) and the item reached when it is done (``reached``, None for the
    approach leg of a landing), whether it ends on the ground (``land``) and the item reached
    at touchdown (``land_seq``)."""

    waypoints: list = field(default_factory=list)
    current: list = field(default_factory=list)
    reached: list = field(default_factory=list)
    land: bool = False
    land_seq: int | None = None
    count: int = 0              # MISSION_COUNT of the download (home included on ArduPilot)
    first_seq: int = 0          # the first item flown (1 on ArduPilot: 0 is the home)

    def describe(self) -> str:
        n = len([r for r in self.reached if r is not None])
        end = f", then land (item {self.land_seq})" if self.land else ""
        return f"{n} waypoint(s){end}"


def _finite(*xs) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


def plan_from_items(items, *, home_geo, home_local=(0.0, 0.0, 0.0), fence=None, skip_home: bool = False,
                    takeoff_alt_m: float = 2.5) -> Plan:
    """The waypoints of a downloaded mission, or ``MissionRefused`` naming every item that cannot
    be flown.  ``home_geo`` (lat deg, lon deg, alt m AMSL) is the daemon's home, ``home_local``
    where it is in the daemon's NED frame; ``fence`` a ``reference.Geofence`` (None: no check);
    ``skip_home``: item 0 is the autopilot's home (ArduPilot)."""
    import pymap3d

    items = sorted(items, key=lambda it: it.seq)
    plan = Plan(count=len(items))
    if skip_home and items and items[0].seq == 0:
        items = items[1:]
        plan.first_seq = 1
    refusals: list = []
    if not items:
        raise MissionRefused([Refusal(0, "the autopilot holds no mission to fly (plan one in the ground station "
                                         "and upload it)")])
    h_lat, h_lon, h_alt = (float(x) for x in home_geo)
    hn, he, hd = (float(x) for x in home_local)
    speed = None
    last = (hn, he, hd - float(takeoff_alt_m))      # where the vehicle is when an item starts
    ended_by = None

    def place(it) -> tuple | None:
        """The item's position in the daemon's frame (None after a refusal)."""
        if it.frame == FRAME_LOCAL_NED:
            return (it.x * 1e-4, it.y * 1e-4, float(it.z))
        lat, lon = it.x * 1e-7, it.y * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            refusals.append(Refusal(it.seq, f"latitude {lat:.7f}, longitude {lon:.7f} out of range"))
            return None
        alt_above_home = it.z if it.frame in RELATIVE_FRAMES else it.z - h_alt
        n, e, _ = pymap3d.geodetic2ned(lat, lon, h_alt, h_lat, h_lon, h_alt)
        return (hn + float(n), he + float(e), hd - float(alt_above_home))

    def fenced(it, p) -> bool:
        if fence is None or not fence.enabled or tuple(fence.clamp(p)) == tuple(p):
            return True
        refusals.append(Refusal(it.seq, f"{cmd_name(it.command)} at N {p[0]:.1f} E {p[1]:.1f} D {p[2]:.1f} m is "
                                        f"outside the geofence (north {list(fence.north)}, east "
                                        f"{list(fence.east)}, down {list(fence.down)})"))
        return False

    def add(p, current, reached, hold=0.0, radius=None, yaw=None):
        plan.waypoints.append(Waypoint(*p, hold_s=hold, speed=speed, radius=radius, yaw_deg=yaw))
        plan.current.append(current)
        plan.reached.append(reached)

    for it in items:
        c = it.command
        if ended_by is not None:
            refusals.append(Refusal(it.seq, f"{cmd_name(c)} comes after {ended_by}, which ends the flight on the "
                                            f"ground"))
            continue
        if not _finite(it.param1, it.param2, it.param3, it.z):
            refusals.append(Refusal(it.seq, f"{cmd_name(c)} has a non-finite parameter"))
            continue
        if c == DO_CHANGE_SPEED:
            kind, v = it.param1, it.param2
            if kind not in (0.0, 1.0):
                refusals.append(Refusal(it.seq, f"DO_CHANGE_SPEED of speed type {kind:g} (only 0 air / 1 ground "
                                                f"speed: the horizontal cruise)"))
            elif v == -2.0:
                speed = None
            elif v == -1.0:
                pass
            elif not 0.0 < v <= MAX_CRUISE_SPEED:
                refusals.append(Refusal(it.seq, f"DO_CHANGE_SPEED {v:g} m/s outside (0, {MAX_CRUISE_SPEED:g}] m/s"))
            else:
                speed = float(v)
            continue
        if c not in (NAV_TAKEOFF, NAV_WAYPOINT, NAV_LAND, NAV_RETURN_TO_LAUNCH):
            refusals.append(Refusal(it.seq, f"{cmd_name(c)} is not supported (supported: NAV_TAKEOFF, "
                                            f"NAV_WAYPOINT, DO_CHANGE_SPEED, NAV_LAND, NAV_RETURN_TO_LAUNCH)"))
            continue
        if c == NAV_RETURN_TO_LAUNCH:
            p = (hn, he, last[2])
            add(p, it.seq, None)
            plan.land, plan.land_seq, ended_by = True, it.seq, f"item {it.seq} (NAV_RETURN_TO_LAUNCH)"
            continue
        here = c in (NAV_TAKEOFF, NAV_LAND) and it.x == 0 and it.y == 0 and it.frame != FRAME_LOCAL_NED
        if not here and it.frame not in POSITION_FRAMES:
            refusals.append(Refusal(it.seq, f"{cmd_name(c)} in {frame_name(it.frame)}, an unsupported frame "
                                            f"(supported: GLOBAL(_INT), GLOBAL_RELATIVE_ALT(_INT), LOCAL_NED)"))
            continue
        if c == NAV_LAND:
            p = last if here else place(it)
            if p is None:
                continue
            p = (p[0], p[1], last[2])        # the approach at the altitude flown, then down
            if not fenced(it, p):
                continue
            if math.dist(p, last) > 0.05:
                add(p, it.seq, None)
            plan.land, plan.land_seq, ended_by = True, it.seq, f"item {it.seq} (NAV_LAND)"
            continue
        if c == NAV_TAKEOFF:
            if here:      # no position: climb where it stands (altitude AMSL in a GLOBAL frame)
                alt = it.z - h_alt if it.frame in GLOBAL_FRAMES else it.z
                p = (last[0], last[1], hd - float(alt))
            else:
                p = place(it)
            hold, radius = 0.0, None
        else:
            p = place(it)
            hold, radius = it.param1, it.param2
            if hold < 0:
                refusals.append(Refusal(it.seq, f"NAV_WAYPOINT hold time {hold:g} s is negative"))
                continue
            if radius < 0:
                refusals.append(Refusal(it.seq, f"NAV_WAYPOINT acceptance radius {radius:g} m is negative"))
                continue
        if p is None or not fenced(it, p):
            continue
        yaw = float(it.param4) if math.isfinite(it.param4) else None     # NaN: keep the heading
        if yaw is not None and not -360.0 <= yaw <= 360.0:
            refusals.append(Refusal(it.seq, f"yaw (param4) {yaw:g} deg is outside [-360, 360]"))
            continue
        add(p, it.seq, it.seq, hold=float(hold), radius=float(radius) if radius else None, yaw=yaw)
        last = p
    if not refusals and not plan.waypoints:
        refusals.append(Refusal(items[-1].seq, "the mission has no position to fly to (no NAV_TAKEOFF, "
                                               "NAV_WAYPOINT or NAV_LAND with a position)"))
    if refusals:
        raise MissionRefused(refusals)
    return plan


# ---------------------------------------------------------------------------- progress
class MissionProgress:
    """MISSION_CURRENT and MISSION_ITEM_REACHED from the flight: ``update(phase, index, t)``
    with the sequencer's phase name and the mission tracker's waypoint index (None when no
    mission tracker runs: take-off, a GCS target) returns ``[("current", seq) | ("reached",
    seq)]`` due now: every change at once, MISSION_CURRENT again every ``period_s``.  The
    landing item is reached at touchdown (the phase after "land" is "disarm")."""

    def __init__(self, plan: Plan, period_s: float = 1.0):
        self.plan = plan
        self.period_s = float(period_s)
        self.current: int | None = None
        self.reached: list = []
        self._index = 0           # waypoints done
        self._sent_at = -math.inf
        self._landing = False

    def _reach(self, out, seq):
        if seq is not None and seq not in self.reached:
            self.reached.append(seq)
            out.append(("reached", seq))

    def update(self, phase: str, index: int | None, t: float) -> list:
        out = []
        plan = self.plan
        n = len(plan.waypoints)
        if index is not None:
            while self._index < min(index, n):
                self._reach(out, plan.reached[self._index])
                self._index += 1
        done = self._index >= n
        if phase == "land" and done:
            self._landing = True
        if phase in ("disarm", "done") and self._landing and plan.land:
            self._reach(out, plan.land_seq)
        if done and plan.land and (self._landing or phase == "mission"):
            cur = plan.land_seq
        elif not done:
            cur = plan.current[self._index]
        else:
            cur = plan.current[-1] if plan.current else None
        if phase in ("error", "stopped", "failsafe"):
            cur = None              # nothing is flown any more: the last MISSION_CURRENT stands
        if cur is not None and (cur != self.current or t - self._sent_at >= self.period_s):
            self.current = cur
            self._sent_at = t
            out.insert(0, ("current", cur))
        return out


# ---------------------------------------------------------------------------- changes
def mission_current_id(msgbuf: bytes) -> int | None:
    """MISSION_CURRENT's ``mission_id`` (a MAVLink 2 extension newer than pymavlink's common
    dialect here) from the packed message: bytes 6..10 of its payload; None when absent or 0
    (not set)."""
    b = bytes(msgbuf or b"")
    if len(b) < 10 or b[0] != 0xFD:
        return None
    payload = b[10:10 + b[1]]
    if len(payload) < 10:
        return None
    mid = struct.unpack_from("<I", payload, 6)[0]
    return mid or None


class MissionWatch:
    """Notices the mission on the autopilot changing after the download; each ``on_*`` returns a
    sentence to say (once per change) or ""."""

    def __init__(self, count: int, mission_id: int | None = None):
        self.count = int(count)          # the download's
        self.mission_id = mission_id
        self.total = None                # MISSION_CURRENT.total as first seen (its meaning differs:
                                         # PX4 counts every item, ArduPilot leaves the home out)
        self.changes: list = []

    def changed(self, what: str) -> str:
        text = (f"the mission on the autopilot changed ({what}); flying on with the mission downloaded at "
                f"start ({self.count} items): restart the daemon to fly the new one")
        self.changes.append(what)
        return text

    def on_current(self, total: int | None, mission_id: int | None) -> str:
        if mission_id is not None:
            if self.mission_id is None:
                self.mission_id = mission_id      # the first id seen is the downloaded mission's
            elif mission_id != self.mission_id:
                old, self.mission_id = self.mission_id, mission_id
                return self.changed(f"MISSION_CURRENT mission_id {old:#010x} -> {mission_id:#010x}")
        if total is not None and int(total) != 0xFFFF:
            if self.total is None:
                self.total = int(total)
            elif int(total) != self.total:
                old, self.total = self.total, int(total)
                return self.changed(f"MISSION_CURRENT total {old} -> {int(total)}")
        return ""

    def on_count(self, count: int, source: str) -> str:
        return self.changed(f"MISSION_COUNT {int(count)} from {source}: an upload")

    def on_clear(self, source: str) -> str:
        return self.changed(f"MISSION_CLEAR_ALL from {source}")


# ---------------------------------------------------------------------------- the daemon's side
@dataclass
class MissionOut:
    sends: list = field(default_factory=list)    # Send
    notes: list = field(default_factory=list)    # (severity, text, to the GCS too)
    plan: Plan | None = None                     # decided now: fly it
    error: str = ""                              # decided now: refuse the flight (exit 4)


class AutopilotMission:
    """``--mission autopilot`` from the bind to the landing, as the service drives it: the
    download and the conversion (``tick``, from the moment the home and the position are known:
    the plan is placed about them, and the mission flown is the one on the autopilot just
    before arming, with time to upload it after the daemon connected), the progress
    (``progress``) and the changes (``on_message``).  ``t`` is the service's wall clock (a
    link protocol: its timeouts count real time); the in-flight recheck is paced on the vehicle
    clock (``tick(vt=...)``)."""

    def __init__(self, *, skip_home: bool = False, fence=None, takeoff_alt_m: float = 2.5,
                 timeout_s: float = TIMEOUT_S, retries: int = RETRIES, recheck_s: float | None = 5.0):
        self.skip_home = skip_home
        self.fence = fence
        self.takeoff_alt_m = takeoff_alt_m
        self.download = MissionDownload(timeout_s, retries)
        self.plan: Plan | None = None
        self.refused: MissionRefused | None = None
        self.error = ""
        self.watch: MissionWatch | None = None
        self.progress_: MissionProgress | None = None
        self._first_id = None       # MISSION_CURRENT mission_id seen during the download
        self.recheck_s = recheck_s  # None: never download again in flight
        self._recheck: MissionDownload | None = None
        self._recheck_at = -math.inf
        self._said = None
        self.rechecks_failed = 0

    @property
    def wait_text(self) -> str:
        """What the sequencer still waits for ("" once decided)."""
        if self.plan is not None or self.error:
            return ""
        if not self.download.started:
            return "the home and the position, then the mission from the autopilot"
        return f"the mission from the autopilot ({self.download.progress})"

    def tick(self, t: float, home_geo=None, home_local=None, vt: float | None = None) -> MissionOut:
        """``t`` the wall clock (the protocol's timeouts), ``vt`` the vehicle clock (the recheck's
        period: the same flight in lockstep whatever the machine's speed; ``t`` when None)."""
        vt = t if vt is None else vt
        if self.plan is not None:
            return self._recheck_tick(t, vt)
        out = MissionOut()
        if self.error:
            return out
        d = self.download
        if not d.started:
            if home_geo is None or home_local is None:
                return out       # the download waits for what places the plan (and the latest upload)
            out.sends += d.start(t)
            out.notes.append((6, "downloading the mission from the autopilot (MISSION_REQUEST_LIST)", False))
            return out
        if d.active:
            n = d.resent
            out.sends += d.tick(t)
            if d.resent > n:
                out.notes.append((5, f"mission download: no answer within {d.timeout_s:g} s, asking again "
                                     f"({d.progress}, retry {d._tries - 1})", False))
        if d.error:
            self.error = d.error
            out.error = d.error
            return out
        if not d.done or home_geo is None or home_local is None:
            return out
        try:
            self.plan = plan_from_items(d.items, home_geo=home_geo, home_local=home_local, fence=self.fence,
                                        skip_home=self.skip_home, takeoff_alt_m=self.takeoff_alt_m)
        except MissionRefused as exc:
            self.refused = exc
            for r in exc.refusals:
                out.notes.append((3, f"mission item {r.seq} refused: {r.reason}", True))
            self.error = (f"mission refused before arming: {len(exc.refusals)} item(s) cannot be flown: "
                          + "; ".join(str(r) for r in exc.refusals))
            out.error = self.error       # the sequencer ends with it ("phase error (...)")
            return out
        p = self.plan
        self.watch = MissionWatch(d.count, self._first_id)
        self.progress_ = MissionProgress(p)
        self._recheck_at = vt
        out.plan = p
        out.notes.append((6, f"mission from the autopilot: {d.count} item(s) -> {p.describe()}", True))
        for w, cur, reached in zip(p.waypoints, p.current, p.reached):
            extra = "".join([f", hold {w.hold_s:g} s" if w.hold_s else "",
                             f", radius {w.radius:g} m" if w.radius is not None else "",
                             f", speed {w.speed:g} m/s" if w.speed is not None else "",
                             f", yaw {w.yaw_deg:g} deg" if w.yaw_deg is not None else "",
                             "" if reached is not None else " (approach)"])
            out.notes.append((6, f"  item {cur}: N {w.n:.1f} E {w.e:.1f} D {w.d:.1f}{extra}", False))
        return out

    @staticmethod
    def _feed(dl: MissionDownload, t: float, msg) -> list:
        """A download's answer from the autopilot: its sends."""
        typ = msg.get_type()
        if getattr(msg, "mission_type", 0) != MISSION_TYPE_MISSION:
            return []
        if typ == "MISSION_COUNT":
            return dl.on_count(t, msg.count)
        if typ in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return dl.on_item(t, MissionItem.from_msg(msg))
        if typ == "MISSION_ACK":
            return dl.on_ack(t, msg.type)
        return []

    def on_message(self, t: float, msg, from_autopilot: bool, source: str = "") -> MissionOut:
        """A MISSION_* message (from the bound autopilot, or a GCS's seen through it)."""
        out = MissionOut()
        typ = msg.get_type()
        d = self.download
        if from_autopilot and d.active:
            if typ == "MISSION_CURRENT":
                self._first_id = mission_current_id(msg.get_msgbuf()) or self._first_id
            else:
                out.sends += self._feed(d, t, msg)
                if d.done and d.count == 0:
                    out.notes.append((5, "the autopilot holds no mission (MISSION_COUNT 0)", False))
            return out
        w = self.watch
        if w is None:
            return out
        rc = self._recheck
        if from_autopilot and rc is not None and rc.active and typ != "MISSION_CURRENT":
            out.sends += self._feed(rc, t, msg)
            if rc.done:
                self._compare(out)
            return out
        text = ""
        if typ == "MISSION_CURRENT" and from_autopilot:
            text = w.on_current(getattr(msg, "total", None), mission_current_id(msg.get_msgbuf()))
        elif typ == "MISSION_COUNT" and not from_autopilot and getattr(msg, "mission_type", 0) == MISSION_TYPE_MISSION:
            text = w.on_count(msg.count, source)
        elif typ == "MISSION_CLEAR_ALL" and not from_autopilot and getattr(msg, "mission_type", 0) in (0, 255):
            text = w.on_clear(source)
        if text:
            out.notes.append((4, text, True))
        return out

    # ---- the recheck: autopilots whose MISSION_CURRENT carries no mission_id (ArduCopter, and
    # "Flight plan received" goes only to the uploading link) are asked for their mission again
    # every recheck_s while it is flown, and the items compared with the ones downloaded
    def _recheck_tick(self, t: float, vt: float) -> MissionOut:
        out = MissionOut()
        w, rc = self.watch, self._recheck
        if w is None or w.mission_id is not None or self.recheck_s is None:
            return out
        if rc is not None and rc.active:
            out.sends += rc.tick(t)
            if rc.error:
                self.rechecks_failed += 1
                self._recheck_at = vt
            return out
        if vt - self._recheck_at >= self.recheck_s:
            self._recheck = MissionDownload(self.download.timeout_s, 1)
            out.sends += self._recheck.start(t)
            self._recheck_at = vt
        return out

    def _compare(self, out: MissionOut) -> None:
        """A recheck done: said once if its items differ from the flown mission's (the home
        item, which ArduCopter moves at arming, and the ``current`` flags left out)."""
        def key(items):
            skip = 1 if self.skip_home else 0
            return [(i.seq, i.frame, i.command, *(None if not math.isfinite(v) else round(v, 4) for v in
                                                  (i.param1, i.param2, i.param3, i.param4, i.z)), i.x, i.y)
                    for i in items[skip:]]
        new = key(self._recheck.items)
        if new != key(self.download.items) and new != self._said:
            self._said = new
            out.notes.append((4, self.watch.changed(f"its items differ from the ones flown ({self._recheck.count} "
                                                     f"now, MISSION_REQUEST_LIST again)"), True))

    def progress(self, t: float, phase: str, tracker=None) -> MissionOut:
        """MISSION_CURRENT / MISSION_ITEM_REACHED due now (``MissionProgress.update``) from the
        sequencer's phase and its tracker (the mission's from the mission phase on)."""
        out = MissionOut()
        if self.progress_ is None:
            return out
        mine = tracker is not None and phase in ("mission", "hold", "land", "disarm", "done")
        for kind, seq in self.progress_.update(phase, tracker.index if mine else None, t):
            out.sends.append(Send(kind, seq, total=self.download.count or 0))
            if kind == "reached":
                out.notes.append((6, f"mission item {seq} reached (MISSION_ITEM_REACHED)", False))
        return out

    def summary(self) -> dict:
        """For the end-of-flight summary: what was downloaded, refused, reached, noticed."""
        p, d = self.plan, self.download
        return {"count": d.count, "resent": d.resent, "error": self.error,
                "refused": [] if self.refused is None else [(r.seq, r.reason) for r in self.refused.refusals],
                "waypoints": None if p is None else len(p.waypoints), "land_seq": None if p is None else p.land_seq,
                "reached": [] if self.progress_ is None else list(self.progress_.reached),
                "changes": [] if self.watch is None else list(self.watch.changes),
                "rechecks_failed": self.rechecks_failed}


def encode_send(mav, target_system: int, target_component: int, x):
    """The MAVLink message of a ``Send`` (``mav``: a pymavlink ``MAVLink`` encoder); the
    "current" and "reached" ones are broadcasts: the autopilot forwards them to the GCS."""
    ts, tc = target_system or 0, target_component or 0
    if x.kind == "request_list":
        return mav.mission_request_list_encode(ts, tc, 0)
    if x.kind == "request_int":
        return mav.mission_request_int_encode(ts, tc, x.seq, 0)
    if x.kind == "ack":
        return mav.mission_ack_encode(ts, tc, x.result, 0)
    if x.kind == "current":
        return mav.mission_current_encode(x.seq, x.total, 3, 0)
    if x.kind == "reached":
        return mav.mission_item_reached_encode(x.seq)
    raise KeyError(x.kind)
