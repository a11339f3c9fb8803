"""Flight recording: MCAP (Foxglove / PlotJuggler) plus a MAVProxy-style tlog beside it.

    from vtol_offboard.recording import FlightRecorder
    rec = FlightRecorder("logs", metadata={"config": {...}, "gains": {...}})
    rec.mavlink_in(msg, t_ns, vehicle_s); rec.mavlink_out(msg, t_ns, vehicle_s)
    rec.controller_state({"cmd": cmd, "p": p, "v": v, "thrust": th, ...}, t_ns, vehicle_s)
    rec.event("warning", "position stale", t_ns, vehicle_s)
    rec.close()

``t_ns``: wall clock (ns since the epoch), the MCAP publish_time; ``vehicle_s``: the vehicle
clock (s), from which the log_time is made (``clock.LogClock``; docs/interfaces.md, Recorder).

Modules: ``recorder`` (the caller's side: the queue and the pump), ``ring`` (the shared-memory
hand-over), ``process`` (the recorder process), ``writer`` (what it writes: MCAP and tlog),
``clock`` (log_time from the two clocks), ``schemas`` (JSON Schemas from pymavlink's
definitions, the controller-state schema, the NaN-safe encoders), ``foxglove`` (well-known
schemas), ``tlog`` (MAVProxy's .tlog format), ``recover`` (rebuild a file cut short by a crash).
"""
from .recorder import FlightRecorder
from .recover import RecoveryReport, recover

__all__ = ["FlightRecorder", "recover", "RecoveryReport"]
