"""The operator's status line, printed every ``status_period_s`` while a flight runs.

Owns:

- the line's text, made from a ``StatusSnapshot`` of the flight (phase, vehicle time, position,
  the shaped reference, the goal, headings, thrust, stream rates, saturations, recorder drops).
  ``ref`` is the shaped reference p_ref the law tracks, ``e_ref`` = |p - ref| (the tracking
  error), ``e_goal`` = |p - goal| (the distance still to go to the target; large during a
  transit, by design); ``hdg`` the autopilot's heading (ATTITUDE / ATTITUDE_QUATERNION; n/a
  before one arrives), ``ref`` the heading reference the law steers to and ``goal`` where it
  turns to, compass degrees (0 north, 90 east);
- the pacing: a line is due each period, and a line that says the same as the last one before
  its rates (nothing moves: link lost, vehicle silent) is said once, not every period.

Pure: the wall time is an argument; the daemon takes the snapshot and prints.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .heading import heading_deg

NAN3 = (math.nan,) * 3


@dataclass(frozen=True)
class StatusSnapshot:
    phase: str
    t: float                        # vehicle time, s
    p: tuple | None                 # position NED, None before one came
    ref: tuple = NAN3               # the shaped reference position
    goal: tuple = NAN3
    autopilot_yaw: float | None = None    # rad
    chi_ref: float = math.nan       # rad
    chi_goal: float = math.nan      # rad
    thrust: float = 0.0
    imu_hz: float | None = None
    pos_hz: float | None = None
    saturations: int = 0
    rec_dropped: int = 0


def status_line(s: StatusSnapshot) -> str:
    p = s.p or NAN3
    e_ref = math.dist(p, s.ref) if s.p else math.nan
    e_goal = math.dist(p, s.goal) if s.p else math.nan
    ay = s.autopilot_yaw
    hdg = f"{heading_deg(ay):5.1f}" if ay is not None and math.isfinite(ay) else "  n/a"
    chi, chi_goal = heading_deg(s.chi_ref), heading_deg(s.chi_goal)
    ref = s.ref
    return (f"{s.phase:<14} t={s.t:7.2f}s pos N{p[0]:6.2f} E{p[1]:6.2f} D{p[2]:6.2f} "
            f"ref N{ref[0]:6.2f} E{ref[1]:6.2f} D{ref[2]:6.2f} e_ref={e_ref:4.2f} e_goal={e_goal:5.2f}m "
            f"hdg={hdg} (ref {chi:5.1f} goal {chi_goal:5.1f}) deg "
            f"thr={s.thrust:.2f} imu={s.imu_hz or 0:.0f}Hz pos={s.pos_hz or 0:.0f}Hz "
            f"sat={s.saturations} rec_drop={s.rec_dropped}")


@dataclass
class StatusPacing:
    """When a status line is due, and whether it says anything new."""

    period_s: float = 1.0
    last_wall: float | None = None
    last_key: str | None = None

    def due(self, wall: float) -> bool:
        if self.last_wall is None:
            self.last_wall = wall
        if wall - self.last_wall < self.period_s:
            return False
        self.last_wall = wall
        return True

    def new(self, line: str) -> bool:
        """True when ``line`` is to be said: it differs from the last one before its rates."""
        key = line.split(" imu=")[0]
        if key == self.last_key:
            return False
        self.last_key = key
        return True


def snapshot_of(r, t: float, rec_dropped: int = 0) -> StatusSnapshot:
    """The snapshot of a flight held by ``flight_rooms.FlightRooms`` ``r`` (its sequencer
    exists), at vehicle time ``t``."""
    s, i = r.seq, r.inputs
    return StatusSnapshot(s.phase.value, t, i.p, tuple(s.planner.p), s.goal, i.autopilot_yaw, s.heading.chi,
                          s.heading_goal, i.last_thrust, i.imu_rate.rate, i.pos_rate.rate, r.step.saturations,
                          rec_dropped)
