"""The verdict on a flight: a report (JSON-ready dict) built from a ``FlightLog``, and its table.

``flight_data(log)`` pulls the arrays the metrics need out of the log; ``build_report`` runs
the pure metrics over them; ``format_table`` prints what a person reads in ten seconds;
``format_comparison`` sets two reports side by side.

Every time is on the log's log_time, the vehicle clock (``FlightLog``); only the step latency
(measured by the daemon, in the state's ``latency``) and ``wall_duration_s`` are wall clock.
Settling times and the final error are ``vtol_offboard.settling``'s, fed with the recorded
control steps as the daemon fed it in flight, so they equal the daemon's summary.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import asdict, dataclass, field
from types import SimpleNamespace

import numpy as np

from .. import settling as S
from . import metrics as M
from .logfile import FlightLog

STATE = "/controller/state"
_PHASE_RE = re.compile(r"^\s*phase\s*[:=]?\s*(\S.*)$", re.IGNORECASE)
_FAILSAFE_RE = re.compile(r"failsafe|fail-safe|emergency|lost|timeout|breach|takeover", re.IGNORECASE)
_NON_VEHICLE_TYPES = {6, 18, 26, 27}


@dataclass
class FlightData:
    """Arrays of one flight, times in s since the log's start."""
    t_state: np.ndarray = field(default_factory=lambda: np.zeros(0))
    p: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    p_ref: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    thrust: np.ndarray = field(default_factory=lambda: np.zeros(0))
    u_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    omega: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sat_thrust: np.ndarray = field(default_factory=lambda: np.zeros(0))
    latency: np.ndarray = field(default_factory=lambda: np.zeros(0))
    dt: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q_d: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    eta_e: np.ndarray = field(default_factory=lambda: np.zeros(0))
    t_att: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tilt: np.ndarray = field(default_factory=lambda: np.zeros(0))
    t_gyro: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gyro: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    target: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))   # nan where not recorded
    phase: list = field(default_factory=list)                             # None where not recorded
    t_pos: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    streams: dict = field(default_factory=dict)   # topic -> times (s)


def _heartbeat_is_vehicle(hb: dict) -> bool:
    return hb.get("autopilot") != 8 and hb.get("type") not in _NON_VEHICLE_TYPES


def flight_data(log: FlightLog) -> FlightData:
    fd = FlightData()
    if log.has(STATE):
        fd.t_state = log.t(STATE)
        fd.p = log.field(STATE, "p", 3)
        fd.p_ref = log.field(STATE, "p_ref", 3)
        if np.all(np.isnan(fd.p_ref)) and log.has(STATE):
            fd.p_ref = fd.p - log.field(STATE, "e_p", 3)
        fd.thrust = log.field(STATE, "thrust", 0)
        fd.u_t = log.field(STATE, "u_t", 0)
        fd.omega = log.field(STATE, "omega", 3)
        fd.sat_thrust = log.field(STATE, "sat_thrust", 0)
        fd.latency = log.field(STATE, "latency", 0)
        fd.dt = log.field(STATE, "dt", 0)
        fd.q_d = log.field(STATE, "q_d", 4)
        fd.eta_e = log.field(STATE, "eta_e", 0)
        fd.target = log.field(STATE, "target", 3)
        fd.phase = [r.get("phase") for r in log.messages[STATE]]
    for topic in ("/mavlink/in/ATTITUDE_QUATERNION", "/mavlink/in/ATTITUDE"):
        if log.has(topic):
            fd.t_att = log.t(topic)
            if topic.endswith("QUATERNION"):
                q = np.column_stack([log.field(topic, k, 0) for k in ("q1", "q2", "q3", "q4")])
                fd.tilt = M.tilt_rad(q)
            else:
                fd.tilt = M.euler_tilt_rad(log.field(topic, "roll", 0), log.field(topic, "pitch", 0))
            break
    if log.has("/mavlink/in/HIGHRES_IMU"):
        topic = "/mavlink/in/HIGHRES_IMU"
        fd.t_gyro = log.t(topic)
        fd.gyro = np.column_stack([log.field(topic, k, 0) for k in ("xgyro", "ygyro", "zgyro")])
    if log.has("/mavlink/in/LOCAL_POSITION_NED"):
        topic = "/mavlink/in/LOCAL_POSITION_NED"
        fd.t_pos = log.t(topic)
        fd.pos = np.column_stack([log.field(topic, k, 0) for k in ("x", "y", "z")])
    if not len(fd.p) and len(fd.t_pos):
        fd.p = fd.pos
    for topic in log.topics:
        if topic.startswith("/mavlink/in/") or topic.startswith("/mavlink/out/"):
            fd.streams[topic] = log.t(topic)
    return fd


def _mode_name(hb: dict) -> str:
    from pymavlink import mavutil

    ns = SimpleNamespace(**{k: hb.get(k, 0) for k in ("type", "autopilot", "base_mode", "custom_mode")},
                         get_type=lambda: "HEARTBEAT")
    try:
        return mavutil.mode_string_v10(ns)
    except Exception:  # noqa: BLE001
        return f"custom_mode {hb.get('custom_mode')}"


def modes(log: FlightLog) -> list[dict]:
    topic = "/mavlink/in/HEARTBEAT"
    if not log.has(topic):
        return []
    t = log.t(topic)
    labels, times = [], []
    for ti, hb in zip(t, log.messages[topic]):
        if not _heartbeat_is_vehicle(hb):
            continue
        armed = bool(int(hb.get("base_mode", 0)) & 128)
        labels.append(f"{_mode_name(hb)}{' (armed)' if armed else ''}")
        times.append(ti)
    return [{"t_start_s": a, "duration_s": b - a, "mode": lab}
            for a, b, lab in M.mode_intervals(times, labels)]


def log_entries(log: FlightLog) -> list[dict]:
    if not log.has("/log"):
        return []
    return [{"t_s": float(t), "level": int(m.get("level", 0)), "text": m.get("message", ""),
             "source": m.get("name", "")} for t, m in zip(log.t("/log"), log.messages["/log"])]


_PHASE_MARK_RE = re.compile(r"^phase: (\S.*)$")


def phases(entries: list[dict], end_s: float) -> list[dict]:
    """Flight phases from the daemon's ``/log`` entries, each phase once.

    The daemon says each phase two ways: the recorder's marker ``phase: <name>``
    (``FlightRecorder.phase``) and its console event ``phase <name>`` (logs written before
    2026-12-20 also hold the STATUSTEXT it sent, in chunks).  The markers are used when the log has any; otherwise the looser
    wording; a repeat of the phase in progress is not a new phase."""
    own = [e for e in entries if e["source"] != "autopilot"]
    marks = [(e["t_s"], m.group(1).strip()) for e in own if (m := _PHASE_MARK_RE.match(e["text"]))]
    if not marks:
        marks = [(e["t_s"], m.group(1).strip()) for e in own if (m := _PHASE_RE.match(e["text"]))]
    found = []
    for t, name in marks:
        if not found or found[-1][1] != name:
            found.append((t, name))
    return [{"t_start_s": t, "duration_s": (found[i + 1][0] if i + 1 < len(found) else end_s) - t,
             "phase": name} for i, (t, name) in enumerate(found)]


def failsafes(entries: list[dict]) -> list[dict]:
    return [e for e in entries if e["level"] >= 4 or _FAILSAFE_RE.search(e["text"])]


def _link_loss(log: FlightLog) -> dict:
    from ..recording.tlog import packet_header

    topic = "/mavlink/raw/in"
    if not log.has(topic):
        return {}
    seqs: dict = {}
    for pkt in log.messages[topic]:
        h = packet_header(pkt)
        if h:
            seqs.setdefault(f"{h[1]}/{h[2]}", []).append(h[0])
    out = {}
    for src, s in sorted(seqs.items()):
        lost = M.sequence_loss(s)
        out[src] = {"packets": len(s), "lost": lost,
                    "loss_pct": None if lost is None else 100.0 * lost / (len(s) + lost)}
    return out


def recorded_band(log: FlightLog) -> tuple[float, float]:
    """(band_frac, band_min) the daemon measured settling with (its metadata), else the defaults."""
    band = log.metadata_json("vtol-offboard", "settling", {}) or {}
    try:
        return float(band.get("band_frac", S.BAND_FRAC)), float(band.get("band_min_m", S.BAND_MIN_M))
    except (AttributeError, TypeError, ValueError):
        return S.BAND_FRAC, S.BAND_MIN_M


def target_windows(fd: FlightData, *, band_frac: float = S.BAND_FRAC,
                   band_min: float = S.BAND_MIN_M) -> list[tuple]:
    """(window, first row, row after the last) for the state rows that carry a target, fed to
    ``settling.SettlingMeter`` as the daemon fed it."""
    meter = S.SettlingMeter(band_frac, band_min)
    rows = []
    for i in range(len(fd.t_state)):
        target = fd.target[i]
        if not np.all(np.isfinite(target)):
            continue
        meter.update(float(fd.t_state[i]), fd.p[i].tolist(), target.tolist(), fd.phase[i])
        rows.append(i)
    out, k = [], 0
    for w in meter.windows():
        out.append((w, rows[k], rows[k + w.steps - 1] + 1))
        k += w.steps
    return out


def build_report(log: FlightLog, *, band_frac: float | None = None, band_min: float | None = None,
                 min_step: float = 0.2) -> dict:
    """The report; ``band_frac`` / ``band_min`` default to what the flight's daemon used."""
    fd = flight_data(log)
    rf, rm = recorded_band(log)
    band_frac = rf if band_frac is None else band_frac
    band_min = rm if band_min is None else band_min
    dur = log.duration_s
    entries = log_entries(log)
    rep: dict = {
        "file": log.path,
        "duration_s": dur,
        "wall_duration_s": log.wall_duration_s,
        "start_time_utc": log.metadata.get("vtol-offboard", {}).get("start_time_utc"),
        "vehicle": log.metadata.get("vehicle", {}),
        "messages": int(sum(i.count for i in log.topics.values())),
        "recorder": log.metadata.get("recorder", {}),
        "recovered": "recovery" in log.metadata,
        "daemon_summary": {k: log.metadata_json("summary", k) for k in log.metadata.get("summary", {})},
        "modes": modes(log),
        "phases": phases(entries, dur),
        "failsafes": failsafes(entries),
        "steps": [],
        "control": {},
        "streams": {},
        "link_loss": _link_loss(log),
    }
    windows = target_windows(fd, band_frac=band_frac, band_min=band_min) if len(fd.t_state) else []
    if windows:   # the daemon's target windows: settling as its summary has it
        for w, i0, i1 in windows:
            rep["steps"].append(asdict(M.window_metrics(fd.p[i0:i1], fd.p_ref[i0:i1], w)))
        rep["settling"] = S.summary([w for w, _, _ in windows])
    elif len(fd.t_state) >= 2 and np.isfinite(fd.p_ref).any():   # no target recorded: p_ref steps
        for st in M.reference_steps(fd.t_state, fd.p_ref, min_step=min_step):
            rep["steps"].append(asdict(M.step_metrics(fd.t_state, fd.p, fd.p_ref, st,
                                                      band_frac=band_frac, band_min=band_min)))
        rep["settling"] = {"settle_times_s": [s["settling_time_s"] for s in rep["steps"]],
                           "final_error_m": rep["steps"][-1]["final_error_m"] if rep["steps"] else None}
    if "settling" in rep:
        rep["settling"].update(band_frac=band_frac, band_min_m=band_min,
                               windows="target" if windows else "reference steps")
    c = rep["control"]
    c["steps"] = int(len(fd.t_state))
    if len(fd.tilt):
        c["max_tilt_deg"] = math.degrees(float(np.nanmax(fd.tilt)))
    if len(fd.q_d) and np.isfinite(fd.q_d).any():
        c["max_desired_tilt_deg"] = math.degrees(float(np.nanmax(M.tilt_rad(fd.q_d))))
    if len(fd.t_state):
        c["thrust_saturation_s"] = M.flag_time(fd.t_state, fd.sat_thrust)
        span = float(np.sum(M.intervals(fd.t_state)))
        c["thrust_saturation_pct"] = 100.0 * c["thrust_saturation_s"] / span if span > 0 else 0.0
        c["thrust_range"] = [float(np.nanmin(fd.thrust)), float(np.nanmax(fd.thrust))] \
            if np.isfinite(fd.thrust).any() else None
        c["max_abs_body_rate_cmd_dps"] = [math.degrees(x) for x in M.abs_extremes(fd.omega)]
        c["latency_us"] = {k: (v * 1e6 if k != "count" else v) for k, v in M.percentiles(fd.latency).items()}
        c["dt_ms"] = {k: (v * 1e3 if k != "count" else v) for k, v in M.percentiles(fd.dt, (50, 99)).items()}
        if np.isfinite(fd.eta_e).any():
            c["min_abs_eta_e"] = float(np.nanmin(np.abs(fd.eta_e)))
            c["final_abs_eta_e"] = float(np.abs(fd.eta_e[np.isfinite(fd.eta_e)][-1]))
        fe = rep.get("settling", {}).get("final_error_m")
        if fe is not None:
            c["final_error_m"] = fe   # settling.final_error: |p - target| at the end of the last hold
    if len(fd.t_gyro):
        c["max_abs_body_rate_meas_dps"] = [math.degrees(x) for x in M.abs_extremes(fd.gyro)]
    for topic, t in sorted(fd.streams.items()):
        rep["streams"][topic] = asdict(M.stream_stats(t))
    return _clean(rep)


def _clean(x):
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def to_json(report: dict) -> str:
    return json.dumps(report, indent=2, allow_nan=False)


# ---- text --------------------------------------------------------------------------------------

def _f(x, fmt="{:.2f}", none="-") -> str:
    return none if x is None else fmt.format(x)


def _vec(v) -> str:
    return "(" + ", ".join(f"{c:.1f}" for c in v) + ")"


def _vec3(v) -> str:
    return "(" + ", ".join(f"{c:.3f}" for c in v) + ")"


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(r[i])) for r in rows + [header]) for i in range(len(header))]
    line = lambda r: "  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip()  # noqa: E731
    return "\n".join([line(header), line(["-" * w for w in widths])] + [line(r) for r in rows])


def format_table(rep: dict) -> str:
    out = []
    veh = rep.get("vehicle") or {}
    who = f"{veh.get('autopilot_name', veh.get('autopilot', '?'))} {veh.get('type_name', '')} " \
          f"sys {veh.get('sysid', '?')}" if veh else "vehicle not identified"
    rec = rep.get("recorder") or {}
    drops = rec.get("dropped", "?") if rec else "? (no recorder record)"
    out.append(f"Flight {rep['file']}")
    wall = rep.get("wall_duration_s")
    out.append(f"  duration {rep['duration_s']:.1f} s (vehicle clock; recorded in {_f(wall, '{:.1f}')} s wall), "
               f"{rep['messages']} messages, {who.strip()}, "
               f"recorder drops {drops}" + (", RECOVERED after a crash" if rep.get("recovered") else ""))
    c = rep["control"]
    verdict = []
    if rep["steps"]:
        settled = sum(1 for s in rep["steps"] if s["settling_time_s"] is not None)
        verdict.append(f"{settled}/{len(rep['steps'])} steps settled")
    if "final_error_m" in c:
        verdict.append(f"final error {c['final_error_m']:.3f} m")
    verdict.append(f"{len(rep['failsafes'])} failsafe events")
    if c.get("thrust_saturation_s"):
        verdict.append(f"thrust saturated {c['thrust_saturation_s']:.2f} s")
    out.append("  verdict: " + ", ".join(verdict))
    ds = rep.get("daemon_summary") or {}
    if ds.get("settle_times_s") is not None or ds.get("final_error_m") is not None:
        st = ", ".join("not settled" if x is None else f"{x:.2f}" for x in ds.get("settle_times_s") or []) or "-"
        mine = rep.get("settling") or {}
        same = (mine.get("settle_times_s") is not None
                and _close(mine.get("settle_times_s"), ds.get("settle_times_s"), 1e-3)
                and _close([mine.get("final_error_m")], [ds.get("final_error_m")], 1e-3))
        out.append(f"  daemon's summary: settling per waypoint {st} s, final error "
                   f"{_f(ds.get('final_error_m'), '{:.3f}')} m, flight {_f(ds.get('duration_s'), '{:.1f}')} s"
                   + (" (the same as here)" if same else " (differs from the steps below)"))
    if rep["phases"]:
        out.append("\nPhases\n" + _table([[_f(p["t_start_s"], "{:.1f}"), _f(p["duration_s"], "{:.1f}"),
                                             p["phase"]] for p in rep["phases"]], ["t [s]", "for [s]", "phase"]))
    if rep["modes"]:
        out.append("\nModes (autopilot heartbeat)\n" + _table(
            [[_f(m["t_start_s"], "{:.1f}"), _f(m["duration_s"], "{:.1f}"), m["mode"]] for m in rep["modes"]],
            ["t [s]", "for [s]", "mode"]))
    out.append("\nFailsafes and errors" + ("\n" + _table(
        [[_f(e["t_s"], "{:.2f}"), e["source"], e["text"]] for e in rep["failsafes"]],
        ["t [s]", "source", "text"]) if rep["failsafes"] else ": none"))
    if rep["steps"]:
        rows = []
        for i, s in enumerate(rep["steps"], 1):
            rows.append([str(i), s.get("phase") or "-", _f(s["t_start"], "{:.1f}"),
                         f"{_vec(s['start'])} -> {_vec(s['target'])}",
                         _f(s["size_m"], "{:.1f}"), _f(s["rms_error_m"], "{:.3f}"), _f(s["max_error_m"], "{:.2f}"),
                         _f(s["settling_time_s"], "{:.2f}", "not settled"), _f(s.get("final_error_m"), "{:.3f}"),
                         f"{_f(s['overshoot_m'], '{:.2f}')} ({_f(s['overshoot_pct'], '{:.0f}')} %)"])
        st = rep.get("settling") or {}
        frac, bmin = st.get("band_frac", 0.02), st.get("band_min_m", rep["steps"][0]["band_m"])
        what = "one per target, labelled with the phase it began in" if st.get("windows") == "target" \
            else "inferred from p_ref (no target in the log)"
        out.append(f"\nReference steps ({what})\n  settled: from the step's start until |p - target| "
                   f"stays within max({100 * frac:g} % of the step, {bmin:.2f} m) to its end\n" + _table(
                       rows, ["#", "phase", "t [s]", "from -> to (NED m)", "size", "RMS err", "max err",
                              "settle [s]", "final err", "overshoot [m]"]))
    if c.get("steps"):
        lat = c.get("latency_us", {})
        rows = [
            ["control steps", f"{c['steps']}  (dt p50 {_f(c.get('dt_ms', {}).get('p50'))} ms, "
                              f"p99 {_f(c.get('dt_ms', {}).get('p99'))} ms)"],
            ["step latency", f"p50 {_f(lat.get('p50'), '{:.0f}')} us, p99 {_f(lat.get('p99'), '{:.0f}')} us, "
                             f"max {_f(lat.get('max'), '{:.0f}')} us"],
            ["max tilt", f"{_f(c.get('max_tilt_deg'), '{:.1f}')} deg vehicle, "
                         f"{_f(c.get('max_desired_tilt_deg'), '{:.1f}')} deg desired"],
            ["thrust", f"range {_vec3(c['thrust_range']) if c.get('thrust_range') else '-'}, saturated "
                       f"{_f(c.get('thrust_saturation_s'))} s ({_f(c.get('thrust_saturation_pct'), '{:.1f}')} %)"],
            ["|body rate| max", "cmd " + (_vec(c["max_abs_body_rate_cmd_dps"]) if c.get("max_abs_body_rate_cmd_dps") else "-")
             + " deg/s; gyro " + (_vec(c["max_abs_body_rate_meas_dps"]) if c.get("max_abs_body_rate_meas_dps") else "-")],
        ]
        if "min_abs_eta_e" in c:
            rows.append(["|eta_e| (truth)", f"min {c['min_abs_eta_e']:.3f}, final {c['final_abs_eta_e']:.3f}"])
        out.append("\nControl\n" + _table(rows, ["metric", "value"]))
    if rep["streams"]:
        rows = [[t.replace("/mavlink/", ""), str(s["count"]), _f(s["rate_hz"], "{:.1f}"),
                 _f(s["max_gap_s"] and s["max_gap_s"] * 1e3, "{:.0f}"), str(s["dropouts"])]
                for t, s in rep["streams"].items()]
        out.append("\nStreams (dropout: an interval > 3x the median)\n" + _table(
            rows, ["stream", "count", "rate [Hz]", "max gap [ms]", "dropouts"]))
    if rep["link_loss"]:
        rows = [[src, str(v["packets"]), "n/a: sequence not numbered" if v["lost"] is None else str(v["lost"]),
                 _f(v["loss_pct"], "{:.2f}")] for src, v in rep["link_loss"].items()]
        out.append("\nLink (MAVLink sequence numbers, received)\n" + _table(rows, ["sys/comp", "packets", "lost", "loss %"]))
    return "\n".join(out)


def _close(a, b, tol) -> bool:
    a, b = list(a or []), list(b or [])
    if len(a) != len(b):
        return False
    return all((x is None and y is None) or (x is not None and y is not None and abs(x - y) <= tol)
               for x, y in zip(a, b))


def format_comparison(a: dict, b: dict) -> str:
    def row(name, fa, fb):
        return [name, fa, fb]

    ca, cb = a["control"], b["control"]
    rows = [
        row("file", a["file"], b["file"]),
        row("duration [s] (vehicle)", _f(a["duration_s"], "{:.1f}"), _f(b["duration_s"], "{:.1f}")),
        row("failsafe events", str(len(a["failsafes"])), str(len(b["failsafes"]))),
        row("final error [m]", _f(ca.get("final_error_m"), "{:.3f}"), _f(cb.get("final_error_m"), "{:.3f}")),
        row("max tilt [deg]", _f(ca.get("max_tilt_deg"), "{:.1f}"), _f(cb.get("max_tilt_deg"), "{:.1f}")),
        row("thrust sat. [s]", _f(ca.get("thrust_saturation_s")), _f(cb.get("thrust_saturation_s"))),
        row("latency p99 [us]", _f(ca.get("latency_us", {}).get("p99"), "{:.0f}"),
            _f(cb.get("latency_us", {}).get("p99"), "{:.0f}")),
    ]
    for i in range(max(len(a["steps"]), len(b["steps"]))):
        sa = a["steps"][i] if i < len(a["steps"]) else None
        sb = b["steps"][i] if i < len(b["steps"]) else None
        fmt = lambda s: "-" if s is None else (  # noqa: E731
            f"{s.get('phase') or 'step'} {_f(s['size_m'], '{:.1f}')} m: rms {_f(s['rms_error_m'], '{:.2f}')}, settle "
            f"{_f(s['settling_time_s'], '{:.1f}', 'never')}, os {_f(s['overshoot_pct'], '{:.0f}')} %")
        rows.append(row(f"step {i + 1}", fmt(sa), fmt(sb)))
    return "Comparison\n" + _table(rows, ["", "A", "B"])
