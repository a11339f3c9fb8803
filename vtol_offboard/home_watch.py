"""The home watch: the daemon's side of the home decision (``home.HomeSelector`` decides).

Owns:

- what the home is needed for (``why``, from the configuration): the World Magnetic Model's r1
  when no ``magfield.vector`` is given, the NED origin of ``position.source = "global"``, the
  geodetic positions of an autopilot mission; "" when nothing needs it, and always "" with the
  raw GPS (its own origin is the home, ``gps_wiring``);
- the pacing of MAV_CMD_REQUEST_MESSAGE(HOME_POSITION): once a second until a home is decided
  (wall clock: the vehicle clock may not run yet).  PX4 answers at once (and streams it);
  ArduPilot accepts it but sends nothing before its home is set, then sends it by itself
  (docs/ardupilot.md);
- the progress of the decision: the fallback after the wait (time passes), the sequencer's
  wait note, a HOME_POSITION that comes after a fallback decision (reported, not used);
- the NED position of a GLOBAL_POSITION_INT about the home (``ned_from_global``).

Pure: times are arguments; returns ``effects`` or values for the daemon to act on.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from . import effects as fx


@dataclass
class HomeWatch:
    why: str = ""                       # what the home is needed for, "" when for nothing
    global_source: bool = False         # position.source = "global": no position before the home
    request_every_s: float = 1.0
    requested_wall: float | None = None   # wall time of the last HOME_POSITION request

    @classmethod
    def needs(cls, *, magfield_vector, position_source: str, mission_source, raw_gps: bool) -> "HomeWatch":
        why = []
        if not magfield_vector:
            why.append("for the World Magnetic Model r1")
        if position_source == "global":
            why.append('for the NED origin of position.source = "global"')
        if mission_source == "autopilot":
            why.append("for the mission's geodetic positions")
        return cls("" if raw_gps else " and ".join(why), position_source == "global")

    def request_due(self, sel, wall: float) -> bool:
        """True when a HOME_POSITION request is to go out now."""
        if sel.decided or not self.why:
            return False
        if self.requested_wall is not None and wall - self.requested_wall < self.request_every_s:
            return False
        self.requested_wall = wall
        return True

    def progress(self, sel, seq, now: float) -> list:
        """Let the selector decide the fallback (time passes) and keep the wait note current."""
        if sel.decided or not self.why:
            return []
        ready = seq is not None and seq.imu_seen and (seq.p is not None or self.global_source)
        if sel.update(now, ready):
            return [fx.HOME_KNOWN]
        if seq is not None:
            seq.extra_wait = sel.waiting(self.why, now)
        return []

    def on_home_position(self, sel, seq, now: float, lat_e7: int, lon_e7: int, alt_mm: int) -> list:
        if not self.why:
            return []
        late = sel.late
        if sel.on_home_position(now, lat_e7, lon_e7, alt_mm):
            return [fx.HOME_KNOWN]
        if sel.late is not None and late is None:
            h, lh = sel.home, sel.late
            import pymap3d
            n, e, _d = pymap3d.geodetic2ned(*lh.geo, *h.geo)
            return [fx.say(5, f"{lh.where} came after the home was taken from {h.source}: "
                              f"{math.hypot(n, e):.1f} m away horizontally; keeping the first")]
        return self.progress(sel, seq, now)


def ned_from_global(lat_e7: int, lon_e7: int, alt_mm: int, home_geo) -> tuple:
    """GLOBAL_POSITION_INT's position, NED m about ``home_geo`` (lat deg, lon deg, alt m)."""
    import pymap3d
    return tuple(pymap3d.geodetic2ned(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3, *home_geo))
