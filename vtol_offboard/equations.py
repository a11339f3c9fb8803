"""The paper's equations, one function each, in numpy: the readable reference of the law.

Frames: inertial I = local NED (m, m/s), body B = FRD.  R is the paper's R of eq. (3),
inertial to body (R = R_mav^T).  g e3 points down.  Units: mu_d, u_t in m/s^2, omega in
rad/s.  b1 and r1 enter only through their directions (normalised by the caller).

``ObserverFreeController`` in ``controller.py`` computes the same law in plain floats for
speed; the tests hold the two equal, and ``reference_step`` below is also the
"straightforward numpy version" the benchmark compares against.
"""
from __future__ import annotations

import numpy as np

from .gains import GRAVITY
from .geometry import E3, rotation_paper, skew


def h(u) -> np.ndarray:
    """Bounded function h(u) = (1 + u^T u)^(-1/2) u of section II-C, satisfying (7)."""
    u = np.asarray(u, dtype=float)
    return u / np.sqrt(1.0 + u @ u)


def phi(u) -> np.ndarray:
    """phi(u) = dh/du = (1 + u^T u)^(-3/2) (I - S(u)^2), eq. (8)."""
    u = np.asarray(u, dtype=float)
    Su = skew(u)
    return (1.0 + u @ u) ** -1.5 * (np.eye(3) - Su @ Su)


def desired_acceleration(e_p, v, kp: float, kv: float) -> np.ndarray:
    """mu_d = -k_p h(e_p) - k_v h(v), eq. (26), m/s^2 in NED."""
    return -kp * h(e_p) - kv * h(v)


def desired_acceleration_tracking(e_p, e_v, zeta, a_r, kp: float, kv: float, kI: float) -> np.ndarray:
    """mu_d = a_r - k_p h(e_p) - k_v h(e_v) - k_I h(zeta), eq. (26') (docs/tracking.md).

    e_p = p - p_r, e_v = v - v_r; zeta the integral state.  With v_r = a_r = 0, zeta = 0 it is (26).
    """
    return np.asarray(a_r, float) - kp * h(e_p) - kv * h(e_v) - kI * h(zeta)


def f_mu_d_tracking(e_p, e_v, zeta, zeta_dot, mu_d, a_r, j_r, kp: float, kv: float, kI: float) -> np.ndarray:
    """f_mu_d = j_r - k_p phi(e_p) e_v - k_v phi(e_v) (mu_d - a_r) - k_I phi(zeta) zeta_dot, eq. (33').

    The part of mu_d_dot known without the attitude when v_dot = mu_d (e_mu = delta = 0); with a
    constant reference and no integral it is (33).  m/s^3, NED.
    """
    return (np.asarray(j_r, float) - kp * phi(e_p) @ np.asarray(e_v, float)
            - kv * phi(e_v) @ (np.asarray(mu_d, float) - np.asarray(a_r, float))
            - kI * phi(zeta) @ np.asarray(zeta_dot, float))


def thrust_from_mu_d(mu_d, g: float) -> float:
    """u_t = ||mu_d - g e3||, eq. (19), m/s^2 (thrust per unit mass)."""
    return float(np.linalg.norm(np.asarray(mu_d, float) - g * E3))


def desired_attitude(mu_d, g: float) -> tuple[float, np.ndarray]:
    """Q_d = (eta_d, q_d) from eqs. (20)-(21); valid for mu_d off the set L of eq. (18)."""
    mu_d = np.asarray(mu_d, dtype=float)
    u_t = thrust_from_mu_d(mu_d, g)
    eta_d = np.sqrt(0.5 * (1.0 + (g - mu_d[2]) / u_t))
    q_d = skew(mu_d) @ E3 / (2.0 * u_t * eta_d)
    return float(eta_d), q_d


def desired_rotation(mu_d, g: float) -> np.ndarray:
    """R_d = R(eta_d, q_d) by eq. (3): inertial to desired body frame."""
    eta_d, q_d = desired_attitude(mu_d, g)
    return rotation_paper(eta_d, q_d)


def M_matrix(mu_d, g: float, u_t: float | None = None, eta_d: float | None = None) -> np.ndarray:
    """M(mu_d) of eq. (24): omega_d = M(mu_d) mu_d_dot (23), rad/s per m/s^3.

    u_t and eta_d of (19)-(20) may be passed when already computed.
    """
    mu_d = np.asarray(mu_d, dtype=float)
    if u_t is None:
        u_t = thrust_from_mu_d(mu_d, g)
    if eta_d is None:
        eta_d, _ = desired_attitude(mu_d, g)
    S_mu, S_e3 = skew(mu_d), skew(E3)
    S_a = skew(mu_d - g * E3)
    inner = (
        -4.0 * np.outer(S_mu @ E3, E3)
        + 4.0 * eta_d**2 * u_t * S_e3
        + 2.0 * S_mu
        - 2.0 * (E3 @ mu_d) * S_e3
    )
    return inner @ S_a @ S_a / (4.0 * eta_d**2 * u_t**4)


def f_mu_d(e_p, v, kp: float, kv: float) -> np.ndarray:
    """f_mu_d = -k_p phi(e_p) v + k_v phi(v) (k_p h(e_p) + k_v h(v)), eq. (33), m/s^3."""
    return -kp * phi(e_p) @ np.asarray(v, float) + kv * phi(v) @ (kp * h(e_p) + kv * h(v))


def beta(R_d, r1, b1, v, v_hat, b2, k1: float, gamma1: float, gamma2: float) -> np.ndarray:
    """beta = gamma_1 S(R_d r_1) b_1 + gamma_2 k_1 S(R_d (v - v_hat)) b_2, eq. (35), rad/s."""
    return gamma1 * np.cross(R_d @ r1, b1) + gamma2 * k1 * np.cross(R_d @ (np.asarray(v) - v_hat), b2)


def heading_sine(R_d, r1, b1, b2, a_ref=None, g: float = GRAVITY) -> float:
    """(35h) the sine of the heading error about the specific-force axis (body frame): the
    horizontal parts h_m of b1 about d_m = -b2/|b2| and h_d of R_d r1 about
    d_d = R_d (g e3 - a_ref)/|g e3 - a_ref| (the specific force the reference asks for; R_d e3 at
    rest), and sin = (h_d x h_m) . d_m / (|h_d| |h_m|); 0 without a vertical (|b2| <= 1 m/s^2)
    or a horizontal part."""
    b2 = np.asarray(b2, float)
    if np.linalg.norm(b2) <= 1.0:
        return 0.0
    d_m = -b2 / np.linalg.norm(b2)
    m = np.asarray(b1, float) / np.linalg.norm(b1)
    Rr = R_d @ (np.asarray(r1, float) / np.linalg.norm(r1))
    u = np.array([0.0, 0.0, float(g)]) - (np.zeros(3) if a_ref is None else np.asarray(a_ref, float))
    d_d = R_d @ (u / np.linalg.norm(u))
    h_m, h_d = m - (m @ d_m) * d_m, Rr - (Rr @ d_d) * d_d
    nn = np.linalg.norm(h_m) * np.linalg.norm(h_d)
    return 0.0 if nn < 1e-9 else float(np.cross(h_d, h_m) @ d_m / nn)


def beta_schedule(v_tilde, floor: float, v_s: float) -> float:
    """The factor on beta's gains (35), scheduled on |v_tilde|: floor + (1 - floor) min(1, |v_tilde| / v_s).

    floor = 1 is the paper's constant gamma_1, gamma_2.  Near equilibrium (|v_tilde| small) both
    corrections of beta are weakened to floor x (gamma_1, gamma_2), which keeps the attitude loop
    slower than a real rate loop and keeps their balance (a magnetometer disturbance tilts the
    vehicle no more than with the paper's gains; docs/gains.md); a large attitude error makes
    v_tilde grow (v_hat follows R_d^T b2 + g e3, v the true acceleration) and gives back the
    full gains.
    """
    if floor >= 1.0:
        return 1.0
    n = float(np.linalg.norm(v_tilde))
    return floor + (1.0 - floor) * min(1.0, n / v_s)


def far_schedule(e_p, far_from_m: float, far_to_m: float) -> tuple[float, float]:
    """(s, ds/d|e_p|) of the schedule (26u): s = 3x^2 - 2x^3, x = (|e_p| - r0) / (r1 - r0) in [0, 1].

    kp(s) = kp + s (kp_far - kp), kv(s) = kv + s (kv_far - kv) in (26'): 0 within r0 of the
    reference (the law as before), 1 beyond r1; C1 in e_p, so mu_d_dot stays bounded."""
    n = float(np.linalg.norm(e_p))
    x = min(1.0, max(0.0, (n - far_from_m) / (far_to_m - far_from_m)))
    return x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x) / (far_to_m - far_from_m)


def integral_taper(e_v, ki_speed_m_s: float) -> float:
    """The factor on zeta_dot (26u'): 1 for |e_v| <= v_g, 0 from 2 v_g, linear between (v_g = 0: 1)."""
    n = float(np.linalg.norm(e_v))
    if ki_speed_m_s <= 0.0 or n <= ki_speed_m_s:
        return 1.0
    return max(0.0, 2.0 - n / ki_speed_m_s)


def scheduled_gains(e_p, e_v, gains) -> tuple[float, float, np.ndarray]:
    """kp(s), kv(s) of (26u) and the schedule's part of mu_d_dot, (33u):
    -s_dot ((kp_far - kp) h(e_p) + (kv_far - kv) h(e_v)), s_dot = ds/d|e_p| (e_p . e_v) / |e_p|.

    Returns (kp, kv, 0) when the schedule is off (Gains.scheduled False)."""
    e_p, e_v = np.asarray(e_p, float), np.asarray(e_v, float)
    if not gains.scheduled:
        return gains.kp, gains.kv, np.zeros(3)
    kp_hi, kv_hi = gains.far_gains
    dkp, dkv = kp_hi - gains.kp, kv_hi - gains.kv
    s, ds = far_schedule(e_p, gains.far_from_m, gains.far_to_m)
    n = float(np.linalg.norm(e_p))
    s_dot = ds * (e_p @ e_v) / n if n > 0 else 0.0
    return gains.kp + s * dkp, gains.kv + s * dkv, -s_dot * (dkp * h(e_p) + dkv * h(e_v))


def body_rate(M, f_mu, v, R_d, b2, u_t: float, kv: float, beta_) -> np.ndarray:
    """omega = M(mu_d) (f_mu_d - k_v phi(v) R_d^T (b_2 + u_t e_3)) + beta, eq. (34), rad/s FRD.

    For (34') pass e_v = v - v_r as ``v`` and f_mu_d of (33')."""
    return M @ (f_mu - kv * phi(v) @ (R_d.T @ (np.asarray(b2, float) + u_t * E3))) + beta_


def v_hat_dot(v, v_hat, R_d, b2, beta_, k1: float, g: float) -> np.ndarray:
    """Adaptive state dynamics, eq. (36): g e3 + R_d^T b2 + k1 (v - v_hat) + R_d^T S(b2) beta / k1."""
    b2 = np.asarray(b2, float)
    return g * E3 + R_d.T @ b2 + k1 * (np.asarray(v, float) - v_hat) + R_d.T @ np.cross(b2, beta_) / k1


def heading_rotation(chi: float) -> np.ndarray:
    """Z(chi) = exp(chi S(e3)), eq. (Y1) (docs/tracking.md): turns a vector by chi about e3.

    chi [rad] is the heading, NED: 0 north, pi/2 east.  Z e3 = e3, Z_dot = chi_dot S(e3) Z."""
    c, s = np.cos(chi), np.sin(chi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def desired_rotation_heading(mu_d, g: float, chi: float) -> np.ndarray:
    """R_d^chi = Z(chi)^T R_d, eq. (Y2): R_d of (20)-(21) turned by chi about its thrust axis.

    Same thrust direction (R_d^chi^T e3 = R_d^T e3, so (17) still holds) and heading chi;
    R_d^chi r1 is r1 turned by -chi about the vertical when R_d = I (hover)."""
    return heading_rotation(chi).T @ desired_rotation(mu_d, g)


def desired_attitude_heading(mu_d, g: float, chi: float) -> np.ndarray:
    """Q_d^chi = Q_d (x) (cos chi/2, 0, 0, sin chi/2), eq. (Y3), [eta, q1, q2, q3]: the
    quaternion of R_d^chi (as MAVLink [w, x, y, z]: the desired body-to-NED attitude)."""
    from .geometry import quat_multiply

    eta_d, q_d = desired_attitude(mu_d, g)
    return quat_multiply(np.r_[eta_d, q_d], np.array([np.cos(chi / 2), 0.0, 0.0, np.sin(chi / 2)]))


def desired_rate_heading(M, mu_d_dot, chi: float, chi_dot: float) -> np.ndarray:
    """omega_d^chi = Z(chi)^T M(mu_d) mu_d_dot + chi_dot e3, eq. (Y4): R_d^chi_dot = -S(omega_d^chi) R_d^chi."""
    return heading_rotation(chi).T @ (M @ np.asarray(mu_d_dot, float)) + chi_dot * E3


def body_rate_heading(M, f_mu, e_v, R_d_chi, b2, u_t: float, kv: float, beta_, chi: float,
                      chi_dot: float) -> np.ndarray:
    """omega = Z^T M(mu_d) (f_mu_d - k_v phi(e_v) R_d^chi^T (b_2 + u_t e_3)) + chi_dot e_3 + beta, eq. (34'').

    beta is (35) with R_d^chi in place of R_d.  With chi = chi_dot = 0 it is (34')."""
    Z = heading_rotation(chi)
    x = f_mu - kv * phi(e_v) @ (R_d_chi.T @ (np.asarray(b2, float) + u_t * E3))
    return Z.T @ (M @ x) + chi_dot * E3 + beta_


def reference_step(gains, r1, g, v_hat, dt, p, v, b1, b2, p_ref, v_ref=None, a_ref=None, j_ref=None,
                   zeta=None, integrate=True, chi=0.0, chi_dot=0.0, recovering=False):
    """One step of the whole law written straightforwardly in numpy (the benchmark's baseline).

    Returns (u_t, omega, v_hat_next).  v_hat is integrated with forward Euler here; the fast
    controller uses the exact zero-order-hold solution of the linear part, which agrees with
    this to O(dt^2).  With v_ref, a_ref, j_ref (NED) and the integral state zeta it is the
    extended law (26'), (33'), (34'); zeta_dot = (ki / kI) e_p inside |e_p| < ki_window_m,
    unless frozen (``integrate`` False) or at the clamp |zeta| = ZETA_MAX and growing.
    ``chi``, ``chi_dot``: the heading reference and its rate, (Y2) and (34'').
    ``recovering``: the flag of (26u') at this sample (the controller's ``recovering`` after it:
    set beyond far_from_m, cleared at rest within RECOVERED_M); it tapers zeta_dot with |e_v|.
    """
    from .controller import ZETA_MAX

    z3 = np.zeros(3)
    v_ref = z3 if v_ref is None else np.asarray(v_ref, float)
    a_ref = z3 if a_ref is None else np.asarray(a_ref, float)
    j_ref = z3 if j_ref is None else np.asarray(j_ref, float)
    zeta = z3 if zeta is None else np.asarray(zeta, float)
    kI = gains.integral_bound
    g = float(g)
    r1 = np.asarray(r1, float) / np.linalg.norm(r1)
    b1 = np.asarray(b1, float) / np.linalg.norm(b1)
    b2 = np.asarray(b2, float)
    e_p = np.asarray(p, float) - np.asarray(p_ref, float)
    e_v = np.asarray(v, float) - v_ref
    kp, kv, f_sched = scheduled_gains(e_p, e_v, gains)                    # (26u), (33u)
    mu_d = desired_acceleration_tracking(e_p, e_v, zeta, a_ref, kp, kv, kI)
    growing = zeta @ zeta >= ZETA_MAX ** 2 and zeta @ e_p > 0
    inside = e_p @ e_p < gains.ki_window_m ** 2
    zeta_dot = gains.ki / kI * e_p if (integrate and gains.ki > 0 and inside and not growing) else z3
    if recovering:                                                                      # (26u')
        zeta_dot = zeta_dot * integral_taper(e_v, gains.ki_speed_m_s)
    u_t = thrust_from_mu_d(mu_d, g)
    eta_d, q_d = desired_attitude(mu_d, g)
    R_d = heading_rotation(chi).T @ rotation_paper(eta_d, q_d)          # (Y2)
    M = M_matrix(mu_d, g, u_t, eta_d)
    f_mu = f_mu_d_tracking(e_p, e_v, zeta, zeta_dot, mu_d, a_ref, j_ref, kp, kv, kI) + f_sched
    sg = beta_schedule(np.asarray(v, float) - v_hat, gains.gamma2_floor, gains.gamma2_vtilde)
    beta_ = beta(R_d, r1, b1, v, v_hat, b2, gains.k1, sg * gains.gamma1, sg * gains.gamma2)
    if gains.gamma_heading:                                             # (35h)
        acc_yaw = sg * gains.gamma2 * gains.k1 * np.cross(R_d @ (np.asarray(v, float) - v_hat), b2)[2]
        beta_ = beta_ + (gains.gamma_heading * heading_sine(R_d, r1, b1, b2, a_ref, g) - acc_yaw) * np.array([0.0, 0.0, 1.0])
    omega = body_rate_heading(M, f_mu, e_v, R_d, b2, u_t, kv, beta_, chi, chi_dot)
    v_hat_next = v_hat + dt * v_hat_dot(v, v_hat, R_d, b2, beta_, gains.k1, g)
    return u_t, omega, v_hat_next
