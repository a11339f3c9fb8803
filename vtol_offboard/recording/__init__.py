"""Flight recording: MCAP (Foxglove / PlotJuggler) plus a MAVProxy-style tlog beside it.

    from vtol_offboard.recording import FlightRecorder
    rec = FlightRecorder("logs", metadata={"config": {...}, "gains": {...}})
    rec.mavlink_in(msg, t_ns); rec.mavlink_out(msg, t_ns)
    rec.controller_state({"cmd": cmd, "p": p, "v": v, "thrust": th, ...}, t_ns)
    rec.event("warning", "position stale", t_ns)
    rec.close()

Modules: ``recorder`` (the writer), ``schemas`` (JSON Schemas from pymavlink's definitions,
the controller-state schema, the NaN-safe encoder), ``foxglove`` (well-known schemas),
``tlog`` (MAVProxy's .tlog format), ``recover`` (rebuild a file cut short by a crash).
"""
from .recorder import FlightRecorder
from .recover import RecoveryReport, recover

__all__ = ["FlightRecorder", "recover", "RecoveryReport"]
