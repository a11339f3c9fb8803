"""The real-stack bench's metrics and the stream-gap statistics, on arrays (no stack needed)."""
import math

import numpy as np
import pymap3d
import pytest

from bench import real_metrics as RM
from bench import stream_gaps as SG
from bench.bench_real import markdown

GOAL = (10.0, 5.0, -8.0)
HOME = (47.397742, 8.545594, 488.0)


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
def _record_flight(log_dir, *, rate_amp=0.05, end_armed=False, landed_state=1, wobble=0.05, forced=False,
                   truth=None, truth_offset=(0.3, 0.4)):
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
        if truth is not None:
            # the truth: the estimate shifted by truth_offset (the EKF origin's error), except the
            # first sample, on the ground at the home point (the take-off spot); no clock of its own
            tn = (0.0, 0.0, 0.0) if k == 0 else (p[0] + truth_offset[0], p[1] + truth_offset[1], p[2])
            lat, lon, alt = pymap3d.ned2geodetic(*tn, *HOME)
            if truth == "px4":
                rx(ap.hil_state_quaternion_encode(0, [1, 0, 0, 0], 0, 0, 0, int(round(lat * 1e7)),
                                                  int(round(lon * 1e7)), int(round(alt * 1e3)),
                                                  0, 0, 0, 0, 0, 0, 0, 0), t_ns)
            else:
                rx(ap.sim_state_encode(1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, lat, lon, alt, 0, 0, 0, 0, 0,
                                       int(round(lat * 1e7)), int(round(lon * 1e7))), t_ns)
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


# ------------------------------------------------------------------ the ground truth (issue 18 item 5)
WGS84_A, WGS84_E2 = 6378137.0, 6.69437999014e-3


def test_geodetic_to_ned_against_the_ellipsoid_by_hand():
    lat0 = math.radians(HOME[0])
    w = math.sqrt(1 - WGS84_E2 * math.sin(lat0) ** 2)
    m_radius = WGS84_A * (1 - WGS84_E2) / w ** 3       # meridian radius of curvature
    n_radius = WGS84_A / w                             # prime vertical
    dlat, dlon = 1e-4, 2e-4                            # degrees: ~11 m north, ~15 m east
    ned = RM.geodetic_to_ned([HOME[0], HOME[0] + dlat, HOME[0]], [HOME[1], HOME[1], HOME[1] + dlon],
                             [HOME[2], HOME[2], HOME[2] + 3.0])
    assert ned[0] == pytest.approx([0, 0, 0], abs=1e-9)              # about the first sample
    assert ned[1, 0] == pytest.approx(m_radius * math.radians(dlat), abs=0.01)
    assert ned[1, 1] == pytest.approx(0.0, abs=0.01)
    assert ned[2, 1] == pytest.approx(n_radius * math.cos(lat0) * math.radians(dlon), abs=0.01)
    assert ned[2, 2] == pytest.approx(-3.0, abs=0.01)                 # up is -D
    # NaN rows stay NaN, and the origin is the first finite sample
    ned = RM.geodetic_to_ned([np.nan, HOME[0], HOME[0] + dlat], [np.nan, HOME[1], HOME[1]], [np.nan, 0, 0])
    assert np.all(np.isnan(ned[0])) and ned[1] == pytest.approx([0, 0, 0], abs=1e-9)
    assert ned[2, 0] == pytest.approx(m_radius * math.radians(dlat), abs=0.01)


def test_truth_fields_scale_per_stack_and_drop_the_unplaced_zero():
    lat, lon, alt = RM.truth_from_fields("px4", [473977420, 0], [85455940, 0], [488000, 0])
    assert lat[0] == pytest.approx(47.397742) and lon[0] == pytest.approx(8.545594) and alt[0] == pytest.approx(488.0)
    assert np.isnan(lat[1]) and np.isnan(alt[1])
    lat, lon, alt = RM.truth_from_fields("arducopter", [473977420], [85455940], [488.0])
    assert alt[0] == pytest.approx(488.0)                  # SIM_STATE's alt is metres, not mm


def test_map_clock_follows_offset_and_rate():
    a = np.arange(0.0, 100.0, 0.5)            # clock A (log time)
    b = 1000.0 + 0.99 * a                     # clock B runs 1 % slow (PX4 SIH vs the wall)
    assert RM.map_clock([10.25, 50.0], a, b) == pytest.approx([1000 + 0.99 * 10.25, 1049.5], abs=1e-9)
    assert RM.map_clock([-1.0], a, b)[0] == pytest.approx(999.0)      # outside: the end pair's offset
    assert np.isnan(RM.map_clock([1.0], [], [])[0])


def _truth_flight(t_goal=10.0, hold_at=(10.3, 0.4), later=None):
    """Truth moving at 1 m/s along N from (0, 0) toward the target (10, 0, -8) from t_goal, stopping
    at N = hold_at[0] with E = hold_at[1]; ``later`` = (t, E): E jumps then.  50 Hz."""
    t = np.arange(0.0, 60.0, 0.02)
    n = np.clip(t - t_goal, 0.0, hold_at[0])
    e = np.full_like(t, hold_at[1])
    if later:
        e[t >= later[0]] = later[1]
    d = np.where(t < t_goal, 0.0, -7.8)
    return t, np.column_stack([n, e, d])


def test_truth_metrics_arrival_within_1_m_and_the_window_after_it():
    target = (10.0, 0.0, -8.0)
    t, ned = _truth_flight(later=(35.0, 1.2))
    m = RM.truth_metrics(t, ned, target, 10.0)
    # within 1 m when (N - 10)^2 + 0.4^2 <= 1: N >= 10 - sqrt(0.84) = 9.0835, at t = 19.0835
    assert m["truth_arrival_s"] == pytest.approx(10 - math.sqrt(0.84), abs=0.021)
    # window 24.08-39.08 s: at (10.3, 0.4) -> 0.5 m until 35 s, then (10.3, 1.2) -> 1.237 m (27 %)
    assert m["truth_h_p50_m"] == pytest.approx(0.5, abs=1e-9)
    assert m["truth_h_p95_m"] == pytest.approx(math.hypot(0.3, 1.2), abs=1e-9)
    assert m["truth_v_p50_m"] == pytest.approx(0.2, abs=1e-9)
    assert m["truth_observed_s"] == pytest.approx(15.0, abs=0.021)
    assert m["truth_closest_m"] == pytest.approx(0.4, abs=1e-9)       # passing over N = 10
    # the bench window, 15-30 s after the goal (25-40 s): 0.5 m, with 1/3 at 1.237 m
    assert m["truth_bench_h_p50_m"] == pytest.approx(0.5, abs=1e-9)
    assert m["truth_bench_h_p95_m"] == pytest.approx(math.hypot(0.3, 1.2), abs=1e-9)


def test_truth_metrics_never_arrived_and_no_goal():
    t, ned = _truth_flight(hold_at=(8.0, 0.0))            # stops 2 m short
    m = RM.truth_metrics(t, ned, (10.0, 0.0, -8.0), 10.0)
    assert m["truth_arrival_s"] is None and m["truth_h_p50_m"] is None
    assert m["truth_closest_m"] == pytest.approx(2.0, abs=1e-9)
    assert m["truth_bench_h_p50_m"] == pytest.approx(2.0, abs=1e-9)    # still judged in the bench window
    assert RM.truth_metrics(t, ned, (10.0, 0.0, -8.0), None)["truth_samples"] == len(t)
    assert RM.truth_metrics([], np.zeros((0, 3)), (10.0, 0.0, -8.0), 1.0)["truth_closest_m"] is None
    # a 0.5 m radius would call the 0.5 m hold of the first flight "never arrived" only if it
    # never passed closer: it passed at 0.4 m, so it arrives later, at N = 10 - sqrt(0.09)
    t, ned = _truth_flight()
    m = RM.truth_metrics(t, ned, (10.0, 0.0, -8.0), 10.0, radius=0.5)
    assert m["truth_arrival_s"] == pytest.approx(10 - 0.3, abs=0.021)


def test_truth_leg_metrics():
    t = np.arange(0.0, 20.0, 0.02)
    n = np.minimum(5.0 * t, 40.0) + 0.3 * np.sin(np.pi * np.clip(t - 8.0, 0, 2) / 2) ** 2 * (t < 10)
    ned = np.column_stack([n, np.zeros_like(t), np.full_like(t, -8.0)])
    m = RM.truth_leg_metrics(t, ned, (40.0, 0.0, -8.0), 0.0)
    assert m["truth_arrival_s"] == pytest.approx(39.0 / 5.0, abs=0.021)
    assert m["truth_overshoot_m"] == pytest.approx(0.3, abs=0.005)
    assert RM.truth_leg_metrics(t, ned * 0.5, (40.0, 0.0, -8.0), 0.0)["truth_arrival_s"] is None


@pytest.mark.parametrize("kind", ["px4", "arducopter"])
def test_daemon_truth_from_a_log_on_the_vehicle_clock(tmp_path, kind):
    """HIL_STATE_QUATERNION (time_usec 0, alt mm) / SIM_STATE (no clock, alt m) in a daemon-like
    log: stamped through ATTITUDE's time_boot_ms (vehicle = log + 1 s here), about the first
    sample (the take-off spot), judged against the target."""
    from vtol_offboard.review.logfile import FlightLog

    log = FlightLog.open(_record_flight(tmp_path, wobble=0.0, truth=kind))
    t, ned = RM.daemon_truth(log, kind)
    assert len(t) == 2500 and t[0] == pytest.approx(1.0, abs=1e-6) and t[-1] == pytest.approx(50.98, abs=1e-6)
    assert ned[0] == pytest.approx([0, 0, 0], abs=1e-9)
    fa, spans = RM.daemon_arrays(log, GOAL)
    assert fa.t_goal == pytest.approx(11.0, abs=1e-6)            # the mission began at log 10 s
    m = RM.truth_metrics(t, ned, GOAL, fa.t_goal)
    # truth = estimate + (0.3, 0.4): |(s - 1)(10, 5) + (0.3, 0.4)| = 1 at 1 - s = (10 + sqrt(475)) / 250
    s_arr = 1 - (10 + math.sqrt(475)) / 250
    assert m["truth_arrival_s"] == pytest.approx(8 * s_arr, abs=0.03)
    assert m["truth_h_p50_m"] == pytest.approx(0.5, abs=0.01)    # 1e-7 deg is 1 cm: rounding
    assert m["truth_v_p50_m"] == pytest.approx(0.0, abs=0.01)
    # the daemon's own estimate (controller state p) is the estimate without the offset
    fd, _ = RM.daemon_arrays(log, GOAL, estimate="daemon")
    assert RM.bench_metrics(fd)["hold_error_p50_m"] == pytest.approx(0.0, abs=1e-9)
    assert len(RM.daemon_truth(FlightLog.open(_record_flight(tmp_path / "none")), kind)[0]) == 0


# ------------------------------------------------------------------ heading (issue 18 item 6)
def test_heading_of_a_level_magnetometer_and_its_shift():
    bh = 0.216
    for psi in (0.0, 30.0, -100.0, 179.0):
        x, y = bh * math.cos(math.radians(psi)), -bh * math.sin(math.radians(psi))
        assert RM.mag_heading_deg(x, y) == pytest.approx(psi, abs=1e-9)
    # a body-fixed offset of 0.2 gauss on y at yaw 0: the heading moves by -atan(0.2 / 0.216)
    rng = np.random.default_rng(3)
    before = np.column_stack([bh + rng.normal(0, 0.02, 500), rng.normal(0, 0.02, 500)])
    after = before + [0.0, 0.2]
    assert RM.heading_shift_deg(before, after) == pytest.approx(-math.degrees(math.atan2(0.2, bh)), abs=0.5)
    # across the +-180 wrap: 175 deg -> -175 deg is +10, not -350
    b = [[bh * math.cos(math.radians(175)), -bh * math.sin(math.radians(175))]]
    a = [[bh * math.cos(math.radians(-175)), -bh * math.sin(math.radians(-175))]]
    assert RM.heading_shift_deg(b, a) == pytest.approx(10.0, abs=1e-9)
    assert RM.heading_shift_deg(np.zeros((0, 2)), a) is None


def test_quat_yaw_and_wrap():
    for yaw in (0.0, 0.7, -2.5, 3.1):
        q = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        assert RM.quat_yaw(q)[0] == pytest.approx(yaw, abs=1e-12)
    assert RM.wrap_deg([190.0, -190.0, 45.0]) == pytest.approx([-170.0, 170.0, 45.0])
    assert RM.circular_mean_deg([179.0, -179.0]) == pytest.approx(180.0, abs=1e-9) or \
        RM.circular_mean_deg([179.0, -179.0]) == pytest.approx(-180.0, abs=1e-9)


def test_yaw_metrics_error_of_the_estimate_against_the_truth():
    t = np.arange(0.0, 30.0, 0.02)
    true = np.radians(np.full_like(t, 178.0))           # near the wrap on purpose
    est = np.radians(np.where(t < 20, 178.0 - 40.0, 178.0 + 10.0))   # 40 deg off, then 10 deg the other way
    m = RM.yaw_metrics(t, true, t, est, 5.0, 25.0)      # 15 s at 40 deg, 5 s at 10 deg
    assert m["true_yaw_deg"] == pytest.approx(178.0, abs=1e-6)
    assert m["yaw_error_p50_deg"] == pytest.approx(40.0, abs=1e-6)
    assert m["yaw_error_p95_deg"] == pytest.approx(40.0, abs=1e-6)
    m = RM.yaw_metrics(t, true, t, est, 18.0, 28.0)     # 2 s at 40, 8 s at 10 (wrapped: 188 -> -172)
    assert m["yaw_error_p50_deg"] == pytest.approx(10.0, abs=1e-6)
    assert RM.yaw_metrics([], [], t, est, 0.0, 10.0)["yaw_error_p50_deg"] is None


def test_bench_markdown_has_the_gps_column_the_truth_rows_and_the_parameters():
    nat = {"metrics": {"hold_error_p50_m": 0.3}, "truth": {"truth_arrival_s": 3.0, "truth_h_p50_m": 0.6},
           "landed_state": 1, "flight_s": 55}
    dae = {"metrics": {"hold_error_p50_m": 0.2}, "truth": {"truth_h_p50_m": 0.3}, "exit_code": 0,
           "summary": {"phase": "done"}, "final": {"armed": False, "landed_state": 1}}
    gps = {"metrics": {"hold_error_p50_m": 0.15}, "truth": {"truth_h_p50_m": 0.12}, "exit_code": 2,
           "summary": {"phase": "error", "reason": "geofence"}, "final": {"armed": True},
           "params": {"EKF2_GPS_CTRL": 0}, "console_tail": ["x", "FAILSAFE geofence"]}
    md = markdown({"px4": {"native": nat, "daemon": dae, "gps": gps}}, {}, "python -m bench real", instance=2)
    assert "fresh instance 2" in md
    assert "| metric | native | daemon | daemon / native | daemon gps, PX4 EKF2_GPS_CTRL=0 | gps / native |" in md
    assert "| hold error p50 [m] | 0.300 | 0.200 | 0.67x | 0.150 | 0.50x |" in md
    assert "| truth: horizontal error p50, 5–20 s after arrival [m] | 0.600 | 0.300 | 0.50x | 0.120 | 0.20x |" in md
    assert "| truth: within 1 m of (N, E) after [s] | 3.0 | - | - | - | - |" in md
    assert "daemon gps: parameters set over MAVLink before the flight and read back: EKF2_GPS_CTRL = 0" in md
    assert "daemon gps: exit 2, ended in phase `error` (geofence)" in md and "FAILSAFE geofence" in md


def test_config_toml_is_valid_and_carries_the_truth_and_the_instance():
    import tomllib

    from bench.bench_real import GPS_CONFIG, config_toml
    cfg = tomllib.loads(config_toml(3, GPS_CONFIG))
    assert cfg == {"streams": {"truth_hz": 50}, "link": {"system_id": 3, "target_system": 3},
                   "position": {"source": "gps"}}
    assert tomllib.loads(config_toml(1)) == {"streams": {"truth_hz": 50}}


def test_param_encoding_round_trips_int32_bytes():
    from types import SimpleNamespace

    from bench.bench_real import decode_param, encode_param
    for v in (0, 1, 7, -1, 197388):
        f = encode_param(v, "INT32")
        assert decode_param(SimpleNamespace(param_type=6, param_value=f)) == v
    assert encode_param(0.2, "REAL32") == pytest.approx(0.2)
    assert decode_param(SimpleNamespace(param_type=9, param_value=0.5)) == 0.5


def test_mag_disturbance_markdown():
    from bench import mag_disturbance as MD
    runs = [{"who": "native", "disturbance": "offset", "run": 1, "prepare": {"heading_shift_deg": -40.0},
             "truth": {"truth_h_p50_m": 0.9}, "yaw": {"true_yaw_deg": 2.0, "yaw_error_p50_deg": 35.0},
             "landed_state": 1},
            {"who": "gps", "disturbance": "offset", "run": 1, "exit_code": 0, "summary": {"phase": "done"},
             "prepare": {"heading_shift_deg": -40.2}, "truth": {"truth_h_p50_m": 0.2}}]
    md = MD.markdown(runs, "python -m bench.mag_disturbance", "offset")
    assert "SIM_MAG_OFFSET_Y = 0.2" in md
    assert "| heading shift on the ground [deg] | -40.0 | -40.2 |" in md
    assert "| truth: horizontal p50, 5–20 s after arrival [m] | 0.900 | 0.200 |" in md
    assert "| PX4 yaw estimate error p50 [deg] | 35.0 | - |" in md
    assert "daemon, source = \"gps\", offset #1: exit 0" in md
