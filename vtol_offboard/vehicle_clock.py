"""The vehicle clock: one time base for every timestamp the autopilot sends.

Owns:

- the offset of each sensor's stamps to one common vehicle clock.  HIGHRES_IMU's ``time_usec``,
  LOCAL_POSITION_NED's ``time_boot_ms`` and GPS_RAW_INT's ``time_usec`` need not share an epoch
  (ArduPilot's GPS stamp is the Unix time).  The first stamp of a source is aligned to the
  clock's "now" at that moment, and later stamps of that source keep that offset;
- the newest vehicle time.  The clock never steps back: a late, older stamp does not move it;
- "now" between samples.  In lockstep it is the newest vehicle time, because the simulation
  stands still between samples.  In real time it is the newest vehicle time plus the wall time
  since that sample came;
- a monotone "now" for the recorder and the settling meter.  In real time, "now" steps back by
  the sample jitter when a sample comes late; this one never goes below a value it gave.

``SupervisionGrid``: in lockstep the supervision (watchdogs, the sequencer's tick, commands)
runs from the IMU path whenever the vehicle clock crosses the next point of a fixed grid, so its
commands go out at the same simulated time in every run; the wall timer stands by, and takes
over when no sample has come for ``stand_by_s`` of wall time (link loss is wall time).

Pure: the wall time is always an argument (the daemon passes its ``monotonic()``, which a test
can replace), and nothing here reads a clock.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class VehicleClock:
    """See the module docstring.  Times in seconds."""

    lockstep: bool = False
    t: float | None = None          # the newest vehicle time
    t_wall: float | None = None     # the wall time when it came
    t_first: float | None = None    # the first vehicle time (the flight's duration runs from it)
    t_given: float = -math.inf      # the last value monotone_now() gave
    offsets: dict = field(default_factory=dict)   # source -> its stamps minus the vehicle clock

    def align(self, source: str, t: float, wall: float) -> float:
        """The stamp ``t`` of ``source`` on the vehicle clock; the clock advances to it if newer."""
        off = self.offsets.get(source)
        if off is None:
            off = t - (self.now(wall) if self.t is not None else t)
            self.offsets[source] = off
        vt = t - off
        if self.t is None or vt > self.t:
            if self.t is None:
                self.t_first = vt
            self.t = vt
            self.t_wall = wall
        return vt

    def now(self, wall: float) -> float:
        """The vehicle time now: 0 before the first stamp."""
        if self.t is None:
            return 0.0
        if self.lockstep:
            return self.t
        return self.t + (wall - self.t_wall)

    def monotone_now(self, wall: float) -> float | None:
        """``now(wall)``, never below the last value it gave; None before the first stamp."""
        if self.t is None:
            return None
        t = self.now(wall)
        if t < self.t_given:
            return self.t_given
        self.t_given = t
        return t

    def forget(self, *sources: str) -> None:
        """Realign these sources at their next stamp (the autopilot rebooted: its stamps restarted)."""
        for s in sources:
            self.offsets.pop(s, None)

    def duration(self, wall: float) -> float | None:
        """Vehicle time since the first stamp; None before it."""
        return None if self.t_first is None else self.now(wall) - self.t_first


@dataclass
class SupervisionGrid:
    """When the IMU path supervises in lockstep (module docstring).  Times in seconds."""

    period: float = 0.01
    stand_by_s: float = 0.5
    next_t: float | None = None     # the next grid point of vehicle time
    last_wall: float = -math.inf    # the wall time it last supervised

    def due(self, t: float, wall: float) -> bool:
        """True when vehicle time ``t`` reached the next grid point (then the one after is next)."""
        if self.next_t is not None and t < self.next_t:
            return False
        self.next_t = (math.floor(t / self.period + 1e-9) + 1) * self.period   # 0.58 / 0.01 = 57.999...
        self.last_wall = wall
        return True

    def wall_stands_by(self, wall: float) -> bool:
        """True while the IMU path supervised within ``stand_by_s`` of wall time."""
        return wall - self.last_wall < self.stand_by_s
