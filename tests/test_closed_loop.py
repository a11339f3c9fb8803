"""Closed loop on the plant with noisy sensors: the observer-free law and the baselines.

Numbers measured on this plant (IRIS preset, PX4 rate loop, 30 ms rotor lag, GPS-following
position estimate) are quoted in the xfail reasons: they are findings, not tolerances.
"""
import math

import numpy as np
import pytest

from sitl_stub.closed_loop import Scenario, Trajectory, random_scenario, simulate
from vtol_offboard.certify import CaseSpec, make_controller, run_case
from vtol_offboard.controller import ObserverFreeController
from vtol_offboard.gains import GRAVITY, Gains

# Gains found by `vtol-offboard gains check` on this plant (see the lead's note in the report):
# gamma2 two orders of magnitude below the default, because beta (35) multiplies it by
# k1 |b2|^2 ~ 20 * 96: gamma2 = 2 asks for an attitude loop far faster than the rate loop.
PROPOSED = Gains(kp=2.0, kv=3.0, k1=20.0, gamma1=5.0, gamma2=0.05)
AGGRESSIVE = Gains(kp=6.0, kv=3.5, k1=20.0, gamma1=5.0, gamma2=0.05)
STEP10 = Scenario(name="step10", p0=(0.0, 0.0, -100.0), p_ref=(10.0, 0.0, -100.0), duration=30.0)


def test_hover_with_noise_holds_the_reference():
    sc = Scenario(duration=8.0)
    tr = simulate(ObserverFreeController(PROPOSED, sc.r1), sc, seed=3)
    assert isinstance(tr, Trajectory) and len(tr.t) == 2000
    assert tr.converged(0.1) and tr.max_error() < 0.3
    lo, hi = tr.u_t_range()
    c_lo, c_hi = PROPOSED.thrust_bounds()
    assert c_lo <= lo and hi <= c_hi
    assert math.isnan(tr.max_att_err())  # the law estimates no attitude
    assert tr.peak_tilt() < 5.0


def test_metrics_on_a_synthetic_trajectory():
    t = np.arange(0.0, 10.0, 0.01)
    x = 10.0 * (1.0 - np.exp(-t)) * (1.0 + 0.2 * np.exp(-t) * np.sin(3 * t))  # overshoots
    p = np.stack([x, 0 * t, 0 * t], axis=1)
    ref = np.tile([10.0, 0.0, 0.0], (len(t), 1))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    tr = Trajectory(Scenario(p0=(0, 0, 0), p_ref=(10, 0, 0)), 0, t, p, 0 * p, q, ref, 0 * t + GRAVITY,
                    0 * p, 0 * t, np.full(len(t), np.nan))
    e = np.abs(x - 10.0)
    k = np.nonzero(e >= 0.1)[0][-1]
    assert tr.settling_time(0.1) == pytest.approx(t[k + 1])
    assert tr.overshoot() == pytest.approx(max(0.0, (x - 10.0).max()))
    assert tr.rms_error() == pytest.approx(np.sqrt(np.mean(e ** 2)))
    assert tr.effort()[0] == pytest.approx(GRAVITY ** 2 * 10.0, rel=1e-3)
    assert tr.peak_tilt() == 0.0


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


def _campaign(gains, seeds, **kw):
    return [run_case(CaseSpec("observer_free", gains, s, duration=90.0, **kw)) for s in seeds]


def test_default_gains_converge_from_50_random_initial_conditions():
    results = _campaign(Gains(), range(50))
    bad = [(r.seed, round(r.final_error, 3)) for r in results if not r.converged]
    assert not bad, f"not converged (seed, final error m): {bad}"
    assert all(r.u_t_in_band for r in results)


def test_proposed_gains_converge_from_random_initial_conditions():
    results = _campaign(PROPOSED, range(20))
    bad = [(r.seed, round(r.final_error, 3)) for r in results if not r.converged]
    assert not bad, f"not converged (seed, final error m): {bad}"
    c_lo, c_hi = PROPOSED.thrust_bounds()
    assert all(c_lo - 1e-9 <= r.u_t_min and r.u_t_max <= c_hi + 1e-9 for r in results)


def test_aggressive_gains_converge():
    tr = simulate(ObserverFreeController(AGGRESSIVE, STEP10.r1), STEP10, seed=1)
    # mean over 5 s: the GPS-following estimate alone makes 2-s means touch 0.1 m at hover
    assert tr.converged(0.1, window=5.0)
    results = _campaign(AGGRESSIVE, range(8))
    assert all(r.converged for r in results), [(r.seed, r.final_error) for r in results if not r.converged]


def test_observer_free_settles_faster_than_mahony_under_the_aggressive_step():
    runs = {name: simulate(make_controller(name, AGGRESSIVE, STEP10.r1), STEP10, seed=1)
            for name in ("observer_free", "mahony", "oracle")}
    of, mh, orc = runs["observer_free"], runs["mahony"], runs["oracle"]
    assert mh.max_att_err() > 10.0                 # the filter is fooled by the acceleration
    assert math.isnan(of.max_att_err())            # the law needs no estimate
    assert orc.max_att_err() < 1e-3                # the oracle flies on the truth
    assert of.settling_time(0.25) < mh.settling_time(0.25)
    assert of.converged(0.1, window=5.0)


def test_baselines_fly_the_same_scenarios():
    sc = Scenario(p0=(3.0, -2.0, -98.0), duration=20.0)
    for name in ("oracle", "mahony", "px4"):
        tr = simulate(make_controller(name, PROPOSED, sc.r1), sc, seed=2)
        assert tr.converged(0.15), name
        if name != "oracle":
            assert np.nanmax(tr.att_err) > 0.0
