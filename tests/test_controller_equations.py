"""The law against the paper's equations, the conventions pinned, the fast path against the reference."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from vtol_offboard import equations as eq
from vtol_offboard.controller import ControlCommand, Gains, InvalidMeasurement, ObserverFreeController
from vtol_offboard.gains import GRAVITY as g
from vtol_offboard.geometry import (
    E3, body_rate_from_quat_derivative, quat_from_euler, quat_inverse, quat_kinematics_matrix,
    quat_multiply, rotation_mavlink, rotation_paper, skew,
)

RNG_SEED = 20111


def random_unit_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def random_mu_d(rng, bound):
    """mu_d with ||mu_d|| < bound < g: always off the singular set L of (18)."""
    d = rng.normal(size=3)
    return d / np.linalg.norm(d) * bound * rng.uniform(0, 0.999)


# --- conventions --------------------------------------------------------------------------

def test_paper_rotation_is_mavlink_rotation_transposed():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(50):
        Q = random_unit_quat(rng)
        np.testing.assert_allclose(rotation_paper(Q[0], Q[1:]), rotation_mavlink(Q).T, atol=1e-14)


def test_paper_rotation_maps_inertial_to_body():
    # Yawed 90 deg right (nose east): the north unit vector is on the body's left, -y in FRD.
    Q = quat_from_euler(0.0, 0.0, math.pi / 2)
    R = rotation_paper(Q[0], Q[1:])
    np.testing.assert_allclose(R @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], atol=1e-12)
    # Rolled 90 deg right: the right wing (+y) points down.
    Q = quat_from_euler(math.pi / 2, 0.0, 0.0)
    R = rotation_paper(Q[0], Q[1:])
    np.testing.assert_allclose(R @ [0.0, 0.0, 1.0], [0.0, 1.0, 0.0], atol=1e-12)


def test_mavlink_rotation_is_pymavlink_quaternion_dcm():
    # MAVLink's own reading of [w, x, y, z] (pymavlink's quaternion module: body to NED) is
    # rotation_mavlink; the paper's R (inertial to body) is its transpose. Same four numbers.
    from pymavlink.quaternion import QuaternionBase
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(20):
        Q = random_unit_quat(rng)
        mav = QuaternionBase(list(Q))
        np.testing.assert_allclose(rotation_mavlink(Q), mav.dcm, atol=1e-12)
        np.testing.assert_allclose(rotation_paper(Q[0], Q[1:]), mav.dcm.T, atol=1e-12)
        # ZYX Euler angles (as ATTITUDE reports them) agree with pymavlink's, both ways
        roll, pitch, yaw = mav.euler
        assert abs(quat_from_euler(roll, pitch, yaw) @ Q) == pytest.approx(1.0, abs=1e-12)
        assert abs(QuaternionBase([roll, pitch, yaw]).q @ Q) == pytest.approx(1.0, abs=1e-12)


def test_accelerometer_reads_minus_g_level_at_hover():
    # (12): b2 = R (v_dot - g e3); level (R = I) hovering (v_dot = 0) gives (0, 0, -g).
    R = rotation_paper(1.0, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(R @ (np.zeros(3) - g * E3), [0.0, 0.0, -g])
    # And (10) closes: mu = g e3 - u_t R^T e3 = 0 at u_t = g.
    np.testing.assert_allclose(g * E3 - g * R.T @ E3, 0.0)


def test_rotation_kinematics_R_dot_is_minus_S_omega_R():
    rng = np.random.default_rng(RNG_SEED)
    Q, w = random_unit_quat(rng), rng.normal(size=3)
    h_ = 1e-6
    Qdot = quat_kinematics_matrix(Q[0], Q[1:]) @ w  # (6)
    Rp = rotation_paper(*(lambda x: (x[0], x[1:]))((Q + h_ * Qdot) / np.linalg.norm(Q + h_ * Qdot)))
    Rm = rotation_paper(*(lambda x: (x[0], x[1:]))((Q - h_ * Qdot) / np.linalg.norm(Q - h_ * Qdot)))
    R_dot = (Rp - Rm) / (2 * h_)
    np.testing.assert_allclose(R_dot, -skew(w) @ rotation_paper(Q[0], Q[1:]), atol=1e-7)
    # (6) is also Q (.) (0, omega) / 2
    np.testing.assert_allclose(Qdot, 0.5 * quat_multiply(Q, np.r_[0.0, w]), atol=1e-14)


def test_quaternion_inverse_and_identity():
    rng = np.random.default_rng(RNG_SEED)
    Q = random_unit_quat(rng)
    np.testing.assert_allclose(quat_multiply(Q, quat_inverse(Q)), [1, 0, 0, 0], atol=1e-14)


# --- bounded functions (7)-(8) ------------------------------------------------------------

@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3))
def test_h_satisfies_7(u):
    u = np.array(u)
    hu = eq.h(u)
    assert np.linalg.norm(hu) < 1.0
    if np.linalg.norm(u) > 1e-9:
        assert u @ hu > 0.0
    assert 0.0 < np.linalg.norm(eq.phi(u), 2) <= 1.0 + 1e-12


def test_phi_is_the_jacobian_of_h():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(20):
        u = rng.normal(size=3) * 3
        J = np.empty((3, 3))
        for j in range(3):
            d = np.zeros(3)
            d[j] = 1e-6
            J[:, j] = (eq.h(u + d) - eq.h(u - d)) / 2e-6
        np.testing.assert_allclose(eq.phi(u), J, atol=1e-9)


# --- extraction (19)-(21) and the bounds (27)-(28) ---------------------------------------

def test_extraction_satisfies_17_off_L():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(500):
        mu_d = rng.normal(size=3) * rng.choice([0.1, 3.0, 30.0])
        if mu_d[2] >= g and np.hypot(mu_d[0], mu_d[1]) < 1e-6:
            continue
        u_t = eq.thrust_from_mu_d(mu_d, g)
        eta_d, q_d = eq.desired_attitude(mu_d, g)
        assert abs(eta_d**2 + q_d @ q_d - 1.0) < 1e-12
        R_d = rotation_paper(eta_d, q_d)
        np.testing.assert_allclose(g * E3 - u_t * R_d.T @ E3, mu_d, atol=1e-9 * (1 + np.abs(mu_d).max()))


def test_mu_d_bounded_and_thrust_inside_28():
    rng = np.random.default_rng(RNG_SEED)
    G = Gains()
    lo, hi = G.thrust_bounds()
    for _ in range(500):
        e_p, v = rng.normal(size=3) * 50, rng.normal(size=3) * 20
        mu_d = eq.desired_acceleration(e_p, v, G.kp, G.kv)
        assert np.linalg.norm(mu_d) < G.kp + G.kv
        assert lo <= eq.thrust_from_mu_d(mu_d, g) <= hi


# --- M(mu_d) (24) and f_mu_d (33) by finite differences ---------------------------------

def test_M_equals_finite_difference_of_desired_attitude_kinematics():
    rng = np.random.default_rng(RNG_SEED)
    h_ = 1e-5
    for _ in range(50):
        mu0, mu_dot = random_mu_d(rng, 9.0), rng.normal(size=3)
        Q = lambda t: np.r_[eq.desired_attitude(mu0 + t * mu_dot, g)[0], eq.desired_attitude(mu0 + t * mu_dot, g)[1]]
        Q_dot = (Q(h_) - Q(-h_)) / (2 * h_)
        omega_fd = body_rate_from_quat_derivative(Q(0.0), Q_dot)
        np.testing.assert_allclose(eq.M_matrix(mu0, g) @ mu_dot, omega_fd, atol=1e-7)


def test_M_norm_bound_29():
    rng = np.random.default_rng(RNG_SEED)
    G = Gains()
    c_lo, _ = G.thrust_bounds()
    for _ in range(300):
        mu = random_mu_d(rng, G.kp + G.kv)
        assert np.linalg.norm(eq.M_matrix(mu, g), 2) <= math.sqrt(2) / c_lo + 1e-12


def test_f_mu_d_is_mu_d_dot_when_the_acceleration_is_tracked():
    # (32) with e_mu = 0 and delta = 0: along v_dot = mu_d, mu_d_dot = f_mu_d.
    rng = np.random.default_rng(RNG_SEED)
    G = Gains()
    for _ in range(20):
        e_p, v = rng.normal(size=3) * 4, rng.normal(size=3) * 2
        mu = eq.desired_acceleration(e_p, v, G.kp, G.kv)
        h_ = 1e-6
        mu_p = eq.desired_acceleration(e_p + h_ * v, v + h_ * mu, G.kp, G.kv)
        mu_m = eq.desired_acceleration(e_p - h_ * v, v - h_ * mu, G.kp, G.kv)
        np.testing.assert_allclose(eq.f_mu_d(e_p, v, G.kp, G.kv), (mu_p - mu_m) / (2 * h_), atol=1e-7)


# --- the fast controller against the per-equation reference ------------------------------

def test_fast_update_equals_reference_equations():
    rng = np.random.default_rng(RNG_SEED)
    r1 = np.array([0.17, 0.01, 0.47])
    for gains in (Gains(ki=0.0, gamma2_floor=1.0, gamma_heading=0.0),
                  Gains(kp=6, kv=3.5, k1=30, gamma1=8, gamma2=3, ki=0.0, gamma2_floor=1.0, gamma_heading=0.0)):
        for _ in range(200):
            p, v, p_ref = rng.normal(size=3) * 10, rng.normal(size=3) * 3, rng.normal(size=3) * 10
            b1, b2, v_hat = rng.normal(size=3), rng.normal(size=3) * 8, rng.normal(size=3) * 2
            ctrl = ObserverFreeController(gains, r1=r1 * 3.7, v_hat0=v_hat)  # r1 in any unit
            cmd = ctrl.update(1e-4, p, v, b1 * 42.0, b2, p_ref)                # b1 in any unit
            u_t, omega, _ = eq.reference_step(gains, r1, g, v_hat, 1e-4, p, v, b1, b2, p_ref)
            assert cmd.thrust == pytest.approx(u_t, rel=1e-12)
            np.testing.assert_allclose(cmd.body_rate, omega, rtol=1e-9, atol=1e-9)
            kp, kv, _ = eq.scheduled_gains(p - p_ref, v, gains)   # (26u): far from p_ref, the far gains
            mu_d = eq.desired_acceleration(p - p_ref, v, kp, kv)
            np.testing.assert_allclose(cmd.mu_d, mu_d, atol=1e-12)
            eta_d, q_d = eq.desired_attitude(mu_d, g)
            np.testing.assert_allclose(cmd.q_d, np.r_[eta_d, q_d], atol=1e-12)
            R_d = eq.desired_rotation(mu_d, g)
            b1n, r1n = b1 / np.linalg.norm(b1), r1 / np.linalg.norm(r1)
            beta = eq.beta(R_d, r1n, b1n, v, v_hat, b2, gains.k1, gains.gamma1, gains.gamma2)
            np.testing.assert_allclose(cmd.beta, beta, rtol=1e-9, atol=1e-9)


def test_v_hat_integrates_36_over_the_sample_interval():
    # Exact zero-order-hold solution: d/dt of v_hat at the start equals (36), and many small
    # steps agree with one large step (the input held constant).
    rng = np.random.default_rng(RNG_SEED)
    G = Gains()
    p, v, p_ref = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    b1, b2, v_hat = rng.normal(size=3), rng.normal(size=3) * 8, rng.normal(size=3)
    r1 = np.array([0.2, 0.0, 0.45])
    ctrl = ObserverFreeController(G, r1=r1, v_hat0=v_hat)
    dt = 1e-7
    cmd = ctrl.update(dt, p, v, b1, b2, p_ref)
    kp, kv, _ = eq.scheduled_gains(p - p_ref, v, G)
    mu_d = eq.desired_acceleration(p - p_ref, v, kp, kv)
    R_d = eq.desired_rotation(mu_d, g)
    beta = np.array(cmd.beta)
    expected = eq.v_hat_dot(v, v_hat, R_d, b2, beta, G.k1, g)
    np.testing.assert_allclose((np.array(cmd.v_hat) - v_hat) / dt, expected, rtol=1e-5, atol=1e-5)
    # Stable for any k1 dt: one 0.4 s step lands on the fixed point v + a / k1 (no blow-up).
    big = ObserverFreeController(G, r1=r1, v_hat0=v_hat).update(0.4, p, v, b1, b2, p_ref)
    assert np.all(np.isfinite(big.v_hat)) and np.linalg.norm(big.v_hat) < 10 * (1 + np.linalg.norm(v))


def test_hover_is_an_equilibrium():
    ctrl = ObserverFreeController(Gains(), r1=(0.2, 0.0, 0.45))
    cmd = ctrl.update(0.004, (1, 2, -5), (0, 0, 0), (0.2, 0.0, 0.45), (0, 0, -g), (1, 2, -5))
    assert isinstance(cmd, ControlCommand)
    assert cmd.thrust == pytest.approx(g)
    np.testing.assert_allclose(cmd.body_rate, 0.0, atol=1e-12)
    np.testing.assert_allclose(cmd.v_hat, 0.0, atol=1e-12)


def test_position_error_north_tilts_the_thrust_towards_the_reference():
    # Reference 5 m north: mu_d points north, so the desired attitude pitches the nose down,
    # i.e. the desired body z (thrust along -b3) leans north: R_d^T e3 has a negative north part.
    ctrl = ObserverFreeController(Gains(), r1=(0.2, 0.0, 0.45))
    cmd = ctrl.update(0.004, (0, 0, -5), (0, 0, 0), (0.2, 0.0, 0.45), (0, 0, -g), (5, 0, -5))
    assert cmd.mu_d[0] > 0
    R_d = rotation_paper(cmd.q_d[0], cmd.q_d[1:])
    thrust_dir_ned = -R_d.T @ E3
    assert thrust_dir_ned[0] > 0.05


# --- validation ---------------------------------------------------------------------------

@pytest.mark.parametrize("gains, fragment", [
    (Gains(kp=5, kv=5), "(27)"),
    (Gains(kp=-1), "kp must be positive"),
    (Gains(k1=0), "k1 must be positive"),
    (Gains(gamma2=float("nan")), "gamma2 must be a finite number"),
])
def test_invalid_gains_name_the_condition(gains, fragment):
    with pytest.raises(ValueError) as err:
        ObserverFreeController(gains, r1=(0.2, 0, 0.45))
    assert fragment in str(err.value)


@pytest.mark.parametrize("field, value, fragment", [
    ("dt", 0.0, "dt must be in"),
    ("dt", -0.001, "dt must be in"),
    ("dt", 5.0, "dt must be in"),
    ("dt", float("nan"), "dt must be in"),
    ("p", (float("nan"), 0, 0), "p has a non-finite"),
    ("v", (0, float("inf"), 0), "v has a non-finite"),
    ("b1", (0, 0, 0), "b1 (magnetometer) is the zero vector"),
    ("b2", (0, 0, 0), "b2 (accelerometer) is exactly zero"),
    ("b2", (0, 0, float("-inf")), "b2 has a non-finite"),
    ("p_ref", (1, 2), "p_ref must be a length-3"),
])
def test_bad_inputs_raise_and_leave_the_state_untouched(field, value, fragment):
    ctrl = ObserverFreeController(Gains(), r1=(0.2, 0, 0.45), v_hat0=(0.1, 0.2, 0.3))
    args = dict(dt=0.004, p=(0, 0, -5), v=(0, 0, 0), b1=(0.2, 0, 0.45), b2=(0, 0, -g), p_ref=(1, 0, -5))
    args[field] = value
    with pytest.raises(InvalidMeasurement) as err:
        ctrl.update(**args)
    assert fragment in str(err.value)
    assert ctrl.v_hat == (0.1, 0.2, 0.3)


finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.lists(finite, min_size=15, max_size=15), st.floats(1e-6, 0.5))
def test_never_returns_non_finite_for_finite_inputs(xs, dt):
    p, v, b1, b2, p_ref = (xs[i:i + 3] for i in range(0, 15, 3))
    if max(map(abs, b1)) < 1e-3 or max(map(abs, b2)) == 0.0:
        return
    cmd = ObserverFreeController(Gains(), r1=(0.2, 0, 0.45)).update(dt, p, v, b1, b2, p_ref)
    values = [cmd.thrust, *cmd.body_rate, *cmd.v_hat, *cmd.q_d]
    assert all(math.isfinite(x) for x in values)
    lo, hi = Gains().thrust_bounds()
    assert lo <= cmd.thrust <= hi


def test_accepts_numpy_arrays_and_returns_plain_floats():
    ctrl = ObserverFreeController(Gains(), r1=np.array([0.2, 0.0, 0.45]))
    cmd = ctrl.update(np.float64(0.004), np.zeros(3), np.zeros(3), np.array([0.2, 0, 0.45]),
                      np.array([0, 0, -g]), np.array([1.0, 0, 0]))
    assert len(cmd.body_rate) == 3 and all(type(x) is float for x in cmd.body_rate)
    assert type(cmd.thrust) is float


# --- the extensions (26'), (33'), (34'): trajectory feedforward and bounded integral ---------

def test_tracking_law_is_exactly_the_paper_law_for_a_constant_reference():
    # v_ref = a_ref = j_ref = 0 and ki = 0: the paper's (26), (33), (34) to the last bit.
    rng = np.random.default_rng(RNG_SEED)
    r1 = np.array([0.17, 0.01, 0.47])
    for _ in range(100):
        p, v, p_ref = rng.normal(size=3) * 10, rng.normal(size=3) * 3, rng.normal(size=3) * 10
        b1, b2, v_hat = rng.normal(size=3), rng.normal(size=3) * 8, rng.normal(size=3) * 2
        a = ObserverFreeController(Gains(), r1=r1, v_hat0=v_hat).update(0.004, p, v, b1, b2, p_ref)
        b = ObserverFreeController(Gains(ki=0.0), r1=r1, v_hat0=v_hat).update(
            0.004, p, v, b1, b2, p_ref, (0, 0, 0), (0, 0, 0), (0, 0, 0), integrate=True)
        assert a == b
        assert b.zeta == (0.0, 0.0, 0.0) and b.mu_i == (0.0, 0.0, 0.0)


def _down_guard(ctrl, gains, e_p, e_v):
    """The down guard on a_r3 at this sample: a_ref_down_max near the reference, less by the
    far gains' growth (26u) far from it (the controller keeps mu_d3 < g (1 - THRUST_FLOOR))."""
    kp, kv, _ = eq.scheduled_gains(e_p, e_v, gains)
    return max(0.0, ctrl.a_ref_down_max - (kp - gains.kp) - (kv - gains.kv))


def _random_extended(rng, gains):
    p, v, p_ref = rng.normal(size=3) * 10, rng.normal(size=3) * 3, rng.normal(size=3) * 10
    v_ref, a_ref, j_ref = rng.normal(size=3) * 3, rng.normal(size=3) * 0.4, rng.normal(size=3) * 2
    b1, b2, v_hat = rng.normal(size=3), rng.normal(size=3) * 8, rng.normal(size=3) * 2
    zeta = rng.normal(size=3) * rng.choice([0.1, 1.0, 5.0])
    if rng.random() < 0.5:          # inside the integral's window too
        p = p_ref + rng.normal(size=3) * 0.3
    return p, v, p_ref, v_ref, a_ref, j_ref, b1, b2, v_hat, zeta


def test_fast_extended_update_equals_reference_equations():
    from vtol_offboard.controller import ZETA_MAX

    rng = np.random.default_rng(RNG_SEED + 1)
    r1 = np.array([0.17, 0.01, 0.47])
    for gains in (Gains(ki=0.8), Gains(kp=2.5, kv=2.5, ki=2.0, ki_bound=1.5),
                  Gains(ki=0.5, gamma2_floor=0.15, gamma2_vtilde=1.2)):
        for integrate in (True, False):
            for _ in range(100):
                p, v, p_ref, v_ref, a_ref, j_ref, b1, b2, v_hat, zeta = _random_extended(rng, gains)
                ctrl = ObserverFreeController(gains, r1=r1, v_hat0=v_hat)
                z0 = zeta if np.linalg.norm(zeta) <= ZETA_MAX else zeta / np.linalg.norm(zeta) * ZETA_MAX
                ctrl.reset(v_hat, z0)
                a_ref[2] = min(a_ref[2], 0.9 * _down_guard(ctrl, gains, p - p_ref, v - v_ref))
                assert np.linalg.norm(a_ref) < ctrl.a_ref_max and a_ref[2] < ctrl.a_ref_down_max  # no guard
                cmd = ctrl.update(1e-4, p, v, b1, b2, p_ref, v_ref, a_ref, j_ref, integrate=integrate)
                u_t, omega, _ = eq.reference_step(gains, r1, g, v_hat, 1e-4, p, v, b1, b2, p_ref,
                                                  v_ref, a_ref, j_ref, z0, integrate)
                assert cmd.thrust == pytest.approx(u_t, rel=1e-12)
                np.testing.assert_allclose(cmd.body_rate, omega, rtol=1e-9, atol=1e-9)
                kp, kv, _ = eq.scheduled_gains(p - p_ref, v - v_ref, gains)
                mu_d = eq.desired_acceleration_tracking(p - p_ref, v - v_ref, z0, a_ref, kp, kv, gains.ki_bound)
                np.testing.assert_allclose(cmd.mu_d, mu_d, atol=1e-12)
                np.testing.assert_allclose(cmd.e_v, v - v_ref, atol=1e-12)


def test_f_mu_d_tracking_is_mu_d_dot_along_the_flow():
    # (33') with e_mu = 0 and delta = 0: along p_dot = v, v_dot = mu_d, zeta_dot = (ki/kI) e_p and a
    # reference p_r(t) with its own derivatives, mu_d_dot = f_mu_d (central difference in t).
    rng = np.random.default_rng(RNG_SEED + 2)
    G = Gains(kp=2.5, kv=3.0, ki=1.2, ki_bound=1.5)
    kI, gi = G.ki_bound, G.ki / G.ki_bound
    for _ in range(20):
        c = rng.normal(size=(4, 3)) * np.array([[5], [2], [0.5], [0.3]])   # p_r(t) = sum c_k t^k / k!

        def ref(t):
            pr = c[0] + c[1] * t + c[2] * t**2 / 2 + c[3] * t**3 / 6
            vr = c[1] + c[2] * t + c[3] * t**2 / 2
            ar = c[2] + c[3] * t
            return pr, vr, ar, c[3]

        t0 = rng.uniform(-1, 1)
        p, v, zeta = rng.normal(size=3) * 4, rng.normal(size=3) * 2, rng.normal(size=3) * 0.7
        pr, vr, ar, jr = ref(t0)
        mu = eq.desired_acceleration_tracking(p - pr, v - vr, zeta, ar, G.kp, G.kv, kI)
        zd = gi * (p - pr)
        h_ = 1e-6

        def mu_at(s):
            prs, vrs, ars, _ = ref(t0 + s)
            return eq.desired_acceleration_tracking(p + s * v - prs, v + s * mu - vrs, zeta + s * zd, ars,
                                                    G.kp, G.kv, kI)

        fd = (mu_at(h_) - mu_at(-h_)) / (2 * h_)
        f = eq.f_mu_d_tracking(p - pr, v - vr, zeta, zd, mu, ar, jr, G.kp, G.kv, kI)
        np.testing.assert_allclose(f, fd, atol=1e-6)


def test_thrust_stays_inside_28_prime_with_feedforward_and_integral():
    # mu_d3 <= a_r3 + kp + kv + kI < g with a_r3 guarded to a_ref_down_max, |a_r| to a_ref_max:
    # u_t inside (28') and the desired tilt below 90 deg (eta_d^2 > 1/2), however large a_r was.
    rng = np.random.default_rng(RNG_SEED + 3)
    G = Gains(ki=1.0)
    for _ in range(500):
        p, v, p_ref, v_ref, a_ref, j_ref, b1, b2, v_hat, zeta = _random_extended(rng, G)
        a_ref = a_ref * rng.choice([1.0, 10.0, 1e3])        # far beyond what a planner would ask
        ctrl = ObserverFreeController(G, r1=(0.2, 0, 0.45))
        ctrl.reset((0, 0, 0), zeta / max(1.0, np.linalg.norm(zeta) / 3.0))
        cmd = ctrl.update(0.004, p, v, b1, b2, p_ref, v_ref, a_ref, j_ref)
        lo, hi = G.thrust_bounds(g, ctrl.a_ref_max, ctrl.a_ref_down_max)
        # (28u): near the reference the feedforward guard leaves 0.2 g; far from it (26u) the
        # far gains' own band g - kp_far - kv_far - kI (the down guard is then 0)
        kp_hi, kv_hi = G.far_gains
        assert lo == pytest.approx(min(0.2 * g, g - kp_hi - kv_hi - G.ki_bound))
        assert lo - 1e-9 <= cmd.thrust <= hi + 1e-9
        if np.linalg.norm(p - p_ref) <= G.far_from_m:
            assert cmd.thrust >= 0.2 * g - 1e-9
        assert np.linalg.norm(cmd.a_ref) <= ctrl.a_ref_max * (1 + 1e-12)
        assert cmd.a_ref[2] <= ctrl.a_ref_down_max + 1e-12 and cmd.q_d[0] ** 2 > 0.5
        assert np.linalg.norm(cmd.mu_i) < G.ki_bound


def test_integral_integrates_freezes_and_clamps():
    from vtol_offboard.controller import ZETA_MAX

    G = Gains(ki=0.6, ki_bound=1.5)
    ctrl = ObserverFreeController(G, r1=(0.2, 0, 0.45))
    far = (0.01, (2.0, 0.0, 0.0), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -g), (0, 0, 0))
    ctrl.update(*far)
    assert ctrl.zeta == (0.0, 0.0, 0.0)                                            # outside the window
    args = (0.01, (0.5, 0.0, 0.0), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -g), (0, 0, 0))
    ctrl.update(*args)
    np.testing.assert_allclose(ctrl.zeta, (0.01 * 0.6 / 1.5 * 0.5, 0, 0), rtol=1e-12)  # (ki/kI) e_p dt
    z = ctrl.zeta
    ctrl.update(*args, integrate=False)
    assert ctrl.zeta == z                                                          # frozen
    for _ in range(5000):
        cmd = ctrl.update(*args)
    assert np.linalg.norm(ctrl.zeta) == pytest.approx(ZETA_MAX)                    # clamped
    assert cmd.mu_i[0] == pytest.approx(-1.5 * ZETA_MAX / math.sqrt(1 + ZETA_MAX**2))  # |mu_i| < kI
    back = ctrl.update(0.01, (-0.5, 0, 0), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -g), (0, 0, 0))
    assert back.zeta[0] == pytest.approx(ZETA_MAX)
    assert ctrl.zeta[0] < ZETA_MAX                                                 # unwinds at once


def test_integral_gain_validation():
    with pytest.raises(ValueError, match="ki = 1 > 0 needs ki_bound > 0"):
        Gains(ki=1.0, ki_bound=0.0).validate()
    with pytest.raises(ValueError, match=r"kp \+ kv \+ ki_bound < g"):
        Gains(kp=4, kv=4, ki=1.0, ki_bound=2.0).validate()
    with pytest.raises(ValueError, match="ki must be >= 0"):
        Gains(ki=-0.1).validate()
    Gains(kp=4, kv=4, ki=0.0, ki_bound=2.0).validate()   # the bound only counts with ki > 0


def test_beta_schedule_reaches_the_paper_gains_for_large_v_tilde_and_is_off_at_floor_one():
    from vtol_offboard.equations import beta_schedule

    assert beta_schedule((5.0, 0, 0), 1.0, 1.2) == 1.0                   # floor 1: constant (35)
    assert beta_schedule((0.0, 0, 0), 0.15, 1.2) == pytest.approx(0.15)
    assert beta_schedule((0.6, 0, 0), 0.15, 1.2) == pytest.approx(0.15 + 0.85 * 0.5)
    assert beta_schedule((0.0, 3.0, 0), 0.15, 1.2) == pytest.approx(1.0)
    # near equilibrium the whole beta shrinks by the factor, both terms alike (their balance kept)
    rng = np.random.default_rng(9)
    r1 = np.array([0.2, 0.0, 0.45])
    for _ in range(20):
        p, v, p_ref = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        b1, b2 = rng.normal(size=3), rng.normal(size=3) * 8
        v_hat = v - rng.normal(size=3) * 0.05                                 # |v_tilde| small
        full = ObserverFreeController(Gains(gamma2_floor=1.0, ki=0.0, gamma_heading=0.0), r1=r1, v_hat0=v_hat).update(0.004, p, v, b1, b2, p_ref)
        sched = ObserverFreeController(Gains(ki=0.0, gamma_heading=0.0), r1=r1, v_hat0=v_hat).update(0.004, p, v, b1, b2, p_ref)
        k = beta_schedule(v - v_hat, Gains().gamma2_floor, Gains().gamma2_vtilde)
        np.testing.assert_allclose(sched.beta, k * np.asarray(full.beta), rtol=1e-12, atol=1e-12)
    # the fast law with the schedule off is the paper's law to the last bit
    for _ in range(50):
        args = (0.004, rng.normal(size=3), rng.normal(size=3), rng.normal(size=3), rng.normal(size=3) * 8,
                rng.normal(size=3))
        a = ObserverFreeController(Gains(gamma2_floor=1.0), r1=(0.2, 0, 0.45)).update(*args)
        b = ObserverFreeController(Gains(gamma2_floor=1.0, gamma2_vtilde=0.01), r1=(0.2, 0, 0.45)).update(*args)
        assert a == b
    with pytest.raises(ValueError, match="gamma2_floor"):
        Gains(gamma2_floor=1.5).validate()


# --- the heading reference chi: (Y1)-(Y4), (34'') (docs/tracking.md "The heading") ----------

def test_heading_law_with_chi_zero_is_exactly_the_law_without_it():
    # chi = chi_dot = 0 passed explicitly: command for command the same as not passing them
    rng = np.random.default_rng(RNG_SEED + 10)
    r1 = np.array([0.17, 0.01, 0.47])
    for gains in (Gains(), Gains(ki=0.8, gamma2_floor=0.15, gamma2_vtilde=1.2)):
        a_ctrl = ObserverFreeController(gains, r1=r1)
        b_ctrl = ObserverFreeController(gains, r1=r1)
        for _ in range(200):
            p, v, p_ref, v_ref, a_ref, j_ref, b1, b2, _, _ = _random_extended(rng, gains)
            a = a_ctrl.update(0.004, p, v, b1, b2, p_ref, v_ref, a_ref, j_ref)
            b = b_ctrl.update(0.004, p, v, b1, b2, p_ref, v_ref, a_ref, j_ref, chi=0.0, chi_dot=0.0)
            assert a == b
        assert a_ctrl.v_hat == b_ctrl.v_hat and a_ctrl.zeta == b_ctrl.zeta


def test_fast_heading_update_equals_reference_equations():
    from vtol_offboard.controller import ZETA_MAX

    rng = np.random.default_rng(RNG_SEED + 11)
    r1 = np.array([0.17, 0.01, 0.47])
    for gains in (Gains(), Gains(ki=0.8), Gains(ki=0.5, gamma2_floor=0.15, gamma2_vtilde=1.2),
                  Gains(gamma_heading=0.5)):
        for _ in range(150):
            p, v, p_ref, v_ref, a_ref, j_ref, b1, b2, v_hat, zeta = _random_extended(rng, gains)
            chi, chi_dot = rng.uniform(-7.0, 7.0), rng.normal() * 1.5
            ctrl = ObserverFreeController(gains, r1=r1, v_hat0=v_hat)
            z0 = zeta if np.linalg.norm(zeta) <= ZETA_MAX else zeta / np.linalg.norm(zeta) * ZETA_MAX
            ctrl.reset(v_hat, z0)
            a_ref[2] = min(a_ref[2], 0.9 * _down_guard(ctrl, gains, p - p_ref, v - v_ref))
            a_ref = a_ref if np.linalg.norm(a_ref) < ctrl.a_ref_max else a_ref * 0.5 * ctrl.a_ref_max / np.linalg.norm(a_ref)
            dt = 1e-4
            cmd = ctrl.update(dt, p, v, b1, b2, p_ref, v_ref, a_ref, j_ref, chi=chi, chi_dot=chi_dot)
            u_t, omega, vh_next = eq.reference_step(gains, r1, g, v_hat, dt, p, v, b1, b2, p_ref,
                                                    v_ref, a_ref, j_ref, z0, True, chi, chi_dot)
            assert cmd.thrust == pytest.approx(u_t, rel=1e-12)
            np.testing.assert_allclose(cmd.body_rate, omega, rtol=1e-9, atol=1e-9)
            # v_hat (36) with R_d^chi: the ZOH step (fast) and Euler (reference) agree to O(k1 dt)
            # relative on the increment
            inc, inc_ref = np.array(cmd.v_hat) - v_hat, vh_next - v_hat
            np.testing.assert_allclose(inc, inc_ref, rtol=0, atol=gains.k1 * dt * np.abs(inc_ref).max() + 1e-15)
            mu_d = np.array(cmd.mu_d)
            np.testing.assert_allclose(cmd.q_d, eq.desired_attitude_heading(mu_d, g, chi), atol=1e-12)
            # the quaternion and the rotation of (Y2) say the same
            np.testing.assert_allclose(rotation_paper(cmd.q_d[0], cmd.q_d[1:]),
                                       eq.desired_rotation_heading(mu_d, g, chi), atol=1e-12)


def test_heading_keeps_the_thrust_direction_17_and_sets_the_heading():
    rng = np.random.default_rng(RNG_SEED + 12)
    for _ in range(100):
        mu_d, chi = random_mu_d(rng, 6.0), rng.uniform(-np.pi, np.pi)
        R0, Rc = eq.desired_rotation(mu_d, g), eq.desired_rotation_heading(mu_d, g, chi)
        u_t = eq.thrust_from_mu_d(mu_d, g)
        np.testing.assert_allclose(g * E3 - u_t * Rc.T @ E3, mu_d, atol=1e-12)      # (17)
        np.testing.assert_allclose(Rc.T @ E3, R0.T @ E3, atol=1e-12)
    # at hover (mu_d = 0) the body x axis points to chi, and R_d^chi r1 is r1 turned by -chi
    for chi in (0.0, 0.5, np.pi / 2, -2.0, np.pi):
        Rc = eq.desired_rotation_heading(np.zeros(3), g, chi)
        np.testing.assert_allclose(Rc.T @ np.array([1.0, 0, 0]), [np.cos(chi), np.sin(chi), 0.0], atol=1e-12)
        r1 = np.array([0.2, 0.05, 0.45])
        np.testing.assert_allclose(Rc @ r1, eq.heading_rotation(-chi) @ r1, atol=1e-12)


def test_heading_rate_term_is_the_derivative_of_the_turned_attitude():
    # (Y4): along mu_d(t) and chi(t) on polynomials, d/dt (R_d^chi r1) = -S(omega_d^chi) R_d^chi r1
    # with omega_d^chi = Z^T M(mu_d) mu_d_dot + chi_dot e3 (central differences); and the
    # quaternion Q_d^chi(t) differentiates to the same body rate (22)
    rng = np.random.default_rng(RNG_SEED + 13)
    r1 = np.array([0.17, 0.01, 0.47]) / np.linalg.norm([0.17, 0.01, 0.47])
    h_ = 1e-6
    for _ in range(50):
        mu0, mu1, mu2 = random_mu_d(rng, 5.0), rng.normal(size=3), rng.normal(size=3) * 0.3
        c0, c1, c2 = rng.uniform(-np.pi, np.pi), rng.normal() * 1.5, rng.normal() * 2.0
        mu = lambda t: mu0 + mu1 * t + mu2 * t * t / 2
        chi = lambda t: c0 + c1 * t + c2 * t * t / 2
        Rr = lambda t: eq.desired_rotation_heading(mu(t), g, chi(t)) @ r1
        fd = (Rr(h_) - Rr(-h_)) / (2 * h_)
        w = eq.desired_rate_heading(eq.M_matrix(mu0, g), mu1, c0, c1)
        np.testing.assert_allclose(fd, -np.cross(w, Rr(0.0)), atol=1e-7)
        Q = lambda t: eq.desired_attitude_heading(mu(t), g, chi(t))
        w_q = body_rate_from_quat_derivative(Q(0.0), (Q(h_) - Q(-h_)) / (2 * h_))
        np.testing.assert_allclose(w_q, w, atol=1e-7)


def test_fast_heading_rate_feedforward_is_chi_dot_on_the_body_z_axis():
    # the only trace of chi_dot in omega is chi_dot e3, whatever chi
    rng = np.random.default_rng(RNG_SEED + 14)
    r1 = np.array([0.17, 0.01, 0.47])
    for _ in range(50):
        p, v, p_ref, v_ref, a_ref, j_ref, b1, b2, v_hat, _ = _random_extended(rng, Gains())
        chi, wz = rng.uniform(-4, 4), rng.normal()
        a = ObserverFreeController(Gains(), r1=r1, v_hat0=v_hat).update(0.004, p, v, b1, b2, p_ref, chi=chi)
        b = ObserverFreeController(Gains(), r1=r1, v_hat0=v_hat).update(0.004, p, v, b1, b2, p_ref, chi=chi,
                                                                         chi_dot=wz)
        assert a.body_rate[:2] == b.body_rate[:2]
        assert b.body_rate[2] - a.body_rate[2] == pytest.approx(wz, abs=1e-12)


@pytest.mark.parametrize("chi, chi_dot", [(math.nan, 0.0), (0.0, math.inf), ("north", 0.0)])
def test_non_finite_heading_is_rejected(chi, chi_dot):
    ctrl = ObserverFreeController(Gains(), r1=(0.2, 0.0, 0.45))
    with pytest.raises((InvalidMeasurement, ValueError)):
        ctrl.update(0.004, (0, 0, -5), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -9.8), (0, 0, -5), chi=chi, chi_dot=chi_dot)
    assert ctrl.v_hat == (0.0, 0.0, 0.0)


# --- issue 19 item 4: the gains far from the reference (26u), (33u), and the integral's taper (26u')

def test_far_schedule_is_the_law_as_before_within_far_from_m_to_the_last_bit():
    rng = np.random.default_rng(RNG_SEED + 40)
    r1 = np.array([0.2, 0.0, 0.45])
    G, OFF = Gains(), Gains(kp_far=0.0, kv_far=0.0)
    assert G.scheduled and not OFF.scheduled
    for _ in range(200):
        p_ref = rng.normal(size=3) * 10
        d = rng.normal(size=3)
        p = p_ref + d / np.linalg.norm(d) * rng.uniform(0, G.far_from_m)
        v = rng.normal(size=3) * G.ki_speed_m_s / 2 if rng.random() < 0.5 else rng.normal(size=3) * 3
        b1, b2, v_hat = rng.normal(size=3), rng.normal(size=3) * 8, rng.normal(size=3)
        a = ObserverFreeController(G, r1=r1, v_hat0=v_hat).update(0.004, p, v, b1, b2, p_ref)
        b = ObserverFreeController(OFF, r1=r1, v_hat0=v_hat).update(0.004, p, v, b1, b2, p_ref)
        assert a.body_rate == b.body_rate and a.thrust == b.thrust and a.v_hat == b.v_hat
        assert ObserverFreeController(G, r1=r1).a_ref_down_max == ObserverFreeController(OFF, r1=r1).a_ref_down_max


def test_far_schedule_reaches_the_far_gains_and_is_c1():
    G = Gains()
    kp_hi, kv_hi = G.far_gains
    assert (kp_hi, kv_hi) == (G.kp_far, G.kv_far) and kp_hi > G.kp
    for n, s_want in ((0.0, 0.0), (G.far_from_m, 0.0), (G.far_to_m, 1.0), (50.0, 1.0),
                      ((G.far_from_m + G.far_to_m) / 2, 0.5)):
        s, _ = eq.far_schedule(np.array([n, 0, 0]), G.far_from_m, G.far_to_m)
        assert s == pytest.approx(s_want)
    # ds/d|e_p| is the derivative of s, and 0 at both ends (C1: no jump in mu_d_dot)
    for n in np.linspace(0, 12, 61):
        h_ = 1e-6
        sp, _ = eq.far_schedule(np.array([n + h_, 0, 0]), G.far_from_m, G.far_to_m)
        sm, _ = eq.far_schedule(np.array([n - h_, 0, 0]), G.far_from_m, G.far_to_m)
        _, ds = eq.far_schedule(np.array([n, 0, 0]), G.far_from_m, G.far_to_m)
        assert ds == pytest.approx((sp - sm) / (2 * h_), abs=1e-6)
    for n in (G.far_from_m, G.far_to_m):
        assert eq.far_schedule(np.array([n, 0, 0]), G.far_from_m, G.far_to_m)[1] == pytest.approx(0.0)


def test_f_mu_d_with_the_far_schedule_is_mu_d_dot_along_the_flow():
    # (33u): with kp(s), kv(s) of (26u), f_mu_d + the schedule's term is mu_d_dot along
    # p_dot = v, v_dot = mu_d (central difference), in the blend, inside and beyond it
    rng = np.random.default_rng(RNG_SEED + 41)
    G = Gains(ki=0.0)

    def mu_of(e_p, e_v):
        kp, kv, _ = eq.scheduled_gains(e_p, e_v, G)
        return eq.desired_acceleration(e_p, e_v, kp, kv)

    for n in list(np.linspace(0.5, 12.0, 24)):
        d = rng.normal(size=3)
        e_p, e_v = d / np.linalg.norm(d) * n, rng.normal(size=3) * 3
        kp, kv, f_s = eq.scheduled_gains(e_p, e_v, G)
        mu = mu_of(e_p, e_v)
        h_ = 1e-6
        fd = (mu_of(e_p + h_ * e_v, e_v + h_ * mu) - mu_of(e_p - h_ * e_v, e_v - h_ * mu)) / (2 * h_)
        f = eq.f_mu_d_tracking(e_p, e_v, np.zeros(3), np.zeros(3), mu, np.zeros(3), np.zeros(3), kp, kv, 0.0)
        np.testing.assert_allclose(f + f_s, fd, atol=1e-6)
        if G.far_from_m < n < G.far_to_m:
            assert np.linalg.norm(f_s) > 1e-6 or abs(e_p @ e_v) < 1e-3   # the term is there


def test_fast_update_equals_reference_equations_in_the_far_schedule():
    # the fast controller's (26u), (33u) against the numpy reference, |e_p| from 0 to 14 m
    rng = np.random.default_rng(RNG_SEED + 42)
    r1 = np.array([0.17, 0.01, 0.47])
    for gains in (Gains(), Gains(ki=0.0, gamma2_floor=1.0), Gains(kp_far=3.0, kv_far=4.0, far_from_m=1.0, far_to_m=4.0)):
        for _ in range(150):
            p_ref = rng.normal(size=3) * 5
            d = rng.normal(size=3)
            p = p_ref + d / np.linalg.norm(d) * rng.uniform(0, 14)
            v, v_hat, b1, b2 = rng.normal(size=3) * 3, rng.normal(size=3), rng.normal(size=3), rng.normal(size=3) * 8
            ctrl = ObserverFreeController(gains, r1=r1, v_hat0=v_hat)
            cmd = ctrl.update(1e-4, p, v, b1, b2, p_ref)
            u_t, omega, _ = eq.reference_step(gains, r1, g, v_hat, 1e-4, p, v, b1, b2, p_ref,
                                              recovering=ctrl.recovering)
            assert cmd.thrust == pytest.approx(u_t, rel=1e-12)
            np.testing.assert_allclose(cmd.body_rate, omega, rtol=1e-9, atol=1e-9)


def test_far_gains_are_held_to_27():
    with pytest.raises(ValueError, match=r"\(27\).*far gains"):
        Gains(kp_far=5.0, kv_far=3.5).validate()          # 5 + 3.5 + 1.5 >= g
    Gains(kp_far=5.0, kv_far=3.5, ki=0.0).validate()       # without the integral it fits
    with pytest.raises(ValueError, match="far_from_m < far_to_m"):
        Gains(far_from_m=5.0, far_to_m=4.0).validate()
    # the far gains never lower a gain: kp = 6 > kp_far keeps kp = 6 everywhere (no schedule)
    assert not Gains(kp=6.0, kv=3.5, ki=0.0).scheduled
    lo, hi = Gains().thrust_bounds()
    assert hi == pytest.approx(g + 4.5 + 3.5 + 1.5) and lo == pytest.approx(g - 4.5 - 3.5 - 1.5)


def test_integral_taper_on_the_speed_error_only_while_recovering():
    # (26u'): zeta_dot x 1 for |e_v| <= v_g, 0 from 2 v_g, linear between, once the vehicle has
    # been beyond far_from_m, until it is back at rest within RECOVERED_M; never in a hold
    from vtol_offboard.controller import RECOVERED_M

    G = Gains(ki=0.6, ki_bound=1.5)
    vg = G.ki_speed_m_s
    far = (0.01, (G.far_from_m + 1.0, 0, 0), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -g), (0, 0, 0))
    args = lambda v: (0.01, (0.6, 0, 0), v, (0.2, 0, 0.45), (0, 0, -g), (0, 0, 0))
    full = G.ki / G.ki_bound * 0.6 * 0.01
    for speed, factor in ((0.0, 1.0), (vg, 1.0), (1.5 * vg, 0.5), (2 * vg, 0.0), (5.0, 0.0)):
        hold = ObserverFreeController(G, r1=(0.2, 0, 0.45))
        hold.update(*args((0.0, speed, 0.0)))
        assert not hold.recovering and hold.zeta[0] == pytest.approx(full), speed   # never tapered
        rec = ObserverFreeController(G, r1=(0.2, 0, 0.45))
        rec.update(*far)
        assert rec.recovering and rec.zeta == (0.0, 0.0, 0.0)     # outside the window: no integral
        cmd = rec.update(*args((0.0, speed, 0.0)))
        assert rec.recovering and rec.zeta[0] == pytest.approx(factor * full), speed
        assert eq.integral_taper((0.0, speed, 0.0), vg) == pytest.approx(factor)
        _, _, _ = eq.reference_step(G, (0.2, 0, 0.45), g, np.zeros(3), 0.01, (0.6, 0, 0), (0.0, speed, 0.0),
                                    (0.2, 0, 0.45), (0, 0, -g), (0, 0, 0), recovering=True)
    # back at rest within RECOVERED_M: recovered, the integral as in a hold again
    rec = ObserverFreeController(G, r1=(0.2, 0, 0.45))
    rec.update(*far)
    rec.update(0.01, (0.9 * RECOVERED_M, 0, 0), (0.0, 0.5 * vg, 0.0), (0.2, 0, 0.45), (0, 0, -g), (0, 0, 0))
    assert not rec.recovering
    off = ObserverFreeController(Gains(ki=0.6, ki_bound=1.5, ki_speed_m_s=0.0), r1=(0.2, 0, 0.45))
    off.update(*far)
    off.update(*args((0.0, 5.0, 0.0)))
    assert not off.recovering and off.zeta[0] == pytest.approx(full)


def test_reference_step_tapers_zeta_dot_when_recovering():
    G = Gains(ki=0.6, ki_bound=1.5)
    r1 = np.array([0.2, 0.0, 0.45])
    a = (G, r1, g, np.zeros(3), 0.004, (0.6, 0.2, 0.0), (0.0, 2.0, 0.0), (0.2, 0, 0.45), (0, 0, -g), (0, 0, 0))
    u0, w0, _ = eq.reference_step(*a)
    u1, w1, _ = eq.reference_step(*a, recovering=True)
    assert u0 == u1 and not np.allclose(w0, w1)      # zeta_dot enters omega through (33')
    ctrl = ObserverFreeController(G, r1=r1)
    ctrl.update(0.004, (G.far_from_m + 1, 0, 0), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -g), (0, 0, 0))
    ctrl.reset(v_hat0=(0, 0, 0))                     # reset clears the flag too
    assert not ctrl.recovering
    ctrl.update(0.004, (G.far_from_m + 1, 0, 0), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -g), (0, 0, 0))
    assert ctrl.recovering
    vh = np.array(ctrl.v_hat)
    cmd = ctrl.update(*a[4:])
    _, w2, _ = eq.reference_step(G, r1, g, vh, *a[4:], recovering=True)
    np.testing.assert_allclose(cmd.body_rate, w2, rtol=1e-9, atol=1e-9)


def test_heading_feedback_35h_reads_the_heading_not_a_tilt():
    # at the hold's attitude (mu_d = 0, R_d^chi = Z(chi)^T), a true heading off chi by psi and a
    # tilt eps left between R and R_d: the sine of (35h) is sin(psi) to second order in eps,
    # while the z part of S(R_d r1) b1 reads the tilt as about eps tan(I) of heading (I = 63.5 deg)
    r1 = np.array([0.2153, 0.0138, 0.4334])
    r1n = r1 / np.linalg.norm(r1)
    chi = 1.2
    R_d = eq.heading_rotation(chi).T @ rotation_paper(1.0, np.zeros(3))
    for psi in (0.0, 0.05, -0.2):
        for eps in (0.0, 0.03, -0.05):
            R = rotation_paper(np.cos(eps / 2), np.array([np.sin(eps / 2), 0.0, 0.0])) @ eq.heading_rotation(chi + psi).T
            b1, b2 = R @ r1, R @ np.array([0.0, 0.0, -g])       # hovering: the thrust carries g
            assert eq.heading_sine(R_d, r1, b1, b2) == pytest.approx(-np.sin(psi), abs=1e-12 + 0.5 * eps * eps)
            if psi == 0.0 and eps:                                     # the plain term reads the tilt
                plain = np.cross(R_d @ r1n, b1 / np.linalg.norm(b1))[2]
                assert abs(eq.heading_sine(R_d, r1, b1, b2)) < 0.1 * abs(plain)
    assert eq.heading_sine(R_d, r1, R_d @ r1, np.zeros(3)) == 0.0  # free fall: no vertical


def test_heading_feedback_35h_takes_the_expected_field_about_the_asked_specific_force():
    # in a leg's deceleration, in drag or in wind the accelerometer's axis is not the desired
    # thrust axis R_d e3: with the vehicle at R_d and the specific force the reference asks for
    # (b2 = R_d (a_ref - g e3)), the sine is 0; taken about R_d e3 it would read the difference
    # (here 0.25 g of horizontal specific force, 14 deg) as a heading of several degrees
    r1 = np.array([0.2153, 0.0138, 0.4334])
    chi = 0.7
    a_ref = np.array([-2.0, 1.2, 0.3])
    for mu_d in (np.zeros(3), np.array([1.5, -0.8, 0.4])):          # thrust tilted by drag, wind
        eta_d, q_d = eq.desired_attitude(mu_d, g)
        R_d = eq.heading_rotation(chi).T @ rotation_paper(eta_d, q_d)
        b1, b2 = R_d @ r1, R_d @ (a_ref - np.array([0.0, 0.0, g]))
        assert eq.heading_sine(R_d, r1, b1, b2, a_ref, g) == pytest.approx(0.0, abs=1e-12)
        assert abs(eq.heading_sine(R_d, r1, b1, b2)) > np.sin(np.radians(3.0))
        for psi in (0.1, -0.3):      # a heading error about that axis is read as it is
            f = a_ref - np.array([0.0, 0.0, g])
            axis = -f / np.linalg.norm(f)
            K = skew(axis)
            Rz = np.eye(3) + np.sin(psi) * K + (1 - np.cos(psi)) * K @ K   # rotate by psi about the axis (world)
            R = R_d @ Rz.T
            b1, b2 = R @ r1, R @ f
            assert eq.heading_sine(R_d, r1, b1, b2, a_ref, g) == pytest.approx(-np.sin(psi), abs=1e-9)


def test_heading_feedback_on_by_default_and_its_gain_checked():
    assert Gains().gamma_heading == 0.5
    with pytest.raises(ValueError, match="gamma_heading must be >= 0"):
        Gains(gamma_heading=-0.1).validate()
    # on, it turns the nose back: 10 deg east of the reference -> a westward (negative) yaw rate
    r1 = (0.2153, 0.0138, 0.4334)
    psi = np.radians(10.0)
    b1 = tuple(eq.heading_rotation(psi).T @ np.array(r1))
    rates = []
    for gh in (0.0, 0.5):
        ctrl = ObserverFreeController(Gains(gamma_heading=gh), r1=r1)
        for _ in range(3):
            cmd = ctrl.update(0.004, (0, 0, 0), (0, 0, 0), b1, (0, 0, -g), (0, 0, 0))
        rates.append(cmd.body_rate[2])
    assert rates[1] - rates[0] == pytest.approx(-0.5 * np.sin(psi), rel=0.02)
