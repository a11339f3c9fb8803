import math

from vtol_offboard.reference import Geofence
from vtol_offboard.safety import Action, Reason, SafetyInputs, SafetyMonitor, finite_command

M = SafetyMonitor(imu_timeout_s=0.05, position_timeout_s=0.3, heartbeat_timeout_s=3.0,
                  geofence=Geofence(north=(-10, 10), east=(-10, 10), down=(-20, 1), margin_m=1))


def inp(**kw):
    base = dict(now=10.0, commanding=True, last_imu=9.996, last_position=9.98, position=(0, 0, -5),
                in_control_mode=True, wall_now=100.0, last_heartbeat_wall=99.5)
    base.update(kw)
    return SafetyInputs(**base)


def test_nominal_ok():
    assert M.check(inp()).ok


def test_imu_and_position_timeouts():
    assert M.check(inp(last_imu=10.0 - 0.049)).ok
    d = M.check(inp(last_imu=10.0 - 0.051))
    assert d.reason is Reason.IMU_STALE and d.action is Action.HOLD
    assert M.check(inp(last_position=10.0 - 0.299)).ok
    assert M.check(inp(last_position=10.0 - 0.301)).reason is Reason.POSITION_STALE
    assert M.check(inp(last_imu=None)).reason is Reason.IMU_STALE


def test_not_commanding_only_link_matters():
    assert M.check(inp(commanding=False, last_imu=0.0, in_control_mode=False)).ok
    d = M.check(inp(commanding=False, last_heartbeat_wall=96.0))
    assert d.reason is Reason.LINK_LOST and d.action is Action.RECONNECT


def test_takeover_stops_without_mode_command():
    d = M.check(inp(in_control_mode=False))
    assert d.reason is Reason.TAKEOVER and d.action is Action.STOP


def test_non_finite_geofence_bad_samples():
    assert M.check(inp(non_finite="IMU")).reason is Reason.NON_FINITE
    assert M.check(inp(position=(math.nan, 0, 0))).reason is Reason.NON_FINITE
    assert M.check(inp(position=(12, 0, -5))).reason is Reason.GEOFENCE
    assert M.check(inp(bad_samples=6)).reason is Reason.BAD_SAMPLES
    land = SafetyMonitor(action="land")
    assert land.check(inp(non_finite="x")).action is Action.LAND


def test_finite_command():
    assert finite_command((0, 0, 0), 0.5)
    assert not finite_command((math.nan, 0, 0), 0.5)
    assert not finite_command((0, 0, 0), math.inf)
    assert not finite_command((0, 0, 0), 1.5)
    assert not finite_command((0, 0), 0.5)


def test_default_timeouts_come_from_the_real_streams():
    """docs/failsafes.md: healthy real stacks showed arrival gaps up to 213 ms on this loaded
    machine (none on their own clocks over 28 ms); the defaults keep a margin over that and still
    fire well before PX4's own offboard-loss failsafe (COM_OF_LOSS_T, 1 s)."""
    from vtol_offboard.config import Config
    f = Config().failsafe
    worst_gap = 0.213
    assert 1.4 * worst_gap <= f.imu_timeout_s < 1.0 / 3, f.imu_timeout_s
    assert 2.0 * worst_gap <= f.position_timeout_s < 1.0, f.position_timeout_s
    m = SafetyMonitor()
    assert (m.imu_timeout_s, m.position_timeout_s) == (f.imu_timeout_s, f.position_timeout_s)
