"""The thrust map learned from the accelerometer: against the plant's true map, alone.

The plant (sitl_stub.plant) maps normalised thrust to force linearly through its own
hover_thrust; the estimator starts from a wrong prior and must find the plant's hover from
-b2_z alone, frozen on the ground and while saturated, bounded and rate-limited."""
import math

import numpy as np
import pytest

from sitl_stub.plant import IRIS, Plant, PlantState
from vtol_offboard.gains import GRAVITY as g
from vtol_offboard.thrust import ThrustModel, curve, curve_inverse
from vtol_offboard.thrust_estimator import HoverThrustEstimator, ThrustEstimatorConfig


def _fly_hover_wobble(plant, est, seconds, dt=0.004, seed=1, sag=None):
    """Command thrust around the plant's (changing) hover with a vertical P-D on the truth, so the
    vehicle stays airborne; feed the estimator what a daemon would (last command, -b2_z)."""
    rng = np.random.default_rng(seed)
    th_cmd = est.hover_thrust
    out = []
    n = int(round(dt / plant.dt))
    for i in range(int(seconds / dt)):
        if sag is not None:
            plant.params = plant.params.with_(hover_thrust=sag(plant.t))
        plant.set_command((0.0, 0.0, 0.0), th_cmd)
        plant.step_n(n)
        sf = plant.specific_force
        acc_z = sf[2] + rng.normal() * 0.05
        est.update(dt, th_cmd, -acc_z, airborne=not plant.on_ground)
        # a crude altitude hold on the truth (the estimator must not depend on it being good)
        z, vz = plant.p[2], plant.v[2]
        u_t = g + 2.0 * (z + 10.0) + 2.5 * vz + 0.5 * math.sin(2 * math.pi * 0.3 * plant.t)
        th_cmd = min(max(est.normalised(u_t)[0], 0.0), 1.0)
        out.append(est.hover_thrust)
    return np.array(out)


@pytest.mark.parametrize("true_hover", [0.3, 0.4, 0.6, 0.75])
def test_learns_the_plants_hover_from_a_wrong_prior(true_hover):
    plant = Plant(IRIS.with_(hover_thrust=true_hover), PlantState(p=(0, 0, -10)))
    est = HoverThrustEstimator(ThrustModel(0.5))
    hist = _fly_hover_wobble(plant, est, 12.0)
    assert est.hover_thrust == pytest.approx(true_hover, rel=0.02)
    assert est.converged
    assert abs(plant.p[2] + 10.0) < 1.0        # the map stayed usable throughout: no fly-away
    # rate limit: never faster than rate_limit per second (relative, on k)
    k = g / np.array([curve(h, 0.0) for h in hist])
    assert np.max(np.abs(np.diff(np.log(k)))) <= est.cfg.rate_limit * 0.004 * 1.001


def test_tracks_battery_sag_of_15_percent():
    # thrust per unit command falling 15 % over 60 s: hover rising from 0.45 to 0.45 / 0.85
    h0 = 0.45
    sag = lambda t: h0 / (1.0 - 0.15 * min(t, 60.0) / 60.0)   # noqa: E731
    plant = Plant(IRIS.with_(hover_thrust=h0), PlantState(p=(0, 0, -10)))
    est = HoverThrustEstimator(ThrustModel(h0))
    hist = _fly_hover_wobble(plant, est, 70.0, sag=sag)
    assert est.hover_thrust == pytest.approx(sag(70.0), rel=0.02)
    lag = hist[int(30 / 0.004)] / sag(30.0) - 1.0
    assert abs(lag) < 0.02                     # follows the ramp within 2 % while it happens


def test_frozen_on_the_ground_and_while_saturated():
    est = HoverThrustEstimator(ThrustModel(0.5))
    k0 = est.k
    for _ in range(1000):     # on the ground the accelerometer reads the ground's reaction, g
        assert not est.update(0.004, 0.3, g, airborne=False)
    assert est.k == k0 and est.airborne_s == 0.0
    for _ in range(1000):
        assert not est.update(0.004, 1.0, 1.2 * g, airborne=True, saturated=True)
    assert est.k == k0
    for bad in (math.nan, math.inf, 0.01 * g, 5 * g):     # implausible samples are ignored
        assert not est.update(0.004, 0.5, bad, airborne=True)
    assert est.k == k0


def test_bounded_to_the_configured_hover_range():
    cfg = ThrustEstimatorConfig(hover_min=0.2, hover_max=0.8)
    est = HoverThrustEstimator(ThrustModel(0.5), cfg)
    for _ in range(5000):          # a measurement that says "hover 0.95"
        est.update(0.004, 0.5, g * 0.5 / 0.95, airborne=True)
    assert est.hover_thrust == pytest.approx(0.8)
    for _ in range(8000):          # ... and one that says "hover 0.1"
        est.update(0.004, 0.2, g * 0.2 / 0.1, airborne=True)
    assert est.hover_thrust == pytest.approx(0.2)


@pytest.mark.parametrize("e", [0.0, 0.65, 1.0])
def test_curve_shapes_learned_and_inverted(e):
    # ArduPilot's MOT_THST_EXPO shape F_e(x) = (1-e) x + e x^2 (e = 0 linear, 1 quadratic)
    for y in (0.0, 0.1, 0.5, 1.0):
        assert curve(curve_inverse(y, e), e) == pytest.approx(y, abs=1e-12)
    true = ThrustModel(0.39, model="expo", expo=e) if 0 < e < 1 else ThrustModel(0.39, model="linear" if e == 0 else "quadratic")
    prior = ThrustModel(0.5, model="expo", expo=e) if 0 < e < 1 else ThrustModel(0.5, model=true.model)
    est = HoverThrustEstimator(prior)
    rng = np.random.default_rng(3)
    for _ in range(3000):
        th = 0.39 + 0.05 * rng.normal()
        est.update(0.004, th, true.acceleration(th), airborne=True)
    assert est.hover_thrust == pytest.approx(0.39, rel=0.01)
    assert est.model().normalised(g)[0] == pytest.approx(0.39, rel=0.01)
