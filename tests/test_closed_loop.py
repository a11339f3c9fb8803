"""Closed loop on the plant with noisy sensors: the observer-free law and the baselines.

Plant: IRIS preset (PX4 rate loop, 30 ms rotor lag, drag), the sensor suite with noise on and
the GPS-following position estimate, body rates clipped at the daemon's 6 rad/s
(``Scenario.rate_limit``).  Gains: the defaults ``Gains()`` and the aggressive set
``AGGRESSIVE_GAINS`` (kp=6, kv=3.5, the rest chosen by ``vtol-offboard gains search``), both
documented with their campaigns in docs/gains.md.

"Converged" is the mean true error over the last 2 s below 0.1 m (``Trajectory.converged``): the
GPS-following estimate the law is fed wanders ~0.07 m mean, ~0.15 m peak, in a perfect hover, so
a peak criterion would judge the GPS, not the law.  Seeded; no wall-clock assertions.
"""
import math

import numpy as np
import pytest

from sitl_stub.closed_loop import Scenario, Trajectory, random_scenario, simulate
from vtol_offboard.certify import AGGRESSIVE_GAINS as AGGRESSIVE
from vtol_offboard.certify import CaseSpec, make_controller, run_case
from vtol_offboard.controller import ObserverFreeController
from vtol_offboard.gains import GRAVITY, Gains

DEFAULT = Gains()
STEP10 = Scenario(name="step10", p0=(0.0, 0.0, -100.0), p_ref=(10.0, 0.0, -100.0), duration=30.0)


def _roll(deg):
    return (math.cos(math.radians(deg) / 2), math.sin(math.radians(deg) / 2), 0.0, 0.0)


def test_hover_with_noise_holds_the_reference():
    # IMU and magnetometer noise on, fed the true position: the law itself holds to millimetres
    sc = Scenario(duration=8.0, position_source="truth")
    tr = simulate(ObserverFreeController(DEFAULT, sc.r1), sc, seed=3)
    assert isinstance(tr, Trajectory) and len(tr.t) == 2000
    assert tr.converged(0.02, statistic="max") and tr.max_error() < 0.05
    # fed the GPS-following estimate it follows the estimate, whose own error wanders ~0.1 m
    # (seed 3: 0.11 m mean over the last 2 s, measured): judge it against that, not 0.1 m
    tr_est = simulate(ObserverFreeController(DEFAULT, sc.r1), Scenario(duration=8.0), seed=3)
    assert tr_est.converged(0.2) and tr_est.max_error() < 0.3
    lo, hi = tr.u_t_range()
    c_lo, c_hi = DEFAULT.thrust_bounds()
    assert c_lo <= lo and hi <= c_hi
    assert math.isnan(tr.max_att_err())  # the law estimates no attitude
    assert tr.peak_tilt() < 5.0
    assert tr.altitude_loss() < 0.3


def test_metrics_on_a_synthetic_trajectory():
    t = np.arange(0.0, 10.0, 0.01)
    x = 10.0 * (1.0 - np.exp(-t)) * (1.0 + 0.2 * np.exp(-t) * np.sin(3 * t))  # overshoots
    z = 3.0 * np.sin(np.pi * t / 10.0)                                          # sinks 3 m
    p = np.stack([x, 0 * t, z], axis=1)
    ref = np.tile([10.0, 0.0, 0.0], (len(t), 1))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    tr = Trajectory(Scenario(p0=(0, 0, 0), p_ref=(10, 0, 0)), 0, t, p, 0 * p, q, ref, 0 * t + GRAVITY,
                    0 * p, 0 * t, np.full(len(t), np.nan))
    e = np.hypot(x - 10.0, z)
    k = np.nonzero(e >= 0.1)[0][-1]
    assert tr.settling_time(0.1) == pytest.approx(t[k + 1])
    assert tr.overshoot() == pytest.approx(max(0.0, (x - 10.0).max()))
    assert tr.rms_error() == pytest.approx(np.sqrt(np.mean(e ** 2)))
    assert tr.effort()[0] == pytest.approx(GRAVITY ** 2 * 10.0, rel=1e-3)
    assert tr.peak_tilt() == 0.0
    assert tr.altitude_loss() == pytest.approx(z.max())  # z is down: below start and reference


def test_random_initial_conditions_are_seeded_and_cover_upside_down():
    a = random_scenario(7, max_pos_error=10, max_speed=3)
    assert a == random_scenario(7, max_pos_error=10, max_speed=3)
    tilts = []
    for s in range(200):
        sc = random_scenario(s, max_pos_error=10, max_speed=3)
        assert math.dist(sc.p0, sc.p_ref) <= 10.0 and math.hypot(*sc.v0) <= 3.0
        w, x, y, z = sc.quat0
        tilts.append(math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y))))))
    assert max(tilts) > 170.0 and min(tilts) < 20.0
    assert sum(t > 90.0 for t in tilts[:50]) >= 15  # the first 50 (the test below) start inverted often


def _campaign(gains, seeds, **kw):
    return [run_case(CaseSpec("observer_free", gains, s, duration=90.0, **kw)) for s in seeds]


def test_default_gains_converge_from_50_random_initial_conditions():
    # seeds 0..49: uniform attitude (up to 159 deg of tilt here), |e_p| <= 10 m, |v| <= 3 m/s,
    # noise on.  Not every seed converges: the 300-seed campaign of docs/gains.md has 298/300
    # (seeds 160 and 226 fail); these are simply the first 50.
    results = _campaign(DEFAULT, range(50))
    bad = [(r.seed, round(r.final_error, 3)) for r in results if not r.converged]
    assert not bad, f"not converged (seed, final error m): {bad}"
    c_lo, c_hi = DEFAULT.thrust_bounds()
    assert all(r.u_t_in_band for r in results)  # u_t inside (28)
    assert all(c_lo - 1e-9 <= r.u_t_min and r.u_t_max <= c_hi + 1e-9 for r in results)


def _inverted_start(roll_deg, seed=1):
    sc = Scenario(name=f"roll{roll_deg:g}", quat0=_roll(roll_deg), duration=60.0)
    return simulate(ObserverFreeController(DEFAULT, sc.r1), sc, seed=seed, stop_when_settled=(0.1, 2.0))


def test_default_gains_recover_from_178_deg_roll():
    # At rest at the reference, rolled 178 deg: inside Theorem 1 (eta_e(t0) = cos(89 deg) != 0).
    # It falls before it can turn and stop: the bounded mu_d (26) caps u_t at g + kp + kv (28),
    # an intrinsic cost of the law, reported as the altitude loss (measured 25.6 m, seed 1).
    tr = _inverted_start(178.0)
    assert tr.converged(0.1), (tr.final_error(), tr.altitude_loss())
    c_lo, c_hi = DEFAULT.thrust_bounds()
    lo, hi = tr.u_t_range()
    assert c_lo - 1e-9 <= lo and hi <= c_hi + 1e-9
    assert 5.0 < tr.altitude_loss() < 40.0


def test_default_gains_from_exactly_upside_down_the_excluded_initial_condition():
    # Q_d = identity and Q = (0, 1, 0, 0) give eta_e(t0) = 0, the initial condition Theorem 1
    # excludes (an equilibrium of the noise-free law).  With the paper's beta it stayed there
    # until the ground (seed 1, 100 m).  With (35h) on (gamma_heading 0.5, the accelerometer
    # term's yaw part off) the noise breaks the symmetry: seeds 1-4 converge after losing
    # 89.5-95.7 m of the 100 m (2026-12-25), the law's cost of a fall it cannot stop (28)
    tr = _inverted_start(180.0)
    assert tr.converged(0.1), (tr.final_error(), tr.altitude_loss(), tr.ground_hit)
    assert not tr.ground_hit and tr.altitude_loss() < 100.0


def test_aggressive_gains_converge():
    tr = simulate(ObserverFreeController(AGGRESSIVE, STEP10.r1), STEP10, seed=1)
    assert tr.converged(0.1)
    results = _campaign(AGGRESSIVE, range(8))
    assert all(r.converged for r in results), [(r.seed, r.final_error) for r in results if not r.converged]
    c_lo, c_hi = AGGRESSIVE.thrust_bounds()
    assert all(c_lo - 1e-9 <= r.u_t_min and r.u_t_max <= c_hi + 1e-9 for r in results)


def test_observer_free_settles_faster_than_mahony_under_the_aggressive_step():
    runs = {name: simulate(make_controller(name, AGGRESSIVE, STEP10.r1), STEP10, seed=1)
            for name in ("observer_free", "mahony", "oracle")}
    of, mh, orc = runs["observer_free"], runs["mahony"], runs["oracle"]
    assert mh.max_att_err() > 10.0                 # the filter is fooled by the acceleration
    assert math.isnan(of.max_att_err())            # the law needs no estimate
    assert orc.max_att_err() < 1e-3                # the oracle flies on the truth
    assert of.settling_time(0.25) < mh.settling_time(0.25)
    assert of.converged(0.1)


def test_baselines_fly_the_same_scenarios():
    sc = Scenario(p0=(3.0, -2.0, -98.0), duration=20.0)
    for name in ("oracle", "mahony", "px4", "px4_truth"):
        tr = simulate(make_controller(name, DEFAULT, sc.r1), sc, seed=2)
        assert tr.converged(0.15), name
        if name in ("mahony", "px4"):
            assert np.nanmax(tr.att_err) > 0.0
        else:
            assert np.nanmax(tr.att_err) < 1e-3


def test_px4_cascade_is_sound_and_the_mahony_filter_is_what_fails_it():
    # The 10 m step: PX4's default gains ask for 9.5 m/s and the 45 deg tilt limit.  On the true
    # attitude the cascade settles; on the Mahony estimate (accelerometer taken as gravity) the
    # estimate is tens of degrees off within a second and the flight is lost.
    sc = STEP10
    truth = simulate(make_controller("px4_truth", DEFAULT, sc.r1), sc, seed=1)
    assert truth.converged(0.1) and truth.settling_time(0.25) < 12.0
    assert truth.peak_tilt() < 60.0
    fooled = simulate(make_controller("px4", DEFAULT, sc.r1), sc, seed=1)
    assert fooled.max_att_err() > 30.0
    assert not fooled.converged(0.1)
