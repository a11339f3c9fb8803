"""The px4-sih and arducopter presets hold the numbers recorded on the real stacks.

The recordings are ``sitl_stub/data/real_px4-sih.json`` and ``real_arducopter.json``
(``python -m bench.identify_real``, docs/real_stacks.md).  Each test flies the recorded
experiment on the pure plant (no network, no real stack, well under a second each) and compares
with the same metric functions (sitl_stub/ident.py) that analysed the recording.

Tolerance of a metric = FLOOR + 2 x spread, where

* spread is how much the stack itself varies: the larger of the run-to-run difference (the data
  file holds a second, repeat run of the whole identification, under a different machine load)
  and the standard error of the mean over the repetitions in the primary run;
* FLOOR is what a measurement or the model can not resolve, per metric:
  - delay, t50: 4 ms, one HIGHRES_IMU period at 250 Hz (PX4's time_usec moves in 4 ms steps;
    the send time is mapped onto the stack clock to about a millisecond);
  - rise_time: 25 % of the recorded value for px4-sih (its PID is the plant's); 30 ms for
    arducopter, which is matched no better: its response reaches ~93 % fast and dips before it
    settles, so its 90 % crossing jumps between the first rise and the later one (the two runs
    give 0.069 and 0.035 s for the same 0.5 rad/s roll step, 0.077 s at 1 rad/s); the plant's
    PX4-like PID is not ArduPilot's and rises smoothly in 0.055-0.06 s.  The curve itself is
    held by the rms test below;
  - overshoot: 0.05: the recorded peak is taken on a noisy gyro (PX4 SIH: 0.075 rad/s per sample
    on roll), which biases a 0.5 rad/s step's peak up by several per cent; the plant is noise-free;
  - thrust: 0.3 m/s^2 per level (PX4 SIH's accelerometer noise is 0.7-0.9 m/s^2 per sample, and
    the drag correction uses an integrated velocity), hover 0.01, lag 5 ms.
The assertion messages say by how much each number matches.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sitl_stub import ident
from sitl_stub.presets import PRESETS, data_path, sensor_preset

STACKS = ("px4-sih", "arducopter")
RATE_METRICS = ("delay", "t50", "rise_time", "overshoot")
FLOOR = {"delay": 0.004, "t50": 0.004, "overshoot": 0.05}
RISE_FLOOR = {"px4-sih": lambda rec: 0.25 * rec, "arducopter": lambda rec: 0.030}
CURVE_RMS = 0.06      # rms of (preset - recorded) normalised response over the step window


def _data(name: str) -> dict:
    return json.loads(data_path(name).read_text())


def _rate_cases():
    for name in STACKS:
        d = _data(name)
        for axis, ax_name in enumerate(ident.AXES):
            for amp, rec in d["rate_step"][ax_name].items():
                if isinstance(rec, dict) and "of_mean_response" in rec:
                    yield pytest.param(name, axis, amp, id=f"{name}-{ax_name}-{amp}")


def _spread(name: str, axis: int, amp: str, metric: str) -> float:
    d = _data(name)
    rec = d["rate_step"][ident.AXES[axis]][amp]
    val = rec["of_mean_response"][metric]
    sem = (rec[metric]["std"] or 0.0) / math.sqrt(max(1, rec[metric]["n"]))
    run = 0.0
    for rep in d.get("repeats", []):
        other = rep["rate_step"].get(ident.AXES[axis], {}).get(amp, {}).get(metric)
        if other is not None:
            run = max(run, abs(other - val))
    return max(sem, run)


@pytest.mark.parametrize("name,axis,amp", list(_rate_cases()))
def test_rate_step_matches_the_recording(name, axis, amp):
    d = _data(name)
    rec = d["rate_step"][ident.AXES[axis]][amp]
    window = d["rate_step"][ident.AXES[axis]]["window_s"]
    got = ident.plant_step_metrics(PRESETS[name], axis, float(amp), window,
                                   filtered=sensor_preset(name).gyro_reports_filtered).as_dict()
    want = rec["of_mean_response"]
    bad = []
    for m in RATE_METRICS:
        floor = RISE_FLOOR[name](want[m]) if m == "rise_time" else FLOOR[m]
        tol = floor + 2.0 * _spread(name, axis, amp, m)
        diff = got[m] - want[m]
        if not abs(diff) <= tol:
            bad.append(f"{m}: preset {got[m]:.4f} vs recorded {want[m]:.4f} (diff {diff:+.4f}, tolerance {tol:.4f})")
    assert not bad, f"{name} {ident.AXES[axis]} {amp} rad/s: " + "; ".join(bad)


@pytest.mark.parametrize("name,axis,amp", list(_rate_cases()))
def test_rate_step_curve_matches_the_recording(name, axis, amp):
    """The whole normalised response, not only its metrics: rms difference over the step window
    below 0.06 (6 % of the step).  The recorded mean of 8 PX4 steps carries gyro noise of ~5 %
    per sample at 0.5 rad/s (0.075 rad/s / 0.5 / sqrt 8); it is compared after the same 12 ms
    moving average the metrics use, which leaves ~3 %."""
    d = _data(name)
    block = d["rate_step"][ident.AXES[axis]]
    window = block["window_s"]
    mr = block[amp]["mean_response"]
    t, y = np.asarray(mr["t_s"]), np.asarray(mr["y"])
    tp, yp = ident.plant_rate_step(PRESETS[name], axis, float(amp), window, sample_hz=250.0,
                                   filtered=sensor_preset(name).gyro_reports_filtered)
    m = (t >= 0) & (t <= window)
    ys = ident.smooth(t[m], y[m], ident.SMOOTH_S)
    rms = float(np.sqrt(np.mean((np.interp(t[m], tp, yp / float(amp)) - ys) ** 2)))
    assert rms < CURVE_RMS, f"{name} {ident.AXES[axis]} {amp}: rms {rms:.3f} of the normalised response"


@pytest.mark.parametrize("name", STACKS)
def test_thrust_curve_matches_the_recording(name):
    d = _data(name)
    tc = d["thrust_curve"]
    got = ident.plant_thrust_experiment(PRESETS[name], tc["levels"], acc_lpf_hz=sensor_preset(name).acc_lpf_hz)
    reps = [r["thrust_curve"] for r in d.get("repeats", [])]
    bad = []
    for i, c in enumerate(tc["levels"]):
        want = tc["accel_mps2"][i]
        spread = max([tc["accel_spread_mps2"][i] / 2.0] + [abs(r["accel_mps2"][i] - want) for r in reps])
        tol = 0.3 + 2.0 * spread
        if not abs(got["accel_mps2"][i] - want) <= tol:
            bad.append(f"u={c}: {got['accel_mps2'][i]:.2f} vs {want:.2f} m/s^2 (tolerance {tol:.2f})")
    hover, want_h = got["fit"]["hover"], tc["fit"]["hover"]
    tol_h = 0.01 + 2.0 * max([0.0] + [abs(r["fit"]["hover"] - want_h) for r in reps])
    if not abs(hover - want_h) <= tol_h:
        bad.append(f"hover {hover:.4f} vs {want_h:.4f} (tolerance {tol_h:.4f})")
    for k in ("tau", "delay"):
        w = tc["lag"][k]
        tol = 0.005 + 2.0 * max([0.0] + [abs(r["lag"][k] - w) for r in reps])
        if not abs(got["lag"][k] - w) <= tol:
            bad.append(f"lag {k} {got['lag'][k]:.4f} vs {w:.4f} s (tolerance {tol:.4f})")
    assert not bad, f"{name}: " + "; ".join(bad)


@pytest.mark.parametrize("name", STACKS)
def test_preset_hovers_at_its_hover_thrust(name):
    """The preset's hover_thrust is the root of its thrust curve (the plant hovers there)."""
    from sitl_stub.plant import Plant, PlantState

    P = PRESETS[name]
    plant = Plant(P, state=PlantState(p=(0.0, 0.0, -50.0)))
    plant.set_command((0.0, 0.0, 0.0), P.hover_thrust)
    plant.step_n(2000)
    assert abs(plant.v[2]) < 0.01 and abs(plant.p[2] + 50.0) < 0.01


def _hover_sensors(name: str, seconds: float, rate: int = 250):
    """A hovering plant sampled by the preset's sensors: the IMU samples (None = not sent) and the
    estimate errors, on simulation time."""
    from sitl_stub.plant import Plant, PlantState
    from sitl_stub.sensors import SensorSuite

    P = PRESETS[name]
    plant = Plant(P, state=PlantState(p=(0.0, 0.0, -20.0)))
    plant.set_command((0.0, 0.0, 0.0), P.hover_thrust)
    suite = SensorSuite(sensor_preset(name), seed=3)
    imu, est = [], []
    for _ in range(int(seconds * rate)):
        plant.step_n(1000 // rate)
        imu.append(suite.imu(plant))
        suite.gps(plant)
        p, v = suite.estimate(plant)
        est.append((*np.subtract(p, plant.p), *np.subtract(v, plant.v)))
    return imu, np.asarray(est)


@pytest.mark.parametrize("name", STACKS)
def test_sensor_timing_matches_the_recording(name):
    """Magnetometer freshness and value changes, HIGHRES_IMU samples not sent, estimate rate."""
    d = _data(name)
    imu, est = _hover_sensors(name, 60.0)
    sent = [s for s in imu if s is not None]
    lost = 1.0 - len(sent) / len(imu)
    want_lost = d["highres_imu"]["stack_time"]["losses"]["loss_fraction"]
    assert abs(lost - want_lost) < 0.02, f"{name}: {lost:.3f} of HIGHRES_IMU not sent vs recorded {want_lost:.3f}"
    fresh = np.mean([bool(s.fields_updated & (0b111 << 6)) for s in sent])
    want_fresh = d["highres_imu"]["mag"]["fresh_fraction"]
    assert abs(fresh - want_fresh) < 0.01, f"{name}: mag fresh in {fresh:.3f} vs recorded {want_fresh:.3f}"
    changed = np.mean([a.mag != b.mag for a, b in zip(sent, sent[1:])]) * len(sent) / 60.0
    want_changed = d["highres_imu"]["mag"]["changed_rate_hz"]
    assert abs(changed - want_changed) < 0.15 * want_changed, f"{name}: mag changes at {changed:.1f} Hz vs {want_changed}"
    if name == "px4-sih":   # the noise the law sees in b2 (ArduCopter's is ~1e-3 m/s^2: not worth a test)
        acc = np.asarray([s.acc for s in sent])
        x = acc - np.mean(acc, axis=0)
        for i in range(3):
            want_s = d["highres_imu"]["noise"]["acc_mps2"][i]
            want_r = d["highres_imu"]["noise"]["acc_lag1_corr"][i]
            r1 = np.corrcoef(x[:-1, i], x[1:, i])[0, 1]
            assert abs(x[:, i].std() - want_s) < 0.15 * want_s, f"acc std axis {i}: {x[:, i].std():.3f} vs {want_s}"
            assert abs(r1 - want_r) < 0.1, f"acc lag-1 correlation axis {i}: {r1:.2f} vs {want_r}"
    changes = np.sum(np.any(np.diff(est[:, 3:], axis=0) != 0, axis=1)) / 60.0
    want_rate = d["local_position_ned"]["changed_rate_hz"]
    assert changes >= 0.95 * want_rate, f"{name}: the estimate changes at {changes:.1f} Hz, recorded {want_rate}"


@pytest.mark.parametrize("name", STACKS)
def test_estimate_error_size_matches_the_recording(name):
    """The estimate's error (vs the plant's truth) has the recorded size per axis: within a factor
    of 2 (one seeded 3-minute hold against one 3-minute recording of a process with 4 s
    correlation time: the std of a std over ~45 correlation times is ~15 %, and the two recorded
    runs differ by up to 20 %)."""
    d = _data(name)
    _, est = _hover_sensors(name, 180.0, rate=50)
    for k, (label, cols) in enumerate((("position_error_m", slice(0, 3)), ("velocity_error_mps", slice(3, 6)))):
        got = est[:, cols].std(axis=0)
        want = [d["estimate"][label][ax]["std"] for ax in ("north", "east", "down")]
        for g, w, ax in zip(got, want, ("north", "east", "down")):
            assert w / 2.0 <= g <= w * 2.0, f"{name} {label} {ax}: std {g:.4f} vs recorded {w:.4f}"


def test_vehicle_presets_select_their_personality_and_report_the_stack_hover():
    from sitl_stub.sim import SimConfig, Simulation

    ac = Simulation(SimConfig(autopilot=None, vehicle="arducopter"))
    assert ac.cfg.autopilot == "ardupilot"
    assert ac.params.get("MOT_THST_HOVER") == pytest.approx(0.39)   # what the real stack says...
    assert ac.plant.params.hover_thrust == pytest.approx(0.3595)     # ...and where it hovers
    px = Simulation(SimConfig(autopilot=None, vehicle="px4-sih"))
    assert px.cfg.autopilot == "px4"
    assert px.params.get("MPC_THR_HOVER") == pytest.approx(0.5)
    assert px.vehicle.hover_thrust == pytest.approx(0.4906)
    explicit = Simulation(SimConfig(autopilot="px4", vehicle="arducopter"))
    assert explicit.cfg.autopilot == "px4"


def test_cli_accepts_the_new_presets_and_rejects_unknown_ones(capsys):
    from sitl_stub.__main__ import build_parser, main

    args = build_parser().parse_args(["--vehicle", "px4-sih"])
    assert args.vehicle == "px4-sih" and args.autopilot is None
    assert main(["--vehicle", "nope"]) == 2
    assert "px4-sih" in capsys.readouterr().err
