"""Issue 12 "Done when" as suite tests: fly the vehicle you are given.

sitl_stub in lockstep, the daemon in its default configuration, ``vtol-offboard run --target
10,5,-8 --hold 5 --land`` through the E2EFlight harness, on vehicles the configuration does not
describe: hover thrust 0.3 / 0.4 / 0.6 / 0.75, 8 m/s of wind with gusts, one rotor at 75 %, a
battery sag of 15 % over the flight.  Each must take off, hold (10, 5, -8) within 0.2 m for 5 s,
land, disarm and exit 0.  An impossible vehicle (hover thrust 0.95) must fail the take-off
clearly (exit 7, the reason on the console and the GCS), within the configured ramp time,
disarmed and never re-armed.

Judged on the simulator's ground truth (HIL_STATE_QUATERNION on the GCS link), not on the
daemon's estimate: the estimate is the daemon's own input (the stub's default one follows GPS,
with ~0.07 m of wander), so an error judged on it says where the daemon thought it was, and a
hold can look met on the estimate while the vehicle is not within 0.2 m (and the other way
round).  The hold judged is the daemon's own: the 5 s that ended when its landing began (the
first "land" sample in /controller/state), every true position in it within 0.2 m.  The
estimate's error over the same window is measured too and reported, not asserted.

Cases the controller cannot meet yet are ``xfail(strict=True)`` with the numbers measured, so
that they flip to XPASS (and fail) when the control improves; the assertions are not relaxed.
Every case prints one ``ACCEPT {json}`` line with its numbers (run with ``-s`` or ``-rA``).
"""
from __future__ import annotations

import json
import math
import statistics
import time
from dataclasses import dataclass
from typing import Callable, Optional

import pytest

from e2e_harness import E2EFlight

from sitl_stub.presets import IRIS
from vtol_offboard.config import Config
from vtol_offboard.review import FlightLog
from vtol_offboard.review.logfile import LogError

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]

GOAL = (10.0, 5.0, -8.0)
HOLD_S = 5.0
RADIUS = 0.2
NOMINAL_HOVER = 0.5          # the iris preset's (and MPC_THR_HOVER's) unless --hover-thrust
SIM_BUDGET_S = 100.0         # simulated seconds a flight may take (nominal: 37-42 s; a waypoint
                             # timeout adds 30 s + the hold): past it the daemon gets SIGTERM
WALL_BUDGET_S = 90.0
ARM = 400                    # MAV_CMD_COMPONENT_ARM_DISARM
LIFTOFF_EXCURSION_M = 0.5    # most horizontal distance from home until lift-off is seen (the
                             # take-off's arrival radius); measured 0.0 m when healthy, 0.22 m in
                             # the 8 m/s wind
LIFTOFF_TILT_DEG = 15.0      # most tilt until then; measured 0 deg when healthy, 47 deg (rotor_75)
LAND_DETECT_S = IRIS.land_detect_time   # s on the ground at low thrust before the stub says landed


# ------------------------------------------------------------------ the cases
def _gusts(every=7.0, first=5.0, last=75.0, length=3.0, vec="4,2,0"):
    """(1 - cos) gusts of (4, 2, 0) m/s (peak 12 m/s over the 8 m/s wind), 3 s long, one every
    7 s: the 4 s between two gusts are shorter than the hold, so every 5 s hold has a gust in it."""
    out, t = [], first
    while t <= last:
        out += ["--fault", f"wind_gust@{t:g}:{length:g}={vec}"]
        t += every
    return out


SAG = 0.15
SAG_RAMP_S = 30.0            # 0 -> 15 % over the first 30 s (the hold ends at ~21-23 s, the
                             # vehicle touches down at ~35-40 s, at the full sag)


def _sag_gain(t: float) -> float:
    return 1.0 - SAG * min(max(t / SAG_RAMP_S, 0.0), 1.0)


@dataclass(frozen=True)
class Case:
    id: str
    sitl_args: tuple
    true_hover: Callable[[float], float]   # the plant's hover throttle at sim time t
    what: str
    radius: float = RADIUS                  # the hold judged on the truth within this [m]
    liftoff_tilt_deg: float = LIFTOFF_TILT_DEG   # most tilt until lift-off is seen


def _const(h):
    return lambda t: h


CASES = [
    Case("hover_0.3", ("--hover-thrust", "0.3"), _const(0.3), "hover thrust 0.3 (MPC_THR_HOVER says 0.3)"),
    Case("hover_0.4", ("--hover-thrust", "0.4"), _const(0.4), "hover thrust 0.4"),
    Case("hover_0.6", ("--hover-thrust", "0.6"), _const(0.6), "hover thrust 0.6"),
    Case("hover_0.75", ("--hover-thrust", "0.75"), _const(0.75), "hover thrust 0.75"),
    # the same vehicles with the autopilot's hover parameter wrong (PX4's default 0.5): the prior
    # is off by -40 % / +50 % and only the learned map can fly them
    Case("hover_0.3_prior_0.5", ("--hover-thrust", "0.3", "--param", "MPC_THR_HOVER=0.5"), _const(0.3),
         "hover thrust 0.3, MPC_THR_HOVER 0.5"),
    Case("hover_0.75_prior_0.5", ("--hover-thrust", "0.75", "--param", "MPC_THR_HOVER=0.5"), _const(0.75),
         "hover thrust 0.75, MPC_THR_HOVER 0.5"),
    Case("wind_8_gusts", ("--wind", "8,0,0", *_gusts()), _const(NOMINAL_HOVER),
         "8 m/s steady wind from the south plus (1 - cos) gusts of (4, 2, 0) m/s every 7 s"),
    # issue 19: a wind whose drag (2.9 m/s^2 on the iris) exceeds kp and is met beyond the
    # integral's 2 m window; held by the disturbance feedforward (docs/tracking.md (D1)-(D4)),
    # judged within 0.3 m as the issue asks
    # (standing against 12 m/s takes atan(2.9 / g) = 16.5 deg of tilt: the lift-off may lean so far)
    Case("wind_12", ("--wind", "12,0,0"), _const(NOMINAL_HOVER), "12 m/s steady wind from the south", radius=0.3,
         liftoff_tilt_deg=20.0),
    Case("wind_12_gusts", ("--wind", "12,0,0", *_gusts()), _const(NOMINAL_HOVER),
         "12 m/s steady wind plus (1 - cos) gusts of (4, 2, 0) m/s every 7 s", radius=0.3, liftoff_tilt_deg=20.0),
    # rotor 1 weak from the start: the take-off has to cope with it (hover 0.5 / (1 - 0.25 / 4))
    Case("rotor_75", ("--fault", "rotor_loss.1@0=25"), _const(NOMINAL_HOVER / (1 - 0.25 / 4)),
         "rotor 1 at 75 % from boot"),
    # the same rotor failing in flight (t = 12 s: in the transit), to tell the take-off from the hold
    Case("rotor_75_in_flight", ("--fault", "rotor_loss.1@12=25"),
         lambda t: NOMINAL_HOVER / (1 - 0.25 / 4) if t >= 12 else NOMINAL_HOVER, "rotor 1 at 75 % from t = 12 s"),
    Case("battery_sag_15", ("--fault", f"battery_sag@0:{SAG_RAMP_S:g}={SAG * 100:g}"),
         lambda t: NOMINAL_HOVER / _sag_gain(t), "thrust per command falling 15 % linearly over 0-30 s"),
]

# Cases the controller cannot meet yet, with the numbers measured (none today: the wind case
# passed once the integral ran at the take-off point with a 2 m window, the weak rotor from boot
# once the lift-off ramp steered the attitude with the law).
XFAIL: dict = {
    # issue 19 (2026-12-22): in the default configuration only the drag is learned
    # ([disturbance] learn_push = false), so a wind whose push exceeds kp beyond the integral's
    # 2 m window still leaves the vehicle downwind, as before: measured with learn_push = true,
    # wind_12 held the truth within 0.16 m (exit 0; the lift-off leant 16.4 deg), wind_12_gusts
    # p50 0.33 m, max 0.45 m (exit 8); but learn_push made wind_8_gusts (a b learned in the windy
    # take-off, then frozen) hold p50 0.19 m instead of 0.10 m, so it is not the default
    "wind_12": "12 m/s steady wind: the push is not learned by default (learn_push = false): the vehicle sits downwind",
    "wind_12_gusts": "12 m/s wind with (4, 2, 0) m/s gusts every 7 s: not held (with learn_push: p50 0.33 m, exit 8)",
    # 2026-12-25: this case passed when the flight's timing fell well.  Since the lockstep flight
    # is reproducible (the supervision on the vehicle clock: the mission starts at 15.32-15.36 s
    # in every run, where it wandered 14.8-16.8 s) it fails every time: every hold attempt has a
    # gust's peak in it, and through a peak the truth leaves 0.2 m by 1-2 cm (hold window p50
    # 0.127-0.128 m, max 0.208-0.218 m; the daemon's own hold 4.7 s of 5 s; the same with
    # gamma_heading 0: max 0.218 m).  It passed 3 of 6 full suites the day before, by the luck
    # of a hold between two peaks.
    "wind_8_gusts": "8 m/s wind with (4, 2, 0) m/s gusts every 7 s: through each gust's peak the truth "
                    "leaves 0.2 m by 1-2 cm (max 0.208-0.218 m), so no 5 s hold is met (exit 8)",
}


def _params():
    out = []
    for c in CASES:
        marks = [pytest.mark.xfail(strict=True, raises=AssertionError, reason=XFAIL[c.id])] if c.id in XFAIL else []
        out.append(pytest.param(c, id=c.id, marks=marks))
    return out


# ------------------------------------------------------------------ measuring a flight
def _truth(f):
    return [s for s in f.truth if math.isfinite(s.t)]


def _err(p) -> float:
    return math.dist(p, GOAL)


def _tilt_deg(q) -> float:
    """Angle between body z and the vertical, from a MAVLink quaternion (w, x, y, z)."""
    w, x, y, z = q
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


def _longest_true_run(truth, radius=RADIUS):
    """(length s, start s) of the longest stretch of consecutive truth samples within radius."""
    best, best_t0, run = 0.0, None, None
    for s in truth:
        if _err(s.p) <= radius:
            run = s.t if run is None else run
            if s.t - run > best:
                best, best_t0 = s.t - run, run
        else:
            run = None
    return best, best_t0


def _open_log(f) -> Optional[FlightLog]:
    try:
        return f.open_log() if f.log_path else None
    except LogError:
        return None


def _phase_starts(log) -> dict:
    """{phase: first vehicle time (s)} from /controller/state (imu_time_usec: the sim clock)."""
    out = {}
    for m in log.messages.get("/controller/state", []):
        out.setdefault(m["phase"], m["imu_time_usec"] * 1e-6)
    return out


def _arm_commands(log) -> int:
    return sum(1 for m in log.messages.get("/mavlink/out/COMMAND_LONG", [])
               if m["command"] == ARM and m["param1"] == 1.0)


def _armed_spans(f) -> int:
    """How many times the vehicle's own heartbeat (GCS link) went from disarmed to armed."""
    n, prev = 0, False
    for b in f.heartbeats:
        if b.src_component != 1:
            continue
        armed = bool(b.base_mode & 128)
        n += armed and not prev
        prev = armed
    return n


def measure(f, case: Case, wall_s: float) -> dict:
    """Everything the assertions and the report need; never raises on a flight that failed."""
    truth = _truth(f)
    s = f.summary or {}
    out = {"case": case.id, "exit": f.exit_code, "phase": s.get("phase"), "reason": s.get("reason"),
           "wall_s": round(wall_s, 1), "flight_time_s": s.get("duration_s"),
           "settle_s": (s.get("settle_times_s") or [None])[-1], "warnings": s.get("warnings"),
           "lockstep_timeouts": f.lockstep_timeouts}
    run, run_t0 = _longest_true_run(truth)
    out["longest_true_run_s"] = round(run, 2)
    out["max_alt_m"] = round(-min(x.p[2] for x in truth), 2) if truth else None
    if truth:
        last = truth[-1]
        out["last_truth"] = [round(x, 2) for x in last.p]
    hv = s.get("hover_thrust") or {}
    out["hover_prior"] = hv.get("prior")
    log = _open_log(f)
    out["log"] = log is not None
    if log is None:
        return out
    ph = _phase_starts(log)
    out["phase_starts"] = {k: round(v, 2) for k, v in ph.items()}
    # the lift-off (boot until the daemon saw lift-off: its "takeoff" phase; the ramp holds zero
    # body rates and is not on /controller/state) and the take-off (until the mission starts):
    # how far from the column above home, how tilted
    for name, t_end in (("liftoff", ph.get("takeoff", math.inf)), ("takeoff", ph.get("mission", math.inf))):
        seg = [x for x in truth if x.t < t_end]
        if seg:
            out[f"{name}_excursion_m"] = round(max(math.hypot(x.p[0], x.p[1]) for x in seg), 2)
            out[f"{name}_max_tilt_deg"] = round(max(_tilt_deg(x.q) for x in seg), 1)
    out["arm_commands"] = _arm_commands(log)
    st = log.messages.get("/controller/state", [])
    t_land = ph.get("land")
    # where the flight got to when it did not finish: the daemon's tracking error |e_p| (estimate
    # to reference) over the last 10 s of control before the landing (or the end)
    ctl = [m for m in st if m["phase"] != "land"]
    if ctl:
        t_last = ctl[-1]["imu_time_usec"] * 1e-6
        e = [math.hypot(*m["e_p"]) for m in ctl if m["imu_time_usec"] * 1e-6 >= t_last - 10.0 and m["e_p"][0] is not None]
        if e:
            out["last_phase"] = ctl[-1]["phase"]
            out["track_err_last10_p50"] = round(statistics.median(e), 3)
        out["hover_last"] = round(ctl[-1]["hover_thrust"], 4)
    if t_land is None:
        return out
    t0 = t_land - HOLD_S
    win = [x for x in truth if t0 <= x.t <= t_land]
    out["hold_window"] = [round(t0, 2), round(t_land, 2)]
    if win:
        e = [_err(x.p) for x in win]
        gaps = [b.t - a.t for a, b in zip(win, win[1:])]
        out.update(hold_true_p50=round(statistics.median(e), 3), hold_true_max=round(max(e), 3),
                   hold_truth_n=len(win), hold_truth_gap_s=round(max(gaps, default=math.inf), 3),
                   hold_truth_cover=[round(win[0].t - t0, 3), round(t_land - win[-1].t, 3)])
    est = [m for m in st if m["phase"] == "mission" and t0 <= m["imu_time_usec"] * 1e-6 <= t_land]
    if est:
        e = [_err(m["p"]) for m in est]
        out.update(hold_est_p50=round(statistics.median(e), 3), hold_est_max=round(max(e), 3))
        out["hover_learned"] = round(est[-1]["hover_thrust"], 4)
        out["hover_true"] = round(case.true_hover(t_land), 4)
    td = [x for x in truth if x.t > t_land and x.p[2] > -0.02]
    out["touchdown_t"] = round(td[0].t, 2) if td else None
    return out


def fly(tmp_path, sitl_args) -> tuple:
    t_wall = time.monotonic()
    f = E2EFlight(target=",".join(f"{x:g}" for x in GOAL), hold=HOLD_S, land=True, log_dir=tmp_path,
                  sitl_args=list(sitl_args), seed=0)
    f.start()
    try:
        f.wait_sim_time(SIM_BUDGET_S, WALL_BUDGET_S)       # returns at once when the daemon exits
        if f.daemon.poll() is None:
            f.daemon.terminate()                          # over budget: the operator's SIGTERM
        f.wait(timeout=30)
        beat = f.next_vehicle_heartbeat()                 # the stub free-runs after the daemon
    finally:
        f.close()
    return f, beat, time.monotonic() - t_wall


# ------------------------------------------------------------------ the acceptance flights
@pytest.mark.parametrize("case", _params())
def test_takes_off_holds_within_02m_for_5s_lands_exit_0(case, tmp_path):
    f, beat, wall = fly(tmp_path, case.sitl_args)
    m = measure(f, case, wall)
    print("ACCEPT " + json.dumps(m))
    rep = json.dumps(m) + "\n" + f.report()
    assert f.exit_code == 0 and m["phase"] == "done", rep
    assert m["log"], rep
    assert m["arm_commands"] == 1 and _armed_spans(f) == 1, rep          # armed once, never again
    # lifted off where it stood and level (no skid or slide while the ramp holds zero rates)
    assert m["liftoff_excursion_m"] <= LIFTOFF_EXCURSION_M and m["liftoff_max_tilt_deg"] <= case.liftoff_tilt_deg, rep
    # the hold: every true position in the daemon's 5 s hold within 0.2 m of the goal, with the
    # truth dense over the window (no lost datagram hides an excursion)
    assert "hold_true_max" in m, rep
    assert m["hold_truth_gap_s"] < 0.1 and max(m["hold_truth_cover"]) < 0.1, rep
    assert m["hold_true_max"] <= case.radius, rep
    # landed below the goal and disarmed (the vehicle's own heartbeat after the daemon exited)
    last = m["last_truth"]
    assert last[2] > -0.05 and math.hypot(last[0] - GOAL[0], last[1] - GOAL[1]) < 0.5, rep
    assert beat is not None and not beat.base_mode & 128, rep
    # the thrust map the daemon flew on at the end of the hold is the vehicle's own
    assert m["hover_learned"] == pytest.approx(m["hover_true"], rel=0.05), rep
    if case.id == "battery_sag_15":     # the flight saw (nearly) the whole sag before touchdown
        assert m["touchdown_t"] is not None and _sag_gain(m["touchdown_t"]) <= 1 - 0.95 * SAG, rep


# ------------------------------------------------------------------ the impossible vehicle
def _ramp_time(cfg, prior: float) -> float:
    """How long ``takeoff.LiftoffRamp`` may ramp before it gives up, for this prior: the fast part,
    the ramp from fast_fraction x prior to max_thrust, the hold at the top; never over timeout_s."""
    start = min(cfg.start_fraction * prior, cfg.max_thrust)
    fast_top = min(max(cfg.fast_fraction * prior, start), cfg.max_thrust)
    return min(cfg.fast_time_s + (cfg.max_thrust - fast_top) / cfg.ramp_rate + cfg.max_hold_s, cfg.timeout_s)


def _disarmed_at(log, after: float) -> Optional[float]:
    """Vehicle time (s) of the first autopilot HEARTBEAT after ``after`` without the armed flag,
    from the daemon's log (log_time is the vehicle clock plus an offset; the offset is read off
    SET_ATTITUDE_TARGET, which carries time_boot_ms)."""
    sp = log.messages["/mavlink/out/SET_ATTITUDE_TARGET"]
    offset = statistics.median(t * 1e-9 - m["time_boot_ms"] * 1e-3
                               for t, m in zip(log.times["/mavlink/out/SET_ATTITUDE_TARGET"], sp))
    for t, m in zip(log.times["/mavlink/in/HEARTBEAT"], log.messages["/mavlink/in/HEARTBEAT"]):
        tv = t * 1e-9 - offset
        if m["autopilot"] == 12 and tv > after and not m["base_mode"] & 128:
            return tv
    return None


def test_impossible_vehicle_fails_the_takeoff_clearly_disarmed_exit_7(tmp_path):
    tk = Config().takeoff
    f, beat, wall = fly(tmp_path, ["--hover-thrust", "0.95"])
    rep = f.report()
    assert f.exit_code == 7, rep
    s = f.summary
    assert s["phase"] == "error" and s["reason"].startswith("take-off failed: no lift-off"), rep
    # why, on the console in full, and to the GCS (daemon STATUSTEXT, critical)
    why = f.console_lines(r"^TAKE-OFF FAILED: no lift-off: thrust ramped to \d\.\d\d over [\d.]+ s "
                          r"\(prior hover \d\.\d\d\); the vehicle needs more than \d\.\d\d to fly")
    assert len(why) == 1, rep
    gcs = f.texts(r"^TAKE-OFF FAILED: no lift-off")
    assert len(gcs) == 1 and gcs[0].severity <= 2, [t.text for t in f.statustexts]
    log = f.open_log()
    # the ramp as sent (SET_ATTITUDE_TARGET on the vehicle clock): never above max_thrust, and
    # over within the configured time for the prior the daemon used
    prior = s["hover_thrust"]["prior"]
    sp = [(m["time_boot_ms"] * 1e-3, m["thrust"]) for m in log.messages["/mavlink/out/SET_ATTITUDE_TARGET"]]
    on = [(t, th) for t, th in sp if th > 0.0]
    assert on, rep
    t_ramp0, t_ramp1 = on[0][0], on[-1][0]
    allowed = _ramp_time(tk, prior)
    ramp = t_ramp1 - t_ramp0
    assert max(th for _, th in on) == pytest.approx(tk.max_thrust, abs=1e-6), rep
    assert allowed - 0.1 <= ramp <= allowed + 0.02, (ramp, allowed, prior)
    assert ramp <= tk.timeout_s
    assert all(th == 0.0 for t, th in sp if t > t_ramp1), "thrust again after giving up"
    # disarmed: by the daemon, soon after giving up (the autopilot's HEARTBEAT as the daemon
    # recorded it, 10 Hz): the daemon waits for the autopilot's land detector (1 s on the ground
    # at low thrust) before it asks; never armed again (one arm command, one armed span), never
    # off the ground
    t_disarmed = _disarmed_at(log, t_ramp1)
    assert t_disarmed is not None and t_disarmed - t_ramp1 <= LAND_DETECT_S + 1.0, (t_disarmed, t_ramp1)
    assert beat is not None and not beat.base_mode & 128, rep
    assert _arm_commands(log) == 1 and _armed_spans(f) == 1, rep
    assert max(-x.p[2] for x in _truth(f)) < 0.02, rep
    print("ACCEPT " + json.dumps({"case": "impossible_0.95", "exit": f.exit_code, "prior": prior,
                                  "ramp_s": round(ramp, 3), "allowed_s": round(allowed, 3),
                                  "disarmed_after_ramp_s": round(t_disarmed - t_ramp1, 3),
                                  "flight_time_s": s["duration_s"], "wall_s": round(wall, 1),
                                  "gcs_text": gcs[0].text, "console": why[0]}))
