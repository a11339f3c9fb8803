"""The observer-free position controller of Roberts & Tayebi, on the hot path.

One call of ``ObserverFreeController.update`` is one sample of the law of section IV:
mu_d (26) -> u_t, Q_d (19)-(21) -> M(mu_d) (24), f_mu_d (33) -> beta (35) -> omega (34), then
the adaptive state v_hat (36) is advanced over the sample interval.  The attitude is never
estimated: the accelerometer b2 and magnetometer b1 enter the law directly.

Frames and units (``../shared/FRAMES.md``): p, v, p_ref in local NED (m, m/s); b1 the
magnetometer in body FRD, any unit (only its direction is used); b2 the accelerometer's
specific force in FRD, m/s^2 (reads (0, 0, -g) level at rest); omega in FRD, rad/s, which is
exactly SET_ATTITUDE_TARGET's body_roll/pitch/yaw_rate; u_t = T/m_b in m/s^2.

The arithmetic is the one of ``equations.py`` re-stated in plain Python floats: every
matrix-vector product is expanded (S(a)^2 x = a (a.x) - |a|^2 x, R x by two cross products)
so no matrix is ever formed.  That is ~20x cheaper than numpy on 3-vectors, and the tests hold
it equal to the per-equation reference.  Pure and deterministic: no clock, no I/O.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from numpy import ndarray as _ndarray

from .gains import GRAVITY, Gains


class InvalidMeasurement(ValueError):
    """An input of ``update`` is unusable (non-finite, zero-length, or a bad dt).

    The controller state is left untouched, so the caller may skip the sample or fail safe.
    """


@dataclass(frozen=True, slots=True)
class ControlCommand:
    """The output of one step, and the internals a log or a review needs.

    thrust:    u_t of (19), m/s^2, always inside the band (28).
    body_rate: omega of (34), rad/s, FRD (roll, pitch, yaw rate).
    mu_d:      desired acceleration (26), m/s^2, NED.
    q_d:       desired attitude (eta_d, q_d1, q_d2, q_d3) of (20)-(21), inertial to body; as
               MAVLink [w, x, y, z] it is the desired body-to-NED attitude.
    v_hat:     adaptive state (36) *after* this step, m/s, NED.
    v_tilde:   v - v_hat used in beta (35), m/s, NED.
    beta:      the vector-measurement correction term (35), rad/s, FRD.
    e_p:       position error p - p_ref, m, NED.
    dt:        the sample interval the step integrated over, s.
    """

    thrust: float
    body_rate: tuple
    mu_d: tuple
    q_d: tuple
    v_hat: tuple
    v_tilde: tuple
    beta: tuple
    e_p: tuple
    dt: float


def _vec3(name: str, x) -> tuple[float, float, float]:
    try:
        if type(x) is _ndarray:
            x = x.tolist()  # one C call instead of three numpy-scalar conversions
        a, b, c = x
        a, b, c = float(a), float(b), float(c)
    except (TypeError, ValueError) as exc:
        raise InvalidMeasurement(f"{name} must be a length-3 sequence of numbers, got {x!r}") from exc
    # a - a is 0.0 for finite a and nan for inf/nan: one test covers the three components.
    if (a - a) + (b - b) + (c - c) != 0.0:
        raise InvalidMeasurement(f"{name} has a non-finite component: ({a}, {b}, {c})")
    return a, b, c


class ObserverFreeController:
    """The law (26), (19)-(21), (24), (33)-(36) with its adaptive state v_hat.

    >>> ctrl = ObserverFreeController(gains=Gains(), r1=(0.2, 0.0, 0.45))
    >>> cmd = ctrl.update(0.004, (0, 0, -5), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -9.80665), (0, 0, -5))
    >>> round(cmd.thrust, 5), cmd.body_rate
    (9.80665, (0.0, 0.0, 0.0))

    ``r1``: the Earth's magnetic field in NED, any unit (normalised here, so gamma1 means the
    same at every site).  ``v_hat0``: initial adaptive state (default: zero).
    ``max_dt``: longest sample interval accepted, s; a longer gap is the caller's to handle
    (``InvalidMeasurement``), because integrating v_hat across it would be meaningless.
    """

    __slots__ = ("gains", "g", "r1", "max_dt", "_vh", "_k")

    def __init__(self, gains: Gains | None = None, r1=(0.2, 0.0, 0.45), *, g: float = GRAVITY,
                 v_hat0=(0.0, 0.0, 0.0), max_dt: float = 0.5):
        self.gains = (gains or Gains()).validate(g)
        r = _vec3("r1", r1)
        n = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
        if n < 1e-12:
            raise ValueError("r1 (the Earth's magnetic field in NED) must not be the zero vector")
        self.r1 = (r[0] / n, r[1] / n, r[2] / n)
        self.g = float(g)
        if not (max_dt > 0.0 and math.isfinite(max_dt)):
            raise ValueError(f"max_dt must be a positive finite number of seconds, got {max_dt!r}")
        self.max_dt = float(max_dt)
        self._vh = _vec3("v_hat0", v_hat0)
        k = self.gains
        self._k = (k.kp, k.kv, k.k1, k.gamma1, k.gamma2)

    @property
    def v_hat(self) -> tuple[float, float, float]:
        """The adaptive state v_hat of (36), m/s, NED."""
        return self._vh

    def reset(self, v_hat0=(0.0, 0.0, 0.0)) -> None:
        """Restart the adaptive state (e.g. after a sensor gap the caller could not bridge)."""
        self._vh = _vec3("v_hat0", v_hat0)

    def update(self, dt, p, v, b1, b2, p_ref) -> ControlCommand:
        """One sample of the law; see the module docstring for frames and units.

        Raises ``InvalidMeasurement`` (a ``ValueError``) for a non-finite input, a zero-length
        b1 or b2, or dt outside (0, max_dt]; the state is then unchanged.
        """
        dt = float(dt)
        if not (0.0 < dt <= self.max_dt):
            raise InvalidMeasurement(f"dt must be in (0, {self.max_dt}] s, got {dt!r}")
        px, py, pz = _vec3("p", p)
        vx, vy, vz = _vec3("v", v)
        m1, m2, m3 = _vec3("b1", b1)
        ax, ay, az = _vec3("b2", b2)
        rx, ry, rz = _vec3("p_ref", p_ref)
        nb1 = math.sqrt(m1 * m1 + m2 * m2 + m3 * m3)
        if nb1 < 1e-12:
            raise InvalidMeasurement("b1 (magnetometer) is the zero vector: no direction to use")
        if ax == 0.0 and ay == 0.0 and az == 0.0:
            raise InvalidMeasurement("b2 (accelerometer) is exactly zero: a dead sensor, not free fall")
        m1 /= nb1
        m2 /= nb1
        m3 /= nb1
        kp, kv, k1, gamma1, gamma2 = self._k
        g = self.g

        # (26) mu_d = -kp h(e_p) - kv h(v), h(u) = u / sqrt(1 + |u|^2)  (8)
        ex, ey, ez = px - rx, py - ry, pz - rz
        ne2 = ex * ex + ey * ey + ez * ez
        nv2 = vx * vx + vy * vy + vz * vz
        se = 1.0 / math.sqrt(1.0 + ne2)
        sv = 1.0 / math.sqrt(1.0 + nv2)
        hex_, hey, hez = ex * se, ey * se, ez * se
        hvx, hvy, hvz = vx * sv, vy * sv, vz * sv
        mux = -kp * hex_ - kv * hvx
        muy = -kp * hey - kv * hvy
        muz = -kp * hez - kv * hvz

        # (19)-(21): a = mu_d - g e3, u_t = |a|, eta_d, q_d = S(mu_d) e3 / (2 u_t eta_d)
        az_ = muz - g
        a2 = mux * mux + muy * muy + az_ * az_
        u_t = math.sqrt(a2)
        eta2 = 0.5 * (1.0 + (g - muz) / u_t)
        eta = math.sqrt(eta2)
        c = 1.0 / (2.0 * u_t * eta)
        qx, qy = muy * c, -mux * c  # S(mu_d) e3 = (mu2, -mu1, 0); q_d3 = 0

        # (33) f_mu_d = -kp phi(e_p) v + kv phi(v) (kp h(e_p) + kv h(v)),
        # phi(u) x = (1+|u|^2)^(-3/2) ((1+|u|^2) x - u (u.x))   (8)
        ce = se * se * se
        ev = ex * vx + ey * vy + ez * vz
        t1 = 1.0 + ne2
        fx = -kp * ce * (t1 * vx - ex * ev)
        fy = -kp * ce * (t1 * vy - ey * ev)
        fz = -kp * ce * (t1 * vz - ez * ev)
        # -mu_d = kp h(e_p) + kv h(v); phi(v) is needed twice, so keep its pieces
        cv = sv * sv * sv
        t2 = 1.0 + nv2
        wx, wy, wz = -mux, -muy, -muz
        vw = vx * wx + vy * wy + vz * wz
        fx += kv * cv * (t2 * wx - vx * vw)
        fy += kv * cv * (t2 * wy - vy * vw)
        fz += kv * cv * (t2 * wz - vz * vw)

        # R_d x = x + 2 q x (q x x) - 2 eta q x x   (3);  R_d^T x flips the sign of the eta term.
        # With q_d3 = 0:  q x x = (qy x3, -qx x3, qx x2 - qy x1).
        # d = R_d^T (b2 + u_t e3)
        dx, dy, dz = ax, ay, az + u_t
        cx, cy, cz = qy * dz, -qx * dz, qx * dy - qy * dx
        ccx, ccy, ccz = qy * cz, -qx * cz, qx * cy - qy * cx
        Dx = dx + 2.0 * ccx + 2.0 * eta * cx
        Dy = dy + 2.0 * ccy + 2.0 * eta * cy
        Dz = dz + 2.0 * ccz + 2.0 * eta * cz
        # x = f_mu_d - kv phi(v) d
        vD = vx * Dx + vy * Dy + vz * Dz
        xx = fx - kv * cv * (t2 * Dx - vx * vD)
        xy = fy - kv * cv * (t2 * Dy - vy * vD)
        xz = fz - kv * cv * (t2 * Dz - vz * vD)

        # (24) M(mu_d) x = (1 / (4 eta^2 u_t^4)) (-4 S(mu)e3 e3^T + 4 eta^2 u_t S(e3) + 2 S(mu)
        #                  - 2 mu3 S(e3)) S(a)^2 x,   S(a)^2 x = a (a.x) - |a|^2 x
        ax_ = xx * mux + xy * muy + xz * az_
        yx = mux * ax_ - a2 * xx
        yy = muy * ax_ - a2 * xy
        yz = az_ * ax_ - a2 * xz
        k_e3 = 4.0 * eta2 * u_t - 2.0 * muz  # coefficient of S(e3) y = (-y2, y1, 0)
        ox = -4.0 * muy * yz - k_e3 * yy + 2.0 * (muy * yz - muz * yy)
        oy = 4.0 * mux * yz + k_e3 * yx + 2.0 * (muz * yx - mux * yz)
        oz = 2.0 * (mux * yy - muy * yx)
        sM = 1.0 / (4.0 * eta2 * a2 * a2)
        ox *= sM
        oy *= sM
        oz *= sM

        # (35) beta = gamma1 S(R_d r1) b1 + gamma2 k1 S(R_d (v - v_hat)) b2
        r1x, r1y, r1z = self.r1
        cx, cy, cz = qy * r1z, -qx * r1z, qx * r1y - qy * r1x
        ccx, ccy, ccz = qy * cz, -qx * cz, qx * cy - qy * cx
        Rr_x = r1x + 2.0 * ccx - 2.0 * eta * cx
        Rr_y = r1y + 2.0 * ccy - 2.0 * eta * cy
        Rr_z = r1z + 2.0 * ccz - 2.0 * eta * cz
        vhx, vhy, vhz = self._vh
        tx, ty, tz = vx - vhx, vy - vhy, vz - vhz
        cx, cy, cz = qy * tz, -qx * tz, qx * ty - qy * tx
        ccx, ccy, ccz = qy * cz, -qx * cz, qx * cy - qy * cx
        Rt_x = tx + 2.0 * ccx - 2.0 * eta * cx
        Rt_y = ty + 2.0 * ccy - 2.0 * eta * cy
        Rt_z = tz + 2.0 * ccz - 2.0 * eta * cz
        gk = gamma2 * k1
        bx = gamma1 * (Rr_y * m3 - Rr_z * m2) + gk * (Rt_y * az - Rt_z * ay)
        by = gamma1 * (Rr_z * m1 - Rr_x * m3) + gk * (Rt_z * ax - Rt_x * az)
        bz = gamma1 * (Rr_x * m2 - Rr_y * m1) + gk * (Rt_x * ay - Rt_y * ax)

        # (34) omega = M(mu_d) (f_mu_d - kv phi(v) R_d^T (b2 + u_t e3)) + beta
        ox += bx
        oy += by
        oz += bz

        # (36) v_hat_dot = g e3 + R_d^T b2 + k1 (v - v_hat) + R_d^T S(b2) beta / k1
        # = k1 (v + a/k1 - v_hat) with a = g e3 + R_d^T (b2 + S(b2) beta / k1) held over dt:
        # the exact zero-order-hold solution, stable for any k1 dt (Euler is not past 2).
        s = 1.0 / k1
        dx = ax + s * (ay * bz - az * by)
        dy = ay + s * (az * bx - ax * bz)
        dz = az + s * (ax * by - ay * bx)
        cx, cy, cz = qy * dz, -qx * dz, qx * dy - qy * dx
        ccx, ccy, ccz = qy * cz, -qx * cz, qx * cy - qy * cx
        Ax = dx + 2.0 * ccx + 2.0 * eta * cx
        Ay = dy + 2.0 * ccy + 2.0 * eta * cy
        Az = dz + 2.0 * ccz + 2.0 * eta * cz + g
        decay = math.exp(-k1 * dt)
        tgx, tgy, tgz = vx + Ax * s, vy + Ay * s, vz + Az * s
        vh = (tgx + (vhx - tgx) * decay, tgy + (vhy - tgy) * decay, tgz + (vhz - tgz) * decay)

        omega = (ox, oy, oz)
        if (ox - ox) + (oy - oy) + (oz - oz) + (vh[0] - vh[0]) + (vh[1] - vh[1]) + (vh[2] - vh[2]) != 0.0:
            # Unreachable for finite inputs under (27); kept so no NaN can ever leave.
            raise InvalidMeasurement("the law produced a non-finite value; sample rejected")
        self._vh = vh
        return ControlCommand(u_t, omega, (mux, muy, muz), (eta, qx, qy, 0.0), vh,
                              (tx, ty, tz), (bx, by, bz), (ex, ey, ez), dt)
