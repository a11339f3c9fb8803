"""The end-of-flight summary: what ``run`` returns and ``--summary-json`` writes.

Owns:

- the summary dict's keys and how each value is made from the flight's parts (sequencer,
  control step, settling meter, safety, raw GPS source, home, link statistics, counters);
- the one end line for the console ("end: <phase> (<reason>), exit <code>");
- the subset of keys written into the log's "summary" metadata, which a review compares with
  what it computes from the log itself;
- the text naming the position source (the console's start line and the summary).

Pure: every part is an argument (``duration_s`` is the vehicle clock's, computed by the daemon);
nothing here prints, records or reads a clock.
"""
from __future__ import annotations

import dataclasses

from .settling import summary as settling_summary

LOG_KEYS = ("exit_code", "phase", "reason", "duration_s", "settle_times_s", "final_error_m",
            "steps", "recorder_dropped")

POSITION_SOURCES = {"local": "LOCAL_POSITION_NED (the autopilot's estimate)",
                    "global": "GLOBAL_POSITION_INT (the autopilot's estimate)",
                    "gps": "GPS_RAW_INT and the barometer (no autopilot estimate)"}


def position_source_text(source: str) -> str:
    return POSITION_SOURCES.get(source, source)


@dataclasses.dataclass
class FlightParts:
    """What the summary is made of; ``seq``, ``mission``, ``gps``, ``home`` may be None."""

    exit_code: int | None
    seq: object
    step: object            # control_step.ControlStep
    settling: object        # settling.SettlingMeter
    duration_s: float | None
    final_position: tuple | None
    learn_thrust: bool
    r1_source: str | None
    position_source: str
    failsafe_action: str
    mission: object = None
    gps: object = None
    home: object = None
    failsafe: tuple | None = None
    failsafe_t: float | None = None
    watchdog_max_age_s: dict = dataclasses.field(default_factory=dict)
    link_stats: dict = dataclasses.field(default_factory=dict)
    counters: dict = dataclasses.field(default_factory=dict)
    log: str | None = None
    recorder_dropped: int = 0


def summary(f: FlightParts) -> dict:
    s, est, gps = f.seq, f.step.estimator, f.gps
    windows = f.settling.windows()
    settled = settling_summary(windows)   # the definition review uses (settling.py)
    return {
        "exit_code": f.exit_code,
        "phase": s.phase.value if s else "no autopilot",
        "reason": s.reason if s else "",
        "duration_s": f.duration_s,
        "settle_times_s": settled["settle_times_s"],
        "final_position": f.final_position,
        "final_error_m": settled["final_error_m"],
        "targets": [dataclasses.asdict(w) for w in windows],
        "log": f.log,
        "steps": f.step.steps,
        "thrust_saturations": f.step.saturations,
        "rate_clips": f.step.rate_clips,
        "warnings": list(s.warnings) if s else [],
        "mission": None if f.mission is None else f.mission.summary(),
        "hold_radius_m": s.hold_radius if s else None,
        "hover_thrust": {"prior": est.prior.hover_thrust,
                         "prior_source": est.prior_source,
                         "learned": est.hover_thrust if f.learn_thrust else None,
                         "converged": est.converged},
        "disturbance": f.step.disturbance.summary(),
        "r1_source": f.r1_source,
        "position_source": position_source_text(f.position_source),
        "failsafe_action": f.failsafe_action,   # "land" with position.source = "gps"
        "gps": None if gps is None else {
            "origin": gps.origin, "scatter_m": gps.scatter_m, "latency_s": gps.latency,
            "counters": dict(gps.counters), "why": gps.why,
            "baro_minus_gps_height_m": gps.alt_disagreement},
        "home": None if f.home is None else f.home.as_dict(),
        "failsafe": f.failsafe,
        "failsafe_t": f.failsafe_t,
        "watchdog_max_age_s": dict(f.watchdog_max_age_s),
        "link": dict(f.link_stats),
        "counters": dict(f.counters),
        "recorder_dropped": f.recorder_dropped,
    }


def end_line(seq, exit_code) -> str | None:
    """The console's last word on the flight; None when no autopilot was seen."""
    if seq is None:
        return None
    return f"end: {seq.phase.value}" + (f" ({seq.reason})" if seq.reason else "") + f", exit {exit_code}"


def for_log(summary_: dict) -> dict:
    """The part of the summary written into the log (metadata "summary")."""
    return {k: summary_.get(k) for k in LOG_KEYS}


def parts_of(r, exit_code, duration_s, *, link_stats, log, recorder_dropped) -> FlightParts:
    """The parts of a flight held by ``flight_rooms.FlightRooms`` ``r``."""
    i = r.inputs
    return FlightParts(exit_code, r.seq, r.step, r.settling, duration_s, i.p, r.cfg.thrust.learn, r.r1_source,
                       r.cfg.position.source, r.safety.action.value, mission=r.mission, gps=r.gps,
                       home=r.home_sel.home, failsafe=i.failsafe_reaction, failsafe_t=i.failsafe_t,
                       watchdog_max_age_s=i.watchdog_max_age, link_stats=link_stats, counters=i.counters,
                       log=log, recorder_dropped=recorder_dropped)
