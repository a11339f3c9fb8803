"""Review: pure metrics against closed-form values, the report of a synthetic log, CLI, replay."""
from __future__ import annotations

import json
import math
import os
import types

import numpy as np
import pytest
from pymavlink.dialects.v20 import common

from vtol_offboard.review import FlightLog, LogError, build_report, format_table
from vtol_offboard.review import metrics as M

T0 = 1_700_000_000_000_000_000


# ---- pure metrics --------------------------------------------------------------------------------

def test_first_order_step_settling_rms_and_overshoot():
    tau, size, hz = 0.8, 10.0, 250
    t = np.arange(0, 12.0, 1 / hz)
    ref = np.where(t[:, None] >= 1.0, [size, 0, 0], [0, 0, 0]).astype(float)
    s = np.clip(t - 1.0, 0, None)
    p = np.zeros((len(t), 3))
    p[:, 0] = np.where(t >= 1.0, size * (1 - np.exp(-s / tau)), 0.0)
    steps = M.reference_steps(t, ref)
    assert len(steps) == 1
    st = steps[0]
    assert st.target == (size, 0.0, 0.0) and st.t_start == pytest.approx(1.0 - 1 / hz)
    m = M.step_metrics(t, p, ref, st)
    assert m.band_m == pytest.approx(0.2)  # 2 % of 10 m
    # |p - target| = 10 exp(-s / tau) <= 0.2  <=>  s >= tau ln 50
    assert m.settling_time_s == pytest.approx(tau * math.log(50) + 1 / hz, abs=1.5 / hz)
    assert m.overshoot_m == 0.0 and m.max_error_m == pytest.approx(size)
    length = 11.0
    expected_rms = math.sqrt(size ** 2 * tau * (1 - math.exp(-2 * length / tau)) / (2 * length))
    assert m.rms_error_m == pytest.approx(expected_rms, rel=0.01)


def test_underdamped_step_overshoot_matches_the_closed_form():
    zeta, wn = 0.3, 3.0
    t = np.arange(0, 15, 0.002)
    wd = wn * math.sqrt(1 - zeta ** 2)
    x = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t))
    ref = np.tile([0.0, 0.0, -5.0], (len(t), 1))
    ref[0] = 0.0
    p = np.zeros((len(t), 3))
    p[:, 2] = -5.0 * x
    st = M.reference_steps(t, ref)[0]
    m = M.step_metrics(t, p, ref, st)
    assert m.overshoot_pct == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2)), rel=1e-3)


def test_shaped_ramps_are_steps_and_small_moves_are_not():
    t = np.arange(0, 30, 0.02)
    r = np.zeros((len(t), 3))
    r[:, 2] = -np.clip(t - 1, 0, 2.5) * 2        # ramp 0 -> -5 from t=1 to 3.5
    r[:, 0] = np.clip(t - 10, 0, 5) * 2           # ramp 0 -> 10 from t=10 to 15
    r[:, 1] = np.where(t > 20, 0.1, 0.0)          # a 0.1 m nudge: not a step
    steps = M.reference_steps(t, r)
    assert [s.target for s in steps] == [(0.0, 0.0, -5.0), (10.0, 0.0, -5.0)]
    assert steps[0].t_end == pytest.approx(10.0, abs=0.03)


def test_never_settling_gives_none():
    t = np.linspace(0, 1, 100)
    assert M.settling_time(t, np.ones(100), 0.5, 0.0) is None
    assert M.settling_time(t, np.zeros(100), 0.5, 0.0) == 0.0


def test_tilt_saturation_percentiles_streams_and_sequence_loss():
    half = math.radians(30) / 2
    assert math.degrees(M.tilt_rad([math.cos(half), math.sin(half), 0, 0])[0]) == pytest.approx(30)
    assert math.degrees(M.tilt_rad([math.cos(half), 0, 0, math.sin(half)])[0]) == pytest.approx(0, abs=1e-6)
    assert math.degrees(M.euler_tilt_rad([0.3], [0.4])[0]) == pytest.approx(
        math.degrees(math.acos(math.cos(0.3) * math.cos(0.4))))
    t = np.arange(0, 10, 0.004)
    flags = (t >= 2) & (t < 2.5)
    assert M.flag_time(t, flags) == pytest.approx(0.5, abs=0.005)
    lat = np.r_[np.full(990, 100e-6), np.full(10, 500e-6)]
    pc = M.percentiles(lat)
    assert pc["p50"] == pytest.approx(100e-6) and pc["max"] == pytest.approx(500e-6)
    ts = np.r_[np.arange(0, 5, 0.004), np.arange(5.5, 10, 0.004)]
    s = M.stream_stats(ts)
    assert s.dropouts == 1 and s.max_gap_s == pytest.approx(0.504, abs=1e-6)
    assert s.rate_hz == pytest.approx((len(ts) - 1) / (ts[-1] - ts[0]))
    assert s.time_in_dropouts_s == pytest.approx(0.5, abs=1e-6)
    assert M.sequence_loss([250, 251, 253, 254, 255, 0, 3]) == 1 + 2
    assert M.mode_intervals([0, 1, 2, 3], ["A", "A", "B", "B"]) == [(0.0, 2.0, "A"), (2.0, 3.0, "B")]
    assert M.eta_e([[1, 0, 0, 0]], [[math.cos(0.1), math.sin(0.1), 0, 0]])[0] == pytest.approx(math.cos(0.1))


# ---- a synthetic log with known values, through the recorder and the review ---------------------

@pytest.fixture(scope="module")
def known_log(tmp_path_factory):
    """10 s: PX4 POSCTL then OFFBOARD at 2 s; a 10 m north step at 3 s answered by a first-order
    response (tau 0.5 s); thrust saturated for 0.4 s; latency 100 us with 1 % at 400 us; an IMU
    gap of 0.5 s at 6 s; a 30 deg roll at 7-8 s; a failsafe STATUSTEXT at 9 s."""
    from vtol_offboard.recording import FlightRecorder

    d = tmp_path_factory.mktemp("known")
    mav, parser = common.MAVLink(None, 1, 1), common.MAVLink(None)

    def rx(msg, t):
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        rec.mavlink_in(parser.decode(bytearray(buf)), T0 + int(round(t * 1e9)))

    rec = FlightRecorder(d, metadata={"gains": {"kp": 2.0, "kv": 3.0, "k1": 20.0, "gamma1": 5.0, "gamma2": 2.0}},
                         name="known")
    hz, tau = 250, 0.5
    rec.phase("takeoff", T0)
    for k in range(10 * hz + 1):
        t = k / hz
        if k % hz == 0:
            mode = (6 << 16) if t >= 2 else (3 << 16)
            rx(mav.heartbeat_encode(2, 12, 128 | 1, mode, 4), t)
        if not (6.0 < t < 6.5):
            rx(mav.highres_imu_encode(k * 4000, 0, 0, -9.8, 0.1, -0.2, 0.05, 0.2, 0, 0.45, 1013, 0, 0, 20, 511), t)
        if k % 5 == 0:
            roll = math.radians(30) if 7 <= t < 8 else 0.0
            rx(mav.attitude_quaternion_encode(k * 4, math.cos(roll / 2), math.sin(roll / 2), 0, 0, 0, 0, 0,
                                              [0, 0, 0, 0]), t)
        ref = (10.0, 0.0, -5.0) if t >= 3 else (0.0, 0.0, -5.0)
        x = 10 * (1 - math.exp(-(t - 3) / tau)) if t >= 3 else 0.0
        p = (x, 0.0, -5.0)
        rec.controller_state({"p": p, "p_ref": ref, "e_p": tuple(a - b for a, b in zip(p, ref)),
                              "thrust": 1.0 if 4 <= t < 4.4 else 0.5, "sat_thrust": 4 <= t < 4.4,
                              "omega": (0.5 if t < 1 else 0.0, -1.0 if 5 <= t < 5.1 else 0.0, 0.0),
                              "latency": 400e-6 if k % 100 == 0 else 100e-6, "dt": 0.004,
                              "q_d": (1.0, 0.0, 0.0, 0.0), "u_t": 9.8, "imu_time_usec": k * 4000},
                             T0 + int(round(t * 1e9)))
        if k == 3 * hz:
            rec.phase("mission", T0 + int(round(t * 1e9)))
    rx(mav.statustext_encode(2, b"Failsafe: no position, landing"), 9.0)
    rec.close()
    return rec.path


def test_report_of_the_known_log(known_log):
    rep = build_report(FlightLog.open(known_log))
    assert rep["duration_s"] == pytest.approx(10.0, abs=1e-6)
    assert [m["mode"] for m in rep["modes"]] == ["POSCTL (armed)", "OFFBOARD (armed)"]
    assert rep["modes"][1]["t_start_s"] == pytest.approx(2.0)
    assert [(p["phase"], round(p["t_start_s"], 3)) for p in rep["phases"]] == [("takeoff", 0.0), ("mission", 3.0)]
    assert [f["text"] for f in rep["failsafes"]] == ["Failsafe: no position, landing"]
    (step,) = rep["steps"]
    assert step["target"] == [10.0, 0.0, -5.0] and step["size_m"] == pytest.approx(10.0)
    assert step["settling_time_s"] == pytest.approx(0.5 * math.log(50) + 0.004, abs=0.006)
    assert step["overshoot_m"] == 0.0 and step["max_error_m"] == pytest.approx(10.0)
    length = 7.004
    assert step["rms_error_m"] == pytest.approx(math.sqrt(100 * 0.5 * (1 - math.exp(-2 * length / 0.5)) / (2 * length)), rel=0.01)
    c = rep["control"]
    assert c["max_tilt_deg"] == pytest.approx(30.0, abs=1e-3)
    assert c["thrust_saturation_s"] == pytest.approx(0.4, abs=0.005)
    assert c["latency_us"]["p50"] == pytest.approx(100.0) and c["latency_us"]["max"] == pytest.approx(400.0)
    assert c["max_abs_body_rate_cmd_dps"] == pytest.approx([math.degrees(0.5), math.degrees(1.0), 0.0])
    assert c["max_abs_body_rate_meas_dps"] == pytest.approx([math.degrees(0.1), math.degrees(0.2), math.degrees(0.05)], rel=1e-6)
    imu = rep["streams"]["/mavlink/in/HIGHRES_IMU"]
    assert imu["dropouts"] == 1 and imu["max_gap_s"] == pytest.approx(0.5, abs=1e-6)  # samples at 6.0 and 6.5
    assert imu["rate_hz"] == pytest.approx((imu["count"] - 1) / 10.0)
    assert rep["link_loss"]["1/1"]["lost"] == 0
    assert rep["vehicle"]["autopilot_name"] == "MAV_AUTOPILOT_PX4"
    table = format_table(rep)
    for text in ("OFFBOARD", "Reference steps", "Failsafe: no position", "HIGHRES_IMU", "p99"):
        assert text in table


def _args(**kw):
    base = dict(logs=[], plot=None, json=False, csv=None, csv_dir=None, topics=False, recover=False,
                output=None, band=0.1)
    base.update(kw)
    return types.SimpleNamespace(**base)


def test_cli_review_table_json_csv_plots_compare_and_errors(known_log, tmp_path, capsys):
    from vtol_offboard.cli import main

    assert main(["review", known_log]) == 0
    assert "Reference steps" in capsys.readouterr().out
    assert main(["review", known_log, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["steps"][0]["settling_time_s"] > 0
    out = tmp_path / "csv"
    assert main(["review", known_log, "--json", "--csv", "/controller/state", "/mavlink/in/HEARTBEAT",
                 "--csv-dir", str(out)]) == 0
    capsys.readouterr()
    header = (out / "controller__state.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["t_s", "log_time_ns", "publish_time_ns"] and "p[0]" in header
    plots = tmp_path / "plots"
    assert main(["review", known_log, "--plot", str(plots)]) == 0
    capsys.readouterr()
    assert {"position.png", "path.png", "thrust_rates.png", "latency.png", "streams.png"} <= set(os.listdir(plots))
    assert main(["review", known_log, known_log]) == 0
    assert "Comparison" in capsys.readouterr().out
    assert main(["review", str(tmp_path / "missing.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "x.mcap").write_text("hello")
    assert main(["review", str(tmp_path / "x.mcap")]) == 2
    assert "not an MCAP" in capsys.readouterr().err
    assert main(["review", known_log, "--csv", "/nope"]) == 2
    assert "/nope" in capsys.readouterr().err


def test_recover_cli_on_a_truncated_copy(known_log, tmp_path, capsys):
    from vtol_offboard.cli import main

    data = open(known_log, "rb").read()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(LogError, match="--recover"):
        FlightLog.open(str(cut))
    assert main(["review", "--recover", str(cut)]) == 0
    assert "recovered" in capsys.readouterr().out
    rep = build_report(FlightLog.open(str(tmp_path / "cut.recovered.mcap")))
    assert rep["recovered"] and rep["duration_s"] > 1


# ---- replay ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def synthetic_log(tmp_path_factory):
    from vtol_offboard.review.synthetic import record_synthetic_flight

    wps = [(0.0, (0.0, 0.0, 0.0)), (0.5, (0.0, 0.0, -2.0)), (3.0, (3.0, 1.0, -3.0)), (7.0, (3.0, 1.0, -3.0))]
    return record_synthetic_flight(str(tmp_path_factory.mktemp("syn")), duration=8.0, waypoints=wps)


def test_replay_with_the_recorded_gains_reproduces_the_commands(synthetic_log):
    from vtol_offboard.gains import Gains
    from vtol_offboard.review.replay import recorded_gains, replay

    log = FlightLog.open(synthetic_log)
    assert recorded_gains(log) == Gains()
    same = replay(log)
    assert same.matched == same.steps > 1900
    # equal up to the 9 significant digits /controller/state keeps (p_ref, dt, u_t, omega)
    assert np.max(np.abs(same.u_t_replayed - same.u_t_recorded)) < 1e-6
    assert np.max(np.abs(same.omega_replayed - same.omega_recorded)) < 1e-6
    other = replay(log, Gains(kp=2.0, kv=3.0, k1=10.0, gamma1=2.0, gamma2=0.5))
    assert np.max(np.abs(other.omega_replayed - other.omega_recorded)) > 1e-3


def test_replay_cli(synthetic_log, tmp_path, capsys):
    from vtol_offboard.cli import main

    assert main(["replay", synthetic_log, "--k1", "10", "--json", "--plot", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["gains"]["k1"] == 10.0 and out["matched_steps"] > 1900
    assert os.path.exists(tmp_path / "replay.png")
    assert main(["replay", synthetic_log, "--kp", "9"]) == 2  # kp + kv >= g: refused with the rule
    assert "(27)" in capsys.readouterr().err


def test_synthetic_flight_review_has_eta_e_and_converges(synthetic_log):
    rep = build_report(FlightLog.open(synthetic_log))
    assert rep["control"]["min_abs_eta_e"] > 0.9
    assert rep["control"]["final_error_m"] < 1.0  # the bounded law is slow: still converging at 8 s
    assert rep["recorder"]["dropped"] == "0"
