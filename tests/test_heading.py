"""The heading reference (issue 20 item 1): heading.py's shaped chi, the waypoint's yaw fields,
--yaw / mission parsing, and the sequencer's use of them (fixed yaw, "travel" legs that turn
first, no yaw = exactly the old law's chi = 0)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from vtol_offboard.autopilot.px4 import PX4
from vtol_offboard.autopilot.sequence import Phase, Sequencer
from vtol_offboard.config import Config, ConfigError, from_dict
from vtol_offboard.heading import HeadingLimits, HeadingReference, YawLoopLag, heading_deg, travel_heading, wrap_pi
from vtol_offboard.reference import MissionTracker, Waypoint, mission_from_dict, parse_yaw, yaw_fields

DEG = math.pi / 180.0


# ------------------------------------------------------------------ heading.py
@pytest.mark.parametrize("seed", range(4))
def test_heading_reference_respects_rate_and_accel_and_stops_on_the_goal(seed):
    rng = np.random.default_rng(seed)
    for _ in range(100):
        lim = HeadingLimits(rng.uniform(10, 120) * DEG, rng.uniform(20, 300) * DEG)
        h = HeadingReference(rng.uniform(-3, 3), lim)
        goal, dt = rng.uniform(-math.pi, math.pi), float(rng.choice([0.004, 0.0041, 0.02]))
        e0 = wrap_pi(goal - h.chi)
        h.set_goal(goal)
        prev, t, over = 0.0, 0.0, 0.0
        while not h.at_goal:
            chi, w = h.step(dt, goal)
            assert abs(w) <= lim.rate + 1e-12                  # rate limit
            assert abs(w - prev) <= lim.accel * dt + 1e-12     # acceleration limit
            prev = w
            e = wrap_pi(goal - chi)
            if e * e0 < 0:
                over = max(over, abs(e))
            t += dt
            assert t < 60.0
        assert h.chi == wrap_pi(goal) and h.chi_dot == 0.0
        assert over < 0.05 * DEG                               # no overshoot to speak of
        E, W, A = abs(e0), lim.rate, lim.accel
        t_opt = 2 * math.sqrt(E / A) if E < W * W / A else E / W + W / A
        assert t <= t_opt + 3 * dt + 0.05                      # about the time-optimal turn


def test_heading_reference_turns_the_short_way_round_and_holds_without_a_goal():
    h = HeadingReference(170 * DEG)
    seen = []
    for _ in range(2000):
        seen.append(h.step(0.004, -170 * DEG)[0])
    assert h.at_goal and heading_deg(h.chi) == pytest.approx(190.0)
    assert all(abs(c) > 160 * DEG for c in seen)               # through 180, never near 0
    h.step(0.004, None)                                        # None: the goal holds
    assert h.at_goal and h.goal == pytest.approx(-170 * DEG)
    assert HeadingReference().step(float("nan"), 1.0) == (0.0, 0.0)   # a bad dt: no move


def test_travel_heading_faces_the_velocity_above_the_minimum_speed():
    assert travel_heading((1.0, 1.0, -3.0), 1.0) == pytest.approx(45 * DEG)
    assert travel_heading((0.0, -2.0, 0.0), 1.0) == pytest.approx(-90 * DEG)
    assert travel_heading((0.5, 0.5, -3.0), 1.0) is None       # slow horizontally: hold
    assert travel_heading((math.nan, 0.0, 0.0), 0.1) is None


@pytest.mark.parametrize("bad", [{"rate": 0.0}, {"accel": -1.0}, {"rate": math.inf}, {"accel": True}])
def test_heading_limits_name_the_bad_one(bad):
    with pytest.raises(ValueError, match=list(bad)[0]):
        HeadingLimits(**bad)


# ------------------------------------------------------------------ parsing: --yaw, mission yaw, Waypoint
def test_a_yaw_rate_loop_with_the_lag_turns_the_vehicle_along_the_lagged_heading():
    # the vehicle's yaw rate w lags the rate it is given by tau (w' = (chi_dot - w) / tau): given
    # the reference's chi_dot it ends up on chi_s = YawLoopLag(tau), not on chi, which it trails
    # by ~chi_dot tau through the turn (what the law's heading feedback would fight)
    tau, dt = 0.4, 0.004
    ref, lag = HeadingReference(0.0), YawLoopLag(tau)
    psi = w = 0.0
    off_lagged = off_chi = 0.0
    for k in range(int(6.0 / dt)):
        chi, chi_dot = ref.step(dt, math.pi / 2)
        chi_s = lag.step(dt, chi)
        a = math.exp(-dt / tau)
        psi += w * tau * (1 - a) + chi_dot * (dt - tau * (1 - a))      # exact over the step (chi_dot held)
        w = chi_dot + (w - chi_dot) * a
        off_lagged = max(off_lagged, abs(wrap_pi(psi - chi_s)))
        off_chi = max(off_chi, abs(wrap_pi(psi - chi)))
    assert off_chi > math.radians(15.0)                 # 45 deg/s x 0.4 s behind chi
    assert off_lagged < math.radians(0.5)
    assert chi_s == pytest.approx(math.pi / 2, abs=1e-3)


def test_the_yaw_loop_lag_is_exact_at_zero_and_turns_the_short_way():
    lag = YawLoopLag(0.0)
    for chi in (0.3, -3.1, 2.0):
        assert lag.step(0.004, chi) == chi
    lag = YawLoopLag(0.5, chi0=math.radians(170.0))
    for _ in range(3000):
        x = lag.step(0.004, math.radians(-170.0))
        assert abs(x) >= math.radians(170.0) - 1e-12      # through 180, never through 0
    assert wrap_pi(x - math.radians(-170.0)) == pytest.approx(0.0, abs=1e-9)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="YawLoopLag.tau"):
            YawLoopLag(bad)


def test_yaw_values_parse_and_bad_ones_name_the_problem():
    assert parse_yaw("90") == 90.0 and parse_yaw(-360) == -360.0 and parse_yaw(" Travel ") == "travel"
    assert yaw_fields(None) == {} and yaw_fields("travel") == {"yaw_travel": True}
    assert yaw_fields("45.5") == {"yaw_deg": 45.5}
    for bad, fragment in (("361", r"\[-360, 360\]"), (-400, r"\[-360, 360\]"), ("east", "travel"),
                          (math.nan, "finite"), (True, "finite"), ([90], "finite")):
        with pytest.raises(ValueError, match=fragment):
            parse_yaw(bad, "--yaw")
    with pytest.raises(ValueError, match="either degrees or travel"):
        Waypoint(0, 0, -5, yaw_deg=10.0, yaw_travel=True)
    with pytest.raises(ValueError, match="yaw_deg"):
        Waypoint(0, 0, -5, yaw_deg=math.inf)
    assert Waypoint(0, 0, -5).yaw_deg is None and not Waypoint(0, 0, -5).yaw_travel


def test_mission_yaw_per_waypoint():
    wps = mission_from_dict({"waypoint": [{"n": 0, "e": 0, "d": -5, "yaw": 90},
                                          {"n": 9, "e": 0, "d": -5, "yaw": "travel"},
                                          {"n": 0, "e": 0, "alt": 5}]})
    assert [(w.yaw_deg, w.yaw_travel) for w in wps] == [(90.0, False), (None, True), (None, False)]
    for bad, fragment in ((400, r"waypoint\[0\]\.yaw: must be within"), ("left", r"waypoint\[0\]\.yaw:.*travel"),
                          (False, r"waypoint\[0\]\.yaw: must be a finite")):
        with pytest.raises(ValueError, match=fragment):
            mission_from_dict({"waypoint": [{"n": 0, "e": 0, "d": -5, "yaw": bad}]})


def test_cli_yaw_builds_the_waypoint_and_refuses_without_a_target():
    import argparse

    from vtol_offboard.commands import run

    p = argparse.ArgumentParser()
    run.add_arguments(p)
    _, wps = run.build(p.parse_args(["--connect", "udpin:x:1", "--target", "10,5,-8", "--yaw", "90"]))
    assert wps == [Waypoint(10.0, 5.0, -8.0, 0.0, None, yaw_deg=90.0)]
    _, wps = run.build(p.parse_args(["--connect", "udpin:x:1", "--target", "10,5,-8", "--yaw", "travel"]))
    assert wps[0].yaw_travel
    with pytest.raises(ValueError, match="--yaw goes with --target"):
        run.build(p.parse_args(["--connect", "udpin:x:1", "--dry-run", "--yaw", "90"]))
    with pytest.raises(ValueError, match=r"--yaw: must be within \[-360, 360\]"):
        run.build(p.parse_args(["--connect", "udpin:x:1", "--target", "1,2,-3", "--yaw", "-361"]))


@pytest.mark.parametrize("key, value, rule", [("yaw_rate_max_deg_s", 0, "> 0.0"),
                                              ("yaw_rate_max_deg_s", 400, "<= 360"),
                                              ("yaw_accel_max_deg_s2", "fast", "must be a number"),
                                              ("yaw_travel_min_speed", -1.0, "> 0.0"),
                                              ("yaw_lag_s", -0.1, ">= 0.0"), ("yaw_lag_s", 3.0, "<= 2.0")])
def test_config_yaw_limits_are_checked(key, value, rule):
    with pytest.raises(ConfigError, match=rf"reference\.{key}: .*{rule}"):
        from_dict({"reference": {key: value}})


# ------------------------------------------------------------------ the sequencer
def _in_mission(waypoints, cfg=None):
    s = Sequencer(PX4(), cfg or Config(), waypoints)
    s.armed = True
    s.in_control_mode = True
    s.home = (0.0, 0.0, 0.0)
    s.on_position(0.0, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0))
    s.planner.reset((0.0, 0.0, -5.0))
    s.planner.set_goal((0.0, 0.0, -5.0))        # at rest at the take-off point
    s.tracker = MissionTracker(s.waypoints, s.hold_radius, timeout_s=30.0)
    s._enter(Phase.MISSION, 0.0)
    return s


def _fly(s, seconds, dt=0.004, every=5):
    """Step the reference on the IMU clock and tick the sequencer at 50 Hz, the vehicle on the
    reference (a perfect follower); returns [(t, Reference)]."""
    out, t = [], 0.0
    for k in range(int(round(seconds / dt))):
        t = (k + 1) * dt
        ref = s.step_reference(dt)
        s.on_position(t, ref.p, ref.v)
        if k % every == 0:
            s.tick(t)
        out.append((t, ref))
        if s.phase is not Phase.MISSION:
            break
    return out


def test_a_fixed_yaw_turns_smoothly_to_it_on_the_leg():
    cfg = Config()
    r = cfg.reference
    s = _in_mission([Waypoint(10.0, 5.0, -8.0, 5.0, yaw_deg=90.0)], cfg)
    refs = _fly(s, 6.0)
    chis = [x.chi for _, x in refs]
    rates = [x.chi_dot for _, x in refs]
    assert refs[-1][1].chi == pytest.approx(math.pi / 2) and rates[-1] == 0.0
    assert max(rates) == pytest.approx(r.yaw_rate_max_deg_s * DEG)          # cruised at the limit
    assert max(abs(b - a) for a, b in zip(rates, rates[1:])) <= r.yaw_accel_max_deg_s2 * DEG * 0.004 + 1e-12
    assert all(b >= a for a, b in zip(chis, chis[1:]))                       # one way, no overshoot
    assert refs[10][1].v != (0.0, 0.0, 0.0)                                  # the leg did not wait


def test_with_a_yaw_lag_the_law_steers_to_the_lagged_heading_and_gets_the_rate_unlagged():
    cfg = Config().with_(reference={"yaw_lag_s": 0.4})
    plain = _fly(_in_mission([Waypoint(10.0, 5.0, -8.0, 5.0, yaw_deg=90.0)]), 6.0)
    lagged = _fly(_in_mission([Waypoint(10.0, 5.0, -8.0, 5.0, yaw_deg=90.0)], cfg), 6.0)
    assert [x.chi_dot for _, x in lagged] == [x.chi_dot for _, x in plain]     # fed forward as it was
    lag = YawLoopLag(0.4)
    assert [x.chi for _, x in lagged] == [lag.step(0.004, x.chi) for _, x in plain]
    assert lagged[-1][1].chi == pytest.approx(math.pi / 2, abs=1e-3)


def test_a_travel_leg_turns_first_then_flies_facing_its_velocity():
    cfg = Config()
    s = _in_mission([Waypoint(0.0, -40.0, -5.0, 0.0, yaw_travel=True)], cfg)   # 40 m west
    refs = _fly(s, 25.0)
    moving = [(t, x) for t, x in refs if math.hypot(*x.v[:2]) > 0.0]
    assert moving, "the leg never started"
    t_start = moving[0][0]
    turning = [x for t, x in refs if t < t_start]
    assert turning[-1].chi == pytest.approx(-math.pi / 2)                      # facing west before it moves
    assert all(x.p == (0.0, 0.0, -5.0) for x in turning)                      # at rest while it turned
    assert t_start == pytest.approx(90 / 45 + 45 / 90, abs=0.05)              # the time-optimal 90 deg turn
    for _, x in moving:
        if math.hypot(*x.v[:2]) > cfg.reference.yaw_travel_min_speed:
            assert abs(wrap_pi(x.chi + math.pi / 2)) < 1e-9


def test_without_yaw_the_heading_reference_is_exactly_north_throughout():
    # no yaw anywhere: chi = chi_dot = 0.0 at every sample, so the law is the old one bit for bit
    # (tests/test_controller_equations.py holds ObserverFreeController to that for chi = 0)
    s = _in_mission([Waypoint(10.0, 5.0, -8.0, 1.0), Waypoint(-10.0, 0.0, -5.0, 0.0)])
    refs = _fly(s, 30.0)
    assert len(refs) > 1000
    assert all(x.chi == 0.0 and x.chi_dot == 0.0 for _, x in refs)


def test_a_gcs_target_and_the_landing_hold_the_heading():
    s = _in_mission([Waypoint(0.0, 20.0, -5.0, 30.0, yaw_travel=True)])
    _fly(s, 1.0)                                     # turning towards the leg (east), not moving yet
    assert s._leg_pending is not None
    s.set_goal((5.0, 0.0, -5.0))
    assert s._leg_pending is None and not s.travel
    chi = s.heading.goal
    refs = _fly(s, 5.0)
    assert s.heading.goal == chi and all(abs(x.chi - chi) <= abs(chi) for _, x in refs)
