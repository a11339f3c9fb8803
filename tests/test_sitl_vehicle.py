"""sitl_stub.vehicle without sockets: PX4 mode encoding, offboard rules, arming, parameters."""
from __future__ import annotations

import pytest
from pymavlink import mavutil

from sitl_stub.params import ParamSpec, ParamStore, px4_params
from sitl_stub.sim import SimConfig, Simulation
from sitl_stub import vehicle as V

M = mavutil.mavlink


@pytest.mark.parametrize("nav,name", [(V.NAV_POSCTL, "POSCTL"), (V.NAV_OFFBOARD, "OFFBOARD"),
                                      (V.NAV_AUTO_LAND, "LAND"), (V.NAV_AUTO_LOITER, "LOITER"),
                                      (V.NAV_AUTO_TAKEOFF, "TAKEOFF"), (V.NAV_AUTO_RTL, "RTL"),
                                      (V.NAV_DESCEND, "LAND")])
def test_px4_heartbeat_modes_read_by_pymavlink(nav, name):
    v = V.Px4Vehicle()
    v.nav_state = nav
    base, custom, _ = v.heartbeat()
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, custom, 3, 3)
    assert mavutil.mode_string_v10(hb) == name
    assert base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if nav in (V.NAV_OFFBOARD, V.NAV_AUTO_LAND, V.NAV_AUTO_LOITER):
        assert base & (M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED) == 28
    assert V.px4_custom_mode(6) == 6 << 16 and V.px4_custom_mode(4, 6) == (4 << 16) | (6 << 24)


def _armed_sim():
    s = Simulation(SimConfig(noiseless=True))
    s.run_for(0.2)
    assert s.vehicle.command(V.MAV_CMD_COMPONENT_ARM_DISARM, [1], s.t) == V.MAV_RESULT_ACCEPTED
    return s, s.vehicle


def test_offboard_entry_needs_one_setpoint_within_com_of_loss_t():
    """PX4 offboardCheck.cpp: OFFBOARD is available once a keep-alive setpoint arrived within
    COM_OF_LOSS_T (1 s); there is no pre-stream, and a stale or thrust-less setpoint is not one."""
    s, v = _armed_sim()
    assert v.command(V.MAV_CMD_DO_SET_MODE, [1, 6, 0], s.t) == V.MAV_RESULT_DENIED   # none yet
    v.on_attitude_target(s.t, 128 | 64, (1, 0, 0, 0), (0, 0, 0), 0.3)               # thrust ignored
    assert v.command(V.MAV_CMD_DO_SET_MODE, [1, 6, 0], s.t) == V.MAV_RESULT_DENIED
    v.on_attitude_target(s.t, 128, (1, 0, 0, 0), (0, 0, 0), 0.3)
    s.run_for(1.1)                                                                  # older than 1 s
    assert v.command(V.MAV_CMD_DO_SET_MODE, [1, 6, 0], s.t) == V.MAV_RESULT_DENIED
    v.params.set("COM_OF_LOSS_T", 2.0)                                              # the parameter decides
    assert v.command(V.MAV_CMD_DO_SET_MODE, [1, 6, 0], s.t) == V.MAV_RESULT_ACCEPTED
    v.command(V.MAV_CMD_DO_SET_MODE, [1, 4, 3], s.t)                                # back to AUTO.LOITER
    v.params.set("COM_OF_LOSS_T", 1.0)
    v.on_attitude_target(s.t, 128, (1, 0, 0, 0), (0, 0, 0), 0.3)                    # one fresh setpoint
    assert v.command(V.MAV_CMD_DO_SET_MODE, [1, 6, 0], s.t) == V.MAV_RESULT_ACCEPTED
    assert v.nav_state == V.NAV_OFFBOARD


def test_setpoint_rules_px4_v115():
    s, v = _armed_sim()
    assert not v.on_attitude_target(s.t, 128 | 1 | 2, (1, 0, 0, 0), (0, 0, 0), 0.5)  # no roll/pitch rate
    last = v.sp_last_t
    assert v.on_attitude_target(s.t, 128 | 64, (1, 0, 0, 0), (0.1, 0, 0), 0.5)      # used, no keep-alive
    assert v.sp_last_t == last
    assert v.on_attitude_target(s.t, 128 | 4, (1, 0, 0, 0), (0.1, 0.2, 9.0), 0.6)   # yaw rate ignored
    assert v.sp.body_rate == (0.1, 0.2, 0.0) and v.sp.thrust == 0.6 and v.sp_last_t == s.t
    assert v.on_attitude_target(s.t, 0, (0.0, 0.0, 0.0, 2.0), (0, 0, 0), 0.5)       # attitude, normalised
    assert v.sp.kind == "attitude" and v.sp.q == (0.0, 0.0, 0.0, 1.0)
    assert v.on_position_target_local(s.t, 0b110111111000, (0, 0, -2), (0, 0, 0), 0, 0)
    assert v.sp.kind == "position"


def test_offboard_loss_holds_or_lands_without_position():
    s, v = _armed_sim()
    for _ in range(300):
        v.on_attitude_target(s.t, 128, (1, 0, 0, 0), (0, 0, 0), 0.6)
        s.tick()
    assert v.command(V.MAV_CMD_DO_SET_MODE, [1, 6, 0], s.t) == 0
    s.run_for(0.9)
    assert v.nav_state == V.NAV_OFFBOARD
    s.run_for(0.3)                            # > COM_OF_LOSS_T after the last setpoint
    assert v.nav_state == V.NAV_AUTO_LOITER and v.failsafe
    # Without a position estimate the failsafe is a descent.
    v2 = V.Px4Vehicle()
    inp = V.VehicleInputs(t=0.0, landed=False, on_ground=False, position_valid=False)
    v2.last_inputs = inp
    v2.armed = True
    v2.nav_state = V.NAV_OFFBOARD
    v2.sp_last_t = -5.0
    v2.step(inp)
    assert v2.nav_state == V.NAV_DESCEND


def test_disarm_rules_and_auto_disarm():
    s, v = _armed_sim()
    s.run_for(10.5)                           # COM_DISARM_PRFLT: armed, never took off
    assert not v.armed
    v.command(V.MAV_CMD_NAV_TAKEOFF, [0] * 7, s.t)
    s.run_for(3.0)
    assert v.armed and not s.plant.landed
    assert v.command(V.MAV_CMD_COMPONENT_ARM_DISARM, [0], s.t) == V.MAV_RESULT_DENIED  # in the air
    assert v.command(V.MAV_CMD_COMPONENT_ARM_DISARM, [0, 21196], s.t) == V.MAV_RESULT_ACCEPTED  # forced


def test_param_store():
    p = px4_params()
    assert p["COM_OF_LOSS_T"] == 1.0 and p.ptype("SIM_IMU_RATE") == 6
    assert p.set("MPC_THR_HOVER", 5.0) and p["MPC_THR_HOVER"] == 0.8  # clamped to its range
    assert not p.set("NOPE", 1)
    seen = []
    p.on_change(lambda n, val: seen.append((n, val)))
    p.set("COM_OF_LOSS_T", 0.5)
    assert seen == [("COM_OF_LOSS_T", 0.5)]
    names = [n for _, n, _, _ in p.items()]
    assert len(names) == len(set(names)) == len(p) and all(len(n) <= 16 for n in names)
    with pytest.raises(ValueError):
        ParamStore([ParamSpec("X" * 17, 0)])


def test_type_mask_128_means_body_rates_and_thrust():
    """The daemon's SET_ATTITUDE_TARGET (id 82) carries type_mask 128: bit 7 ATTITUDE_IGNORE set,
    bits 0-2 (body-rate ignore) and 6 (thrust ignore) clear, so the body rates (FRD, rad/s) and
    the normalised thrust are what is used; the stub reads it as PX4's mavlink_receiver does."""
    import types

    from vtol_offboard.link import Link

    sent = []
    # _att_packer None: the pymavlink path, which hands the message to send (the fast packer's
    # message and bytes are the same: tests/test_mavlink_fast.py)
    fake_link = types.SimpleNamespace(mav=M.MAVLink(None, srcSystem=1, srcComponent=191),
                                      target_system=1, target_component=1, send=sent.append, _att_packer=None)
    Link.attitude_target(fake_link, 1234, (0.1, -0.2, 0.3), 0.55)
    buf = sent[0].pack(fake_link.mav)
    m = M.MAVLink(None).decode(bytearray(buf))
    assert m.get_msgId() == M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET == 82
    assert m.type_mask == M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE == 128
    for bit in (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE, M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
                M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE, M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE):
        assert not m.type_mask & bit
    s, v = _armed_sim()
    assert v.on_attitude_target(s.t, m.type_mask, tuple(m.q), (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate),
                                m.thrust)
    assert v.sp.kind == "rates"
    assert v.sp.body_rate == pytest.approx((0.1, -0.2, 0.3)) and v.sp.thrust == pytest.approx(0.55)
