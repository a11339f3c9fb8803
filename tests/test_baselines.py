"""Baselines: conventions, the attitude-known law of [8], the Mahony filter, the PX4 cascade.

These tests fly an ideal kinematic vehicle (eqs. (9)-(11) without drag, perfect rate and thrust
tracking) so that they check the algebra and signs alone; the closed-loop comparisons on the
full plant are in test_closed_loop.py.
"""
import math
import random

import numpy as np
import pytest

from vtol_offboard import equations as eq
from vtol_offboard.baselines import (AttitudeKnownController, AttitudeOracleController,
                                     BaselineCommand, MahonyController, MahonyFilter,
                                     PX4CascadeController, attitude_error_deg,
                                     attitude_feedback_rate, desired_attitude_and_rate, qexp_rate,
                                     qmul, qnormalize, q_from_two_vectors, rot_body_to_ned,
                                     rot_ned_to_body, triad)
from vtol_offboard.gains import GRAVITY as G, Gains
from vtol_offboard.geometry import quat_multiply, rotation_mavlink, rotation_paper

R1 = (0.2, 0.0, 0.45)


def random_quat(rng):
    q = qnormalize(tuple(rng.gauss(0.0, 1.0) for _ in range(4)))
    return q


def test_quaternion_helpers_match_geometry():
    rng = random.Random(1)
    for _ in range(20):
        a, b = random_quat(rng), random_quat(rng)
        x = tuple(rng.uniform(-2, 2) for _ in range(3))
        assert np.allclose(qmul(a, b), quat_multiply(a, b))
        assert np.allclose(rot_body_to_ned(a, x), rotation_mavlink(a) @ x)
        assert np.allclose(rot_ned_to_body(a, x), rotation_paper(a[0], a[1:]) @ x)
        # R_mav(a (.) b) = R_mav(a) R_mav(b): the paper's product is Hamilton's
        assert np.allclose(rotation_mavlink(qmul(a, b)), rotation_mavlink(a) @ rotation_mavlink(b))
        u = np.array(x) / np.linalg.norm(x)
        w = np.array(tuple(rng.uniform(-1, 1) for _ in range(3)))
        w /= np.linalg.norm(w)
        assert np.allclose(rot_body_to_ned(q_from_two_vectors(tuple(u), tuple(w)), tuple(u)), w)


def test_attitude_error_is_q_times_qd_inverse():
    # Q_e = Q (.) Q_d^-1 has R(Q_e) = R_d^T R (section III-B), with R of eq. (3)
    rng = random.Random(2)
    for _ in range(10):
        Q, Qd = random_quat(rng), random_quat(rng)
        _, Qe = attitude_feedback_rate(Q, Qd, (0.0, 0.0, 0.0), 1.0)
        R, Rd = rotation_paper(Q[0], Q[1:]), rotation_paper(Qd[0], Qd[1:])
        assert np.allclose(rotation_paper(Qe[0], Qe[1:]), Rd.T @ R)


def test_desired_attitude_and_rate_match_the_equations():
    rng = np.random.default_rng(3)
    gains = Gains()
    for _ in range(20):
        e_p, v, v_dot = rng.normal(0, 3, 3), rng.normal(0, 2, 3), rng.normal(0, 4, 3)
        mu_d, u_t, Q_d, omega_d = desired_attitude_and_rate(gains, G, tuple(e_p), tuple(v), tuple(v_dot))
        mu_ref = eq.desired_acceleration(e_p, v, gains.kp, gains.kv)
        assert np.allclose(mu_d, mu_ref)
        assert u_t == pytest.approx(eq.thrust_from_mu_d(mu_ref, G))
        eta_d, q_d = eq.desired_attitude(mu_ref, G)
        assert np.allclose(Q_d, (eta_d, *q_d))
        mu_dot = -gains.kp * eq.phi(e_p) @ v - gains.kv * eq.phi(v) @ v_dot
        assert np.allclose(omega_d, eq.M_matrix(mu_ref, G) @ mu_dot)


@pytest.mark.parametrize("seed", range(6))
def test_attitude_feedback_converges_to_the_desired_attitude(seed):
    # kinematics (11) only: Q_dot = 1/2 Q (.) (0, omega), Q_d fixed, omega_d = 0
    rng = random.Random(seed)
    Q, Qd = random_quat(rng), random_quat(rng)
    eta_abs = []
    for _ in range(3000):
        omega, Qe = attitude_feedback_rate(Q, Qd, (0.0, 0.0, 0.0), 2.0)
        eta_abs.append(abs(Qe[0]))
        Q = qnormalize(qmul(Q, qexp_rate(omega, 0.002)))
    assert attitude_error_deg(Q, Qd) < 0.1
    assert all(b >= a - 1e-9 for a, b in zip(eta_abs, eta_abs[1:]))  # |eta_e| non-decreasing


def fly_ideal(ctrl, q, p, v, T=15.0, dt=0.001, every=4, observer_free=False):
    """Ideal vehicle: p_dot = v, v_dot = g e3 - u_t R^T e3 (10), Q_dot by (11); sensors exact.

    Returns final (p, v) and the largest attitude-estimate error (deg) the controller reported.
    """
    r1 = tuple(c / math.sqrt(sum(x * x for x in R1)) for c in R1)
    omega, u_t, max_err = (0.0, 0.0, 0.0), G, 0.0
    for k in range(int(T / dt)):
        if k % every == 0:
            b2 = (0.0, 0.0, -u_t)           # specific force (12), no drag
            b1 = rot_ned_to_body(q, r1)     # b1 = R r1
            if observer_free:
                cmd = ctrl.update(dt * every, p, v, b1, b2, (0.0, 0.0, 0.0))
            else:
                cmd = ctrl.update(dt * every, p, v, b1, b2, (0.0, 0.0, 0.0), gyro=omega, quat_true=q)
                max_err = max(max_err, attitude_error_deg(cmd.q_used, q))
            u_t, omega = cmd.thrust, cmd.body_rate
        a = rot_body_to_ned(q, (0.0, 0.0, -u_t))
        v = (v[0] + a[0] * dt, v[1] + a[1] * dt, v[2] + (a[2] + G) * dt)
        p = (p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt)
        q = qnormalize(qmul(q, qexp_rate(omega, dt)))
    return p, v, max_err


@pytest.mark.parametrize("roll_deg", [0.0, 90.0, 178.0, 180.0])
def test_oracle_converges_from_any_attitude(roll_deg):
    r = math.radians(roll_deg)
    q = (math.cos(r / 2), math.sin(r / 2), 0.0, 0.0)
    ctrl = AttitudeOracleController(Gains(), R1)
    p, v, err = fly_ideal(ctrl, q, (5.0, -3.0, 2.0), (1.0, 0.0, -1.0))
    assert math.dist(p, (0, 0, 0)) < 0.01 and math.hypot(*v) < 0.01
    assert err < 1e-4  # it flies on the true attitude


def test_contract_shape_and_required_inputs():
    for cls in (AttitudeOracleController, MahonyController, PX4CascadeController):
        ctrl = cls(Gains(), R1)
        cmd = ctrl.update(0.004, (0, 0, -5), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -G), (0, 0, -5),
                          gyro=(0, 0, 0), quat_true=(1, 0, 0, 0))
        assert isinstance(cmd, BaselineCommand)
        assert cmd.thrust == pytest.approx(G, rel=1e-3)
        assert len(cmd.body_rate) == 3 and max(map(abs, cmd.body_rate)) < 1e-6
    with pytest.raises(ValueError, match="quat_true"):
        AttitudeOracleController().update(0.004, (0, 0, 0), (0, 0, 0), R1, (0, 0, -G), (0, 0, 0))
    with pytest.raises(ValueError, match="gyro"):
        MahonyController().update(0.004, (0, 0, 0), (0, 0, 0), R1, (0, 0, -G), (0, 0, 0))


def test_triad_recovers_a_static_attitude():
    rng = random.Random(4)
    r1 = (0.18, 0.03, 0.46)
    for _ in range(10):
        q = random_quat(rng)
        acc = rot_ned_to_body(q, (0.0, 0.0, -G))
        mag = rot_ned_to_body(q, r1)
        assert attitude_error_deg(triad(acc, mag, r1), q) < 1e-4


def test_mahony_filter_converges_and_estimates_gyro_bias():
    rng = random.Random(5)
    q_true = random_quat(rng)
    bias = (0.02, -0.015, 0.01)
    wrong = qmul(q_true, (math.cos(0.3), math.sin(0.3) * 0.6, 0.0, math.sin(0.3) * 0.8))  # 34 deg off
    filt = MahonyFilter(R1, q0=wrong)
    acc = rot_ned_to_body(q_true, (0.0, 0.0, -G))
    mag = rot_ned_to_body(q_true, R1)
    assert attitude_error_deg(filt.q_hat, q_true) > 30.0
    for _ in range(int(40.0 / 0.004)):
        filt.update(0.004, bias, acc, mag)
    assert attitude_error_deg(filt.q_hat, q_true) < 0.5
    assert np.allclose(filt.b_hat, bias, atol=2e-3)


def test_mahony_is_fooled_by_a_sustained_acceleration():
    # the flaw the paper points at: a vehicle held at 30 deg of roll, accelerating sideways
    # at g tan(30) with its thrust, has an accelerometer reading of "level" (along body z)
    roll = math.radians(30.0)
    q_true = (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0)
    filt = MahonyFilter(R1, q0=q_true)
    acc = (0.0, 0.0, -G / math.cos(roll))
    mag = rot_ned_to_body(q_true, R1)
    for _ in range(int(2.0 / 0.004)):
        filt.update(0.004, (0.0, 0.0, 0.0), acc, mag)
    assert attitude_error_deg(filt.q_hat, q_true) > 20.0  # drifts toward "level"


def test_px4_cascade_limits_and_hover():
    ctrl = PX4CascadeController(Gains(), R1, hover_thrust=0.4)
    thr = ctrl._thrust_vector((0.0, 0.0, 0.0))
    assert np.allclose(thr, (0.0, 0.0, -0.4))
    thr = ctrl._thrust_vector((30.0, 0.0, 0.0))  # huge horizontal demand: tilt limited to 45 deg
    tilt = math.degrees(math.atan2(math.hypot(thr[0], thr[1]), -thr[2]))
    assert tilt == pytest.approx(45.0, abs=1e-6)
    thr = ctrl._thrust_vector((0.0, 0.0, -40.0))  # huge climb demand: thrust max 1
    assert math.sqrt(sum(t * t for t in thr)) <= 1.0 + 1e-12
    # far away: velocity setpoint saturates (12 m/s horizontal), rates limited to 220 deg/s
    cmd = ctrl.update(0.004, (100.0, 0.0, 0.0), (0.0, 0.0, 0.0), R1, (0, 0, -G), (0, 0, 0),
                      gyro=(0, 0, 0), quat_true=(1, 0, 0, 0))
    assert max(map(abs, cmd.body_rate)) <= math.radians(220.0) + 1e-12
    assert attitude_error_deg(cmd.q_d, (1, 0, 0, 0)) == pytest.approx(45.0, abs=0.1)


def test_px4_yaw_gain_is_compensated_for_the_yaw_weight():
    # PX4 AttitudeControl::setProportionalGain divides MC_YAW_P by MC_YAW_WEIGHT, so a pure yaw
    # error d gives a yaw rate of about MC_YAW_P * d (2 sin(0.4 d / 2) * 2.8 / 0.4)
    ctrl = PX4CascadeController(Gains(), R1)
    d = math.radians(5.0)
    rate = ctrl._attitude_control((1.0, 0.0, 0.0, 0.0), (math.cos(d / 2), 0.0, 0.0, math.sin(d / 2)))
    assert rate[0] == pytest.approx(0.0, abs=1e-12) and rate[1] == pytest.approx(0.0, abs=1e-12)
    assert rate[2] == pytest.approx(2.0 * math.sin(0.2 * d) * 2.8 / 0.4, rel=1e-9)
    assert rate[2] == pytest.approx(2.8 * d, rel=1e-2)


def test_px4_cascade_on_the_true_attitude():
    with pytest.raises(ValueError, match="attitude"):
        PX4CascadeController(Gains(), R1, attitude="ekf")
    ctrl = PX4CascadeController(Gains(), R1, attitude="truth")
    with pytest.raises(ValueError, match="quat_true"):
        ctrl.update(0.004, (0, 0, 0), (0, 0, 0), R1, (0, 0, -G), (0, 0, 0))
    # no gyro needed; flies the ideal vehicle home from nearly inverted
    r = math.radians(178.0)
    p, v, err = fly_ideal(PX4CascadeController(Gains(), R1, attitude="truth"),
                          (math.cos(r / 2), math.sin(r / 2), 0.0, 0.0), (3.0, -2.0, 1.0), (0.5, 0.0, 0.0), T=25.0)
    assert math.dist(p, (0, 0, 0)) < 0.05 and err < 1e-4  # q_used is the truth


def test_px4_cascade_and_mahony_converge_from_level_in_the_ideal_vehicle():
    for cls in (PX4CascadeController, MahonyController):
        p, v, err = fly_ideal(cls(Gains(), R1), (1.0, 0.0, 0.0, 0.0), (3.0, -2.0, 1.0), (0.5, 0.0, 0.0), T=25.0)
        assert math.dist(p, (0, 0, 0)) < 0.1, cls.__name__
        assert err > 1.0  # the estimate is disturbed by the manoeuvre's accelerations
