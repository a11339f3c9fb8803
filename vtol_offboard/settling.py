"""Settling time and final error: the one definition that the daemon's end-of-flight summary and
``vtol-offboard review`` both use (docs/metrics.md).

Pure: fed with control steps ``(t, p, target, phase)`` in time order; no clock, no I/O.  The
daemon feeds it online, one ``update`` per recorded control step, with the values it writes to
``/controller/state`` (t: the step's vehicle time); ``review`` feeds it offline with the rows of
``/controller/state`` (t: their log_time, the same vehicle clock).  Same samples, same code, same
numbers.

Definitions
- A *target window* is a maximal run of consecutive control steps with the same target (the
  goal the reference is shaped towards: the take-off point, a waypoint, a GCS target, the
  landing point).  It starts at its first step and ends at its last; its phase is the phase of
  its first step (the sequencer may change phase a tick before it sets the next goal: that
  does not make a window of its own).  Consecutive waypoints at the same position are one
  window; so are a mission's last waypoint and the hold after it (land = false).
- Its *size* is |target - p| at its first step; its *band* is max(band_frac * size, band_min):
  2 % of the step and at least ``reference.arrive_radius_m`` (0.5 m by default), the tolerance
  within which the daemon counts a waypoint as reached.  The daemon writes the two numbers into
  the log's metadata ("settling"), so ``review`` uses the flight's own.
- *Settling time*: from the window's first step to the first step after which |p - target|
  stays within the band up to the window's last step; None ("not settled") when it is outside
  the band at the window's end.  A non-finite error counts as outside.
- *Final error* of a window: |p - target| at its last step.  The flight's final error is that of
  the last window in phase "mission" or "hold" (for a mission: at the end of the last
  waypoint's hold, just before landing); None when the flight never reached those phases.
- The daemon's summary: ``settle_times_s`` = the settling times of the "mission" windows (one
  per waypoint, None when not settled) and ``final_error_m``.  ``review`` prints every window.

The arrival test that moves the mission on (``reference.MissionTracker``: within
``reference.arrive_radius_m`` with the reference at the goal, for the hold time) is a control
decision, not this measurement; it is not reported as a settling time.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

BAND_FRAC = 0.02
BAND_MIN_M = 0.2          # for a log that does not record its band (the arrival radius of logs before 2026-12-15)
FINAL_PHASES = ("mission", "hold")


class Settling:
    """Settling of one error signal towards a band, from ``t_start``: ``update(t, err)`` per
    sample in time order, ``time_s`` at any moment (None while outside the band)."""

    __slots__ = ("t_start", "band", "entered", "last_error")

    def __init__(self, t_start: float, band: float) -> None:
        self.t_start = float(t_start)
        self.band = float(band)
        self.entered: float | None = None   # first sample of the current run inside the band
        self.last_error = math.nan

    def update(self, t: float, err: float) -> None:
        if err <= self.band:
            if self.entered is None:
                self.entered = t
        else:                       # outside, or not finite
            self.entered = None
        self.last_error = err

    @property
    def time_s(self) -> float | None:
        return None if self.entered is None else max(self.entered - self.t_start, 0.0)


def band_for(size: float, band_frac: float = BAND_FRAC, band_min: float = BAND_MIN_M) -> float:
    return max(band_frac * size, band_min) if math.isfinite(size) else band_min


@dataclass(frozen=True)
class TargetWindow:
    phase: str | None
    target: tuple
    start: tuple              # p at the first step
    t_start: float
    t_end: float
    size_m: float
    band_m: float
    settling_time_s: float | None
    final_error_m: float
    steps: int


class SettlingMeter:
    """Target windows of a flight, built one control step at a time (see the module doc).

    ``update(t, p, target, phase)``: one control step (p and target 3-sequences, t in s;
    phase a label, kept for the window's first step).
    ``windows()``: every window so far, the current one included (as if it ended now).
    """

    __slots__ = ("band_frac", "band_min", "_closed", "_target", "_phase", "_start", "_size",
                 "_s", "_t_end", "_n")

    def __init__(self, band_frac: float = BAND_FRAC, band_min: float = BAND_MIN_M) -> None:
        self.band_frac = float(band_frac)
        self.band_min = float(band_min)
        self._closed: list[TargetWindow] = []
        self._target = None
        self._phase = None
        self._s: Settling | None = None

    def update(self, t: float, p, target, phase: str | None = None) -> None:
        err = math.dist(p, target)
        if self._s is None or tuple(target) != self._target:
            if self._s is not None:
                self._closed.append(self._window())
            self._target, self._phase, self._start = tuple(target), phase, tuple(p)
            self._size = err
            self._s = Settling(t, band_for(err, self.band_frac, self.band_min))
            self._n = 0
        self._s.update(t, err)
        self._t_end = t
        self._n += 1

    def _window(self) -> TargetWindow:
        s = self._s
        return TargetWindow(self._phase, self._target, self._start, s.t_start, self._t_end,
                            self._size, s.band, s.time_s, s.last_error, self._n)

    def windows(self) -> list[TargetWindow]:
        return self._closed + ([self._window()] if self._s is not None else [])


def final_error(windows) -> float | None:
    """The flight's final error (module doc); windows without a phase (a log that does not say)
    all count, so the last one's."""
    ws = list(windows)
    if any(w.phase is not None for w in ws):
        ws = [w for w in ws if w.phase in FINAL_PHASES]
    return ws[-1].final_error_m if ws else None


def summary(windows) -> dict:
    """What the daemon's summary and ``review`` report: settle_times_s (mission windows) and
    final_error_m."""
    ws = list(windows)
    return {"settle_times_s": [w.settling_time_s for w in ws if w.phase == "mission"],
            "final_error_m": final_error(ws)}
