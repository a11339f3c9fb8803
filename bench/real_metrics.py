"""Metrics of one flight to a goal on a real stack, as pure functions of arrays on the vehicle clock.

Used by ``bench/bench_real.py`` (native controllers vs the daemon) and by the acceptance flights
(``tests/test_real_sitl.py``); tested on arrays in ``tests/test_bench_real_metrics.py``.

Every time is the stack's own clock in seconds (time_boot_ms * 1e-3 or time_usec * 1e-6, the
same boot clock on PX4 and ArduPilot), never the wall clock of the machine that watched.

Definitions
- ``t_goal``: when the goal was commanded (native: the first SET_POSITION_TARGET_LOCAL_NED to
  it, stamped with the newest vehicle time received; daemon: its first control step in the
  ``mission`` phase).
- hold window ``[t0, t1]``: given in vehicle seconds (the bench uses t_goal + 15 s to
  t_goal + 30 s for every controller; the acceptance test uses the daemon's own ``hold`` phase).
- settling time: from ``t_goal`` until |p - goal| enters ``band`` (0.25 m) and stays there up to
  the end of the observed interval; None if it is outside at the end (or never observed).
- hold error: |p - goal| of the position estimate (LOCAL_POSITION_NED) in the window, p50/p95.
- tilt: acos(cos(roll) cos(pitch)) from ATTITUDE, p95 in the window, degrees.
- body-rate std: sqrt(var(p) + var(q) + var(r)) of the body-rate command in the window (the
  spread of the 3-vector about its mean, rad/s; at least the largest per-axis std).
- thrust range: [min, max] of the normalised thrust command in the window.

Ground truth (issue 18 item 5; ``truth_*`` functions)
- The simulator's truth (PX4 SIH: HIL_STATE_QUATERNION lat/lon 1e-7 deg, alt mm; ArduCopter
  SITL: SIM_STATE lat_int/lon_int 1e-7 deg, alt m) is converted to local NED (pymap3d) about its
  **first sample**, taken on the ground before arming: the take-off spot.  So the truth says
  where the vehicle went relative to where it took off, with no estimate and no shared origin
  (the EKF's own origin differs from that spot by up to about 1 m on PX4 SIH).
- The target (N, E, D) is judged against that displacement: horizontal error
  |truth[N, E] - target[N, E]|, vertical error |truth[D] - target[D]| (the target's D is from
  the ground the vehicle took off from).
- Arrival (truth): the first truth sample at or after ``t_goal`` within ``TRUTH_ARRIVE_M``
  (1.0 m) horizontally of the target.  Truth-based, so it needs no estimate and reads the same
  for every controller (a native step has no reference to reach the goal; the daemon's does);
  1.0 m rather than 0.5 m because a controller that holds its *estimate* on the goal holds the
  truth off it by the estimate's origin error (PX4's own with its EKF: p50 0.6 m on truth), and
  must still be judged rather than read as "never arrived".  At 1-2 m/s of approach, 0.5 m
  more radius moves the window by a fraction of a second; the window starts 5 s later.
- Truth hold: p50 / p95 of the horizontal error **5-20 s after that arrival** (``TRUTH_WINDOW_S``),
  and over the bench window (15-30 s after t_goal) beside the estimate's columns.
- Times: truth messages carry no usable clock (PX4's time_usec reads 0; SIM_STATE has none), so
  each is stamped on its arrival: on the bench's own link with the newest vehicle time received;
  in the daemon's log by mapping its log_time onto the vehicle clock through a stream that has
  both (``map_clock``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vtol_offboard.review import metrics as review_metrics

SETTLE_BAND_M = 0.25
BENCH_WINDOW_S = (15.0, 30.0)   # after t_goal


@dataclass
class FlightArrays:
    """One flight's arrays on the vehicle clock (s); empty arrays when a stream is absent."""
    goal: tuple
    t_goal: float | None = None
    t_pos: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    t_att: np.ndarray = field(default_factory=lambda: np.zeros(0))
    roll: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pitch: np.ndarray = field(default_factory=lambda: np.zeros(0))
    t_rate: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rate: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    t_thrust: np.ndarray = field(default_factory=lambda: np.zeros(0))
    thrust: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rate_source: str = ""          # where the body rates came from (for the table)


def window(t, t0: float, t1: float) -> np.ndarray:
    """Boolean mask of ``t0 <= t <= t1``."""
    t = np.asarray(t, dtype=float)
    return (t >= t0) & (t <= t1)


def distance(pos, goal) -> np.ndarray:
    p = np.asarray(pos, dtype=float).reshape(-1, 3)
    return np.linalg.norm(p - np.asarray(goal, dtype=float), axis=1)


def settling_time(t, err, band: float, t_from: float, t_until: float | None = None) -> float | None:
    """Seconds from ``t_from`` until ``err`` enters ``band`` and stays there through ``t_until``
    (default: the last sample); None if the last sample in the interval is outside (or none)."""
    t = np.asarray(t, dtype=float)
    sel = (t >= t_from) & (t <= (np.inf if t_until is None else t_until))
    return review_metrics.settling_time(t[sel], np.asarray(err, dtype=float)[sel], band, t_from)


def _pct(x, q) -> float | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if x.size else None


def tilt_deg(roll, pitch) -> np.ndarray:
    c = np.cos(np.asarray(roll, dtype=float)) * np.cos(np.asarray(pitch, dtype=float))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def vector_std(v) -> float | None:
    """sqrt of the summed per-axis variances of an (n, 3) array (None when empty)."""
    v = np.asarray(v, dtype=float).reshape(-1, 3)
    v = v[np.all(np.isfinite(v), axis=1)]
    if len(v) < 2:
        return None
    return float(math.sqrt(float(np.sum(np.var(v, axis=0)))))


def hold_metrics(fa: FlightArrays, t0: float, t1: float, *, band: float = SETTLE_BAND_M) -> dict:
    """The metrics of the module docstring over the window ``[t0, t1]`` (vehicle s)."""
    out: dict = {"window_s": [t0, t1]}
    wp = window(fa.t_pos, t0, t1)
    err = distance(fa.pos, fa.goal)
    out["samples"] = int(np.sum(wp))
    out["hold_error_p50_m"] = _pct(err[wp], 50)
    out["hold_error_p95_m"] = _pct(err[wp], 95)
    out["settling_time_s"] = (settling_time(fa.t_pos, err, band, fa.t_goal, t1)
                              if fa.t_goal is not None else None)
    wa = window(fa.t_att, t0, t1)
    out["tilt_p95_deg"] = _pct(tilt_deg(fa.roll[wa], fa.pitch[wa]), 95) if np.any(wa) else None
    wr = window(fa.t_rate, t0, t1)
    out["rate_std_rad_s"] = vector_std(fa.rate[wr])
    wt = window(fa.t_thrust, t0, t1)
    th = np.asarray(fa.thrust, dtype=float)[wt]
    th = th[np.isfinite(th)]
    out["thrust_range"] = [float(th.min()), float(th.max())] if th.size else None
    # the window really observed (a flight cut short has fewer seconds than asked)
    tp = np.asarray(fa.t_pos, dtype=float)[wp]
    out["observed_s"] = float(tp[-1] - tp[0]) if len(tp) > 1 else 0.0
    return out


def bench_metrics(fa: FlightArrays, window_after_goal=BENCH_WINDOW_S) -> dict:
    """``hold_metrics`` over the bench's fixed window after ``t_goal``."""
    if fa.t_goal is None:
        return {"window_s": None, "samples": 0, "hold_error_p50_m": None, "hold_error_p95_m": None,
                "settling_time_s": None, "tilt_p95_deg": None, "rate_std_rad_s": None,
                "thrust_range": None, "observed_s": 0.0}
    return hold_metrics(fa, fa.t_goal + window_after_goal[0], fa.t_goal + window_after_goal[1])


LEG_ARRIVE_M = 0.5     # issue 13: "within 0.5 m of the target"


def leg_metrics(fa: FlightArrays, start, *, radius: float = LEG_ARRIVE_M, after_s: float = 5.0) -> dict:
    """One straight leg from ``start`` to ``fa.goal`` begun at ``fa.t_goal`` (vehicle s).

    arrival_s: from t_goal to the first |p - goal| <= radius; mean_speed_m_s: |goal - start| /
    arrival_s; overshoot_m: the largest excursion past the goal along the leg's direction,
    max((p - goal) . d, 0) from t_goal to ``after_s`` after arrival; tilt p95 / max and the
    commanded body-rate std from t_goal to arrival.  None where the flight never arrived."""
    out = {"leg_m": None, "arrival_s": None, "mean_speed_m_s": None, "overshoot_m": None,
           "tilt_p95_deg": None, "tilt_max_deg": None, "rate_std_rad_s": None}
    if fa.t_goal is None or len(fa.t_pos) == 0:
        return out
    start, goal = np.asarray(start, dtype=float), np.asarray(fa.goal, dtype=float)
    leg = float(np.linalg.norm(goal - start))
    out["leg_m"] = leg
    t = np.asarray(fa.t_pos, dtype=float)
    after = t >= fa.t_goal
    inside = after & (distance(fa.pos, goal) <= radius)
    if not inside.any():
        return out
    t_arr = float(t[np.argmax(inside)])
    out["arrival_s"] = t_arr - fa.t_goal
    out["mean_speed_m_s"] = leg / out["arrival_s"] if out["arrival_s"] > 0 else None
    d = (goal - start) / leg if leg > 0 else np.zeros(3)
    w = after & (t <= t_arr + after_s)
    out["overshoot_m"] = max(float(np.max((np.asarray(fa.pos)[w] - goal) @ d)), 0.0)
    wa = window(fa.t_att, fa.t_goal, t_arr)
    if np.any(wa):
        tilt = tilt_deg(fa.roll[wa], fa.pitch[wa])
        out["tilt_p95_deg"], out["tilt_max_deg"] = _pct(tilt, 95), float(np.max(tilt))
    out["rate_std_rad_s"] = vector_std(fa.rate[window(fa.t_rate, fa.t_goal, t_arr)])
    return out


def ratio(daemon, native) -> float | None:
    """daemon / native, None when either is missing or native is 0."""
    if daemon is None or native is None or native == 0:
        return None
    return float(daemon) / float(native)


# ----------------------------------------------------------------- from the daemon's flight log
def phase_span(t_state, phases, name: str) -> tuple[float, float] | None:
    """(first, last) time of the control steps recorded in phase ``name``; None if none."""
    t = np.asarray(t_state, dtype=float)
    sel = np.asarray([p == name for p in phases], dtype=bool)
    if not sel.any():
        return None
    return float(t[sel].min()), float(t[sel].max())


def daemon_arrays(log, goal, estimate: str = "autopilot") -> tuple[FlightArrays, dict]:
    """FlightArrays (vehicle clock) and the phase spans from a daemon MCAP (``FlightLog``).

    ``estimate``: "autopilot" takes the position from LOCAL_POSITION_NED (the autopilot's EKF);
    "daemon" from the daemon's own ``/controller/state`` p (what its law flew on: with
    ``[position] source = "gps"`` the autopilot's horizontal estimate is off or meaningless)."""
    fa = FlightArrays(goal=tuple(goal))
    spans = {}
    st = "/controller/state"
    if log.has(st):
        t_state = log.field(st, "imu_time_usec", 0) * 1e-6
        phases = [m.get("phase") for m in log.messages[st]]
        for name in ("takeoff", "mission", "hold", "land"):
            spans[name] = phase_span(t_state, phases, name)
        if spans.get("mission"):
            fa.t_goal = spans["mission"][0]
    lp = "/mavlink/in/LOCAL_POSITION_NED"
    if estimate == "daemon":
        if log.has(st):
            fa.t_pos = log.field(st, "imu_time_usec", 0) * 1e-6
            fa.pos = log.field(st, "p", 3)
    elif log.has(lp):
        fa.t_pos = log.field(lp, "time_boot_ms", 0) * 1e-3
        fa.pos = np.column_stack([log.field(lp, k, 0) for k in ("x", "y", "z")])
    at = "/mavlink/in/ATTITUDE"
    if log.has(at):
        fa.t_att = log.field(at, "time_boot_ms", 0) * 1e-3
        fa.roll, fa.pitch = log.field(at, "roll", 0), log.field(at, "pitch", 0)
    elif log.has("/mavlink/in/HIL_STATE_QUATERNION"):
        hq = "/mavlink/in/HIL_STATE_QUATERNION"
        q = log.field(hq, "attitude_quaternion", 4)
        w, x, y, z = q.T
        fa.t_att = log_vehicle_clock(log, hq)   # its time_usec reads 0 on PX4 SIH
        fa.roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        fa.pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    sat = "/mavlink/out/SET_ATTITUDE_TARGET"
    if log.has(sat):
        fa.t_rate = log.field(sat, "time_boot_ms", 0) * 1e-3
        fa.rate = np.column_stack([log.field(sat, k, 0) for k in
                                   ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")])
        fa.t_thrust, fa.thrust = fa.t_rate, log.field(sat, "thrust", 0)
        fa.rate_source = "SET_ATTITUDE_TARGET sent"
    return fa, spans


def final_state(log) -> dict:
    """Armed and landed state at the end of the log (last HEARTBEAT of the autopilot, last
    EXTENDED_SYS_STATE; landed_state 1 = on ground) and whether the daemon forced a disarm
    (MAV_CMD_COMPONENT_ARM_DISARM with param2 = 21196, which skips the autopilot's landed check)."""
    out = {"armed": None, "landed_state": None, "forced_disarm": False}
    hb = "/mavlink/in/HEARTBEAT"
    if log.has(hb):
        for m in reversed(log.messages[hb]):
            if m.get("autopilot") != 8 and m.get("type") not in (6, 18, 26, 27):
                out["armed"] = bool(int(m.get("base_mode", 0)) & 128)
                break
    es = "/mavlink/in/EXTENDED_SYS_STATE"
    if log.has(es):
        out["landed_state"] = int(log.messages[es][-1].get("landed_state", 0))
    cl = "/mavlink/out/COMMAND_LONG"
    if log.has(cl):
        out["forced_disarm"] = any(m.get("command") == 400 and m.get("param1") == 0 and m.get("param2") == 21196
                                   for m in log.messages[cl])
    return out


# ----------------------------------------------------------------- the acceptance rule (issue 11)
HOLD_RATIO, TILT_P95_DEG, RATE_STD_RAD_S = 1.1, 10.0, 0.5


def acceptance(kind: str, exit_code: int, log, anchor: dict, goal, hold_s: float = 5.0) -> tuple[list[str], dict]:
    """Issue 11's "Done when" for one daemon flight: (failures, measured).

    exit 0 (which the daemon gives only after the mission's hold completed within its arrival
    radius, then landing and disarming); over the bench window (15-30 s after the goal, the
    window the native controller is measured on in ``python -m bench real``) when the daemon was
    still holding then, else over its own hold (the last ``hold_s`` of the mission): hold error p50 <= 1.1 x the native p50 of ``anchor[kind]``
    (``bench/real_anchor.json``), tilt p95 <= 10 deg, commanded body-rate std <= 0.5 rad/s; at the
    end disarmed without forcing (the autopilot refuses a plain disarm in the air: PX4 "Disarming
    denied: not landed"), or landed_state 1."""
    failures, got = [], {"exit_code": exit_code}
    if exit_code != 0:
        failures.append(f"exit code {exit_code} (0 expected)")
    fa, spans = daemon_arrays(log, goal)
    got["phases"] = {k: v for k, v in spans.items() if v}
    fin = final_state(log)
    got.update(fin)
    mission = spans.get("mission")
    if mission is None:
        failures.append("the mission phase never began")
    # the window: the bench's (15-30 s after the goal, as for the native controller) when the
    # daemon was still at the goal then; a short hold (--hold 5 --land) has landed by then, so
    # its own hold, the last hold_s of the mission (the mission ends when the hold completes)
    m = got["bench_window"] = bench_metrics(fa)
    comparable = True
    if mission is not None and fa.t_goal is not None and mission[1] < fa.t_goal + BENCH_WINDOW_S[1]:
        m = got["hold"] = hold_metrics(fa, max(mission[0], mission[1] - hold_s), mission[1])
        comparable = False
    ref = (anchor.get(kind) or {}).get("hold_error_p50_m")
    p50, tilt, rate = m.get("hold_error_p50_m"), m.get("tilt_p95_deg"), m.get("rate_std_rad_s")
    got["hold_ratio"] = None if (ref is None or p50 is None) else p50 / ref
    if ref is None:
        failures.append(f"no native hold error for {kind} in the anchor: run `python -m bench real`")
    elif p50 is None:
        failures.append("no hold error measured")
    elif comparable and p50 > HOLD_RATIO * ref:
        failures.append(f"hold error p50 {p50} m > {HOLD_RATIO} x native {ref:.3f} m")
    # a short hold (--hold 5) lands before the native's window (15-30 s after the goal): its
    # first seconds after arrival are not comparable with a settled hold, so the ratio is only
    # reported (got["hold_ratio"]); `python -m bench real` flies --hold 20 and holds the ratio there
    if tilt is None or tilt > TILT_P95_DEG:
        failures.append(f"tilt p95 in the hold {tilt} deg > {TILT_P95_DEG}")
    if rate is None or rate > RATE_STD_RAD_S:
        failures.append(f"commanded body-rate std in the hold {rate} rad/s > {RATE_STD_RAD_S}")
    if fin["armed"] is not False:
        failures.append(f"not disarmed at the end (armed={fin['armed']})")
    elif fin["forced_disarm"] and fin["landed_state"] != 1:
        failures.append(f"disarm was forced and the autopilot never said landed (landed_state={fin['landed_state']})")
    return failures, got


# ----------------------------------------------------------------- ground truth (issue 18 item 5)
TRUTH_ARRIVE_M = 1.0           # horizontal, on the truth: see the module docstring
TRUTH_WINDOW_S = (5.0, 20.0)   # after the truth's arrival


def geodetic_to_ned(lat_deg, lon_deg, alt_m, origin=None) -> np.ndarray:
    """(n, 3) NED metres of geodetic points about ``origin`` (lat deg, lon deg, alt m), default
    the first point (the take-off spot).  Non-finite rows stay NaN."""
    import pymap3d

    lat = np.asarray(lat_deg, dtype=float).reshape(-1)
    lon = np.asarray(lon_deg, dtype=float).reshape(-1)
    alt = np.asarray(alt_m, dtype=float).reshape(-1)
    out = np.full((len(lat), 3), np.nan)
    ok = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt)
    if not ok.any():
        return out
    if origin is None:
        i0 = int(np.argmax(ok))
        origin = (lat[i0], lon[i0], alt[i0])
    n, e, d = pymap3d.geodetic2ned(lat[ok], lon[ok], alt[ok], *origin)
    out[ok] = np.column_stack([n, e, d])
    return out


def truth_from_fields(kind: str, lat, lon, alt) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat deg, lon deg, alt m) from the raw message fields: PX4 HIL_STATE_QUATERNION (lat/lon
    1e-7 deg, alt mm) or ArduPilot SIM_STATE (lat_int/lon_int 1e-7 deg, alt m).  Samples at
    exactly (0, 0) (a simulator not yet placed) become NaN."""
    lat = np.asarray(lat, dtype=float) * 1e-7
    lon = np.asarray(lon, dtype=float) * 1e-7
    alt = np.asarray(alt, dtype=float) * (1e-3 if kind == "px4" else 1.0)
    bad = (lat == 0) & (lon == 0)
    lat, lon, alt = lat.copy(), lon.copy(), alt.copy()
    lat[bad] = lon[bad] = alt[bad] = np.nan
    return lat, lon, alt


def map_clock(t, t_from, t_to) -> np.ndarray:
    """Times ``t`` on clock A mapped onto clock B through pairs (``t_from`` on A, ``t_to`` on B)
    of one stream that carries both (linear interpolation; the end pairs' offset outside)."""
    t = np.asarray(t, dtype=float)
    a, b = np.asarray(t_from, dtype=float), np.asarray(t_to, dtype=float)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if len(a) == 0:
        return np.full_like(t, np.nan)
    order = np.argsort(a, kind="stable")
    a, b = a[order], b[order]
    off = np.interp(t, a, b - a)
    return t + off


def horizontal_error(ned, target) -> np.ndarray:
    p = np.asarray(ned, dtype=float).reshape(-1, 3)
    return np.linalg.norm(p[:, :2] - np.asarray(target, dtype=float)[:2], axis=1)


def truth_arrival(t, herr, t_from: float, radius: float = TRUTH_ARRIVE_M) -> float | None:
    """The first time at or after ``t_from`` with ``herr <= radius``; None if never."""
    t, herr = np.asarray(t, dtype=float), np.asarray(herr, dtype=float)
    sel = (t >= t_from) & (herr <= radius)
    return float(t[np.argmax(sel)]) if sel.any() else None


def truth_metrics(t, ned, target, t_goal, *, radius: float = TRUTH_ARRIVE_M,
                  window_after_arrival=TRUTH_WINDOW_S, bench_window=BENCH_WINDOW_S) -> dict:
    """The truth's judgement of one flight (module docstring): ``t`` vehicle s, ``ned`` the
    displacement from the take-off spot, ``target`` (N, E, D), ``t_goal`` when it was commanded."""
    out = {"truth_samples": 0, "truth_arrival_s": None, "truth_closest_m": None,
           "truth_h_p50_m": None, "truth_h_p95_m": None, "truth_v_p50_m": None, "truth_observed_s": 0.0,
           "truth_bench_h_p50_m": None, "truth_bench_h_p95_m": None,
           "truth_window": f"{window_after_arrival[0]:g}-{window_after_arrival[1]:g} s after arrival within {radius:g} m"}
    t = np.asarray(t, dtype=float)
    ned = np.asarray(ned, dtype=float).reshape(-1, 3)
    out["truth_samples"] = int(np.sum(np.all(np.isfinite(ned), axis=1)))
    if t_goal is None or len(t) == 0:
        return out
    herr = horizontal_error(ned, target)
    verr = np.abs(ned[:, 2] - float(target[2]))
    after = t >= t_goal
    if np.any(after & np.isfinite(herr)):
        out["truth_closest_m"] = float(np.nanmin(herr[after]))
    wb = window(t, t_goal + bench_window[0], t_goal + bench_window[1])
    out["truth_bench_h_p50_m"], out["truth_bench_h_p95_m"] = _pct(herr[wb], 50), _pct(herr[wb], 95)
    t_arr = truth_arrival(t, herr, t_goal, radius)
    if t_arr is None:
        return out
    out["truth_arrival_s"] = t_arr - t_goal
    w = window(t, t_arr + window_after_arrival[0], t_arr + window_after_arrival[1])
    out["truth_h_p50_m"], out["truth_h_p95_m"] = _pct(herr[w], 50), _pct(herr[w], 95)
    out["truth_v_p50_m"] = _pct(verr[w], 50)
    tw = t[w]
    out["truth_observed_s"] = float(tw[-1] - tw[0]) if len(tw) > 1 else 0.0
    return out


def truth_leg_metrics(t, ned, goal, t_goal, *, radius: float = TRUTH_ARRIVE_M, after_s: float = 5.0) -> dict:
    """The leg on the truth: arrival (horizontal, within ``radius``) from ``t_goal``, and the
    horizontal overshoot past the goal along the leg's horizontal direction (from the truth at
    ``t_goal`` to the goal) up to ``after_s`` after arrival."""
    out = {"truth_arrival_s": None, "truth_overshoot_m": None}
    t = np.asarray(t, dtype=float)
    ned = np.asarray(ned, dtype=float).reshape(-1, 3)
    if t_goal is None or len(t) == 0 or not np.any(t >= t_goal):
        return out
    herr = horizontal_error(ned, goal)
    t_arr = truth_arrival(t, herr, t_goal, radius)
    if t_arr is None:
        return out
    out["truth_arrival_s"] = t_arr - t_goal
    i0 = int(np.argmax(t >= t_goal))
    start, g = ned[i0, :2], np.asarray(goal, dtype=float)[:2]
    length = float(np.linalg.norm(g - start))
    if length > 0:
        d = (g - start) / length
        w = (t >= t_goal) & (t <= t_arr + after_s)
        out["truth_overshoot_m"] = max(float(np.nanmax((ned[w, :2] - g) @ d)), 0.0)
    return out


TRUTH_TOPICS = {"px4": ("/mavlink/in/HIL_STATE_QUATERNION", "lat", "lon", "alt"),
                "arducopter": ("/mavlink/in/SIM_STATE", "lat_int", "lon_int", "alt")}
# streams with the vehicle clock in a field, for mapping the log_time onto it (first present wins)
CLOCK_TOPICS = (("/mavlink/in/ATTITUDE", "time_boot_ms", 1e-3),
                ("/mavlink/in/LOCAL_POSITION_NED", "time_boot_ms", 1e-3),
                ("/mavlink/in/HIGHRES_IMU", "time_usec", 1e-6))


def log_vehicle_clock(log, topic: str) -> np.ndarray | None:
    """The vehicle time (s, the autopilot's boot clock) of each message of ``topic`` in a daemon
    log, from its log_time mapped through the first of ``CLOCK_TOPICS`` present; None if none."""
    if not log.has(topic):
        return None
    for ref, fld, scale in CLOCK_TOPICS:
        if log.has(ref) and len(log.times[ref]) > 1:
            return map_clock(np.asarray(log.times[topic], dtype=float) * 1e-9,
                             np.asarray(log.times[ref], dtype=float) * 1e-9, log.field(ref, fld, 0) * scale)
    return None


def daemon_truth(log, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """(t vehicle s, NED from the take-off spot) of the simulator's truth in a daemon log
    (recorded with ``[streams] truth_hz``); empty arrays when absent."""
    topic, flat, flon, falt = TRUTH_TOPICS[kind]
    t = log_vehicle_clock(log, topic)
    if t is None:
        return np.zeros(0), np.zeros((0, 3))
    lat, lon, alt = truth_from_fields(kind, log.field(topic, flat, 0), log.field(topic, flon, 0),
                                      log.field(topic, falt, 0))
    return t, geodetic_to_ned(lat, lon, alt)


# ----------------------------------------------------------------- heading (issue 18 item 6)
def wrap_deg(a) -> np.ndarray:
    """Angles in degrees wrapped to [-180, 180)."""
    return (np.asarray(a, dtype=float) + 180.0) % 360.0 - 180.0


def quat_yaw(q) -> np.ndarray:
    """Yaw (rad, NED, ZYX Euler) of (n, 4) quaternions w, x, y, z."""
    w, x, y, z = np.asarray(q, dtype=float).reshape(-1, 4).T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def mag_heading_deg(xmag, ymag) -> np.ndarray:
    """The heading a level magnetometer reads (deg, from magnetic north, clockwise): the body
    field of a vehicle yawed by psi is (B_h cos psi, -B_h sin psi), so psi = atan2(-y, x)."""
    return np.degrees(np.arctan2(-np.asarray(ymag, dtype=float), np.asarray(xmag, dtype=float)))


def circular_mean_deg(a) -> float | None:
    a = np.radians(np.asarray(a, dtype=float))
    a = a[np.isfinite(a)]
    if a.size == 0:
        return None
    return float(np.degrees(np.arctan2(np.mean(np.sin(a)), np.mean(np.cos(a)))))


def heading_shift_deg(mag_before, mag_after) -> float | None:
    """How far the magnetometer's heading moved between two sets of level (x, y) samples of a
    vehicle at rest (deg, wrapped): what a disturbance did to it as seen by every consumer."""
    b = circular_mean_deg(mag_heading_deg(*np.asarray(mag_before, dtype=float).reshape(-1, 2).T))
    a = circular_mean_deg(mag_heading_deg(*np.asarray(mag_after, dtype=float).reshape(-1, 2).T))
    if a is None or b is None:
        return None
    return float(wrap_deg(a - b))


def yaw_metrics(t_true, yaw_true, t_est, yaw_est, t0: float, t1: float) -> dict:
    """In ``[t0, t1]``: the true yaw's circular mean and the estimate's yaw error (estimate minus
    truth, at the estimate's samples, truth interpolated on the unwrapped angle), p50 and p95 of
    its magnitude, degrees.  None where a stream is missing."""
    out = {"true_yaw_deg": None, "yaw_error_p50_deg": None, "yaw_error_p95_deg": None}
    tt, yt = np.asarray(t_true, dtype=float), np.asarray(yaw_true, dtype=float)
    ok = np.isfinite(tt) & np.isfinite(yt)
    tt, yt = tt[ok], yt[ok]
    w = window(tt, t0, t1)
    if np.any(w):
        out["true_yaw_deg"] = circular_mean_deg(np.degrees(yt[w]))
    te, ye = np.asarray(t_est, dtype=float), np.asarray(yaw_est, dtype=float)
    we = window(te, t0, t1) & np.isfinite(ye)
    if len(tt) > 1 and np.any(we):
        order = np.argsort(tt, kind="stable")
        y_on_est = np.interp(te[we], tt[order], np.unwrap(yt[order]))
        err = np.abs(wrap_deg(np.degrees(ye[we] - y_on_est)))
        out["yaw_error_p50_deg"], out["yaw_error_p95_deg"] = _pct(err, 50), _pct(err, 95)
    return out


def daemon_yaw(log, kind: str) -> tuple:
    """(t, true yaw rad, t, estimated yaw rad) from a daemon log: the truth's attitude (PX4
    HIL_STATE_QUATERNION; ArduPilot SIM_STATE yaw) and the autopilot's ATTITUDE yaw."""
    topic = TRUTH_TOPICS[kind][0]
    tt, yt = np.zeros(0), np.zeros(0)
    if log.has(topic):
        tt = log_vehicle_clock(log, topic)
        yt = quat_yaw(log.field(topic, "attitude_quaternion", 4)) if kind == "px4" else log.field(topic, "yaw", 0)
    te, ye = np.zeros(0), np.zeros(0)
    if log.has("/mavlink/in/ATTITUDE"):
        te = log.field("/mavlink/in/ATTITUDE", "time_boot_ms", 0) * 1e-3
        ye = log.field("/mavlink/in/ATTITUDE", "yaw", 0)
    return tt, yt, te, ye
