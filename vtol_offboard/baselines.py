"""Baselines flown side by side with the observer-free law, in the same contract shape.

Every class here has ``update(dt, p, v, b1, b2, p_ref, *, gyro=None, quat_true=None)`` and
returns a ``BaselineCommand`` with ``.thrust`` (u_t = T/m_b, m/s^2) and ``.body_rate``
(omega, FRD, rad/s), like ``ObserverFreeController``, plus the attitude it used.

1. ``AttitudeOracleController``: the attitude-known controller of the paper's reference [8]
   (Roberts & Tayebi 2011): the same mu_d (26) and extraction (19)-(21), the exact desired
   angular velocity omega_d (23)-(24), and a quaternion feedback on the attitude error
   Q_e = Q (.) Q_d^-1, R_e = R_d^T R of section III-B, fed with the TRUE attitude.
2. ``MahonyController``: what is common practice: a Mahony explicit complementary filter
   (Mahony, Hamel & Pfimlin 2008; gyro propagation, accelerometer taken as gravity,
   magnetometer for heading) whose estimate feeds the controller of 1.
3. ``PX4CascadeController``: PX4's multicopter position controller (mc_pos_control
   PositionControl: P position, PID velocity, acceleration setpoint -> thrust vector with
   tilt limit and thrust prioritisation) and attitude controller (mc_att_control:
   quaternion P with yaw de-weighting) with PX4's default gains, fed by the Mahony estimate.

Conventions (``docs/frames.md``): quaternions are the four numbers (eta, q1, q2, q3)
= MAVLink [w, x, y, z]; read as MAVLink they rotate body (FRD) to NED, and the paper's
R(eta, q) of eq. (3) is R_mav^T (inertial to body).  The paper's product (5) is the Hamilton
product, so R_mav(A (.) B) = R_mav(A) R_mav(B).

Plain floats and tuples (as in ``controller.py``) so a closed-loop run stays cheap; pure and
deterministic: the only state is the filters' and integrators', advanced by ``update``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .gains import GRAVITY, Gains


# ---------------------------------------------------------------- small float vector algebra
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def _unit(a, name="vector"):
    n = _norm(a)
    if not n > 1e-12 or not math.isfinite(n):
        raise ValueError(f"{name} has no direction: {a!r}")
    return (a[0] / n, a[1] / n, a[2] / n)


def _vec3(name, x):
    try:
        a, b, c = (float(t) for t in x)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a length-3 sequence of numbers, got {x!r}") from exc
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        raise ValueError(f"{name} has a non-finite component: ({a}, {b}, {c})")
    return (a, b, c)


def qmul(a, b):
    """Hamilton product a (.) b, eq. (5); quaternions (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + bw * ax + ay * bz - az * by,
            aw * by + bw * ay + az * bx - ax * bz,
            aw * bz + bw * az + ax * by - ay * bx)


def qconj(a):
    """Unit-quaternion inverse (eta, -q)."""
    return (a[0], -a[1], -a[2], -a[3])


def qnormalize(a):
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3])
    return (a[0] / n, a[1] / n, a[2] / n, a[3] / n)


def rot_body_to_ned(q, x):
    """R_mav x = R^T x (paper's R^T): a body (FRD) vector in NED; R_mav = I + 2S(u)^2 + 2w S(u)."""
    w, u = q[0], q[1:]
    c = _cross(u, x)
    cc = _cross(u, c)
    return (x[0] + 2.0 * (w * c[0] + cc[0]), x[1] + 2.0 * (w * c[1] + cc[1]), x[2] + 2.0 * (w * c[2] + cc[2]))


def rot_ned_to_body(q, x):
    """R x with the paper's R(eta, q) of eq. (3) = R_mav^T: an NED vector in body axes."""
    w, u = q[0], q[1:]
    c = _cross(u, x)
    cc = _cross(u, c)
    return (x[0] + 2.0 * (-w * c[0] + cc[0]), x[1] + 2.0 * (-w * c[1] + cc[1]), x[2] + 2.0 * (-w * c[2] + cc[2]))


def qexp_rate(omega, dt):
    """The unit quaternion of a rotation omega*dt (body rate held over dt): exp((0, omega dt / 2))."""
    wx, wy, wz = omega
    th = math.sqrt(wx * wx + wy * wy + wz * wz) * dt
    if th < 1e-9:
        h = 0.5 * dt
        return qnormalize((1.0, wx * h, wy * h, wz * h))
    s = math.sin(0.5 * th) / (th / dt)
    return (math.cos(0.5 * th), wx * s, wy * s, wz * s)


def q_from_two_vectors(a, b):
    """Shortest-arc unit quaternion rotating unit vector a onto unit vector b (R_mav(q) a = b)."""
    c = _cross(a, b)
    d = _dot(a, b)
    if d < -1.0 + 1e-9:  # opposite: any axis orthogonal to a
        axis = _cross(a, (1.0, 0.0, 0.0)) if abs(a[0]) < 0.9 else _cross(a, (0.0, 1.0, 0.0))
        axis = _unit(axis)
        return (0.0, axis[0], axis[1], axis[2])
    return qnormalize((1.0 + d, c[0], c[1], c[2]))


def attitude_error_deg(qa, qb) -> float:
    """Angle (deg, 0..180) of the rotation between two attitudes."""
    d = abs(qa[0] * qb[0] + qa[1] * qb[1] + qa[2] * qb[2] + qa[3] * qb[3])
    return math.degrees(2.0 * math.acos(min(1.0, d)))


def q_from_rotation_mavlink(m):
    """(w, x, y, z), w >= 0, of a body-to-NED rotation given as rows ((r00,r01,r02),...)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = m
    tr = r00 + r11 + r22
    best = max(tr, r00, r11, r22)
    if best == tr:
        w = 0.5 * math.sqrt(1.0 + tr)
        q = (w, (r21 - r12) / (4 * w), (r02 - r20) / (4 * w), (r10 - r01) / (4 * w))
    elif best == r00:
        x = 0.5 * math.sqrt(1.0 + 2 * r00 - tr)
        q = ((r21 - r12) / (4 * x), x, (r01 + r10) / (4 * x), (r02 + r20) / (4 * x))
    elif best == r11:
        y = 0.5 * math.sqrt(1.0 + 2 * r11 - tr)
        q = ((r02 - r20) / (4 * y), (r01 + r10) / (4 * y), y, (r12 + r21) / (4 * y))
    else:
        z = 0.5 * math.sqrt(1.0 + 2 * r22 - tr)
        q = ((r10 - r01) / (4 * z), (r02 + r20) / (4 * z), (r12 + r21) / (4 * z), z)
    q = qnormalize(q)
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


def triad(acc_body, mag_body, r1_ned):
    """Attitude (w, x, y, z) body->NED from one accelerometer (taken as -g down) and one
    magnetometer sample: the usual initialisation of an attitude filter (TRIAD)."""
    d_b = _unit((-acc_body[0], -acc_body[1], -acc_body[2]), "accelerometer")
    e_b = _unit(_cross(d_b, _unit(mag_body, "magnetometer")), "magnetometer x down")
    n_b = _cross(e_b, d_b)
    d_i = (0.0, 0.0, 1.0)
    e_i = _unit(_cross(d_i, _unit(r1_ned, "r1")), "r1 x down")
    n_i = _cross(e_i, d_i)
    # R_mav B = N with B = [n_b e_b d_b], N = [n_i e_i d_i] (columns): R_mav = N B^T
    rows = tuple(tuple(n_i[r] * n_b[c] + e_i[r] * e_b[c] + d_i[r] * d_b[c] for c in range(3)) for r in range(3))
    return q_from_rotation_mavlink(rows)


# ------------------------------------------------------------------------------- commands
@dataclass(frozen=True)
class BaselineCommand:
    """One step of a baseline.

    thrust:    u_t, m/s^2 (T/m_b).
    body_rate: omega, FRD, rad/s.
    q_d:       desired attitude (w, x, y, z), body->NED as MAVLink reads it.
    q_used:    the attitude the controller used (truth for the oracle, the filter's estimate
               otherwise), same convention.
    mu_d:      desired acceleration, NED, m/s^2 (eq. (26) for 1-2; PX4's acc setpoint with
               gravity, i.e. g e3 - u_t R_d^T e3, for 3).
    e_p:       position error p - p_ref, NED, m.
    """

    thrust: float
    body_rate: tuple
    q_d: tuple
    q_used: tuple
    mu_d: tuple
    e_p: tuple
    dt: float


# ---------------------------------------------------------- 1. attitude-known law of [8]
def desired_attitude_and_rate(gains: Gains, g: float, e_p, v, v_dot):
    """mu_d (26), u_t (19), Q_d (20)-(21) and omega_d = M(mu_d) mu_d_dot (23)-(24).

    mu_d_dot is the exact derivative of (26) along the motion: -kp phi(e_p) v - kv phi(v) v_dot
    (eqs. (30)-(33)), with v_dot measured (the attitude-known law reads v_dot = g e3 + R^T b2).
    Returns (mu_d, u_t, Q_d, omega_d); Q_d = (eta_d, q_d1, q_d2, 0).
    """
    kp, kv = gains.kp, gains.kv
    ex, ey, ez = e_p
    vx, vy, vz = v
    ne2 = ex * ex + ey * ey + ez * ez
    nv2 = vx * vx + vy * vy + vz * vz
    se = 1.0 / math.sqrt(1.0 + ne2)
    sv = 1.0 / math.sqrt(1.0 + nv2)
    mux = -kp * ex * se - kv * vx * sv
    muy = -kp * ey * se - kv * vy * sv
    muz = -kp * ez * se - kv * vz * sv
    az_ = muz - g
    a2 = mux * mux + muy * muy + az_ * az_
    u_t = math.sqrt(a2)
    eta2 = 0.5 * (1.0 + (g - muz) / u_t)
    eta = math.sqrt(eta2)
    c = 1.0 / (2.0 * u_t * eta)
    qx, qy = muy * c, -mux * c
    # mu_d_dot = -kp phi(e_p) v - kv phi(v) v_dot,  phi(u) x = (1+|u|^2)^-3/2 ((1+|u|^2) x - u (u.x))  (8)
    ce, cv = se * se * se, sv * sv * sv
    ev = ex * vx + ey * vy + ez * vz
    t1, t2 = 1.0 + ne2, 1.0 + nv2
    ax, ay, azz = v_dot
    va = vx * ax + vy * ay + vz * azz
    xx = -kp * ce * (t1 * vx - ex * ev) - kv * cv * (t2 * ax - vx * va)
    xy = -kp * ce * (t1 * vy - ey * ev) - kv * cv * (t2 * ay - vy * va)
    xz = -kp * ce * (t1 * vz - ez * ev) - kv * cv * (t2 * azz - vz * va)
    # (24) M(mu_d) x, as in controller.py
    ax_ = xx * mux + xy * muy + xz * az_
    yx, yy, yz = mux * ax_ - a2 * xx, muy * ax_ - a2 * xy, az_ * ax_ - a2 * xz
    k_e3 = 4.0 * eta2 * u_t - 2.0 * muz
    sM = 1.0 / (4.0 * eta2 * a2 * a2)
    ox = sM * (-4.0 * muy * yz - k_e3 * yy + 2.0 * (muy * yz - muz * yy))
    oy = sM * (4.0 * mux * yz + k_e3 * yx + 2.0 * (muz * yx - mux * yz))
    oz = sM * (2.0 * (mux * yy - muy * yx))
    return (mux, muy, muz), u_t, (eta, qx, qy, 0.0), (ox, oy, oz)


def attitude_feedback_rate(Q, Q_d, omega_d, k_q: float):
    """omega driving Q to Q_d: omega = omega_d + R_d omega_e, omega_e = -2 k_q sgn(eta_e) q_e.

    Attitude error of section III-B: Q_e = Q (.) Q_d^-1 (R(Q_e) = R_d^T R), whose kinematics
    (25) are Q_e_dot = 1/2 Q_e (.) (0, omega_e) with omega_e = R_d^T (omega - omega_d).  Then
    eta_e_dot = -1/2 q_e^T omega_e = k_q sgn(eta_e) |q_e|^2 >= 0 for the choice above:
    |eta_e| -> 1, i.e. R -> R_d, along the shorter way round (sgn(0) := +1).  For small errors
    2 q_e is the rotation vector, so k_q [1/s] is an attitude bandwidth like PX4's MC_ROLL_P.
    """
    Qe = qmul(Q, qconj(Q_d))
    s = -2.0 * k_q * (1.0 if Qe[0] >= 0.0 else -1.0)
    omega_e = (s * Qe[1], s * Qe[2], s * Qe[3])
    # R_d x with the paper's R (3): rot_ned_to_body(Q_d, x)
    c = rot_ned_to_body(Q_d, omega_e)
    return (omega_d[0] + c[0], omega_d[1] + c[1], omega_d[2] + c[2]), Qe


class AttitudeKnownController:
    """The attitude-known position controller of [8] on a given attitude Q.

    ``step(dt, p, v, b2, p_ref, Q)``: Q (w, x, y, z) body->NED, from any source.  The velocity
    derivative in omega_d is the accelerometer read through Q: v_dot = g e3 + R^T b2 (12).
    """

    def __init__(self, gains: Gains | None = None, *, k_q: float = 6.5, g: float = GRAVITY):
        self.gains = (gains or Gains()).validate(g)
        if not (k_q > 0 and math.isfinite(k_q)):
            raise ValueError(f"k_q must be positive, got {k_q!r}")
        self.k_q = float(k_q)
        self.g = float(g)

    def step(self, dt, p, v, b2, p_ref, Q) -> BaselineCommand:
        p, v, b2, p_ref = _vec3("p", p), _vec3("v", v), _vec3("b2", b2), _vec3("p_ref", p_ref)
        Q = qnormalize(tuple(float(c) for c in Q))
        e_p = (p[0] - p_ref[0], p[1] - p_ref[1], p[2] - p_ref[2])
        a = rot_body_to_ned(Q, b2)
        v_dot = (a[0], a[1], a[2] + self.g)
        mu_d, u_t, Q_d, omega_d = desired_attitude_and_rate(self.gains, self.g, e_p, v, v_dot)
        omega, _ = attitude_feedback_rate(Q, Q_d, omega_d, self.k_q)
        return BaselineCommand(u_t, omega, Q_d, Q, mu_d, e_p, float(dt))


class AttitudeOracleController(AttitudeKnownController):
    """Baseline 1: the attitude-known law fed with the TRUE attitude (``quat_true``)."""

    def __init__(self, gains: Gains | None = None, r1=None, *, k_q: float = 6.5, g: float = GRAVITY):
        super().__init__(gains, k_q=k_q, g=g)

    def update(self, dt, p, v, b1, b2, p_ref, *, gyro=None, quat_true=None) -> BaselineCommand:
        if quat_true is None:
            raise ValueError("the attitude oracle needs quat_true (the true attitude, [w, x, y, z])")
        return self.step(dt, p, v, b2, p_ref, quat_true)


# ------------------------------------------------------------------- 2. Mahony filter
@dataclass(frozen=True)
class MahonyGains:
    """Explicit complementary filter gains (Mahony, Hamel & Pfimlin 2008, eq. (32)-(33)).

    k_p [rad/s]: proportional correction (their experiments: 1); k_i [rad/s^2]: gyro-bias
    integral (0.3 there, as a rate per unit error); k_acc, k_mag: weights of the accelerometer
    (gravity direction) and magnetometer (heading only, as PX4's attitude_estimator_q does:
    the field's inclination then cannot tilt the estimate).
    """

    k_p: float = 1.0
    k_i: float = 0.3
    k_acc: float = 1.0
    k_mag: float = 1.0


class MahonyFilter:
    """Explicit complementary filter on SO(3), quaternion form.

    q_hat_dot = 1/2 q_hat (.) (0, gyro - b_hat + k_p w_mes),  b_hat_dot = -k_i w_mes,
    w_mes = k_acc v_a x v_a_hat + k_mag (heading correction about NED down, in body),
    v_a = -b2/|b2| (accelerometer taken as gravity: at rest b2 = -g R e3), v_a_hat = R_hat e3.
    Initial estimate: ``q0`` if given, else the first ``update`` may pass ``q_init`` (the
    closed loop passes the true attitude: a filter that had been tracking since before the
    scenario began, the fair start for a baseline), else TRIAD on the first sample
    (accelerometer + magnetometer, which is wrong by the tilt if the vehicle is not at rest).
    """

    def __init__(self, r1=(0.2, 0.0, 0.45), gains: MahonyGains | None = None, q0=None):
        self.r1 = _unit(_vec3("r1", r1), "r1")
        self.declination = math.atan2(self.r1[1], self.r1[0])
        self.gains = gains or MahonyGains()
        self.q_hat = None if q0 is None else qnormalize(tuple(float(c) for c in q0))
        self.b_hat = (0.0, 0.0, 0.0)

    def update(self, dt, gyro, acc, mag, q_init=None):
        """Advance over dt [s] with gyro [rad/s FRD], acc [m/s^2 FRD], mag [any unit FRD]."""
        gyro, acc, mag = _vec3("gyro", gyro), _vec3("acc", acc), _vec3("mag", mag)
        if self.q_hat is None:
            if q_init is not None:
                self.q_hat = qnormalize(tuple(float(c) for c in q_init))
            else:
                self.q_hat = triad(acc, mag, self.r1)
                return self.q_hat
        k = self.gains
        q = self.q_hat
        # accelerometer: measured and estimated body "down" directions
        v_a = _unit((-acc[0], -acc[1], -acc[2]), "accelerometer")
        v_ah = rot_ned_to_body(q, (0.0, 0.0, 1.0))
        w_a = _cross(v_a, v_ah)
        # magnetometer, heading only: yaw error of the field's horizontal projection in NED
        m_i = rot_body_to_ned(q, _unit(mag, "magnetometer"))
        err = math.atan2(m_i[1], m_i[0]) - self.declination
        err = (err + math.pi) % (2.0 * math.pi) - math.pi
        w_m = rot_ned_to_body(q, (0.0, 0.0, -err))
        w_mes = (k.k_acc * w_a[0] + k.k_mag * w_m[0], k.k_acc * w_a[1] + k.k_mag * w_m[1],
                 k.k_acc * w_a[2] + k.k_mag * w_m[2])
        b = self.b_hat
        self.b_hat = (b[0] - k.k_i * w_mes[0] * dt, b[1] - k.k_i * w_mes[1] * dt, b[2] - k.k_i * w_mes[2] * dt)
        omega = (gyro[0] - self.b_hat[0] + k.k_p * w_mes[0], gyro[1] - self.b_hat[1] + k.k_p * w_mes[1],
                 gyro[2] - self.b_hat[2] + k.k_p * w_mes[2])
        self.q_hat = qnormalize(qmul(q, qexp_rate(omega, dt)))
        return self.q_hat


class MahonyController:
    """Baseline 2: Mahony filter -> the attitude-known law of [8] (common practice)."""

    def __init__(self, gains: Gains | None = None, r1=(0.2, 0.0, 0.45), *, k_q: float = 6.5,
                 filter_gains: MahonyGains | None = None, g: float = GRAVITY):
        self.law = AttitudeKnownController(gains, k_q=k_q, g=g)
        self.filter = MahonyFilter(r1, filter_gains)
        self.gains = self.law.gains

    def update(self, dt, p, v, b1, b2, p_ref, *, gyro=None, quat_true=None) -> BaselineCommand:
        if gyro is None:
            raise ValueError("the Mahony baseline needs the gyro (FRD rad/s)")
        q_hat = self.filter.update(dt, gyro, b2, b1, quat_true)
        return self.law.step(dt, p, v, b2, p_ref, q_hat)


# ---------------------------------------------------------------- 3. PX4-style cascade
@dataclass(frozen=True)
class PX4Gains:
    """PX4 defaults (mc_pos_control / mc_att_control parameter files, PX4 v1.14-1.15)."""

    MPC_XY_P: float = 0.95
    MPC_Z_P: float = 1.0
    MPC_XY_VEL_P_ACC: float = 1.8
    MPC_XY_VEL_I_ACC: float = 0.4
    MPC_XY_VEL_D_ACC: float = 0.2
    MPC_Z_VEL_P_ACC: float = 4.0
    MPC_Z_VEL_I_ACC: float = 2.0
    MPC_Z_VEL_D_ACC: float = 0.0
    MPC_XY_VEL_MAX: float = 12.0     # m/s
    MPC_Z_VEL_MAX_UP: float = 3.0    # m/s
    MPC_Z_VEL_MAX_DN: float = 1.5    # m/s
    MPC_TILTMAX_AIR: float = 45.0    # deg
    MPC_THR_MIN: float = 0.12        # normalised
    MPC_THR_MAX: float = 1.0
    MPC_THR_XY_MARG: float = 0.3
    MPC_VELD_LP: float = 5.0         # Hz, velocity-derivative low-pass
    MC_ROLL_P: float = 6.5
    MC_PITCH_P: float = 6.5
    MC_YAW_P: float = 2.8
    MC_YAW_WEIGHT: float = 0.4
    MC_ROLLRATE_MAX: float = 220.0   # deg/s
    MC_PITCHRATE_MAX: float = 220.0
    MC_YAWRATE_MAX: float = 200.0


class PX4CascadeController:
    """Baseline 3: PX4's position -> velocity -> acceleration -> thrust/attitude -> rate cascade.

    PositionControl (PX4 mc_pos_control): vel_sp = MPC_*_P (p_ref - p) limited to the velocity
    limits; acc_sp = K_vp (vel_sp - v) + vel_int - K_vd v_dot (v_dot: low-passed derivative of
    v); thrust direction body_z = normalise(-acc_x, -acc_y, g) tilt-limited to MPC_TILTMAX_AIR;
    collective = (acc_z hover/g - hover) / body_z.e3 (NED, negative up), limited by MPC_THR_MIN,
    vertical priority with MPC_THR_XY_MARG; integrator anti-windup as PX4 (vertical clamp,
    horizontal tracking).  Yaw setpoint: held at the first estimate.  AttitudeControl (PX4
    mc_att_control): reduced attitude with MC_YAW_WEIGHT, rate = 2 K imag(q^-1 q_d), limited by
    MC_*RATE_MAX.  The attitude is the Mahony estimate.  u_t = |thr| g / hover (linear).
    """

    def __init__(self, gains: Gains | None = None, r1=(0.2, 0.0, 0.45), *,
                 px4: PX4Gains | None = None, hover_thrust: float = 0.5,
                 filter_gains: MahonyGains | None = None, g: float = GRAVITY,
                 attitude: str = "mahony"):
        if attitude not in ("mahony", "truth"):
            raise ValueError(f"attitude must be 'mahony' or 'truth', got {attitude!r}")
        self.attitude = attitude
        self.px4 = px4 or PX4Gains()
        self.hover = float(hover_thrust)
        if not 0.0 < self.hover < 1.0:
            raise ValueError(f"hover_thrust must be in (0, 1), got {hover_thrust!r}")
        self.g = float(g)
        self.filter = MahonyFilter(r1, filter_gains)
        self.vel_int = (0.0, 0.0, 0.0)
        self.v_prev = None
        self.v_dot = (0.0, 0.0, 0.0)
        self.yaw_sp = None

    def _thrust_vector(self, acc_sp):
        """PX4 _accelerationControl + thrust limits: NED thrust vector, normalised units."""
        k = self.px4
        bz = _unit((-acc_sp[0], -acc_sp[1], self.g))  # PX4 body_z: the FRD z axis in NED (thrust is along -bz)
        # ControlMath::limitTilt(body_z, (0,0,1), tilt)
        tilt_max = math.radians(k.MPC_TILTMAX_AIR)
        dot = max(-1.0, min(1.0, bz[2]))
        if math.acos(dot) > tilt_max:
            rej = (bz[0], bz[1], 0.0)
            rn = _norm(rej)
            if rn > 1e-9:
                s = math.sin(tilt_max) / rn
                bz = (rej[0] * s, rej[1] * s, math.cos(tilt_max))
        collective = acc_sp[2] * (self.hover / self.g) - self.hover
        collective /= bz[2]
        collective = min(collective, -k.MPC_THR_MIN)
        thr = (bz[0] * collective, bz[1] * collective, bz[2] * collective)
        # vertical priority keeping a horizontal margin
        xy = math.hypot(thr[0], thr[1])
        tmax2 = k.MPC_THR_MAX ** 2
        alloc_h = min(xy, k.MPC_THR_XY_MARG)
        tz = max(thr[2], -math.sqrt(tmax2 - alloc_h ** 2))
        txy_max2 = tmax2 - tz * tz
        txy_max = math.sqrt(txy_max2) if txy_max2 > 0.0 else 0.0
        tx, ty = thr[0], thr[1]
        if xy > txy_max:
            tx, ty = tx / xy * txy_max, ty / xy * txy_max
        return (tx, ty, tz)

    def update(self, dt, p, v, b1, b2, p_ref, *, gyro=None, quat_true=None) -> BaselineCommand:
        k = self.px4
        p, v, p_ref = _vec3("p", p), _vec3("v", v), _vec3("p_ref", p_ref)
        dt = float(dt)
        if self.attitude == "truth":
            if quat_true is None:
                raise ValueError("the PX4 cascade on the true attitude needs quat_true ([w, x, y, z])")
            q = qnormalize(tuple(float(c) for c in quat_true))
        else:
            if gyro is None:
                raise ValueError("the PX4 cascade baseline needs the gyro (FRD rad/s) for its estimator")
            q = self.filter.update(dt, gyro, b2, b1, quat_true)
        if self.yaw_sp is None:
            self.yaw_sp = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
        # velocity derivative, first-order low-pass at MPC_VELD_LP
        if self.v_prev is not None and dt > 0.0:
            a = 1.0 - math.exp(-2.0 * math.pi * k.MPC_VELD_LP * dt)
            raw = tuple((v[i] - self.v_prev[i]) / dt for i in range(3))
            self.v_dot = tuple(self.v_dot[i] + a * (raw[i] - self.v_dot[i]) for i in range(3))
        self.v_prev = v
        # _positionControl: P, then velocity limits
        e_p = (p[0] - p_ref[0], p[1] - p_ref[1], p[2] - p_ref[2])
        vsp = [-k.MPC_XY_P * e_p[0], -k.MPC_XY_P * e_p[1], -k.MPC_Z_P * e_p[2]]
        hn = math.hypot(vsp[0], vsp[1])
        if hn > k.MPC_XY_VEL_MAX:
            vsp[0], vsp[1] = vsp[0] / hn * k.MPC_XY_VEL_MAX, vsp[1] / hn * k.MPC_XY_VEL_MAX
        vsp[2] = max(-k.MPC_Z_VEL_MAX_UP, min(k.MPC_Z_VEL_MAX_DN, vsp[2]))
        # _velocityControl: PID on velocity (NED acceleration setpoint, gravity excluded);
        # PX4 first constrains the vertical integral to +-g
        vi = self.vel_int
        self.vel_int = (vi[0], vi[1], max(-self.g, min(self.g, vi[2])))
        ve = [vsp[i] - v[i] for i in range(3)]
        kp_v = (k.MPC_XY_VEL_P_ACC, k.MPC_XY_VEL_P_ACC, k.MPC_Z_VEL_P_ACC)
        ki_v = (k.MPC_XY_VEL_I_ACC, k.MPC_XY_VEL_I_ACC, k.MPC_Z_VEL_I_ACC)
        kd_v = (k.MPC_XY_VEL_D_ACC, k.MPC_XY_VEL_D_ACC, k.MPC_Z_VEL_D_ACC)
        acc_sp = tuple(ve[i] * kp_v[i] + self.vel_int[i] - self.v_dot[i] * kd_v[i] for i in range(3))
        thr = self._thrust_vector(acc_sp)
        # integrator anti-windup: vertical clamp, horizontal tracking (Rundqwist)
        if (thr[2] >= -k.MPC_THR_MIN and ve[2] >= 0.0) or (thr[2] <= -k.MPC_THR_MAX and ve[2] <= 0.0):
            ve[2] = 0.0
        prod = (thr[0] * self.g / self.hover, thr[1] * self.g / self.hover)
        lim = prod if (acc_sp[0] ** 2 + acc_sp[1] ** 2) > (prod[0] ** 2 + prod[1] ** 2) else acc_sp[:2]
        arw = 2.0 / k.MPC_XY_VEL_P_ACC
        ve[0] -= arw * (acc_sp[0] - lim[0])
        ve[1] -= arw * (acc_sp[1] - lim[1])
        self.vel_int = tuple(self.vel_int[i] + ve[i] * ki_v[i] * dt for i in range(3))
        # ControlMath::thrustToAttitude: body z (FRD, down) = -thr/|thr|, yaw = yaw_sp
        tn = _norm(thr)
        z_b = (-thr[0] / tn, -thr[1] / tn, -thr[2] / tn)
        y_c = (-math.sin(self.yaw_sp), math.cos(self.yaw_sp), 0.0)
        x_b = _cross(y_c, z_b)
        x_b = _unit(x_b) if _norm(x_b) > 1e-9 else (1.0, 0.0, 0.0)
        y_b = _cross(z_b, x_b)
        rows = tuple((x_b[r], y_b[r], z_b[r]) for r in range(3))  # columns are the body axes in NED
        q_d = q_from_rotation_mavlink(rows)
        omega = self._attitude_control(q, q_d)
        u_t = tn * self.g / self.hover
        mu = rot_body_to_ned(q_d, (0.0, 0.0, -u_t))
        mu_d = (mu[0], mu[1], mu[2] + self.g)
        return BaselineCommand(u_t, omega, q_d, q, mu_d, e_p, dt)

    def _attitude_control(self, q, qd):
        """PX4 AttitudeControl::update: reduced attitude, yaw weight, P gains, rate limits."""
        k = self.px4
        e_z = rot_body_to_ned(q, (0.0, 0.0, 1.0))
        e_z_d = rot_body_to_ned(qd, (0.0, 0.0, 1.0))
        qd_red = q_from_two_vectors(e_z, e_z_d)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            qd_red = qd
        else:
            qd_red = qmul(qd_red, q)
        q_mix = qmul(qconj(qd_red), qd)
        if q_mix[0] < 0.0:
            q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
        w0 = max(-1.0, min(1.0, q_mix[0]))
        w3 = max(-1.0, min(1.0, q_mix[3]))
        yw = k.MC_YAW_WEIGHT
        qd = qmul(qd_red, (math.cos(yw * math.acos(w0)), 0.0, 0.0, math.sin(yw * math.asin(w3))))
        qe = qmul(qconj(q), qd)
        if qe[0] < 0.0:
            qe = (-qe[0], -qe[1], -qe[2], -qe[3])
        # AttitudeControl::setProportionalGain divides the yaw gain by the yaw weight (it
        # compensates the weight's rescaling of the yaw error): 2.8 / 0.4 = 7 on yaw.
        gains = (k.MC_ROLL_P, k.MC_PITCH_P, k.MC_YAW_P / yw if yw > 1e-4 else k.MC_YAW_P)
        lims = tuple(math.radians(x) for x in (k.MC_ROLLRATE_MAX, k.MC_PITCHRATE_MAX, k.MC_YAWRATE_MAX))
        return tuple(max(-lims[i], min(lims[i], 2.0 * qe[i + 1] * gains[i])) for i in range(3))


BASELINES = {
    "oracle": AttitudeOracleController,
    "mahony": MahonyController,
    "px4": PX4CascadeController,
}
