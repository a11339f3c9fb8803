"""Sensors: accelerometer/gyro/magnetometer against the truth, fields_updated honesty, noise
levels from the densities, GPS rate and delay, the estimate, each fault, determinism."""
from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

from sitl_stub.plant import IRIS, Plant, PlantState
from sitl_stub.sensors import (ACC_BITS, BARO_BITS, GYRO_BITS, MAG_BITS, DEFAULT_R1_NED_GAUSS,
                               GpsFix, ImuSample, SensorParams, SensorSuite)
from vtol_offboard.gains import GRAVITY
from vtol_offboard.geometry import quat_from_euler, rotation_mavlink

R1 = (0.2, 0.0, 0.45)
IMU_STEPS = 4          # plant steps per IMU sample: 250 Hz at dt = 1 ms


def hover_plant(**kw):
    plant = Plant(IRIS, state=PlantState(p=(0.0, 0.0, -10.0), **kw))
    plant.set_command((0, 0, 0), IRIS.hover_thrust)
    return plant


def run(plant, suite, seconds, every=IMU_STEPS):
    """Step the plant and poll all sensors at 1/(every*dt); yield (t, imu, fix, estimate)."""
    for _ in range(int(round(seconds / (plant.dt * every)))):
        plant.step_n(every)
        yield plant.t, suite.imu(plant), suite.gps(plant), suite.estimate(plant)


# ---- IMU ---------------------------------------------------------------------------------
def test_noiseless_accelerometer_reads_minus_g_level_at_rest():
    plant = Plant(IRIS)          # on the ground, level
    s = SensorSuite(SensorParams.noiseless(), r1_ned_gauss=R1)
    imu = s.imu(plant)
    assert isinstance(imu, ImuSample)
    assert imu.acc == pytest.approx((0.0, 0.0, -GRAVITY))
    assert imu.gyro == (0.0, 0.0, 0.0)
    assert imu.mag == pytest.approx(R1)
    assert imu.time_usec == 0


def test_magnetometer_is_R_mav_transpose_r1_in_any_attitude():
    q = tuple(quat_from_euler(2.5, -0.7, 1.9))
    plant = Plant(IRIS, state=PlantState(p=(0, 0, -10), quat=q))
    s = SensorSuite(SensorParams.noiseless(), r1_ned_gauss=R1)
    imu = s.imu(plant)
    expected = rotation_mavlink(q).T @ np.array(R1)
    assert np.allclose(imu.mag, expected, atol=1e-12)
    # and the accelerometer is the plant's specific force
    assert imu.acc == pytest.approx(plant.specific_force)


def test_noise_levels_follow_the_densities():
    plant = hover_plant()
    P = SensorParams()
    s = SensorSuite(P, r1_ned_gauss=R1, seed=5)
    acc_x, gyro_x = [], []
    for _, imu, _, _ in run(plant, s, 8.0):
        acc_x.append(imu.acc[0])
        gyro_x.append(imu.gyro[0])
    dt = IMU_STEPS * plant.dt
    # the short-term scatter (first differences / sqrt 2) removes the slowly walking bias
    d_acc = statistics.pstdev(np.diff(acc_x)) / math.sqrt(2)
    d_gyro = statistics.pstdev(np.diff(gyro_x)) / math.sqrt(2)
    assert d_acc == pytest.approx(P.acc_noise_density / math.sqrt(dt), rel=0.1)
    assert d_gyro == pytest.approx(P.gyro_noise_density / math.sqrt(dt), rel=0.1)


def test_fields_updated_mag_and_baro_at_their_own_rates():
    plant = hover_plant()
    s = SensorSuite(r1_ned_gauss=R1, seed=1)
    samples = [imu for _, imu, _, _ in run(plant, s, 1.0)]
    assert len(samples) == 250
    assert all(x.fields_updated & (ACC_BITS | GYRO_BITS) == ACC_BITS | GYRO_BITS for x in samples)
    mag_fresh = [x for x in samples if x.fields_updated & MAG_BITS]
    baro_fresh = [x for x in samples if x.fields_updated & BARO_BITS]
    assert len(mag_fresh) == pytest.approx(100, abs=1) and len(baro_fresh) == pytest.approx(50, abs=1)
    assert all(x.fields_updated & MAG_BITS in (0, MAG_BITS) for x in samples)
    assert not any(x.fields_updated & (1 << 10) for x in samples)     # no diff pressure
    # a stale sample repeats the previous magnetometer value
    for a, b in zip(samples, samples[1:]):
        if not b.fields_updated & MAG_BITS:
            assert b.mag == a.mag
    assert samples[-1].pressure_alt == pytest.approx(SensorParams().home_alt_m + 10.0, abs=0.5)


# ---- GPS ------------------------------------------------------------------------------------
@pytest.mark.parametrize("rate, delay", [(10.0, 0.15), (5.0, 0.2), (10.0, 0.1)])
def test_gps_rate_and_delay(rate, delay):
    plant = hover_plant(v=(2.0, 0.0, 0.0))
    s = SensorSuite(SensorParams.noiseless(gps_rate_hz=rate, gps_delay_s=delay), r1_ned_gauss=R1)
    fixes = []
    for t, _, fix, _ in run(plant, s, 5.0, every=1):
        if fix is not None:
            fixes.append((t, fix))
    assert len(fixes) == pytest.approx(5.0 * rate, abs=2)
    for t, fix in fixes:
        assert isinstance(fix, GpsFix)
        assert t - fix.time_usec * 1e-6 == pytest.approx(delay, abs=1.5e-3)
        assert fix.released_usec * 1e-6 == pytest.approx(t, abs=1.5e-3)
    # the fix reports where the vehicle *was* at its measurement time (noiseless)
    (t1, f1), (t2, f2) = fixes[-2], fixes[-1]
    assert (f2.p[0] - f1.p[0]) / ((f2.time_usec - f1.time_usec) * 1e-6) == pytest.approx(f2.v[0], rel=0.05)
    assert f2.p[0] < plant.p[0] - 0.9 * delay * f2.v[0]


def test_gps_geodetic_conversion_about_home():
    fix = GpsFix(time_usec=0, released_usec=0, p=(111.2, 0.0, -10.0), v=(0, 0, 0))
    lat, lon, alt = fix.geodetic(47.0, 8.0, 500.0)
    assert lat == pytest.approx(47.001, abs=2e-5) and lon == pytest.approx(8.0) and alt == pytest.approx(510.0, abs=0.01)


def test_estimate_is_smooth_current_and_close():
    plant = hover_plant()
    s = SensorSuite(r1_ned_gauss=R1, seed=2)
    errs, steps = [], []
    prev = None
    for _, _, _, (p, v) in run(plant, s, 20.0):
        e = np.subtract(p, plant.p)
        errs.append(np.linalg.norm(e))
        if prev is not None:
            steps.append(np.linalg.norm(np.subtract(p, prev)))
        prev = p
    assert s.position_valid
    assert max(errs) < 0.4                       # smoothed GPS error, not the raw 0.2-0.35 m noise
    assert max(steps) < 0.05                     # smooth at 250 Hz: no jumps when fixes arrive


# ---- faults ---------------------------------------------------------------------------------
def test_accelerometer_bias_step():
    plant = hover_plant()
    s = SensorSuite(SensorParams.noiseless(), r1_ned_gauss=R1)
    before = s.imu(plant).acc
    s.accel_bias_fault = (0.5, 0.0, -0.2)
    plant.step_n(4)
    after = s.imu(plant).acc
    assert np.allclose(np.subtract(after, before), (0.5, 0.0, -0.2), atol=1e-12)


def test_magnetometer_disturbance_adds_field():
    plant = hover_plant()
    s = SensorSuite(SensorParams.noiseless(), r1_ned_gauss=R1)
    s.mag_disturbance = (0.1, -0.05, 0.0)
    plant.step_n(10)
    assert np.allclose(s.imu(plant).mag, np.add(R1, (0.1, -0.05, 0.0)), atol=1e-12)


def test_imu_dropout_returns_none_then_recovers():
    plant = hover_plant()
    s = SensorSuite(r1_ned_gauss=R1)
    assert s.imu(plant) is not None
    s.imu_dropout = True
    plant.step_n(4)
    assert s.imu(plant) is None
    s.imu_dropout = False
    plant.step_n(4)
    assert s.imu(plant) is not None


def test_gps_loss_no_fixes_estimate_drifts_and_goes_invalid_then_recovers():
    plant = hover_plant()
    P = SensorParams.noiseless()
    s = SensorSuite(P, r1_ned_gauss=R1, seed=3)
    list(run(plant, s, 1.0))
    s.gps_lost = True
    fixes, errs, valid = [], [], []
    for t, _, fix, (p, _) in run(plant, s, 7.0):
        fixes.append(fix)
        errs.append(np.linalg.norm(np.subtract(p, plant.p)))
        valid.append((t, s.position_valid))
    assert all(f is None for f in fixes)
    # dead reckoning: error 1/2 a t^2 = 0.05 * 49 m after 7 s
    assert errs[-1] == pytest.approx(0.5 * P.dead_reckoning_accel * 7.0 ** 2, rel=0.05)
    assert all(v for t, v in valid if t < 1.0 + P.no_aid_timeout - 0.2)
    assert not valid[-1][1]
    s.gps_lost = False
    out = list(run(plant, s, 8.0))
    assert sum(1 for o in out if o[2] is not None) > 70
    assert s.position_valid
    assert np.linalg.norm(np.subtract(out[-1][3][0], plant.p)) < 0.05


def test_gps_glitch_jumps_fixes_and_the_estimate_follows_smoothly():
    plant = hover_plant()
    P = SensorParams.noiseless()
    s = SensorSuite(P, r1_ned_gauss=R1)
    list(run(plant, s, 1.0))
    s.glitch_gps(north=10.0)
    fixes, est_n = [], []
    for _, _, fix, (p, _) in run(plant, s, 5.0):
        if fix is not None:
            fixes.append(fix)
        est_n.append(p[0] - plant.p[0])
    assert fixes[-1].p[0] - plant.p[0] == pytest.approx(10.0, abs=1e-9)
    assert max(np.diff(est_n)) < 1.0                 # no jump in the estimate
    assert est_n[-1] == pytest.approx(10.0 * (1 - math.exp(-(5.0 - P.gps_delay_s) / P.estimate_time_constant)), abs=0.3)


# ---- determinism ----------------------------------------------------------------------------
def _record(seed, poll_gps_every=1):
    plant = hover_plant(quat=tuple(quat_from_euler(0.1, 0.2, 0.3)))
    s = SensorSuite(r1_ned_gauss=DEFAULT_R1_NED_GAUSS, seed=seed)
    out = []
    for k in range(500):
        plant.step_n(IMU_STEPS)
        imu = s.imu(plant)
        if k % poll_gps_every == 0:
            s.gps(plant)
        out.append((imu.acc, imu.gyro, imu.mag))
    return out


def test_same_seed_same_samples_independent_of_gps_polling():
    assert _record(1) == _record(1)
    assert _record(1) != _record(2)
    assert _record(1, poll_gps_every=1) == _record(1, poll_gps_every=3)


def test_time_going_back_resets_history():
    plant = hover_plant()
    s = SensorSuite(r1_ned_gauss=R1)
    list(run(plant, s, 1.0))
    plant.reset(PlantState(p=(0, 0, -10.0)))
    assert s.imu(plant).time_usec == 0
    with pytest.raises(ValueError):
        SensorSuite(r1_ned_gauss=(0.0, float("nan"), 0.0))
