"""vtol_offboard.trajectory: the jerk-limited reference (closed forms, limits, continuity,
derivatives, re-plans, the stepper, the budget) and the mission's per-waypoint speed.

Tolerances: limits hold to a relative 1e-9; p, v, a are continuous at every segment boundary
to 1e-7 over a 1e-9 s step; finite differences with h = 1e-3 s agree to J h^2 (p), 1e-7 (v and
a within a segment) and J h (a across boundaries, where j jumps).
"""
import math

import pytest
from hypothesis import given, settings, strategies as st

from vtol_offboard.reference import Waypoint, mission_from_dict
from vtol_offboard.trajectory import Planner, RefState, TrajectoryLimits, direction_speed, plan

LIM = TrajectoryLimits(speed=5.0, vertical_speed=1.0, accel=2.0, jerk=4.0)
REL = 1e-9
ZERO = (0.0, 0.0, 0.0)
PROPS = settings(max_examples=60, deadline=None, derandomize=True)


def _hyp(v):
    return math.hypot(v[0], v[1])


def _norm(v):
    return math.sqrt(sum(x * x for x in v))


def check(tr, goal, lim=LIM, *, vh=None, vz=None, accel=None, jerk=None, n=1500, h=1e-3):
    """The invariants of any trajectory; the bounds default to lim's (None: unchecked: pass
    math.inf)."""
    vh = lim.speed if vh is None else vh
    vz = lim.vertical_speed if vz is None else vz
    accel = lim.accel if accel is None else accel
    jerk = lim.jerk if jerk is None else jerk
    T = tr.duration
    bps = list(tr.breakpoints)
    for t in sorted({T * k / n for k in range(n + 1)} | set(bps)):
        s = tr.sample(t)
        assert all(math.isfinite(x) for x in (*s.p, *s.v, *s.a, *s.j)), (t, s)
        assert _hyp(s.v) <= vh * (1 + REL) + 1e-12, ("horizontal speed", t, s.v)
        assert abs(s.v[2]) <= vz * (1 + REL) + 1e-12, ("vertical speed", t, s.v)
        assert _norm(s.a) <= accel * (1 + REL) + 1e-12, ("accel", t, s.a)
        assert _norm(s.j) <= jerk * (1 + REL) + 1e-12, ("jerk", t, s.j)
    # continuity of p, v, a at every segment boundary and at the end
    eps = 1e-9
    for t in bps[1:] + [T]:
        left, right = tr.sample(t - eps), tr.sample(t)
        for k in range(3):
            assert math.dist(left[k], right[k]) <= 1e-7, ("jump", "pva"[k], t, left[k], right[k])
    # v = p', a = v', j = a' by central differences inside segments
    ends = bps[1:] + [T]
    for t0, t1 in zip(bps, ends):
        if t1 - t0 > 4 * h:
            tm = 0.5 * (t0 + t1)
            m, s, p = tr.sample(tm - h), tr.sample(tm), tr.sample(tm + h)
            for i in range(3):
                assert abs((p.p[i] - m.p[i]) / (2 * h) - s.v[i]) <= jerk * h * h + 1e-9
                assert abs((p.v[i] - m.v[i]) / (2 * h) - s.a[i]) <= 1e-7
                assert abs((p.a[i] - m.a[i]) / (2 * h) - s.j[i]) <= 1e-7
    # ... and across boundaries on a coarse grid (j jumps: a' only to J h)
    for k in range(1, 200):
        t = T * k / 200
        if h < t < T - h:
            m, s, p = tr.sample(t - h), tr.sample(t), tr.sample(t + h)
            for i in range(3):
                assert abs((p.p[i] - m.p[i]) / (2 * h) - s.v[i]) <= jerk * h * h + 1e-9
                assert abs((p.v[i] - m.v[i]) / (2 * h) - s.a[i]) <= 2 * jerk * h + 1e-7
    # ends exactly at rest at the goal, and stays there
    for t in (T, T + 1.0, T + 1e6):
        assert tr.sample(t) == RefState(tuple(map(float, goal)), ZERO, ZERO, ZERO)


# ------------------------------------------------------------------ closed forms
def test_long_leg_is_the_seven_segment_profile():
    L, V, A, J = 40.0, LIM.speed, LIM.accel, LIM.jerk
    tr = plan((0, 0, -5), ZERO, ZERO, (L, 0, -5), LIM)
    assert tr.duration == pytest.approx(L / V + V / A + A / J, rel=1e-12)
    assert (tr.max_speed, tr.max_accel, tr.max_jerk) == pytest.approx((V, A, J), rel=1e-12)
    jerks = [tr.sample(t + 1e-6).j[0] for t in tr.breakpoints]
    assert jerks == pytest.approx([J, 0, -J, 0, -J, 0, J], abs=1e-12)
    tj, ta = A / J, V / A - A / J
    assert list(tr.breakpoints) == pytest.approx(
        [0, tj, tj + ta, 2 * tj + ta, tr.duration - 2 * tj - ta, tr.duration - tj - ta, tr.duration - tj], abs=1e-9)
    assert tr.limited is None and tr.notes == ()
    check(tr, (L, 0, -5))


def test_short_leg_reaching_accel_but_not_cruise():
    L, A, J = 6.0, LIM.accel, LIM.jerk           # needs < V (V/A + A/J) = 15 m, > 2 A^3/J^2 = 1 m
    vp = A / 2 * (math.sqrt(A * A / J / J + 4 * L / A) - A / J)
    tr = plan(ZERO, ZERO, ZERO, (L, 0, 0), LIM)
    assert tr.duration == pytest.approx(2 * (vp / A + A / J), rel=1e-9)
    assert tr.max_speed == pytest.approx(vp, rel=1e-9)
    assert tr.max_accel == pytest.approx(A, rel=1e-9)
    assert any("too short" in n for n in tr.notes)
    check(tr, (L, 0, 0))


def test_short_leg_reaching_neither():
    L, J = 0.2, LIM.jerk                          # < 2 A^3 / J^2 = 1 m: four jerk segments
    tr = plan(ZERO, ZERO, ZERO, (0, -L, 0), LIM)
    tau = (L / (2 * J)) ** (1 / 3)
    assert tr.duration == pytest.approx(4 * tau, rel=1e-9)
    assert tr.max_accel == pytest.approx(J * tau, rel=1e-9)
    assert tr.max_speed == pytest.approx(J * tau * tau, rel=1e-9)
    check(tr, (0, -L, 0))


@pytest.mark.parametrize("goal, cruise", [((0, 0, -20), 1.0), ((0, 40, 0), 5.0),
                                          ((30, 0, 10), 1.0 / math.sin(math.atan2(10, 30))),
                                          ((60, 0, -1), 5.0 / math.cos(math.atan2(1, 60)))])
def test_the_speed_limit_of_a_direction(goal, cruise):
    """Vertical legs at vertical_speed, horizontal ones at speed, oblique ones at the tighter."""
    tr = plan(ZERO, ZERO, ZERO, goal, LIM)
    assert tr.cruise_speed == pytest.approx(cruise, rel=1e-12)
    assert tr.max_speed == pytest.approx(cruise, rel=1e-9)
    u = tuple(g / _norm(goal) for g in goal)
    assert direction_speed(u, LIM.speed, LIM.vertical_speed) == pytest.approx(cruise, rel=1e-12)
    check(tr, goal)


# ------------------------------------------------------------------ degenerate cases
def test_zero_length_legs():
    tr = plan((1, 2, -3), ZERO, ZERO, (1, 2, -3), LIM)
    assert tr.duration == 0.0 and tr.sample(0.0) == tr.sample(5.0) == RefState((1.0, 2.0, -3.0), ZERO, ZERO, ZERO)
    # moving or accelerating through the goal: it stops, comes back, ends at rest on it
    for v0, a0 in (((3, 0, 0), ZERO), (ZERO, (1.5, 0, 0)), ((2, 1, -0.5), (0.5, -1, 0.2))):
        tr = plan((1, 2, -3), v0, a0, (1, 2, -3), LIM)
        assert tr.duration > 0
        assert tr.start.v == pytest.approx(v0, abs=1e-12) and tr.start.a == pytest.approx(a0, abs=1e-12)
        check(tr, (1, 2, -3), vh=max(LIM.speed, _norm(v0) + 1), vz=max(LIM.vertical_speed, _norm(v0) + 1))


@pytest.mark.parametrize("lim", [TrajectoryLimits(1e-3, 1e-3, 1e-3, 1e-3), TrajectoryLimits(1e3, 1e3, 1e4, 1e6),
                                 TrajectoryLimits(5, 1, 1e-4, 100.0), TrajectoryLimits(5, 1, 100.0, 1e-3)])
def test_extreme_limits_stay_finite(lim):
    for goal in ((1e-9, 0, 0), (0.3, 0.1, -0.2), (1e4, -1e4, 0)):
        tr = plan(ZERO, ZERO, ZERO, goal, lim)
        assert math.isfinite(tr.duration) and tr.duration >= 0
        T = tr.duration
        for k in range(101):
            s = tr.sample(T * k / 100)
            assert all(math.isfinite(x) for x in (*s.p, *s.v, *s.a, *s.j))
            assert _norm(s.a) <= lim.accel * (1 + REL) and _norm(s.j) <= lim.jerk * (1 + REL)
        assert tr.sample(T).p == tuple(float(g) for g in goal)


@pytest.mark.parametrize("field", ["speed", "vertical_speed", "accel", "jerk"])
@pytest.mark.parametrize("bad", [0, -1.0, math.nan, math.inf, "2", True, None])
def test_invalid_limits_name_the_limit(field, bad):
    with pytest.raises(ValueError, match=rf"TrajectoryLimits\.{field}: must be a finite number > 0"):
        TrajectoryLimits(**{field: bad})


def test_invalid_plan_arguments():
    with pytest.raises(ValueError, match=r"plan\.speed"):
        plan(ZERO, ZERO, ZERO, (1, 0, 0), LIM, speed=0.0)
    with pytest.raises(ValueError, match=r"plan\.accel_budget"):
        plan(ZERO, ZERO, ZERO, (1, 0, 0), LIM, accel_budget=-1.0)
    with pytest.raises(ValueError, match=r"plan\.drag"):
        plan(ZERO, ZERO, ZERO, (1, 0, 0), LIM, accel_budget=3.0, drag=math.nan)
    with pytest.raises(ValueError, match="goal"):
        plan(ZERO, ZERO, ZERO, (1, math.nan, 0), LIM)
    with pytest.raises(ValueError, match="v0"):
        plan(ZERO, (1, 2), ZERO, (1, 0, 0), LIM)
    with pytest.raises(ValueError, match="limits"):
        plan(ZERO, ZERO, ZERO, (1, 0, 0), {"speed": 1})
    with pytest.raises(ValueError, match="NaN"):
        plan(ZERO, ZERO, ZERO, (1, 0, 0), LIM).sample(math.nan)
    p = Planner(ZERO, LIM)
    with pytest.raises(ValueError, match=r"plan\.speed"):
        p.set_goal((1, 0, 0), speed=-2.0)
    assert p.goal == (0.0, 0.0, 0.0) and p.speed is None          # a refused goal changes nothing


# ------------------------------------------------------------------ properties
coord = st.floats(-40, 40, allow_nan=False)
limits = st.builds(TrajectoryLimits, st.floats(0.5, 10), st.floats(0.3, 3), st.floats(0.5, 5), st.floats(0.5, 20))


@PROPS
@given(goal=st.tuples(coord, coord, st.floats(-15, 15)), lim=limits)
def test_legs_from_rest(goal, lim):
    tr = plan(ZERO, ZERO, ZERO, goal, lim)
    check(tr, goal, lim)
    if tr.duration > 0:                       # the straight line
        for k in range(1, 20):
            p = tr.sample(tr.duration * k / 20).p
            cross = math.dist(p, tuple(x * _norm(p) / _norm(goal) for x in goal)) if _norm(p) > 0 else 0.0
            assert cross <= 1e-9 * (1 + _norm(goal))


@PROPS
@given(goal1=st.tuples(coord, coord, st.floats(-15, 0)), goal2=st.tuples(coord, coord, st.floats(-15, 0)),
       frac=st.floats(0.0, 1.0), lim=limits)
def test_replan_from_the_planners_own_state_keeps_every_limit(goal1, goal2, frac, lim):
    """A new target mid-leg (GCS): continuous p, v, a at the switch, then all limits exactly."""
    first = plan((0, 0, -5), ZERO, ZERO, goal1, lim)
    t1 = frac * first.duration
    s1 = first.sample(t1)
    second = plan(s1.p, s1.v, s1.a, goal2, lim)
    for k in range(3):
        assert second.start[k] == pytest.approx(s1[k], abs=1e-9)
    check(second, goal2, lim)
    # and a second switch inside the first re-plan (a blend or a brake)
    s2 = second.sample(0.37 * second.duration)
    third = plan(s2.p, s2.v, s2.a, goal1, lim)
    for k in range(3):
        assert third.start[k] == pytest.approx(s2[k], abs=1e-9)
    check(third, goal1, lim)


@PROPS
@given(goal=st.tuples(coord, coord, st.floats(-15, 15)),
       v0=st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(-3, 3)),
       a0=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)))
def test_arbitrary_start_states(goal, v0, a0):
    """From any state: continuous start, |a| <= max(A, |a0|), |j| <= J, at rest at the goal; the
    speed may exceed a limit only as far as the start forces (module docstring, section 4)."""
    tr = plan((1, -2, -5), v0, a0, goal, LIM)
    assert tr.start.p == pytest.approx((1, -2, -5), abs=1e-12)
    assert tr.start.v == pytest.approx(v0, abs=1e-9) and tr.start.a == pytest.approx(a0, abs=1e-9)
    forced = _norm(v0) + 1.5 * _norm(a0) ** 2 / LIM.jerk
    check(tr, goal, vh=max(LIM.speed, forced), vz=max(LIM.vertical_speed, math.sqrt(3) * forced),
          accel=max(LIM.accel, _norm(a0)))
    assert tr.max_speed <= max(math.hypot(LIM.speed, LIM.vertical_speed), forced) * (1 + 1e-6)


# ------------------------------------------------------------------ the stepper
def test_stepper_reproduces_sample():
    p = Planner((0, 0, -5), LIM)
    assert p.set_goal((30, 10, -8))
    dt, t, switched = 0.004, 0.0, False
    tr = p.trajectory
    while not p.at_goal:
        s = p.step(dt)
        t += dt
        ref = tr.sample(t)
        for k in range(4):
            assert s[k] == pytest.approx(ref[k], abs=1e-9)
        if t >= 4.0 and not switched:           # re-plan mid-leg: a new trajectory from here
            assert p.set_goal((-10, 25, -6))
            tr, t, switched = p.trajectory, 0.0, True
            assert len(tr.breakpoints) > 7      # unload / blend pieces
    assert switched and p.p == (-10.0, 25.0, -6.0) and p.v == ZERO and p.a == ZERO and p.j == ZERO
    assert p.distance_to_goal == 0.0
    assert not p.set_goal((-10, 25, -6))       # the same target again (a GCS repeating): no-op


@pytest.mark.parametrize("new_goal", [(40, 30, -5), (40, -20, -5), (-10, 0, -5), (20, 0, -12), (45, 0, -5)])
@pytest.mark.parametrize("t_switch", [0.8, 2.0, 6.0])
def test_replan_mid_leg_is_continuous_at_250_hz(new_goal, t_switch):
    """90, 45-ish, reverse, climbing and along-line re-plans, while accelerating (0.8 s, 2 s)
    and at cruise (6 s): per-sample increments bounded by the limits (no jump in p, v, a)."""
    p = Planner((0, 0, -5), LIM)
    p.set_goal((40, 0, -5))
    dt = 0.004
    prev = p.state
    vmax = math.hypot(LIM.speed, LIM.vertical_speed)
    for k in range(int(60 / dt)):
        if k == int(t_switch / dt):
            p.set_goal(new_goal)
            for k in range(3):                    # re-planning does not move the reference
                assert p.state[k] == pytest.approx(prev[k], abs=1e-12)
        s = p.step(dt)
        assert math.dist(s.p, prev.p) <= vmax * dt * (1 + REL)
        assert math.dist(s.v, prev.v) <= LIM.accel * dt * (1 + REL)
        assert math.dist(s.a, prev.a) <= LIM.jerk * dt * (1 + REL)
        assert _hyp(s.v) <= LIM.speed * (1 + REL) and abs(s.v[2]) <= LIM.vertical_speed * (1 + REL)
        assert _norm(s.a) <= LIM.accel * (1 + REL) and _norm(s.j) <= LIM.jerk * (1 + REL)
        prev = s
        if p.at_goal:
            break
    assert p.at_goal and p.p == tuple(map(float, new_goal))


def test_planner_bookkeeping():
    p = Planner((1, 2, -3), LIM)
    assert p.at_goal and p.goal == (1.0, 2.0, -3.0) and p.p == (1.0, 2.0, -3.0)
    for bad in (0.0, -1.0, math.nan, math.inf):
        assert p.step(bad) == p.state
    p.set_goal((11, 2, -3))
    for _ in range(100):
        p.step(0.01)
    assert 0 < p.distance_to_goal < 10 and not p.at_goal
    p.reset((0, 0, -3))                           # at rest there, still heading for the goal
    assert p.p == (0.0, 0.0, -3.0) and p.v == ZERO and p.a == ZERO and p.goal == (11.0, 2.0, -3.0)
    p.step(1.0)                                   # dt is capped at max_dt like ReferenceShaper's
    assert p.t == pytest.approx(0.1)
    # a new limit mid-leg (the landing's slower descent): continuous, then within it
    p.set_goal((0, 0, 10))
    for _ in range(500):
        p.step(0.01)
    assert p.v[2] == pytest.approx(LIM.vertical_speed)
    before = p.state
    p.set_limits(TrajectoryLimits(LIM.speed, 0.5, LIM.accel, LIM.jerk))
    for k in range(3):
        assert p.state[k] == pytest.approx(before[k], abs=1e-12)
    prev = before
    while not p.at_goal:
        s = p.step(0.004)
        assert math.dist(s.v, prev.v) <= LIM.accel * 0.004 * (1 + REL)
        assert abs(s.v[2]) <= LIM.vertical_speed * (1 + REL)
        prev = s
        if p.t > 1.0:
            assert abs(s.v[2]) <= 0.5 * (1 + REL)
    assert p.p == (0.0, 0.0, 10.0)


# ------------------------------------------------------------------ budget, missions
def test_accel_above_the_budget_is_limited_and_said():
    tr = plan(ZERO, ZERO, ZERO, (30, 0, 0), TrajectoryLimits(5, 1, 3.0, 6.0), accel_budget=2.0)
    assert tr.max_accel == pytest.approx(2.0, rel=1e-12) and tr.accel_limit == 2.0
    assert tr.limited == "accel 3.00 m/s^2 limited to 2.00 m/s^2 by the accel budget"
    assert plan(ZERO, ZERO, ZERO, (30, 0, 0), LIM, accel_budget=5.0).limited is None


MISSION = [Waypoint(60, 0, -5, 0.0, 3.0), Waypoint(60, 60, -5, 0.0, 5.0),
           Waypoint(0, 60, -5, 0.0, 8.0), Waypoint(0, 0, -5, 0.0, None)]


def fly(planner, waypoints, dt=0.004):
    """Each leg's (peak speed, trajectory) flown by the stepper."""
    out = []
    for wp in waypoints:
        planner.set_goal(wp.p, speed=wp.speed)
        tr, peak, worst = planner.trajectory, 0.0, 0.0
        while not planner.at_goal:
            s = planner.step(dt)
            peak = max(peak, _norm(s.v))
            worst = max(worst, _norm(s.a) + planner.drag * _norm(s.v) ** 2)
        out.append((peak, worst, tr))
    return out


def test_mission_at_3_5_and_8_m_s_reaches_each_cruise():
    legs = fly(Planner((0, 0, -5), LIM), MISSION)
    for (peak, _, tr), want in zip(legs, (3.0, 5.0, 8.0, LIM.speed)):
        assert peak == pytest.approx(want, rel=1e-6) and tr.limited is None


def test_mission_with_drag_and_budget_slows_down_and_says_so():
    """|a_ref| + c |v_ref|^2 never exceeds the budget: A gives way first, then the cruise."""
    c, budget = 0.02, 2.0
    legs = fly(Planner((0, 0, -5), LIM, accel_budget=budget, drag=c), MISSION)
    for (peak, worst, tr), want in zip(legs, (3.0, 5.0, 8.0, LIM.speed)):
        assert worst <= budget * (1 + REL)
        assert peak == pytest.approx(tr.cruise_speed, rel=1e-6)
        if tr.cruise_speed < want - 1e-9:
            assert f"cruise {want:.1f} m/s limited to {tr.cruise_speed:.1f} m/s" in tr.limited
        else:
            assert tr.cruise_speed == want
    assert legs[2][2].cruise_speed == pytest.approx(math.sqrt((budget - LIM.accel / 2) / c))
    assert "accel 2.00 m/s^2 limited to 1.50 m/s^2" in legs[1][2].limited


def test_waypoint_speed_in_missions():
    wps = mission_from_dict({"waypoint": [{"n": 1, "e": 2, "alt": 5, "speed": 8}, {"n": 0, "e": 0, "d": -4}]})
    assert wps == [Waypoint(1, 2, -5, 0.0, 8.0), Waypoint(0, 0, -4, 0.0, None)]
    for bad, why in ((0, "range"), (-3.0, "range"), (15.5, "range"), (math.nan, "finite"), ("fast", "finite"),
                     (True, "finite")):
        with pytest.raises(ValueError, match=r"waypoint\[0\]\.speed: must be a finite number in \(0, 15\] m/s"
                           if why == "range" else rf"waypoint\[0\]\.speed: must be a finite number"):
            mission_from_dict({"waypoint": [{"n": 1, "e": 2, "d": -1, "speed": bad}]})
