"""The lift-off ramp alone, on the plant: it finds lift-off for any hover throttle it can fly,
seeds the thrust map with the truth, refuses an impossible vehicle in time, and is not fooled by
one signal alone."""
import math

import pytest

from sitl_stub.plant import IRIS, Plant
from vtol_offboard.gains import GRAVITY as g
from vtol_offboard.takeoff import LiftoffRamp, LiftoffState, TakeoffConfig

DT = 0.004


def _ramp_on_plant(true_hover, prior=0.5, cfg=TakeoffConfig(), seconds=20.0):
    plant = Plant(IRIS.with_(hover_thrust=true_hover))
    ramp = LiftoffRamp(cfg, prior)
    n = int(round(DT / plant.dt))
    t = 0.0
    while ramp.state is LiftoffState.RAMP and t < seconds:
        th = ramp.step(DT, plant.p, plant.v, -plant.specific_force[2])
        plant.set_command((0.0, 0.0, 0.0), th)
        plant.step_n(n)
        t += DT
    return ramp, plant, t


@pytest.mark.parametrize("true_hover", [0.3, 0.4, 0.5, 0.6, 0.75])
def test_lifts_off_and_seeds_the_thrust_map_with_the_truth(true_hover):
    ramp, plant, t = _ramp_on_plant(true_hover)
    assert ramp.state is LiftoffState.LIFTED, ramp.reason
    # it stopped ramping soon after the thrust crossed the weight: a gentle lift-off
    assert true_hover <= ramp.liftoff_thrust <= true_hover + 0.08
    assert -plant.p[2] < 1.0 and -plant.v[2] < 1.5
    k_true = g / true_hover                       # the plant's map is linear through its hover
    assert ramp.k_seed == pytest.approx(k_true, rel=0.05)
    assert t < 1.0 + (true_hover + 0.1 - 0.4) / ramp.cfg.ramp_rate + 0.5


def test_an_impossible_vehicle_fails_within_the_configured_time():
    cfg = TakeoffConfig()
    ramp, plant, t = _ramp_on_plant(0.95, cfg=cfg)
    assert ramp.state is LiftoffState.FAILED
    assert "no lift-off" in ramp.reason and "0.90" in ramp.reason
    # fast phase, ramp to max_thrust, then max_hold_s: well inside timeout_s
    expected = cfg.fast_time_s + (cfg.max_thrust - cfg.fast_fraction * 0.5) / cfg.ramp_rate + cfg.max_hold_s
    assert t == pytest.approx(expected, abs=0.05) and t < cfg.timeout_s
    assert ramp.step(DT, plant.p, plant.v, g) == 0.0          # and it commands nothing after
    assert plant.on_ground


def test_one_signal_alone_is_not_a_lift_off():
    ramp = LiftoffRamp(TakeoffConfig(), 0.5)
    for _ in range(200):   # the estimate jumps up 1 m (a GPS glitch), the accelerometer reads g
        ramp.step(DT, (0, 0, -1.0), (0, 0, -0.5), g)
    assert ramp.state is LiftoffState.RAMP
    ramp = LiftoffRamp(TakeoffConfig(), 0.5)
    for _ in range(200):   # a kick on the accelerometer, the estimate stays on the ground
        ramp.step(DT, (0, 0, 0.0), (0, 0, 0.0), 1.3 * g)
    assert ramp.state is LiftoffState.RAMP


def test_timeout_bounds_a_slow_ramp():
    cfg = TakeoffConfig(ramp_rate=0.01, timeout_s=4.0)
    ramp, _, t = _ramp_on_plant(0.8, cfg=cfg)
    assert ramp.state is LiftoffState.FAILED and t == pytest.approx(4.0, abs=0.01)


def test_bad_prior_is_refused():
    with pytest.raises(ValueError, match="hover_prior"):
        LiftoffRamp(TakeoffConfig(), 1.2)
    assert math.isnan(LiftoffRamp(TakeoffConfig(), 0.5).k_seed)


def test_tipping_on_the_ground_ends_the_ramp_but_one_shaken_sample_does_not():
    ramp = LiftoffRamp(TakeoffConfig(), 0.5)
    ramp.step(DT, (0, 0, 0), (0, 0, 0), g, tilt_deg=50.0)          # one shaken sample
    for _ in range(10):
        ramp.step(DT, (0, 0, 0), (0, 0, 0), g, tilt_deg=2.0)
    assert ramp.state is LiftoffState.RAMP
    for _ in range(int(0.25 / DT) + 1):                             # 35 deg for a quarter second
        th = ramp.step(DT, (0, 0, 0), (0, 0, 0), g, tilt_deg=35.0)
    assert ramp.state is LiftoffState.FAILED and th == 0.0 and "tipping over" in ramp.reason
    # a tilt once it climbs is the law's to handle, not the ramp's
    ramp = LiftoffRamp(TakeoffConfig(), 0.5)
    ramp.step(DT, (0, 0, 0.0), (0, 0, 0.0), g)                      # the ramp starts on the ground
    for _ in range(200):
        ramp.step(DT, (0, 0, -0.5), (0, 0, 0.0), g, tilt_deg=35.0)  # 0.5 m up (no lift-off seen yet)
    assert ramp.state is LiftoffState.RAMP
