"""sitl_stub, PX4 personality, over UDP: identity, streams, modes, arming, offboard rules."""
from __future__ import annotations

import time

import pytest
from pymavlink import mavutil

from sitl_fixtures import command, send_rates, set_interval, sitl, stream_setpoints, wait_msg  # noqa: F401

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(60)]

M = mavutil.mavlink


def _rate(conn, mtype: str, seconds: float, time_field: str = "time_boot_ms", scale: float = 1e-3) -> float:
    """Message rate in simulation time (from the messages' own timestamps)."""
    t = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = conn.recv_match(type=mtype, blocking=True, timeout=0.2)
        if m is not None:
            t.append(getattr(m, time_field) * scale)
    assert len(t) > 3, f"no {mtype}"
    return (len(t) - 1) / (t[-1] - t[0])


def test_identity_heartbeat_and_default_streams(sitl):
    stub = sitl("--speed", "4")
    comp = stub.companion()
    hb = wait_msg(comp, "HEARTBEAT")
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert comp.flightmode == "POSCTL"
    assert (hb.custom_mode >> 16) & 0xFF == 3
    assert comp.WIRE_PROTOCOL_VERSION == "2.0" or hb.get_msgbuf()[0] == 0xFD
    ss = wait_msg(comp, "SYS_STATUS")
    for bit in (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, M.MAV_SYS_STATUS_SENSOR_3D_MAG,
                M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_PREARM_CHECK):
        assert ss.onboard_control_sensors_present & bit and ss.onboard_control_sensors_health & bit
    es = wait_msg(comp, "EXTENDED_SYS_STATE")
    assert es.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    imu = _rate(comp, "HIGHRES_IMU", 0.5, "time_usec", 1e-6)
    assert 240 < imu < 260
    lp = _rate(comp, "LOCAL_POSITION_NED", 0.5)
    assert 45 < lp < 55
    # Ground truth only on request.
    assert wait_msg(comp, "HIL_STATE_QUATERNION", 0.5) is None
    for t in ("GLOBAL_POSITION_INT", "ATTITUDE_QUATERNION", "GPS_RAW_INT", "BATTERY_STATUS", "ATTITUDE_TARGET", "HOME_POSITION"):
        assert wait_msg(comp, t, 3.0) is not None, t
    imu = wait_msg(comp, "HIGHRES_IMU")
    assert abs(imu.zacc + 9.81) < 0.3 and imu.fields_updated & 0b111111111 in (0b111111111, 0b111111)


def test_message_interval_autopilot_version_timesync_params(sitl):
    stub = sitl("--speed", "4")
    comp = stub.companion()
    wait_msg(comp, "HEARTBEAT")
    assert set_interval(comp, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 50) == M.MAV_RESULT_ACCEPTED
    hil = wait_msg(comp, "HIL_STATE_QUATERNION", 2.0)
    assert hil is not None and abs(hil.attitude_quaternion[0] - 1.0) < 1e-3
    assert 45 < _rate(comp, "HIL_STATE_QUATERNION", 0.5, "time_usec", 1e-6) < 55
    assert set_interval(comp, M.MAVLINK_MSG_ID_HIGHRES_IMU, 100) == M.MAV_RESULT_ACCEPTED
    time.sleep(0.05)
    assert 95 < _rate(comp, "HIGHRES_IMU", 0.5, "time_usec", 1e-6) < 105
    assert set_interval(comp, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0) == M.MAV_RESULT_ACCEPTED  # disable? no: 0 = default
    assert command(comp, 511, M.MAVLINK_MSG_ID_ATTITUDE_TARGET, -1) == M.MAV_RESULT_ACCEPTED
    time.sleep(0.1)
    comp.port.setblocking(False)
    while comp.recv_match(blocking=False) is not None:
        pass
    assert wait_msg(comp, "ATTITUDE_TARGET", 0.5) is None
    assert command(comp, 512, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    av = wait_msg(comp, "AUTOPILOT_VERSION", 2.0)
    assert av is not None and av.flight_sw_version >> 24 == 1 and (av.flight_sw_version >> 16) & 0xFF == 15
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    comp.mav.timesync_send(0, 123456789)
    ts = wait_msg(comp, "TIMESYNC", 2.0, cond=lambda m: m.ts1 == 123456789)
    assert ts is not None and ts.tc1 > 0
    comp.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    pv = wait_msg(comp, "PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert pv is not None and pv.param_value == pytest.approx(1.0)
    comp.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.5, M.MAV_PARAM_TYPE_REAL32)
    pv = wait_msg(comp, "PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert pv.param_value == pytest.approx(0.5)
    comp.mav.param_request_list_send(1, 1)
    names = set()
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        m = comp.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if m:
            names.add(m.param_id)
            if len(names) == m.param_count:
                break
    assert {"COM_OF_LOSS_T", "MPC_THR_HOVER", "SIM_IMU_RATE", "SIM_FLT_GPS_LOSS"} <= names
    # Unknown commands are acknowledged too.
    assert command(comp, 31000) == M.MAV_RESULT_UNSUPPORTED


def test_offboard_denied_without_stream_then_flies_and_fails_safe(sitl):
    stub = sitl("--speed", "4")
    comp = stub.companion()
    wait_msg(comp, "HEARTBEAT")
    assert command(comp, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert wait_msg(comp, "HEARTBEAT", 3, cond=lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    offboard = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
    assert command(comp, M.MAV_CMD_DO_SET_MODE, *offboard) == M.MAV_RESULT_DENIED
    # A stream that ignores thrust does not count (type_mask bit 6).
    stream_setpoints(comp, 1.5, thrust=0.0, type_mask=128 | 64)
    assert command(comp, M.MAV_CMD_DO_SET_MODE, *offboard) == M.MAV_RESULT_DENIED
    # A setpoint with thrust within COM_OF_LOSS_T (PX4's offboardCheck.cpp): accepted.
    stream_setpoints(comp, 0.1, thrust=0.75)
    assert command(comp, M.MAV_CMD_DO_SET_MODE, *offboard) == M.MAV_RESULT_ACCEPTED
    hb = wait_msg(comp, "HEARTBEAT", 3, cond=lambda m: (m.custom_mode >> 16) & 0xFF == 6)
    assert hb is not None
    assert hb.base_mode & M.MAV_MODE_FLAG_AUTO_ENABLED and hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
    assert comp.flightmode == "OFFBOARD"
    stream_setpoints(comp, 1.5, thrust=0.75)
    lp = wait_msg(comp, "LOCAL_POSITION_NED", 2)
    assert lp.z < -1.0 and lp.vz < -0.5  # climbing on thrust 0.75 (hover 0.5)
    # Stop the setpoints: after COM_OF_LOSS_T (1 s) PX4 holds (AUTO.LOITER).
    hb = wait_msg(comp, "HEARTBEAT", 5, cond=lambda m: (m.custom_mode >> 16) & 0xFF == 4 and (m.custom_mode >> 24) == 3)
    assert hb is not None and comp.flightmode == "LOITER"
    st = wait_msg(comp, "STATUSTEXT", 0.1)  # already consumed most likely; the mode is the proof
    assert command(comp, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    hb = wait_msg(comp, "HEARTBEAT", 3, cond=lambda m: (m.custom_mode >> 24) == 6)
    assert comp.flightmode == "LAND"


def test_arming_refused_without_position(sitl):
    stub = sitl("--speed", "10", "--fault", "gps_loss@0")
    comp = stub.companion()
    # EKF2_NOAID_TOUT (5 s) after the GPS loss the position is invalid.
    ss = wait_msg(comp, "SYS_STATUS", 5, cond=lambda m: not m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
    assert ss is not None and not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
    assert command(comp, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_DENIED
    st = wait_msg(comp, "STATUSTEXT", 2, cond=lambda m: "Preflight Fail" in m.text)
    assert st is not None
    gps = wait_msg(comp, "GPS_RAW_INT")
    assert gps.fix_type <= 1 and gps.satellites_visible == 0
    # Forced arming (param2 = 21196) bypasses the checks, as PX4.
    assert command(comp, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == M.MAV_RESULT_ACCEPTED


def test_auto_takeoff_hold_land_and_auto_disarm(sitl):
    stub = sitl("--speed", "10")
    comp = stub.companion()
    wait_msg(comp, "HEARTBEAT")
    assert command(comp, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan")) == M.MAV_RESULT_ACCEPTED
    assert wait_msg(comp, "HEARTBEAT", 3, cond=lambda m: (m.custom_mode >> 24) == 2) is not None
    assert comp.flightmode == "TAKEOFF"
    lp = wait_msg(comp, "LOCAL_POSITION_NED", 10, cond=lambda m: m.z < -2.2)
    assert lp is not None
    assert wait_msg(comp, "HEARTBEAT", 5, cond=lambda m: (m.custom_mode >> 24) == 3) is not None  # LOITER after takeoff
    es = wait_msg(comp, "EXTENDED_SYS_STATE", 2)
    assert es.landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert command(comp, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    hb = wait_msg(comp, "HEARTBEAT", 20, cond=lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None
    lp = wait_msg(comp, "LOCAL_POSITION_NED", 2)
    assert abs(lp.z) < 0.3
