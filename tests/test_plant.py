"""The plant: hover, free fall, rate loop, thrust lag, drag (Assumption 1), ground contact,
land detection, quaternion/energy sanity, the 70 % rotor fault, wind, determinism."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sitl_stub.plant import IRIS, X500, Plant, PlantState, VehicleParams, preset
from sitl_stub.wind import Gust, WindModel
from vtol_offboard.gains import GRAVITY
from vtol_offboard.geometry import quat_from_euler, rotation_mavlink

AIR = PlantState(p=(0.0, 0.0, -50.0))


def norm(v):
    return math.sqrt(sum(c * c for c in v))


# ---- presets -------------------------------------------------------------------------------
def test_presets_are_sourced_values():
    assert IRIS.mass == 1.5 and IRIS.inertia == (0.029125, 0.029125, 0.055225)
    assert IRIS.rotor_max_thrust == pytest.approx(5.84e-06 * 1100 ** 2)
    assert 1.7 < IRIS.thrust_to_weight < 2.2 and 1.7 < X500.thrust_to_weight < 2.2
    assert preset("X500") is X500
    with pytest.raises(ValueError):
        preset("nope")


@pytest.mark.parametrize("params", [IRIS, X500])
def test_allocation_inverse_reproduces_wrench(params):
    mix = np.array(params.allocation_inverse())
    wrench = np.array([14.0, 0.3, -0.2, 0.05])
    T = mix @ wrench
    pos = params.rotor_positions
    assert T.sum() == pytest.approx(14.0)
    assert sum(-y * t for (x, y), t in zip(pos, T)) == pytest.approx(0.3)
    assert sum(x * t for (x, y), t in zip(pos, T)) == pytest.approx(-0.2)
    assert sum(params.moment_constant * s * t for s, t in zip(params.rotor_spin, T)) == pytest.approx(0.05)


# ---- hover and free fall -------------------------------------------------------------------
@pytest.mark.parametrize("params", [IRIS, X500])
def test_hover_at_hover_thrust_stays_put(params):
    plant = Plant(params, state=AIR)
    plant.set_command((0.0, 0.0, 0.0), params.hover_thrust)
    plant.step_n(5000)
    assert plant.t == pytest.approx(5.0)
    assert norm(np.subtract(plant.p, AIR.p)) < 1e-9
    assert norm(plant.v) < 1e-9
    assert plant.specific_force == pytest.approx((0.0, 0.0, -GRAVITY), abs=1e-9)
    assert not plant.on_ground and not plant.landed


def test_free_fall_accelerates_at_g_with_zero_specific_force():
    plant = Plant(IRIS, state=PlantState(p=(0.0, 0.0, -500.0), rotor_thrust=(0.0,) * 4))
    plant.set_command((0.0, 0.0, 0.0), 0.0)
    plant.step_n(100)          # 0.1 s: drag c v^2 is still < 0.02 m/s^2
    assert plant.acceleration[2] == pytest.approx(GRAVITY, abs=0.03)
    assert plant.v[2] == pytest.approx(GRAVITY * 0.1, rel=1e-2)
    assert norm(plant.specific_force) < 0.03
    # later the only specific force is drag, pointing up (-z NED = -z body for a level body);
    # the step's drag used v before its update, hence the loose tolerance
    plant.step_n(1900)
    f = plant.specific_force
    c = IRIS.drag_coefficient
    assert f[2] == pytest.approx(-c * plant.v[2] ** 2, rel=2e-3)


def test_thrust_map_is_linear_and_clipped():
    plant = Plant(IRIS, state=AIR)
    plant.set_command((0, 0, 0), 0.25)
    plant.step_n(1000)   # rotors settled (30 tau)
    assert sum(plant.rotor_thrust) == pytest.approx(0.25 * IRIS.mass * GRAVITY / IRIS.hover_thrust, rel=1e-6)
    plant.set_command((0, 0, 0), 1.0)
    plant.step_n(1000)
    assert sum(plant.rotor_thrust) == pytest.approx(IRIS.thrust_to_weight * IRIS.mass * GRAVITY, rel=1e-6)
    with pytest.raises(ValueError):
        plant.set_command((0, float("nan"), 0), 0.5)


# ---- rate loop and thrust lag ----------------------------------------------------------------
@pytest.mark.parametrize("axis", [0, 1])
def test_body_rate_step_is_tracked(axis):
    """PX4 default gains on the iris geometry: rise to 90 % in under 0.2 s, within 10 % by 0.3 s,
    and the integrator's overshoot is back under 5 % by 1 s (PX4's P/I = 0.75 s)."""
    plant = Plant(IRIS, state=AIR)
    sp = [0.0, 0.0, 0.0]
    sp[axis] = 1.0
    plant.set_command(sp, IRIS.hover_thrust)
    trace = []
    for _ in range(1000):
        plant.step()
        trace.append(plant.omega[axis])
    t90 = next(i for i, w in enumerate(trace) if w >= 0.9) * plant.dt
    assert t90 < 0.2
    assert all(abs(w - 1.0) < 0.1 for w in trace[300:])
    assert abs(trace[-1] - 1.0) < 0.05        # the PI overshoot decays on the I time scale
    other = [plant.omega[i] for i in range(3) if i != axis]
    assert max(abs(w) for w in other) < 1e-6


def test_yaw_rate_step_is_tracked():
    plant = Plant(IRIS, state=AIR)
    plant.set_command((0.0, 0.0, 1.0), IRIS.hover_thrust)
    plant.step_n(1500)
    assert plant.omega[2] == pytest.approx(1.0, abs=0.1)
    # yaw reaction torque does not tilt the vehicle
    assert abs(plant.omega[0]) < 1e-6 and abs(plant.omega[1]) < 1e-6


def test_thrust_lag_time_constant():
    plant = Plant(IRIS, state=AIR)
    T0 = sum(plant.rotor_thrust)
    plant.set_command((0, 0, 0), 0.7)
    T1 = 0.7 * IRIS.mass * GRAVITY / IRIS.hover_thrust
    tau = IRIS.motor_time_constant
    plant.step_n(int(round(tau / plant.dt)))
    frac = (sum(plant.rotor_thrust) - T0) / (T1 - T0)
    assert frac == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)
    plant.step_n(int(round(4 * tau / plant.dt)))
    assert (sum(plant.rotor_thrust) - T0) / (T1 - T0) == pytest.approx(1 - math.exp(-5), abs=0.01)


def test_mixer_keeps_roll_authority_when_saturated_by_lowering_thrust():
    """Full thrust plus a large roll demand: the collective is lowered, roll torque survives."""
    plant = Plant(IRIS, state=AIR)
    plant.set_command((5.0, 0.0, 0.0), 1.0)
    plant.step_n(200)
    assert plant.omega[0] > 1.0
    T = plant.rotor_thrust
    assert max(T) <= IRIS.rotor_max_thrust + 1e-9 and min(T) >= 0.0
    assert sum(T) < IRIS.thrust_to_weight * IRIS.mass * GRAVITY - 1.0


# ---- drag --------------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(st.tuples(*[st.floats(-25, 25)] * 3))
def test_drag_satisfies_assumption_1(v):
    """delta(v) = accel - thrust - gravity; delta . v <= 0 and |delta| <= c1 |v|^2."""
    q = (1.0, 0.0, 0.0, 0.0)
    plant = Plant(IRIS, state=PlantState(p=(0, 0, -1000), v=v, quat=q, rotor_thrust=(0.0,) * 4))
    plant.set_command((0, 0, 0), 0.0)
    plant.step()
    a = plant.acceleration
    delta = (a[0], a[1], a[2] - GRAVITY)
    v_used = v   # the step's drag used the velocity before the update
    c1 = IRIS.drag_coefficient
    assert sum(d * c for d, c in zip(delta, v_used)) <= 1e-12
    assert norm(delta) <= c1 * norm(v_used) ** 2 * (1 + 1e-9) + 1e-12


def test_wind_makes_drag_act_on_air_velocity():
    plant = Plant(IRIS, state=AIR, wind=WindModel(steady=(5.0, 0.0, 0.0)))
    plant.set_command((0, 0, 0), IRIS.hover_thrust)
    plant.step_n(3000)
    assert plant.v[0] > 0.5           # pushed downwind (north)
    assert plant.wind_velocity == (5.0, 0.0, 0.0)


# ---- ground ---------------------------------------------------------------------------------
def test_ground_nothing_falls_through_takeoff_and_landing():
    plant = Plant(IRIS)
    assert plant.on_ground and plant.landed
    assert plant.specific_force == pytest.approx((0.0, 0.0, -GRAVITY))
    plant.set_command((0, 0, 0), 0.45)          # below weight: stays put
    plant.step_n(1000)
    assert plant.p == (0.0, 0.0, 0.0) and plant.v == (0.0, 0.0, 0.0) and plant.on_ground
    assert not plant.landed                     # 0.45 is not "low thrust"
    plant.set_command((0, 0, 0), 0.7)           # above weight: takes off
    plant.step_n(1000)
    assert not plant.on_ground and not plant.landed and plant.p[2] < -0.5
    plant.set_command((0, 0, 0), 0.3)           # descend (0.3 is above the low-thrust level)
    plant.step_n(4000)
    assert plant.on_ground and plant.p[2] == 0.0 and plant.touchdown_speed > 0.0
    plant.set_command((0, 0, 0), 0.0)
    plant.step_n(int(0.5 / plant.dt))
    assert not plant.landed                     # land detector needs its trigger time
    plant.step_n(int(0.6 / plant.dt))
    assert plant.landed


def test_falling_vehicle_stops_at_ground_upside_down_too():
    q = tuple(quat_from_euler(math.pi, 0.0, 0.3))
    plant = Plant(IRIS, state=PlantState(p=(0, 0, -20), quat=q, omega=(1.0, -2.0, 0.5)))
    plant.set_command((0, 0, 0), 0.3)
    for _ in range(50):
        plant.step_n(100)
        assert plant.p[2] <= 0.0
    assert plant.on_ground and plant.v == (0.0, 0.0, 0.0) and plant.omega == (0.0, 0.0, 0.0)
    # resting specific force is -g along NED down, seen in the body frame
    R = rotation_mavlink(plant.quat)
    assert plant.specific_force == pytest.approx(tuple(R.T @ np.array([0, 0, -GRAVITY])), abs=1e-9)


def test_starting_state_below_ground_is_lifted_to_ground():
    plant = Plant(IRIS, state=PlantState(p=(1.0, 2.0, 3.0)))
    assert plant.p == (1.0, 2.0, 0.0) and plant.on_ground


# ---- quaternion, energy, kinematics -------------------------------------------------------
def test_quaternion_norm_and_torque_free_energy():
    """Rotors off, far from the ground, spinning: |Q| stays 1, rotational energy and |I w|
    are conserved (Euler's equations), attitude kinematics follow eq. (11)."""
    I = np.array(IRIS.inertia)
    plant = Plant(IRIS, state=PlantState(p=(0, 0, -1e6), quat=tuple(quat_from_euler(0.3, -0.5, 2.0)),
                                         omega=(0.5, -0.4, 1.5), rotor_thrust=(0.0,) * 4))
    plant.set_command((0.0, 0.0, 0.0), 0.0)
    plant.rotor_efficiency[:] = [0.0] * 4     # rotors produce nothing: torque-free body
    w0 = np.array(plant.omega)
    E0 = 0.5 * w0 @ (I * w0)
    H0 = norm(I * w0)
    plant.step_n(3000)
    w = np.array(plant.omega)
    assert abs(norm(plant.quat) - 1.0) < 1e-12
    assert 0.5 * w @ (I * w) == pytest.approx(E0, rel=2e-3)
    assert norm(I * w) == pytest.approx(H0, rel=2e-3)


def test_quaternion_kinematics_match_constant_rate_rotation():
    plant = Plant(IRIS, state=PlantState(p=(0, 0, -1e6), omega=(0.0, 0.0, 1.0), rotor_thrust=(0.0,) * 4))
    plant.rotor_efficiency[:] = [0.0] * 4
    plant.step_n(1000)    # 1 s at 1 rad/s about body z (= NED down when level): yaw 1 rad
    w, x, y, z = plant.quat
    assert 2 * math.atan2(z, w) == pytest.approx(1.0, abs=1e-6)


def test_attitude_follows_eq_6_with_the_body_rate_of_set_attitude_target():
    """The plant's omega (FRD, rad/s: what SET_ATTITUDE_TARGET's body rates command) is the
    paper's omega: R_paper = R_mav^T evolves as R_dot = -S(omega) R (eq. (6)), and a positive
    roll rate from level puts the right wing (+y body) down."""
    from vtol_offboard.geometry import skew
    q0 = tuple(quat_from_euler(0.3, -0.5, 2.0))
    plant = Plant(IRIS, state=PlantState(p=(0, 0, -1e6), quat=q0, omega=(0.7, -0.4, 1.1),
                                         rotor_thrust=(0.0,) * 4))
    plant.set_command((0.0, 0.0, 0.0), 0.0)
    plant.rotor_efficiency[:] = [0.0] * 4      # torque-free: omega changes only by Euler's equations
    plant.step_n(100)
    R_before = rotation_mavlink(plant.quat).T
    plant.step()
    R_now, w = rotation_mavlink(plant.quat).T, np.array(plant.omega)
    plant.step()
    R_dot = (rotation_mavlink(plant.quat).T - R_before) / (2 * plant.dt)
    np.testing.assert_allclose(R_dot, -skew(w) @ R_now, atol=2e-3)
    level = Plant(IRIS, state=PlantState(p=(0, 0, -1e6), omega=(1.0, 0.0, 0.0), rotor_thrust=(0.0,) * 4))
    level.set_command((0.0, 0.0, 0.0), 0.0)
    level.rotor_efficiency[:] = [0.0] * 4
    level.step_n(100)                            # 0.1 s at 1 rad/s about body x
    right_wing_ned = rotation_mavlink(level.quat) @ np.array([0.0, 1.0, 0.0])
    assert right_wing_ned[2] == pytest.approx(math.sin(0.1), abs=1e-6)   # +D: down


def test_specific_force_is_R_times_vdot_minus_g_by_finite_difference():
    """b2 = R (v_dot - g e3) (eq. (12)) with R = R_mav^T, v_dot by finite difference of v."""
    q0 = tuple(quat_from_euler(0.4, -0.3, 1.0))
    plant = Plant(IRIS, state=PlantState(p=(0, 0, -100), v=(3.0, -2.0, 1.0), quat=q0, omega=(0.2, 0.1, -0.3)))
    plant.set_command((0.5, -0.3, 0.2), 0.6)
    plant.step_n(300)
    for _ in range(5):
        v0 = np.array(plant.v)
        plant.step()
        v1 = np.array(plant.v)
        vdot = (v1 - v0) / plant.dt
        R_paper = rotation_mavlink(plant.quat).T
        # the step's acceleration used the attitude before the quaternion update: compare loosely
        b2 = R_paper @ (vdot - np.array([0, 0, GRAVITY]))
        assert np.allclose(plant.specific_force, b2, atol=5e-3)


# ---- faults and hooks ----------------------------------------------------------------------
def test_rotor_at_70_percent_gives_the_expected_disturbance_torque():
    """Rotor 0 (front right, CCW) at 70 %: right side weaker -> +roll, front weaker -> -pitch,
    less CCW reaction -> -yaw; the rate loop's integrators then work against it."""
    plant = Plant(IRIS, state=AIR)
    plant.rotor_efficiency[0] = 0.7
    plant.set_command((0, 0, 0), IRIS.hover_thrust)
    plant.step()
    lost = 0.3 * IRIS.mass * GRAVITY / 4
    x0, y0 = IRIS.rotor_positions[0]
    w = plant.omega
    dt = plant.dt
    assert w[0] == pytest.approx(dt * (-y0 * -lost) / IRIS.inertia[0], rel=1e-6)
    assert w[1] == pytest.approx(dt * (x0 * -lost) / IRIS.inertia[1], rel=1e-6)
    assert w[2] == pytest.approx(dt * (IRIS.moment_constant * -lost) / IRIS.inertia[2], rel=1e-6)
    plant.step_n(50)
    assert plant.omega[0] > 0 and plant.omega[1] < 0 and plant.omega[2] < 0
    # the rate loop answers with the opposite torque
    tq = plant.torque_command
    assert tq[0] < 0 and tq[1] > 0 and tq[2] > 0


def test_external_force_and_torque_hooks():
    plant = Plant(IRIS, state=AIR)
    plant.external_force = (1.5, 0.0, 0.0)       # 1 m/s^2 north
    plant.step_n(1000)
    assert plant.v[0] == pytest.approx(1.0, rel=0.02)
    plant = Plant(IRIS, state=AIR)
    plant.external_torque = (0.0, 0.0, 0.1)
    plant.step()
    assert plant.omega[2] == pytest.approx(plant.dt * 0.1 / IRIS.inertia[2], rel=1e-6)


def test_gust_pushes_the_vehicle():
    wind = WindModel(gusts=[Gust(t0=0.5, duration=1.0, amplitude=(0.0, 8.0, 0.0))])
    plant = Plant(IRIS, state=AIR, wind=wind)
    plant.set_command((0, 0, 0), IRIS.hover_thrust)
    plant.step_n(400)
    assert plant.v == (0.0, 0.0, 0.0)
    plant.step_n(1500)
    assert plant.v[1] > 0.2


# ---- determinism and API -------------------------------------------------------------------
def _fly(seed):
    wind = WindModel(steady=(2, 1, 0), turbulence_sigma=1.0, seed=seed)
    plant = Plant(X500, state=PlantState(p=(0, 0, -30), quat=tuple(quat_from_euler(0.5, 0.2, 0))),
                  wind=wind, seed=seed)
    out = []
    for k in range(40):
        plant.set_command((math.sin(k), math.cos(k), 0.3), 0.5 + 0.1 * math.sin(0.3 * k))
        plant.step_n(50)
        out.append(plant.p + plant.quat)
    return out


def test_same_seed_same_trajectory_and_step_equals_step_n():
    assert _fly(3) == _fly(3)
    assert _fly(3) != _fly(4)
    a = Plant(IRIS, state=AIR)
    b = Plant(IRIS, state=AIR)
    for p in (a, b):
        p.set_command((0.3, -0.2, 0.1), 0.55)
    a.step_n(777)
    for _ in range(777):
        b.step()
    assert a.state() == b.state()


def test_state_and_reset_round_trip():
    plant = Plant(IRIS, state=AIR)
    plant.set_command((0.3, -0.2, 0.1), 0.55)
    plant.step_n(500)
    s = plant.state()
    assert isinstance(s, PlantState) and s.t == pytest.approx(0.5)
    other = Plant(IRIS, state=s)
    assert other.p == plant.p and other.t == plant.t
    assert other.quat == pytest.approx(plant.quat, abs=1e-15)
    plant.reset(AIR)
    assert plant.t == 0.0 and plant.p == AIR.p
    with pytest.raises(ValueError):
        Plant(IRIS, state=PlantState(quat=(0, 0, 0, 0)))
    assert isinstance(IRIS, VehicleParams) and IRIS.with_(mass=2.0).mass == 2.0


# ---- options the real-stack presets use (sitl_stub/presets.py PX4_SIH, ARDUCOPTER) ----------
def test_command_delay_holds_the_command_back_by_whole_steps():
    P = IRIS.with_(command_delay=0.010)
    a, b = Plant(IRIS, state=AIR), Plant(P, state=AIR)
    for p in (a, b):
        p.set_command((1.0, 0.0, 0.0), IRIS.hover_thrust)
    b.step_n(10)
    assert b.omega == (0.0, 0.0, 0.0) and b.body_rate_command == (0.0, 0.0, 0.0)
    b.step_n(20)
    a.step_n(20)
    assert b.omega == pytest.approx(a.omega, abs=1e-12)      # the same response, 10 ms later


def test_measured_thrust_curve_hovers_at_its_root_and_is_not_linear():
    c = (-0.111, 3.215, -0.344)
    hover = (-c[1] + math.sqrt(c[1] ** 2 - 4 * c[2] * (c[0] - 1.0))) / (2 * c[2])
    P = IRIS.with_(thrust_curve=c, hover_thrust=hover)
    plant = Plant(P, state=AIR)
    plant.set_command((0.0, 0.0, 0.0), hover)
    plant.step_n(3000)
    assert abs(plant.v[2]) < 1e-6
    plant.set_command((0.0, 0.0, 0.0), 0.03)      # below the curve's zero: no thrust, free fall
    plant.step_n(500)
    assert sum(plant.rotor_thrust) == pytest.approx(0.0, abs=0.01)


def test_gyro_low_pass_delays_what_the_rate_loop_sees():
    P = IRIS.with_(gyro_lpf_hz=20.0)
    plant = Plant(P, state=PlantState(p=(0.0, 0.0, -50.0), omega=(0.5, 0.0, 0.0)))
    assert plant.omega_filtered[0] == pytest.approx(0.5)     # trimmed to the starting rate
    plant.set_command((1.0, 0.0, 0.0), IRIS.hover_thrust)
    plant.step_n(30)
    assert plant.omega_filtered[0] < plant.omega[0]


def test_rate_setpoint_acceleration_limit_ramps_the_setpoint():
    P = IRIS.with_(rate_sp_accel=(10.0, 10.0, 10.0))
    slow, fast = Plant(P, state=AIR), Plant(IRIS, state=AIR)
    for p in (slow, fast):
        p.set_command((1.0, 0.0, 0.0), IRIS.hover_thrust)
        p.step_n(50)
    assert slow.omega[0] < 0.6 * fast.omega[0]
