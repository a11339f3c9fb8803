"""The recorder's log_time: the vehicle's clock, as an epoch anchored at its first sample.

Pure (no clock of its own): ``LogClock.log_ns(wall_ns, vehicle_s)`` is called by the
recorder process once per recorded item, in the order the items were recorded, and returns the
item's MCAP log_time (ns since the Unix epoch).

- ``vehicle_s`` is the caller's vehicle clock in seconds (any origin, monotone; the daemon passes
  ``Daemon.now()``: the sensor clock aligned across streams, in lockstep the simulated clock).
  The first item carrying one fixes the anchor: ``anchor_ns`` = its wall time ``wall_ns``, and from
  then on ``log_time = anchor_ns + (vehicle_s - anchor_vehicle_s) * 1e9``.  A lockstep flight of
  71 simulated seconds therefore spans 71 s of log_time, however fast the machine flew it.
- Before the anchor exists (the first heartbeat, the stream requests: nothing has a vehicle time
  yet) the log_time is the wall time.  The anchor is the wall time of the first vehicle-timed
  item, so the change-over is continuous.
- After the anchor, an item without a (finite) vehicle time gets the latest log_time (it is "now" as the
  vehicle clock last said; the wall clock is not mixed in, as it runs at another pace in lockstep).
- log_time never decreases: a value below the previous one is raised to it.  Readers (Foxglove,
  PlotJuggler, ``review``) may then rely on file order = log_time order.  This clamps the wall
  clock stepping back (NTP) before the anchor, and in real time the jitter of ``now()`` (the
  sensor clock advanced by the wall clock between samples can overshoot the next sample's own
  time by the transport delay's jitter, a few ms at most); in lockstep the vehicle clock is
  monotone and nothing is clamped.

publish_time is not this module's business: it is the wall time, written as given.
"""
from __future__ import annotations

import math


class LogClock:
    __slots__ = ("anchor_ns", "anchor_vehicle_s", "last_ns", "clamped")

    def __init__(self) -> None:
        self.anchor_ns: int | None = None        # wall time of the first vehicle-timed item
        self.anchor_vehicle_s: float | None = None
        self.last_ns = 0
        self.clamped = 0                         # items whose log_time was raised to the previous one

    def log_ns(self, wall_ns: int, vehicle_s: float | None) -> int:
        if vehicle_s is not None and math.isfinite(vehicle_s):
            a = self.anchor_vehicle_s
            if a is None:
                self.anchor_vehicle_s = a = vehicle_s
                self.anchor_ns = max(int(wall_ns), self.last_ns)
            t = self.anchor_ns + round((vehicle_s - a) * 1e9)
        elif self.anchor_vehicle_s is None:
            t = int(wall_ns)
        else:
            return self.last_ns
        if t < self.last_ns:
            self.clamped += 1
            return self.last_ns
        self.last_ns = t
        return t
