"""The disturbance feedforward (vtol_offboard/disturbance.py, (D1)-(D4) of docs/tracking.md):
learned from a plant that obeys (D1), bounded whatever it is fed, frozen when told, and
what it feeds forward against its equation and its derivative."""
from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

from vtol_offboard.controller import ObserverFreeController
from vtol_offboard.disturbance import DisturbanceConfig, DisturbanceEstimator
from vtol_offboard.gains import GRAVITY, Gains

DT = 0.004


def fly_model(est, b, c, t_end, *, v_r=(0.0, 0.0, 0.0), mu=lambda t: (0.0, 0.0), lag_s=None, t0=0.0, v0=(0.0, 0.0)):
    """The plant of (D1) with the attitude loop of (D2): v_dot = L mu + b - c v, explicit Euler
    at the IMU rate; mu(t) is what the 'law' asks.  Returns the final velocity."""
    lag = est.cfg.lag_s if lag_s is None else lag_s
    vn, ve = v0
    ml = mu(t0)
    t = t0
    while t < t_end:
        m = mu(t)                    # what the law asks now; it acts over the next DT
        a = 1.0 - math.exp(-DT / lag) if lag > 0 else 1.0
        ml = (ml[0] + (m[0] - ml[0]) * a, ml[1] + (m[1] - ml[1]) * a)
        vn += DT * (ml[0] + b[0] - c * vn)
        ve += DT * (ml[1] + b[1] - c * ve)
        t += DT
        # as ControlStep does: the new velocity with the mu_d that made it
        est.update(DT, (vn, ve, 0.0), (m[0], m[1], 0.0), True, v_r=v_r)
    return vn, ve


PUSH = DisturbanceConfig(learn_push=True)


def test_by_default_only_the_drag_is_learned():
    est = DisturbanceEstimator()
    fly_model(est, b=(2.0, 1.0), c=0.0, t_end=5.0, mu=lambda t: (0.5 * math.sin(t), 0.0))
    assert est.b == (0.0, 0.0) and not est.cfg.learn_push


def test_a_steady_wind_in_a_hold_is_learned_as_b():
    est = DisturbanceEstimator(PUSH)
    # the law holds the vehicle still against b: mu = -b once it is known; here it asks a
    # constant 0.5 north and the rest shows in the velocity
    fly_model(est, b=(2.9, -1.0), c=0.0, t_end=20.0, mu=lambda t: (0.5 * math.sin(t), 0.3 * math.cos(0.7 * t)))
    assert est.b == pytest.approx((2.9, -1.0), abs=0.05)
    assert est.c == 0.0     # the reference was at rest: c does not move


def test_drag_at_cruise_is_learned_as_c_and_b_stays_what_the_hold_taught():
    est = DisturbanceEstimator(PUSH)
    fly_model(est, b=(0.4, 0.0), c=0.0, t_end=15.0, mu=lambda t: (0.1 * math.sin(t), 0.0))
    b_hold = est.b
    assert b_hold[0] == pytest.approx(0.4, abs=0.02)
    # cruise at ~5 m/s north against drag c = 1 /s (PX4 SIH's): the law asks 5 + noise - b
    v = fly_model(est, b=(0.4, 0.0), c=1.0, t_end=35.0, t0=15.0, v_r=(5.0, 0.0, 0.0), v0=(5.0, 0.0),
                  mu=lambda t: (4.6 + 0.3 * math.sin(3 * t), 0.2 * math.sin(2 * t)))
    assert v[0] == pytest.approx(5.0, abs=0.3)
    assert est.c == pytest.approx(1.0, abs=0.03)
    assert est.b == b_hold                       # cruising teaches c only


def test_b_learns_only_where_the_integral_cannot_bring_the_vehicle_back():
    cfg = PUSH
    near, far = DisturbanceEstimator(cfg), DisturbanceEstimator(cfg)
    for est, e in ((near, 0.5 * cfg.push_error_m), (far, 2.0 * cfg.push_error_m)):
        est.update(DT, (0, 0, 0), (0, 0, 0), True, e_p=(e, 0.0, 0.0))
        for _ in range(2000):        # the law asks 1 m/s^2 north and nothing moves: a push of -1
            est.update(DT, (0, 0, 0), (1.0, 0, 0), True, e_p=(e, 0.0, 0.0))
    assert near.b == (0.0, 0.0)                  # inside: the integral's hold, b untouched
    assert far.b[0] == pytest.approx(-1.0, abs=0.02)


def test_an_accelerating_reference_teaches_nothing():
    est = DisturbanceEstimator()
    ks = DisturbanceConfig()
    est.update(DT, (0, 0, 0), (0, 0, 0), True)
    for i in range(500):
        est.update(DT, (0.01 * i, 0, 0), (3.0, 0, 0), True, v_r=(2.0, 0, 0), a_r=(2 * ks.cruise_accel, 0, 0))
    assert est.b == (0.0, 0.0) and est.c == 0.0


@pytest.mark.parametrize("seed", range(5))
def test_the_estimates_stay_in_their_box_whatever_they_are_fed(seed):
    rng = np.random.default_rng(seed)
    cfg = PUSH
    est = DisturbanceEstimator(cfg)
    for _ in range(5000):
        v = rng.normal(0, 20, 3)
        mu = rng.normal(0, 30, 3)
        v_r = rng.choice([0.0, 5.0]) * rng.normal(0, 1, 3)
        est.update(DT, v, mu, bool(rng.random() < 0.95), v_r=v_r)
        assert 0.0 <= est.c <= cfg.drag_max
        assert math.hypot(*est.b) <= cfg.bias_max * (1 + 1e-12)
        a, j = est.feedforward(v_r, rng.normal(0, 3, 3))
        assert all(math.isfinite(x) for x in a + j)


def test_a_non_finite_sample_is_not_learned_and_the_filters_restart():
    est = DisturbanceEstimator(PUSH)
    fly_model(est, b=(1.0, 0.0), c=0.0, t_end=5.0)
    b = est.b
    est.update(DT, (math.nan, 0, 0), (0, 0, 0), True)
    assert est.b == b and est.eps == (0.0, 0.0)
    # frozen, then live again at a very different velocity: the first live step only restarts
    est.update(DT, (0, 0, 0), (0, 0, 0), False)
    est.update(DT, (7.0, -3.0, 0), (1.0, 2.0, 0), True)
    assert est.b == b and est.eps == (0.0, 0.0)
    est.update(DT, (7.0, -3.0, 0), (1.0, 2.0, 0), True)
    # the residual is made of the present only: the velocity did not change while the law
    # asked (1, 2), so eps = -mu_d - b, nothing of the stale filters
    assert est.eps == pytest.approx((-1.0 - b[0], -2.0 - b[1]), abs=1e-9)


def test_feedforward_is_d4_and_its_jerk_is_its_derivative():
    est = DisturbanceEstimator()
    est.b, est.c = (0.7, -0.2), 0.9
    a, j = est.feedforward((3.0, -1.0, 0.5), (0.4, 0.1, -0.2))
    assert a == pytest.approx((0.9 * 3.0 - 0.7, 0.9 * -1.0 + 0.2, 0.0))
    assert j == pytest.approx((0.9 * 0.4, 0.9 * 0.1, 0.0))
    # along a reference v_r(t) = (sin t, t^2, 0) with the estimates constant: j = d a / dt
    h = 1e-6
    for t in (0.3, 1.1, 2.0):
        vr = lambda s: (math.sin(s), s * s, 0.0)
        ar = (math.cos(t), 2 * t, 0.0)
        fd = [(p - m) / (2 * h) for p, m in zip(est.feedforward(vr(t + h), ar)[0], est.feedforward(vr(t - h), ar)[0])]
        assert est.feedforward(vr(t), ar)[1] == pytest.approx(fd, abs=1e-6)


def test_disabled_feeds_nothing_forward():
    est = DisturbanceEstimator(DisturbanceConfig(enabled=False))
    fly_model(est, b=(2.0, 2.0), c=0.0, t_end=3.0)
    assert est.feedforward((5, 5, 0), (1, 1, 0)) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert est.b == (0.0, 0.0)


@pytest.mark.parametrize("bad", [dict(filter_s=0.0), dict(bias_time_s=-1.0), dict(drag_max=math.nan),
                                 dict(lag_s=-0.1)])
def test_a_bad_configuration_names_its_key(bad):
    (key,) = bad
    with pytest.raises(ValueError, match=f"disturbance.{key}"):
        DisturbanceEstimator(DisturbanceConfig(**bad))


# ---------------------------------------------------------------- the authority budget
def test_the_feedforward_tilt_limit_clips_only_the_horizontal_part():
    g = GRAVITY
    ctrl = ObserverFreeController(Gains(), a_ref_max=20.0, ff_tilt_max_deg=40.0)
    args = (0.004, (0, 0, -5), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -g), (0, 0, -5))
    tan40 = math.tan(math.radians(40.0))
    for a_r3 in (0.0, -3.0, 1.0):       # (a_ref_down_max is 1.35 with the default gains)
        cmd = ctrl.update(*args, (0, 0, 0), (12.0, 5.0, a_r3), (1.0, 0.0, 0.0))
        h = math.hypot(cmd.a_ref[0], cmd.a_ref[1])
        assert h == pytest.approx((g - a_r3) * tan40)
        assert cmd.a_ref[2] == a_r3                                    # the vertical is untouched
        assert cmd.a_ref[0] / cmd.a_ref[1] == pytest.approx(12.0 / 5.0)   # the direction kept
    # within the limit nothing changes, to the bit
    cmd = ctrl.update(*args, (0, 0, 0), (3.0, 4.0, 0.0), None)
    assert cmd.a_ref == (3.0, 4.0, 0.0)
    # and the thrust never goes below the floor of (28') whatever the horizontal request
    assert ctrl.update(*args, (0, 0, 0), (50.0, 0.0, 9.0), None).thrust >= 0.2 * g - 1e-9


# ---------------------------------------------------------------- in the per-sample path
def _control_step(**kw):
    from vtol_offboard.control_step import ControlStep
    from vtol_offboard.thrust import ThrustModel
    s = ControlStep(Gains(), ThrustModel(0.5), **kw)
    s.start_controller((0.2, 0.0, 0.45))
    return s


def test_a_hold_the_tilt_limit_cannot_give_is_said_once_after_a_second():
    from vtol_offboard.control_step import CANNOT_HOLD_S, ImuReading
    s = _control_step(ff_tilt_max_deg=20.0, a_ref_max=10.0)
    s.disturbance.b = (-5.0, 0.0)                  # a push south the law must answer with 5 north
    acc, mag = (0.0, 0.0, -GRAVITY), (0.2, 0.0, 0.45)
    s.sample(ImuReading(0, acc, mag), mode="control")
    said = []
    for k in range(1, int(2 * CANNOT_HOLD_S / DT) + 1):
        r = s.sample(ImuReading(k * 4000, acc, mag), mode="control", p=(0, 0, -5), v=(0, 0, 0), airborne=False)
        said += [(k * DT, text) for sev, text in r.notes if text.startswith("cannot hold")]
        assert math.hypot(*r.cmd.a_ref[:2]) == pytest.approx(GRAVITY * math.tan(math.radians(20.0)))
    assert len(said) == 1 and said[0][0] == pytest.approx(CANNOT_HOLD_S, abs=DT)
    assert "5.0 m/s^2" in said[0][1] and "tilt limit 20 deg" in said[0][1] and "3.6" in said[0][1]


def _leg_flight(preset, enabled, seed=0, trace=False):
    """The 40 m leg at 5 m/s of issue 19 in the closed loop (no network), the product's
    ControlStep with the defaults' limits, flown on a stub preset: seconds from leaving the
    start by 0.5 m to the estimate within 0.5 m of the goal, and the overshoot past it
    (``trace``: and the flown ``closed_loop.Trajectory`` after them)."""
    from sitl_stub.closed_loop import Scenario, simulate
    from sitl_stub.presets import PRESETS
    from vtol_offboard.config import Config, planner_accel_budget
    from vtol_offboard.control_step import Reference, StepController
    from vtol_offboard.thrust import ThrustModel
    from vtol_offboard.trajectory import Planner, TrajectoryLimits
    cfg = Config()
    veh, z, goal = PRESETS[preset], -100.0, np.array([40.0, 0.0, -100.0])
    r = cfg.reference
    planner = Planner((0, 0, z), TrajectoryLimits(speed=5.0, vertical_speed=r.max_vertical_speed, accel=r.max_accel,
                                                  jerk=r.max_jerk), accel_budget=planner_accel_budget(cfg))
    clock = [0.0]

    def ref(dt):          # 2 s of hover first, as after the daemon's take-off
        clock[0] += dt
        if clock[0] >= 2.0 and planner.goal != tuple(goal):
            planner.set_goal(tuple(goal))
        s = planner.step(dt) if clock[0] >= 2.0 else planner.state
        return Reference(s.p, s.v, s.a, s.j)
    ctl = StepController(cfg.gains, (0.2, 0.0, 0.45), ThrustModel(hover_thrust=veh.hover_thrust), reference=ref,
                         a_ref_max=cfg.limits.max_feedforward_accel, ff_tilt_max_deg=cfg.limits.max_feedforward_tilt_deg,
                         disturbance_cfg=DisturbanceConfig(enabled=enabled))
    tr = simulate(ctl, Scenario(p0=(0, 0, z), p_ref=(0, 0, z), duration=20.0, vehicle=veh), seed=seed)
    p = tr.p_seen
    left = tr.t[np.argmax(np.linalg.norm(p - p[0], axis=1) > 0.5)]
    inside = np.linalg.norm(p - goal, axis=1) <= 0.5
    arrival = tr.t[np.argmax(inside)] - left if inside.any() else math.inf
    if trace:
        return arrival, float(p[:, 0].max() - goal[0]), ctl.step.disturbance, tr
    return arrival, float(p[:, 0].max() - goal[0]), ctl.step.disturbance


@pytest.mark.parametrize("preset", ["px4-sih", "arducopter"])
def test_the_40m_leg_arrives_within_the_issues_time_with_the_drag_fed_forward(preset):
    """Issue 19's leg on the stub presets identified on the real stacks, seeds 0-7: with the
    feedforward every flight arrives within 9 s, the overshoot's median is at most 0.25 m and its
    largest 0.55 m; without it PX4 SIH's 1 /s drag (and ArduCopter's 0.57 /s) make it seconds
    late.  Measured 2026-12-25 on px4-sih: arrivals 8.52-9.00 s, overshoots -0.01 to 0.51 m
    (seed 0: 0.513 m; 0.492 m with the paper's beta, when seeds 1, 2, 4, 5 arrived 9.5-11.6 s
    late, so a single seed said little).  The real stacks fly it in tests/test_real_sitl.py."""
    runs = [_leg_flight(preset, True, seed=seed) for seed in range(8)]
    arrivals, overs = [r[0] for r in runs], [r[1] for r in runs]
    assert max(arrivals) <= 9.0 and statistics.median(overs) <= 0.25 and max(overs) <= 0.55, (arrivals, overs)
    off, _, _ = _leg_flight(preset, False)
    assert off > arrivals[0] + 2.0, (off, arrivals[0])
    assert all(0.1 < r[2].c < 1.5 for r in runs)     # drag learned in cruise, inside its box


def test_the_leg_on_px4_sih_keeps_its_heading_and_its_line_whatever_the_seed():
    """Issue 19's leg on the px4-sih preset (linear drag 1 /s, its rate loop), seeds 0-4: the true
    heading stays within 8 deg of north (the reference's), the estimate within 0.5 m of the line
    after the leg, and it arrives within 10 s of leaving.  On PX4 SIH the same leg drifted
    8-19 deg in yaw (truth, 5 of 5 flights) and 0.4-0.7 m west (the estimate), and 1 of 5 (2 of 4
    the session before) arrived after 10 s; here, with the paper's beta, seeds 1 and 4 did the
    same (yaw 19.5 and 18 deg, 0.69 and 0.73 m off the line, 11.1 and 11.6 s).  (35h) on (the
    accelerometer term's yaw part off): yaw at most 4.2-6.4 deg, 0.25-0.29 m off the line."""
    bad = []
    for seed in range(5):
        arrival, _, _, tr = _leg_flight("px4-sih", True, seed=seed, trace=True)
        w, x, y, z = tr.quat.T
        yaw = np.degrees(np.abs(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))))
        side = float(np.max(np.abs(tr.p_seen[tr.t > 10.0, 1])))
        if arrival > 10.0 or float(np.max(yaw)) > 8.0 or side > 0.5:
            bad.append((seed, round(arrival, 2), round(float(np.max(yaw)), 1), round(side, 2)))
    assert not bad, f"(seed, arrival s, |yaw| max deg, off the line m): {bad}"


def test_a_12_m_s_wind_is_held_within_0_3_m_where_the_integral_window_alone_cannot():
    """The iris in a steady 12 m/s wind (drag 2.9 m/s^2: more than kp, beyond the integral's
    2 m window) holding a point 10 m away in the closed loop: with b learned
    (``learn_push = true``) it holds within 0.3 m; without it the vehicle sits downwind.  (The
    e2e flights with take-off and landing, in the default configuration, are in
    tests/test_e2e_vehicle_agnostic.py: wind_12 and wind_12_gusts are expected failures.)"""
    from sitl_stub.closed_loop import Scenario, simulate
    from sitl_stub.plant import IRIS
    from sitl_stub.wind import WindModel
    from vtol_offboard.control_step import StepController
    from vtol_offboard.thrust import ThrustModel
    z = -100.0
    goal = (10.0, 5.0, z)
    errs = {}
    for enabled in (True, False):
        ctl = StepController(Gains(), (0.2, 0.0, 0.45), ThrustModel(0.5), ff_tilt_max_deg=40.0, a_ref_max=10.0,
                             disturbance_cfg=DisturbanceConfig(enabled=enabled, learn_push=True))
        sc = Scenario(p0=goal, p_ref=goal, duration=30.0, vehicle=IRIS, wind=WindModel(steady=(12.0, 0.0, 0.0)))
        tr = simulate(ctl, sc, seed=1)
        errs[enabled] = np.linalg.norm(tr.p - np.array(goal), axis=1)[tr.t > 20.0]
        if enabled:
            assert ctl.step.disturbance.b[0] > 0.5       # the wind's push, learned north-going
    assert np.max(errs[True]) < 0.3, np.max(errs[True])
    assert np.median(errs[False]) > 0.3


def test_the_gps_source_flies_without_the_feedforward():
    """position.source = "gps": the velocity is the GPS's own, late and slow; the drag fed
    forward lost ArduCopter SITL at the end of a leg (config.disturbance_config)."""
    from vtol_offboard.config import Config, disturbance_config
    cfg = Config()
    assert disturbance_config(cfg).enabled
    assert not disturbance_config(cfg.with_(position={"source": "gps"})).enabled
    assert disturbance_config(cfg.with_(position={"source": "global"})).enabled
