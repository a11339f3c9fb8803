"""The real-stack bench's metrics and the stream-gap statistics, on arrays (no stack needed)."""
import math

import numpy as np
import pytest

from bench import real_metrics as RM
from bench import stream_gaps as SG
from bench.bench_real import markdown

GOAL = (10.0, 5.0, -8.0)


def _approach(t, t_goal=0.0, tau=2.0, wobble=0.0):
    """Position approaching GOAL exponentially from the origin (along one line), plus a wobble."""
    s = np.where(t < t_goal, 0.0, 1.0 - np.exp(-(t - t_goal) / tau))
    g = np.asarray(GOAL)
    return s[:, None] * g[None, :] + wobble * np.sin(2 * np.pi * t)[:, None] * np.array([1.0, 0, 0])


def test_settling_time_is_the_entry_into_the_band_for_good():
    t = np.arange(0, 40, 0.02)
    err = np.linalg.norm(np.asarray(GOAL)) * np.exp(-t / 2.0)   # enters 0.25 m at 2 ln(|g|/0.25)
    expect = 2.0 * math.log(np.linalg.norm(GOAL) / 0.25)
    assert RM.settling_time(t, err, 0.25, 0.0) == pytest.approx(expect, abs=0.02)
    err2 = err.copy()
    err2[(t > 20) & (t < 21)] = 0.3          # leaves the band once: settles after the excursion
    assert RM.settling_time(t, err2, 0.25, 0.0) == pytest.approx(21.0, abs=0.03)
    assert RM.settling_time(t, err2, 0.25, 0.0, t_until=19.0) == pytest.approx(expect, abs=0.02)
    assert RM.settling_time(t, err + 1.0, 0.25, 0.0) is None     # never inside
    assert RM.settling_time(t, err, 0.25, 50.0) is None          # nothing observed


def test_hold_metrics_on_a_known_flight():
    t = np.arange(0, 40, 0.001)   # fine enough for the percentiles of a sine
    fa = RM.FlightArrays(goal=GOAL, t_goal=0.0, t_pos=t, pos=_approach(t, tau=1.0, wobble=0.1))
    fa.t_att = t
    fa.roll = np.full_like(t, math.radians(3.0))
    fa.pitch = np.full_like(t, math.radians(4.0))
    fa.t_rate = t
    fa.rate = np.column_stack([0.3 * np.sin(5 * t), 0.4 * np.cos(5 * t), np.zeros_like(t)])
    fa.t_thrust, fa.thrust = t, 0.5 + 0.1 * np.sin(t)
    m = RM.bench_metrics(fa)
    assert m["window_s"] == [15.0, 30.0]
    # at t >= 15 the approach term is < 1e-5 m: the error is |0.1 sin(2 pi t)|
    assert m["hold_error_p50_m"] == pytest.approx(0.1 * math.sin(math.pi / 4), abs=2e-3)
    assert m["hold_error_p95_m"] == pytest.approx(0.1 * math.sin(0.95 * math.pi / 2), abs=2e-3)
    assert m["tilt_p95_deg"] == pytest.approx(math.degrees(math.acos(math.cos(math.radians(3)) * math.cos(math.radians(4)))), abs=1e-6)
    assert m["rate_std_rad_s"] == pytest.approx(math.sqrt(0.3 ** 2 / 2 + 0.4 ** 2 / 2), rel=0.01)
    assert m["thrust_range"][0] == pytest.approx(0.4, abs=1e-3) and m["thrust_range"][1] == pytest.approx(0.6, abs=1e-3)
    assert m["observed_s"] == pytest.approx(15.0, abs=0.002)
    # the wobble (0.1 m) keeps it inside 0.25 m once the approach is within 0.15 m
    assert m["settling_time_s"] is not None and 2.0 < m["settling_time_s"] < 10.0


def test_vector_std_is_the_spread_of_the_vector_and_at_least_each_axis():
    rng = np.random.default_rng(1)
    v = rng.normal(0, [0.1, 0.2, 0.3], size=(20000, 3)) + [1.0, -2.0, 0.5]
    s = RM.vector_std(v)
    assert s == pytest.approx(math.sqrt(0.01 + 0.04 + 0.09), rel=0.02)
    assert s >= np.std(v, axis=0).max()
    assert RM.vector_std(np.zeros((1, 3))) is None


def test_missing_streams_and_goal_give_none_not_zero():
    fa = RM.FlightArrays(goal=GOAL)
    m = RM.bench_metrics(fa)
    assert m["hold_error_p50_m"] is None and m["tilt_p95_deg"] is None and m["rate_std_rad_s"] is None
    fa.t_goal = 0.0
    m = RM.bench_metrics(fa)
    assert m["samples"] == 0 and m["hold_error_p50_m"] is None and m["settling_time_s"] is None
    assert RM.ratio(None, 1.0) is None and RM.ratio(1.0, 0.0) is None and RM.ratio(3.0, 2.0) == 1.5


def test_phase_span():
    t = np.arange(10.0)
    ph = ["takeoff"] * 3 + ["mission"] * 4 + ["hold"] * 2 + ["land"]
    assert RM.phase_span(t, ph, "mission") == (3.0, 6.0)
    assert RM.phase_span(t, ph, "hold") == (7.0, 8.0)
    assert RM.phase_span(t, ph, "failsafe") is None


def test_bench_markdown_states_the_window_the_ratio_and_what_was_skipped():
    nat = {"metrics": {"hold_error_p50_m": 0.2, "hold_error_p95_m": 0.4, "settling_time_s": 8.0,
                       "tilt_p95_deg": 3.0, "rate_std_rad_s": 0.1, "thrust_range": [0.4, 0.6], "observed_s": 15.0},
           "landed_state": 1, "flight_s": 60}
    dae = {"metrics": {"hold_error_p50_m": 0.5, "hold_error_p95_m": 0.8, "settling_time_s": None,
                       "tilt_p95_deg": 12.0, "rate_std_rad_s": 2.0, "thrust_range": [0.1, 0.9], "observed_s": 15.0},
           "exit_code": 1, "summary": {"phase": "stopped", "reason": "SIGTERM"}, "final": {"armed": True}}
    md = markdown({"px4": {"native": nat, "daemon": dae}}, {"arducopter": "not found"}, "python -m bench real")
    assert "python -m bench real" in md and "15–30 s after the goal" in md
    assert "| hold error p50 [m] | 0.200 | 0.500 | 2.50x |" in md
    assert "| settling time into 0.25 m [s] | 8.0 | - | - |" in md
    assert "arducopter: not run (not found)" in md
    assert "daemon: exit 1, ended in phase `stopped` (SIGTERM); at the end armed=True" in md
    assert "m leg at" not in md                       # no leg flown: no leg table


def test_bench_markdown_tabulates_the_leg_beside_the_native_controller():
    leg_n = {"arrival_s": 8.2, "mean_speed_m_s": 4.9, "overshoot_m": 0.12, "tilt_p95_deg": 15.0,
             "tilt_max_deg": 21.0, "rate_std_rad_s": 0.2}
    leg_d = dict(leg_n, arrival_s=9.9, overshoot_m=0.02)
    res = {"px4": {"native_leg": {"leg": leg_n}, "daemon_leg": {"leg": leg_d, "exit_code": 8, "summary": {"phase": "land"}}},
           "arducopter": {"native_leg": {"error": "TimeoutError: take-off"}}}
    md = markdown(res, {}, "python -m bench real")
    assert "### The 40 m leg at 5 m/s" in md
    assert "| within 0.5 m of the goal after [s] | 8.2 | 9.9 | - | - |" in md
    assert "| tilt p95 / max on the leg [deg] | 15.0 / 21.0 | 15.0 / 21.0 | - / - | - / - |" in md
    assert "arducopter native leg: failed: TimeoutError: take-off" in md
    assert "px4 daemon leg: exit 8" in md


# ------------------------------------------------------------------ stream gaps
def test_gap_stats_of_a_regular_stream_with_one_hole():
    t = np.arange(0, 10, 0.004)
    t = np.delete(t, np.arange(1000, 1020))          # 20 samples missing: one 84 ms interval
    s = SG.gap_stats(t)
    assert s["count"] == len(t)
    assert s["p50_ms"] == pytest.approx(4.0, abs=1e-6)
    assert s["max_ms"] == pytest.approx(84.0, abs=1e-6)
    assert s["rate_hz"] == pytest.approx((len(t) - 1) / (t[-1] - t[0]))
    assert s["nonpositive"] == 0
    over = SG.exceedances(t)
    assert over["0.05"] == 1 and over["0.08"] == 1 and over["0.1"] == 0


def test_gap_stats_counts_repeats_and_survives_empty_input():
    s = SG.gap_stats([0.0, 0.004, 0.004, 0.008, 0.006])
    assert s["nonpositive"] == 2 and s["max_ms"] == pytest.approx(4.0)
    assert SG.gap_stats([])["rate_hz"] is None
    assert SG.exceedances([1.0]) == {f"{th:g}": 0 for th in SG.THRESHOLDS_S}


def test_stream_gaps_markdown_names_load_duration_and_clocks():
    samples = {"HIGHRES_IMU": {"vehicle": list(np.arange(0, 1, 0.004)), "arrival": list(np.arange(0, 1, 0.004))}}
    md = SG.markdown("px4", SG.summarise(samples), {"seconds": 1.0, "load": 1, "lost": 0, "received": 250})
    assert "1 CPU-bound process(es)" in md and "| px4 | HIGHRES_IMU | vehicle | 250.0 |" in md
    assert "| px4 | HIGHRES_IMU | arrival |" in md


# ------------------------------------------------------------------ the acceptance rule on a log
def _record_flight(log_dir, *, rate_amp=0.05, end_armed=False, landed_state=1, wobble=0.05, forced=False):
    """A daemon-like MCAP of a flight to GOAL, 50 Hz, vehicle clock from 1 s: take-off 0-10 s,
    mission 10-45 s (at the goal from 18 s: the bench window is 25-40 s, 26-41 on the vehicle
    clock), land 45-50 s."""
    from pymavlink.dialects.v20 import common as mavlink

    from vtol_offboard.recording import FlightRecorder

    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    cc = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    parser = mavlink.MAVLink(None)
    rec = FlightRecorder(str(log_dir), metadata={"synthetic": "true"}, name="accept")
    t0_ns = 1_700_000_000_000_000_000

    def rx(msg, t_ns):
        rec.mavlink_in(parser.decode(bytearray(msg.pack(ap))), t_ns)

    for k in range(2500):
        t = k * 0.02
        tus = 1_000_000 + int(round(t * 1e6))
        t_ns = t0_ns + int(t * 1e9)
        phase = "takeoff" if t < 10 else "mission" if t < 45 else "land"
        s = min(max((t - 10) / 8, 0.0), 1.0)
        p = [s * GOAL[0] + wobble * math.sin(2 * math.pi * 0.7 * t), s * GOAL[1], -5 + s * (GOAL[2] + 5)]
        if phase == "land":
            p[2] = GOAL[2] * (1 - (t - 45) / 5)
        rx(ap.local_position_ned_encode(tus // 1000, *p, 0, 0, 0), t_ns)
        rx(ap.attitude_encode(tus // 1000, math.radians(2), math.radians(1), 0, 0, 0, 0), t_ns)
        w = rate_amp * math.sin(2 * math.pi * 1.9 * t)
        out = cc.set_attitude_target_encode(tus // 1000, 1, 1, 128, [1, 0, 0, 0], w, -w, 0, 0.5)
        out.pack(cc)
        rec.mavlink_out(out, t_ns)
        rec.controller_state({"p": p, "v": (0, 0, 0), "p_ref": p, "target": GOAL, "thrust": 0.5,
                              "imu_time_usec": tus, "phase": phase}, t_ns)
        if forced and k == 2490:
            dis = cc.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
            dis.pack(cc)
            rec.mavlink_out(dis, t_ns)
        if k % 25 == 0:
            armed = 128 if (t < 49.5 or end_armed) else 0
            rx(ap.heartbeat_encode(2, 12, armed | 1, 6 << 16, 4), t_ns)
            rx(ap.extended_sys_state_encode(0, 2 if t < 49.5 else landed_state), t_ns)
    rec.close()
    return rec.path


ANCHOR_OK = {"px4": {"hold_error_p50_m": 0.05}}


def test_acceptance_passes_a_good_flight_and_measures_the_bench_window(tmp_path):
    from vtol_offboard.review.logfile import FlightLog

    log = FlightLog.open(_record_flight(tmp_path))
    failures, got = RM.acceptance("px4", 0, log, ANCHOR_OK, GOAL)
    assert failures == []
    h = got["bench_window"]               # 15-30 s after the goal, as for the native controller
    assert h["window_s"][0] == pytest.approx(26.0, abs=0.03) and h["window_s"][1] == pytest.approx(41.0, abs=0.03)
    assert h["hold_error_p50_m"] == pytest.approx(0.05 * math.sin(math.pi / 4), abs=0.005)
    assert h["tilt_p95_deg"] == pytest.approx(math.degrees(math.acos(math.cos(math.radians(2)) * math.cos(math.radians(1)))), abs=0.01)
    assert h["rate_std_rad_s"] == pytest.approx(0.05, rel=0.05)   # two axes of amplitude 0.05: sqrt(2 x 0.05^2 / 2)
    assert got["armed"] is False and got["landed_state"] == 1 and not got["forced_disarm"]
    # PX4 refuses a plain disarm in the air: a plain disarm is a landing even when the last
    # EXTENDED_SYS_STATE before the daemon exits still said "in air" (it lags the disarm)
    failures, _ = RM.acceptance("px4", 0, FlightLog.open(_record_flight(tmp_path / "p", landed_state=2)),
                                ANCHOR_OK, GOAL)
    assert failures == []


def test_acceptance_names_each_failure(tmp_path):
    from vtol_offboard.review.logfile import FlightLog

    log = FlightLog.open(_record_flight(tmp_path / "a", rate_amp=1.0, wobble=0.3, end_armed=True, landed_state=2))
    failures, _ = RM.acceptance("px4", 1, log, ANCHOR_OK, GOAL)
    text = "; ".join(failures)
    assert "exit code 1" in text and "hold error p50" in text and "body-rate std in the hold" in text
    assert "not disarmed" in text and "tilt" not in text
    log = FlightLog.open(_record_flight(tmp_path / "b", forced=True, landed_state=2))
    failures, got = RM.acceptance("px4", 0, log, ANCHOR_OK, GOAL)
    assert failures == ["disarm was forced and the autopilot never said landed (landed_state=2)"]
    failures, _ = RM.acceptance("arducopter", 0, FlightLog.open(_record_flight(tmp_path / "c")), ANCHOR_OK, GOAL)
    assert failures == ["no native hold error for arducopter in the anchor: run `python -m bench real`"]


def test_leg_metrics_on_a_known_leg():
    """A leg flown at 5 m/s from (0, 0, -5) to (40, 0, -8), overshooting by 0.3 m and coming back."""
    start, goal = np.array([0.0, 0.0, -5.0]), np.array([40.0, 0.0, -8.0])
    length = float(np.linalg.norm(goal - start))
    d = (goal - start) / length
    t = np.arange(0.0, 20.0, 0.02)
    s = np.minimum(5.0 * t, length) + 0.3 * np.sin(np.pi * np.clip(t - length / 5.0, 0, 2) / 2) ** 2 * (t < length / 5.0 + 2)
    pos = start + s[:, None] * d
    fa = RM.FlightArrays(goal=tuple(goal), t_goal=0.0, t_pos=t, pos=pos)
    fa.t_att = t
    fa.roll, fa.pitch = np.radians(np.where(t < 2, 20.0, 5.0)), np.zeros_like(t)
    fa.t_rate, fa.rate = t, np.zeros((len(t), 3))
    m = RM.leg_metrics(fa, start)
    assert m["leg_m"] == pytest.approx(length)
    assert m["arrival_s"] == pytest.approx((length - 0.5) / 5.0, abs=0.021)   # enters 0.5 m before the goal
    assert m["mean_speed_m_s"] == pytest.approx(length / m["arrival_s"])
    assert m["overshoot_m"] == pytest.approx(0.3, abs=0.005)
    assert m["tilt_max_deg"] == pytest.approx(20.0, abs=0.01)
    assert m["rate_std_rad_s"] == pytest.approx(0.0)
    never = RM.FlightArrays(goal=tuple(goal), t_goal=0.0, t_pos=t, pos=np.tile(start, (len(t), 1)))
    assert RM.leg_metrics(never, start)["arrival_s"] is None      # never within 0.5 m
