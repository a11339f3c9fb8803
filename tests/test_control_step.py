"""The per-sample path (vtol_offboard.control_step) alone: the IMU clock, the magnetometer latch,
the modes, the lift-off ramp and the product in closed loop on the plant with a wrong prior."""
import math

import pytest

from sitl_stub.closed_loop import Scenario, simulate
from sitl_stub.plant import IRIS
from vtol_offboard.control_step import ControlStep, ImuReading, Reference, StepController
from vtol_offboard.gains import GRAVITY as g, Gains
from vtol_offboard.thrust import ThrustModel

ACC = (0.0, 0.0, -g)
MAG = (0.2, 0.0, 0.45)


def _step(**kw):
    s = ControlStep(Gains(), ThrustModel(0.5), **kw)
    s.start_controller(MAG)
    return s


def test_the_imu_clock_first_repeat_gap_reboot():
    s = _step()
    assert s.sample(ImuReading(10_000_000, ACC, MAG), mode="control").kind == "first"
    r = s.sample(ImuReading(10_004_000, ACC, MAG), mode="control", p=(0, 0, -5), v=(0, 0, 0))
    assert r.kind == "control" and r.dt == pytest.approx(0.004) and r.send
    assert s.sample(ImuReading(10_004_000, ACC, MAG), mode="control").kind == "repeat"
    assert s.sample(ImuReading(10_003_000, ACC, MAG), mode="control").kind == "repeat"
    assert s.sample(ImuReading(10_300_000, ACC, MAG), mode="control").kind == "gap"   # 296 ms
    assert s.sample(ImuReading(5_000, ACC, MAG), mode="control").kind == "reboot"     # back > 1 s
    assert s.sample(ImuReading(9_000, ACC, MAG), mode="control", p=(0, 0, -5), v=(0, 0, 0)).kind == "control"


def test_a_stale_or_zero_magnetometer_keeps_the_last_direction():
    s = _step()
    s.sample(ImuReading(0, ACC, (0.2, 0.0, 0.45)), mode="none")
    s.sample(ImuReading(4000, ACC, None), mode="none")                 # not fresh
    s.sample(ImuReading(8000, ACC, (0.0, 0.0, 0.0)), mode="none")      # ArduPilot before its mag is up
    assert s.b1 == (0.2, 0.0, 0.45)


def test_idle_and_none_modes():
    s = _step()
    s.sample(ImuReading(0, ACC, MAG), mode="idle")
    r = s.sample(ImuReading(4000, ACC, MAG), mode="idle", p=(0, 0, 0), v=(0, 0, 0))
    assert r.kind == "idle" and r.send and r.thrust == 0.0 and r.rates == (0.0, 0.0, 0.0)
    assert not s.sample(ImuReading(8000, ACC, MAG), mode="none").send
    # control without a position yet: idle setpoints, never a law step on None
    r = s.sample(ImuReading(12000, ACC, MAG), mode="control")
    assert r.kind == "idle" and r.thrust == 0.0


def test_control_uses_the_reference_and_clips_the_rates():
    s = _step(max_body_rate=0.5)
    s.sample(ImuReading(0, ACC, MAG), mode="control")
    refs = []

    def ref(dt):
        refs.append(dt)
        return Reference((5.0, 0.0, -5.0), (1.0, 0.0, 0.0), (0.5, 0.0, 0.0))

    # a big attitude error (the accelerometer says rolled 30 deg): the rate is clipped at 0.5
    acc = (0.0, g * math.sin(math.radians(30)), -g * math.cos(math.radians(30)))
    r = s.sample(ImuReading(4000, acc, MAG), mode="control", p=(0, 0, -5), v=(0, 0, 0), reference=ref)
    assert refs == [pytest.approx(0.004)]
    assert r.cmd.e_p == pytest.approx((-5.0, 0.0, 0.0)) and r.cmd.e_v == pytest.approx((-1.0, 0.0, 0.0))
    assert r.sat_rate and max(abs(w) for w in r.rates) == pytest.approx(0.5)
    assert s.rate_clips == 1


def test_liftoff_mode_ramps_then_hands_the_seed_to_the_thrust_map():
    s = _step()
    s.sample(ImuReading(0, ACC, MAG), mode="liftoff", p=(0, 0, 0), v=(0, 0, 0))
    th = [s.sample(ImuReading(4000 * (i + 1), ACC, MAG), mode="liftoff", p=(0, 0, 0), v=(0, 0, 0)).thrust
          for i in range(100)]
    assert th[0] == pytest.approx(0.25, abs=0.01) and th == sorted(th)          # rising from 0.5 x prior
    # lift-off seen: climbing, and the accelerometer feels thrust above g at thrust ~0.45
    for i in range(100, 140):
        r = s.sample(ImuReading(4000 * (i + 1), (0, 0, -1.1 * g), MAG), mode="liftoff",
                     p=(0, 0, -0.3), v=(0, 0, -0.3))
    assert s.ramp.state.value == "lifted"
    assert s.estimator.k == pytest.approx(s.ramp.k_seed)       # the map starts from the lift-off
    assert 0.25 < s.estimator.hover_thrust < 0.5


@pytest.mark.parametrize("true_hover", [0.3, 0.75])
def test_the_product_in_closed_loop_learns_a_hover_it_was_not_told(true_hover):
    # the plant hovers at true_hover; the step starts from a prior of 0.5 and must fly anyway
    sc = Scenario(vehicle=IRIS.with_(hover_thrust=true_hover), duration=20.0, p_ref=(3.0, 2.0, -101.0))
    c = StepController(Gains(), sc.r1, ThrustModel(0.5))
    tr = simulate(c, sc, seed=1)
    assert c.step.estimator.hover_thrust == pytest.approx(true_hover, rel=0.02)
    # engaging in the air with a prior 33 % off: it sinks (or climbs) while the map converges at its
    # rate limit; the daemon avoids this by seeding the map at lift-off (test_takeoff.py)
    assert tr.converged(0.15) and tr.altitude_loss() < 2.0
