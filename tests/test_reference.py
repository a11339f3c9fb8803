import math

import pytest

from vtol_offboard.reference import (Geofence, MissionTracker, ReferenceShaper, Waypoint,
                                     mission_from_dict, parse_target)


def test_parse_target():
    assert parse_target("10,5,-8") == (10.0, 5.0, -8.0)
    for bad in ("10,5", "a,b,c", "1,2,nan"):
        with pytest.raises(ValueError):
            parse_target(bad)


def test_shaper_is_slowly_varying_and_arrives():
    s = ReferenceShaper((0, 0, 0), v_max=2.0, vz_max=1.0, a_max=1.0)
    s.set_goal((10, 5, -8))
    dt = 0.004
    prev_v = (0, 0, 0)
    prev_p = (0, 0, 0)
    for _ in range(int(40 / dt)):
        p = s.step(dt)
        v = tuple((a - b) / dt for a, b in zip(p, prev_p))
        assert math.hypot(v[0], v[1]) <= 2.0 + 1e-6
        assert abs(v[2]) <= 1.0 + 1e-6
        acc = math.dist(v, prev_v) / dt
        # bounded acceleration (the final snap onto the goal is below 1e-4 m)
        assert acc <= 1.0 + 1e-3 or math.dist(p, (10, 5, -8)) < 1e-4
        prev_v, prev_p = v, p
    assert s.at_goal and math.dist(s.p, (10, 5, -8)) < 1e-9


def test_geofence_clamp_and_breach():
    f = Geofence(north=(-10, 10), east=(-10, 10), down=(-20, 1), margin_m=1.0)
    assert f.clamp((50, -50, -100)) == (10, -10, -20)
    assert not f.breached((10.5, 0, -5))
    assert f.breached((11.5, 0, -5))
    assert not Geofence(enabled=False).breached((1e6, 0, 0))


def test_mission_parsing_and_errors():
    wps = mission_from_dict({"waypoint": [{"n": 1, "e": 2, "alt": 5, "hold": 3}, {"n": 0, "e": 0, "d": -4}]})
    assert wps == [Waypoint(1, 2, -5, 3), Waypoint(0, 0, -4, 0)]
    with pytest.raises(ValueError, match="exactly one of d"):
        mission_from_dict({"waypoint": [{"n": 1, "e": 2}]})
    with pytest.raises(ValueError, match="hold"):
        mission_from_dict({"waypoint": [{"n": 1, "e": 2, "d": -1, "hold": -1}]})
    with pytest.raises(ValueError, match="at least one"):
        mission_from_dict({})


def test_tracker_holds_then_advances():
    s = ReferenceShaper((0, 0, -5))
    tr = MissionTracker([Waypoint(0, 0, -5, 2.0), Waypoint(1, 0, -5, 0.0)], arrive_radius=0.2)
    t = 0.0
    while not tr.update(t, tuple(s.p), s):
        s.step(0.01)
        t += 0.01
        assert t < 10
    assert 2.0 <= t < 6.0
    assert len(tr.settle_times) == 2


def test_a_hold_restarts_when_the_vehicle_leaves_the_radius_even_slightly():
    """ "5 s within 0.2 m": an excursion to 0.25 m at 3 s into the hold starts the 5 s again."""
    s = ReferenceShaper((0, 0, -5))
    tr = MissionTracker([Waypoint(0, 0, -5, 5.0)], arrive_radius=0.2)
    t, done_at = 0.0, None
    while t < 20.0 and done_at is None:
        off = 0.25 if 3.0 <= t < 3.1 else 0.1
        if tr.update(t, (off, 0.0, -5.0), s):
            done_at = t
        t = round(t + 0.01, 2)
    assert done_at == pytest.approx(3.1 + 5.0, abs=0.011)
    assert tr.settle_times == [pytest.approx(3.1, abs=0.011)]   # the entry that lasted


def test_a_hold_that_cannot_be_met_times_out_and_the_mission_goes_on():
    # the vehicle hovers 0.3 m off the waypoint (a tolerance of 0.2 m is never met): after
    # timeout_s past the reference's arrival, the tracker gives the waypoint up and says so
    sh = ReferenceShaper((0, 0, -5))
    tr = MissionTracker([Waypoint(0, 0, -5, 5.0), Waypoint(1, 0, -5, 0.0)], arrive_radius=0.2, timeout_s=10.0)
    t, t_next = 0.0, None
    while not tr.done and t < 30.0:
        sh.step(0.1)
        p = (0.0, 0.3, -5.0) if tr.index == 0 else (1.0, 0.0, -5.0)
        tr.update(t, p, sh)
        if tr.index == 1 and t_next is None:
            t_next = t
        t += 0.1
    assert tr.done and len(tr.timeouts) == 1
    idx, best, held = tr.timeouts[0]
    assert idx == 0 and best == pytest.approx(0.3) and held == 0.0
    assert 15.0 < t_next < 15.2                  # given up just after timeout + hold, not later
    assert len(tr.settle_times) == 1             # only the waypoint that was really reached


def test_without_timeout_a_hold_waits_for_ever():
    sh = ReferenceShaper((0, 0, -5))
    tr = MissionTracker([Waypoint(0, 0, -5, 5.0)], arrive_radius=0.2)
    for i in range(3000):
        sh.step(0.1)
        tr.update(i * 0.1, (0.0, 0.3, -5.0), sh)
    assert not tr.done and not tr.timeouts


def test_hold_tolerance_widens_to_the_accuracy_the_autopilot_reports():
    from vtol_offboard.autopilot.px4 import PX4
    from vtol_offboard.autopilot.sequence import Sequencer
    from vtol_offboard.config import Config

    s = Sequencer(PX4(), Config(), [Waypoint(0, 0, -5, 1.0)])
    assert s.hold_radius == pytest.approx(0.2)                     # nothing reported: the radius
    s.on_position_accuracy(0.29)                                   # PX4 SIH's ESTIMATOR_STATUS
    assert s.hold_radius == pytest.approx(1.5 * 0.29)
    s.on_position_accuracy(0.05)                                   # a good estimate: the radius again
    assert s.hold_radius == pytest.approx(0.2)
    for bad in (math.nan, -1.0, 0.0, 1e3):                         # nonsense is ignored
        s.on_position_accuracy(bad)
        assert s.hold_radius == pytest.approx(0.2)
    off = Sequencer(PX4(), Config().with_(reference={"accuracy_factor": 0.0}), [])
    off.on_position_accuracy(0.29)
    assert off.hold_radius == pytest.approx(0.2)
    # a hold starts again beyond the tolerance plus the stated uncertainty: 0.44 + 0.44 m on PX4 SIH
    s.on_position_accuracy(0.29)
    assert s.hold_margin == pytest.approx(1.5 * 0.29)
    assert Sequencer(PX4(), Config(), []).hold_margin == 0.0        # nothing reported: strict


def test_a_hold_restarts_only_beyond_the_margin_of_an_uncertain_estimate():
    s = ReferenceShaper((0, 0, -5))
    tr = MissionTracker([Waypoint(0, 0, -5, 5.0)], arrive_radius=0.44, restart_margin=0.44)
    t, done_at = 0.0, None
    while t < 20.0 and done_at is None:
        off = 0.8 if 2.0 <= t < 2.1 else (1.0 if 4.0 <= t < 4.1 else 0.1)   # 0.8 m stays, 1.0 m restarts
        if tr.update(t, (off, 0.0, -5.0), s):
            done_at = t
        t = round(t + 0.01, 2)
    assert done_at == pytest.approx(4.1 + 5.0, abs=0.011)


def test_landing_descends_on_below_its_goal_until_the_ground_is_felt():
    """PX4 SIH on the ground: the estimate sits 0.6 m under home (above the landing goal 1 m
    under home), still reading a 0.2 m/s descent, and the land detector says in air.  The
    reference must not stop there (the law would brake and hover on the ground for ever): it
    goes on down until the accelerometer witness ends the descent."""
    from vtol_offboard.autopilot.px4 import PX4
    from vtol_offboard.autopilot.sequence import LAND_BELOW_M, Phase, Sequencer
    from vtol_offboard.config import Config

    s = Sequencer(PX4(), Config(), [Waypoint(0, 0, -5, 0.0)])
    s.home = (0.0, 0.0, 0.1)
    s.armed = True
    s.landed_state = 2                                     # MAV_LANDED_STATE_IN_AIR
    s.on_position(0.0, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0))
    s._start_land(0.0)
    assert s.phase is Phase.LAND and s.goal[2] == pytest.approx(0.1 + LAND_BELOW_M)
    t, notes, lowest_goal = 0.0, [], s.goal[2]
    while t < 40.0:
        t = round(t + 0.02, 2)
        s.step_reference(0.02)
        s.on_position(t, (0.0, 0.0, min(s.planner.p[2], 0.7)), (0.0, 0.0, 0.2))   # stuck 0.6 m under home
        notes += s.tick(t).notes
        lowest_goal = max(lowest_goal, s.goal[2])
    assert s.phase is Phase.LAND                           # no witness yet: still descending
    assert lowest_goal > 0.1 + 3 * LAND_BELOW_M            # the goal went on down
    assert sum("descending on until the ground is felt" in n[1] for n in notes) == 1   # said once
    s.ground_contact_s = s.cfg.sequence.touchdown_s       # the accelerometer feels the ground
    s.step_reference(0.02)
    s.tick(t + 0.02)
    assert s.phase is Phase.DISARM


def test_a_waypoint_is_reached_only_with_the_reference_at_rest_on_it():
    """Within 1 mm but still moving (a jerk-limited stop has ~0.02 m/s left there) is not
    reached: the next leg would start from a moving reference."""
    import types
    pl = types.SimpleNamespace(distance_to_goal=0.0005, at_goal=False, set_goal=lambda *a, **k: None)
    tr = MissionTracker([Waypoint(0, 0, -5, 0.0), Waypoint(1, 0, -5, 0.0)], arrive_radius=0.2)
    for i in range(100):
        assert not tr.update(i * 0.01, (0.0, 0.0, -5.0), pl)
    assert tr.index == 0
    pl.at_goal = True
    tr.update(1.0, (0.0, 0.0, -5.0), pl)
    assert tr.index == 1                     # at rest on it, inside the radius, hold 0: next
