"""sitl_stub --autopilot ardupilot: what the daemon's ArduPilot dialect relies on (docs/ardupilot.md)."""
from __future__ import annotations

import time

import pytest
from pymavlink import mavutil

from sitl_fixtures import command, drain, set_interval, sitl, stream_setpoints, wait_msg, wait_sim  # noqa: F401
from sitl_stub.ardupilot import ArduCopterVehicle, GUIDED, LOITER, STABILIZE
from sitl_stub.sim import SimConfig, Simulation

pytestmark = [pytest.mark.timeout(60)]
M = mavutil.mavlink


@pytest.mark.e2e
def test_identity_no_streams_until_requested_origin_and_arming(sitl):
    stub = sitl("--autopilot", "ardupilot", "--speed", "4", "--ekf-delay", "3.0", "--arm-delay", "5.0")
    comp = stub.companion()
    hb = wait_msg(comp, "HEARTBEAT")
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == STABILIZE and comp.flightmode == "STABILIZE"
    # Only HEARTBEAT (and STATUSTEXT) until asked.
    seen = set()
    deadline = time.monotonic() + 0.25
    while time.monotonic() < deadline:
        m = comp.recv_match(blocking=True, timeout=0.1)
        if m:
            seen.add(m.get_type())
    assert seen <= {"HEARTBEAT", "STATUSTEXT"}, seen
    # Arming refused with ArduPilot's text until the estimator is ready.
    assert command(comp, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert wait_msg(comp, "STATUSTEXT", 2, cond=lambda m: m.text == "Arm: Need Position Estimate")
    # Every SET_MESSAGE_INTERVAL is acknowledged; rates honoured.
    assert set_interval(comp, M.MAVLINK_MSG_ID_HIGHRES_IMU, 100) == M.MAV_RESULT_ACCEPTED
    assert set_interval(comp, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50) == M.MAV_RESULT_ACCEPTED
    assert set_interval(comp, 12345, 10) == M.MAV_RESULT_ACCEPTED
    imu = [wait_msg(comp, "HIGHRES_IMU", 2) for _ in range(20)]
    dt = (imu[-1].time_usec - imu[0].time_usec) / 19 * 1e-6
    assert dt == pytest.approx(0.01, rel=0.05)
    assert abs(imu[-1].xmag) > 1e4 or abs(imu[-1].zmag) > 1e4  # the x1000 milligauss quirk
    lp = wait_msg(comp, "LOCAL_POSITION_NED", 5)
    assert lp is not None and lp.time_boot_ms >= 3000  # only once the EKF has an origin
    while wait_msg(comp, "HIGHRES_IMU").time_usec < 5.1e6:
        pass
    assert command(comp, M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    assert wait_msg(comp, "HEARTBEAT", 3, cond=lambda m: m.custom_mode == GUIDED) and comp.flightmode == "GUIDED"
    assert command(comp, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert command(comp, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == M.MAV_RESULT_ACCEPTED
    assert wait_msg(comp, "LOCAL_POSITION_NED", 10, cond=lambda m: m.z < -2.5)
    assert command(comp, M.MAV_CMD_DO_SET_MODE, 1, 9) == M.MAV_RESULT_ACCEPTED  # LAND
    assert wait_msg(comp, "HEARTBEAT", 20, cond=lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


@pytest.mark.e2e
def test_thrust_is_climb_rate_unless_guid_options_8(sitl):
    stub = sitl("--autopilot", "ardupilot", "--speed", "5", "--ekf-delay", "0.2", "--arm-delay", "0.3")
    comp = stub.companion()
    wait_msg(comp, "HEARTBEAT")
    set_interval(comp, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50)
    set_interval(comp, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 50)
    wait_sim(comp, 0.5)
    # Outside GUIDED: ignored silently (no ACK, no effect).
    stream_setpoints(comp, 0.3, thrust=0.9)
    assert wait_msg(comp, "COMMAND_ACK", 0.2) is None
    assert command(comp, M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    assert command(comp, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    # Climb-rate reading: 0.5 = hold, never takes off.
    stream_setpoints(comp, 1.5, thrust=0.5)
    lp = wait_msg(comp, "LOCAL_POSITION_NED", 2)
    assert abs(lp.z) < 0.3
    # 0.7 -> climb at 0.4 * 2.5 = 1.0 m/s.
    stream_setpoints(comp, 2.0, thrust=0.7)
    lp = wait_msg(comp, "LOCAL_POSITION_NED", 2)
    assert -lp.vz == pytest.approx(1.0, abs=0.3)
    # GUID_OPTIONS = 8: thrust is thrust; 0.75 (> hover 0.5) accelerates upward strongly.
    comp.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8, M.MAV_PARAM_TYPE_INT32)
    assert wait_msg(comp, "PARAM_VALUE", 2, cond=lambda m: m.param_id == "GUID_OPTIONS").param_value == 8
    stream_setpoints(comp, 1.0, thrust=0.75)
    lp = wait_msg(comp, "LOCAL_POSITION_NED", 2)
    assert -lp.vz > 3.0
    # GUID_TIMEOUT: 3 s after the last command it levels and holds altitude.
    stream_setpoints(comp, 0.5, rates=(0.3, 0.0, 0.0), thrust=0.5)
    wait_sim(comp, 4.0)
    aq = wait_msg(comp, "ATTITUDE_QUATERNION", 2)
    lp = wait_msg(comp, "LOCAL_POSITION_NED", 2)
    assert abs(aq.q2) < 0.02 and abs(lp.vz) < 0.3


def test_guid_timeout_levels_pure():
    s = Simulation(SimConfig(autopilot="ardupilot", ekf_origin_delay=0.1, arm_ready_delay=0.1))
    v: ArduCopterVehicle = s.vehicle
    s.run_for(0.2)
    assert v.set_mode(GUIDED, s.t) == 0 and v.command(400, [1], s.t) == 0
    v.params.set("GUID_OPTIONS", 8)
    for _ in range(250):
        v.on_attitude_target(s.t, 128, (1, 0, 0, 0), (0, 0, 0), 0.7)
        s.tick()
    assert s.plant.p[2] < -1.0
    v.on_attitude_target(s.t, 128, (1, 0, 0, 0), (0.5, 0, 0), 0.5)
    s.run_for(0.5)
    assert abs(s.plant.quat[1]) > 0.05  # rolling on the last command
    s.run_for(4.0)
    assert abs(s.plant.quat[1]) < 0.01 and abs(s.plant.v[2]) < 0.3  # levelled, holding altitude
    assert v.set_mode(LOITER, s.t) == 0 and v.heartbeat()[1] == LOITER
