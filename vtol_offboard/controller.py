"""The observer-free position controller of Roberts & Tayebi, on the hot path.

One call of ``ObserverFreeController.update`` is one sample of the law of section IV:
mu_d (26) -> u_t, Q_d (19)-(21) -> M(mu_d) (24), f_mu_d (33) -> beta (35) -> omega (34), then
the adaptive state v_hat (36) is advanced over the sample interval.  The attitude is never
estimated: the accelerometer b2 and magnetometer b1 enter the law directly.

Two extensions, both reducing exactly to the paper's law when switched off (docs/tracking.md
has the derivation, what is proven and what is checked by campaign only):

* trajectory feedforward: a reference (p_r, v_r, a_r, j_r) instead of a constant p_r,
  mu_d = a_r - kp h(e_p) - kv h(e_v) - kI h(zeta)   (26'),  e_p = p - p_r, e_v = v - v_r;
* bounded integral action: zeta_dot = (ki / kI) e_p while |e_p| < ki_window_m (frozen when the
  caller says so, and at |zeta| = ZETA_MAX when growing), entering mu_d through kI h(zeta),
  |kI h(zeta)| < kI.
* a heading reference chi (rad, NED: 0 north, pi/2 east) with its rate chi_dot: the desired
  attitude is turned about its own thrust axis, R_d^chi = Z(chi)^T R_d (Y2), so that beta (35)
  aligns R_d^chi r1, r1 turned by chi about the vertical at hover, with b1; omega gets
  Z(chi)^T on its tracking term and chi_dot e3 fed forward (34'').  chi = chi_dot = 0 is the
  law without it, to the last bit (docs/tracking.md, "The heading").
* far from the reference (issue 19 item 4, docs/gains.md campaign 4): kp, kv scheduled on |e_p|,
  kp(s) = kp + s (kp_far - kp), kv(s) = kv + s (kv_far - kv)  (26u), s the C1 smoothstep of
  |e_p| from far_from_m (s = 0: the law as before, to the last bit) to far_to_m (s = 1); the
  schedule's rate enters f_mu_d as - s_dot (dkp h(e_p) + dkv h(e_v))  (33u), s_dot from e_p and
  e_v only; the down guard on a_r3 shrinks by s (dkp + dkv), so mu_d3 < g (1 - THRUST_FLOOR)
  still; and while recovering (26u': since |e_p| reached far_from_m, until at rest within
  RECOVERED_M) zeta_dot is tapered off with |e_v| (ki_speed_m_s).
f_mu_d (33) becomes (33'): j_r - kp phi(e_p) e_v - kv phi(e_v) (mu_d - a_r) - kI phi(zeta) zeta_dot,
and omega (34') uses phi(e_v) in place of phi(v).  With v_r = a_r = j_r = 0 and ki = 0 this is
(26), (33), (34) to the last bit (tests/test_controller_equations.py holds it so).
The bound (27) becomes kp + kv + kI < g.  The feedforward needs its own guard: what keeps
mu_d off L (18) and u_t from vanishing is the *downward* component, mu_d3 < g, not |mu_d| < g
(a horizontal a_r only tilts the thrust).  So a_r is clipped to |a_r| <= ``a_ref_max`` and its
down component to ``a_ref_down_max`` = g (1 - THRUST_FLOOR) - kp - kv - kI; then (28') holds:
g THRUST_FLOOR <= u_t <= g + kp + kv + kI + a_ref_max.  A planner that respects both never
sees the guard act.  Far from the reference (26u) the band is the far gains' (28u):
min(g THRUST_FLOOR, g - kp_far - kv_far - kI) <= u_t <= g + kp_far + kv_far + kI + a_ref_max
(``Gains.thrust_bounds``).

Frames and units (docs/frames.md): p, v, p_ref in local NED (m, m/s); b1 the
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
               MAVLink [w, x, y, z] it is the desired body-to-NED attitude.  With a heading
               reference chi it is Q_d^chi of (Y3), the attitude turned by chi about its thrust axis.
    v_hat:     adaptive state (36) *after* this step, m/s, NED.
    v_tilde:   v - v_hat used in beta (35), m/s, NED.
    beta:      the vector-measurement correction term (35), rad/s, FRD.
    e_p:       position error p - p_ref, m, NED.
    dt:        the sample interval the step integrated over, s.
    e_v:       velocity error v - v_ref, m/s, NED (= v for a constant reference).
    zeta:      integral state (26') used by this step (before its update), NED.
    mu_i:      the integral's part of mu_d, -kI h(zeta), m/s^2, NED.
    a_ref:     the feedforward acceleration actually used (after the a_ref_max guard), m/s^2.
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
    e_v: tuple = (0.0, 0.0, 0.0)
    zeta: tuple = (0.0, 0.0, 0.0)
    mu_i: tuple = (0.0, 0.0, 0.0)
    a_ref: tuple = (0.0, 0.0, 0.0)

ZERO3 = (0.0, 0.0, 0.0)
ZETA_MAX = 3.0          # |zeta| clamp: |h(zeta)| <= 0.949, so the integral can unwind quickly
THRUST_FLOOR = 0.2      # of g: the least u_t the feedforward guard leaves (the lower bound of (28'))
RECOVERED_M = 0.5       # m: back within this of the reference at rest ends a recovery (26u')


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


def _heading_sine(m1, m2, m3, ax, ay, az, Rr_x, Rr_y, Rr_z, eta, qx, qy, zc, zs, ux, uy, uz) -> float:
    """(35h): the sine of the heading error about the measured vertical.

    Each field's horizontal part is taken about its own specific-force axis: the measured field
    b1 (unit, body) about d_m = -b2/|b2|, the expected one R_d r1 (unit, body) about
    d_d = R_d u, u = (g e3 - a_ref)/|g e3 - a_ref| the specific force the reference asks for
    (the rotation of (Y2), so (eta, q_d1, q_d2) turned by chi: (zc, zs) = (cos, sin) chi).  At
    rest u = e3; in a leg's acceleration, in drag and in wind the accelerometer's axis is not the
    thrust axis R_d e3, and taking the expected field about that would read the difference as a
    heading.  The sine is (h_d x h_m) . d_m / (|h_d| |h_m|).  Unlike the z part of S(R_d r1) b1,
    a tilt left between R and R_d does not enter it (in a field inclined by I that part reads a
    tilt e as a heading of about e tan I).  0 when |b2| < 1 m/s^2 (free fall: no vertical) or a
    field is vertical."""
    na = math.sqrt(ax * ax + ay * ay + az * az)
    if na <= 1.0:
        return 0.0
    dmx, dmy, dmz = -ax / na, -ay / na, -az / na
    # d_d = R_d u = u + 2 q x (q x u) - 2 eta q x u, q = (q_d1, q_d2, 0), then Z(chi)^T
    cx, cy, cz = qy * uz, -qx * uz, qx * uy - qy * ux
    ddx = ux + 2.0 * (qy * cz) - 2.0 * eta * cx
    ddy = uy + 2.0 * (-qx * cz) - 2.0 * eta * cy
    ddz = uz + 2.0 * (qx * cy - qy * cx) - 2.0 * eta * cz
    ddx, ddy = zc * ddx + zs * ddy, zc * ddy - zs * ddx
    pm = m1 * dmx + m2 * dmy + m3 * dmz
    hmx, hmy, hmz = m1 - pm * dmx, m2 - pm * dmy, m3 - pm * dmz
    pd = Rr_x * ddx + Rr_y * ddy + Rr_z * ddz
    hdx, hdy, hdz = Rr_x - pd * ddx, Rr_y - pd * ddy, Rr_z - pd * ddz
    nn = math.sqrt((hmx * hmx + hmy * hmy + hmz * hmz) * (hdx * hdx + hdy * hdy + hdz * hdz))
    if nn < 1e-9:
        return 0.0
    return ((hdy * hmz - hdz * hmy) * dmx + (hdz * hmx - hdx * hmz) * dmy + (hdx * hmy - hdy * hmx) * dmz) / nn


class ObserverFreeController:
    """The law (26), (19)-(21), (24), (33)-(36) with its adaptive state v_hat, and the
    feedforward / integral extensions (26'), (33'), (34') of the module docstring.

    >>> ctrl = ObserverFreeController(gains=Gains(), r1=(0.2, 0.0, 0.45))
    >>> cmd = ctrl.update(0.004, (0, 0, -5), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -9.80665), (0, 0, -5))
    >>> round(cmd.thrust, 5), cmd.body_rate
    (9.80665, (0.0, 0.0, 0.0))

    ``r1``: the Earth's magnetic field in NED, any unit (normalised here, so gamma1 means the
    same at every site).  ``v_hat0``: initial adaptive state (default: zero).
    ``max_dt``: longest sample interval accepted, s; a longer gap is the caller's to handle
    (``InvalidMeasurement``), because integrating v_hat across it would be meaningless.
    ``a_ref_max``: the largest feedforward |a_r| used, m/s^2 (a larger one is scaled down with
    its jerk); ``a_ref_down_max`` (derived): the largest downward a_r3, g (1 - THRUST_FLOOR) -
    kp - kv - kI (a larger one is clipped, its jerk dropped).
    """

    __slots__ = ("gains", "g", "r1", "max_dt", "a_ref_max", "a_ref_down_max", "ff_tan_max", "_vh", "_z", "_k",
                 "_w2", "_g2s", "_far", "_kis", "_rec", "_gh")

    def __init__(self, gains: Gains | None = None, r1=(0.2, 0.0, 0.45), *, g: float = GRAVITY,
                 v_hat0=(0.0, 0.0, 0.0), max_dt: float = 0.5, a_ref_max: float = 5.0,
                 ff_tilt_max_deg: float | None = None):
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
        self._z = ZERO3
        self._rec = False       # recovering (26u'): been beyond far_from_m, not yet back at rest
        k = self.gains
        self._k = (k.kp, k.kv, k.k1, k.gamma1, k.gamma2, k.ki, k.integral_bound)
        kp_hi, kv_hi = k.far_gains
        # (26u): kp, kv scheduled on |e_p| far from the reference (None: the law without it)
        self._far = ((kp_hi - k.kp, kv_hi - k.kv, k.far_from_m, k.far_to_m - k.far_from_m)
                     if k.scheduled else None)
        self._w2 = k.ki_window_m * k.ki_window_m
        self._kis = k.ki_speed_m_s
        self._g2s = None if k.gamma2_floor >= 1.0 else (k.gamma2_floor, k.gamma2_vtilde)
        self._gh = k.gamma_heading     # (35h): 0 leaves beta as it was
        if not (a_ref_max >= 0.0 and math.isfinite(a_ref_max)):
            raise ValueError(f"a_ref_max must be a finite number >= 0 m/s^2, got {a_ref_max!r}")
        self.a_ref_max = float(a_ref_max)
        self.a_ref_down_max = max(0.0, self.g * (1.0 - THRUST_FLOOR) - k.kp - k.kv - k.integral_bound)
        if ff_tilt_max_deg is not None and not (0.0 < ff_tilt_max_deg < 90.0):
            raise ValueError(f"ff_tilt_max_deg must be in (0, 90) degrees, got {ff_tilt_max_deg!r}")
        self.ff_tan_max = None if ff_tilt_max_deg is None else math.tan(math.radians(ff_tilt_max_deg))

    @property
    def v_hat(self) -> tuple[float, float, float]:
        """The adaptive state v_hat of (36), m/s, NED."""
        return self._vh

    @property
    def zeta(self) -> tuple[float, float, float]:
        """The integral state of (26'), NED (its contribution to mu_d is -kI h(zeta))."""
        return self._z

    @property
    def recovering(self) -> bool:
        """(26u'): the vehicle has been beyond far_from_m and is not yet back at rest within
        RECOVERED_M of the reference; the integral is tapered with |e_v| meanwhile."""
        return self._rec

    def reset(self, v_hat0=(0.0, 0.0, 0.0), zeta0=(0.0, 0.0, 0.0)) -> None:
        """Restart the adaptive state (e.g. after a sensor gap the caller could not bridge)."""
        self._vh = _vec3("v_hat0", v_hat0)
        self._z = _vec3("zeta0", zeta0)
        self._rec = False

    def update(self, dt, p, v, b1, b2, p_ref, v_ref=None, a_ref=None, j_ref=None, *,
               integrate: bool = True, chi: float = 0.0, chi_dot: float = 0.0) -> ControlCommand:
        """One sample of the law; see the module docstring for frames and units.

        ``v_ref``, ``a_ref``, ``j_ref``: the reference's velocity, acceleration and jerk (NED;
        None = 0, the paper's constant reference).  ``integrate``: advance the integral state
        (False freezes it: on the ground, during a take-off ramp, while the thrust saturates).
        ``chi``, ``chi_dot``: the heading reference [rad, rad/s; 0 = north, pi/2 = east] and its
        rate: the desired attitude is R_d^chi = Z(chi)^T R_d (Y2) and chi_dot e3 is fed forward
        (34''); chi = chi_dot = 0 is the law without them, to the last bit.
        Raises ``InvalidMeasurement`` (a ``ValueError``) for a non-finite input, a zero-length
        b1 or b2, or dt outside (0, max_dt]; the state is then unchanged.
        """
        dt = float(dt)
        if not (0.0 < dt <= self.max_dt):
            raise InvalidMeasurement(f"dt must be in (0, {self.max_dt}] s, got {dt!r}")
        chi, chi_dot = float(chi), float(chi_dot)
        if (chi - chi) + (chi_dot - chi_dot) != 0.0:
            raise InvalidMeasurement(f"the heading reference must be finite, got chi={chi!r}, chi_dot={chi_dot!r}")
        yaw = chi != 0.0
        if yaw:
            # Z(chi) = exp(chi S(e3)) (Y1): Z x = (c x1 - s x2, s x1 + c x2, x3)
            zc, zs = math.cos(chi), math.sin(chi)
        px, py, pz = _vec3("p", p)
        vx, vy, vz = _vec3("v", v)
        m1, m2, m3 = _vec3("b1", b1)
        ax, ay, az = _vec3("b2", b2)
        rx, ry, rz = _vec3("p_ref", p_ref)
        wrx, wry, wrz = ZERO3 if v_ref is None else _vec3("v_ref", v_ref)
        arx, ary, arz = ZERO3 if a_ref is None else _vec3("a_ref", a_ref)
        jrx, jry, jrz = ZERO3 if j_ref is None else _vec3("j_ref", j_ref)
        kp, kv, k1, gamma1, gamma2, ki, kI = self._k
        g = self.g
        ex, ey, ez = px - rx, py - ry, pz - rz
        ne2 = ex * ex + ey * ey + ez * ez
        # (26u) far from the reference: kp(s) = kp + s dkp, kv(s) = kv + s dkv, s the C1
        # smoothstep 3x^2 - 2x^3 of x = (|e_p| - r0) / (r1 - r0) clipped to [0, 1]; its rate
        # s_dot = 6 x (1 - x) / (r1 - r0) (e_p . e_v) / |e_p| enters (33u) below
        sdot_c = 0.0
        down_max = self.a_ref_down_max
        far = self._far
        if far is not None and ne2 > far[2] * far[2]:
            dkp, dkv, r0, dr = far
            ne = math.sqrt(ne2)
            xs = (ne - r0) / dr
            if xs >= 1.0:
                sf = 1.0
            else:
                sf = xs * xs * (3.0 - 2.0 * xs)
                sdot_c = 6.0 * xs * (1.0 - xs) / (dr * ne)   # x (e_p . e_v) gives s_dot
            kp += sf * dkp
            kv += sf * dkv
            # the down guard shrinks as the gains grow: mu_d3 < g (1 - THRUST_FLOOR) still
            down_max = max(0.0, down_max - sf * (dkp + dkv))
        if arz > down_max:
            # keep mu_d3 < g (off L, u_t above the floor): a planner should never ask this much
            arz, jrz = down_max, 0.0
        if self.ff_tan_max is not None:
            # the authority budget: the feedforward's own tilt stays within the limit,
            # |a_r,h| <= (g - a_r3) tan(tilt_max); only tilts, never takes thrust away
            nh2 = arx * arx + ary * ary
            hm = (self.g - arz) * self.ff_tan_max
            if nh2 > hm * hm:
                sc = hm / math.sqrt(nh2)
                arx, ary, jrx, jry = arx * sc, ary * sc, jrx * sc, jry * sc
        na = arx * arx + ary * ary + arz * arz
        if na > self.a_ref_max * self.a_ref_max:
            sc = self.a_ref_max / math.sqrt(na)
            arx, ary, arz, jrx, jry, jrz = arx * sc, ary * sc, arz * sc, jrx * sc, jry * sc, jrz * sc
        nb1 = math.sqrt(m1 * m1 + m2 * m2 + m3 * m3)
        if nb1 < 1e-12:
            raise InvalidMeasurement("b1 (magnetometer) is the zero vector: no direction to use")
        if ax == 0.0 and ay == 0.0 and az == 0.0:
            raise InvalidMeasurement("b2 (accelerometer) is exactly zero: a dead sensor, not free fall")
        m1 /= nb1
        m2 /= nb1
        m3 /= nb1

        # (26') mu_d = a_r - kp h(e_p) - kv h(e_v) - kI h(zeta), h(u) = u / sqrt(1 + |u|^2)  (8)
        # (with v_r = a_r = 0, zeta = 0: the paper's (26); kp, kv of (26u) far from the reference)
        uvx, uvy, uvz = vx - wrx, vy - wry, vz - wrz
        nv2 = uvx * uvx + uvy * uvy + uvz * uvz
        # (26u') recovering: set beyond far_from_m (where the schedule starts), cleared back at
        # rest near the reference (|e_p| < RECOVERED_M, |e_v| <= ki_speed_m_s); only then the
        # integral is tapered, so a hold or a leg that never left far_from_m is the law as before
        rec = self._rec
        vg = self._kis
        if vg > 0.0 and far is not None:
            if ne2 >= far[2] * far[2]:
                rec = True
            elif rec and ne2 < RECOVERED_M * RECOVERED_M and nv2 <= vg * vg:
                rec = False
        else:
            rec = False
        se = 1.0 / math.sqrt(1.0 + ne2)
        sv = 1.0 / math.sqrt(1.0 + nv2)
        hex_, hey, hez = ex * se, ey * se, ez * se
        hvx, hvy, hvz = uvx * sv, uvy * sv, uvz * sv
        zx, zy, zz = self._z
        nz2 = zx * zx + zy * zy + zz * zz
        if nz2 > 0.0:
            sz = 1.0 / math.sqrt(1.0 + nz2)
            mix, miy, miz = -kI * zx * sz, -kI * zy * sz, -kI * zz * sz
        else:
            sz = 1.0
            mix = miy = miz = 0.0
        mux = arx - kp * hex_ - kv * hvx + mix
        muy = ary - kp * hey - kv * hvy + miy
        muz = arz - kp * hez - kv * hvz + miz

        # (19)-(21): a = mu_d - g e3, u_t = |a|, eta_d, q_d = S(mu_d) e3 / (2 u_t eta_d)
        az_ = muz - g
        a2 = mux * mux + muy * muy + az_ * az_
        u_t = math.sqrt(a2)
        eta2 = 0.5 * (1.0 + (g - muz) / u_t)
        eta = math.sqrt(eta2)
        c = 1.0 / (2.0 * u_t * eta)
        qx, qy = muy * c, -mux * c  # S(mu_d) e3 = (mu2, -mu1, 0); q_d3 = 0

        # (33') f_mu_d = j_r - kp phi(e_p) e_v - kv phi(e_v) (mu_d - a_r) - kI phi(zeta) zeta_dot,
        # phi(u) x = (1+|u|^2)^(-3/2) ((1+|u|^2) x - u (u.x))   (8)
        # (the paper's (33) for a constant reference and no integral: -mu_d = kp h + kv h)
        ce = se * se * se
        ev = ex * uvx + ey * uvy + ez * uvz
        t1 = 1.0 + ne2
        fx = jrx - kp * ce * (t1 * uvx - ex * ev)
        fy = jry - kp * ce * (t1 * uvy - ey * ev)
        fz = jrz - kp * ce * (t1 * uvz - ez * ev)
        if sdot_c:
            # (33u): - s_dot (dkp h(e_p) + dkv h(e_v)), the rate of the schedule (26u)
            sd = sdot_c * ev
            fx -= sd * (dkp * hex_ + dkv * hvx)
            fy -= sd * (dkp * hey + dkv * hvy)
            fz -= sd * (dkp * hez + dkv * hvz)
        # phi(e_v) is needed twice, so keep its pieces
        cv = sv * sv * sv
        t2 = 1.0 + nv2
        wx, wy, wz = arx - mux, ary - muy, arz - muz
        vw = uvx * wx + uvy * wy + uvz * wz
        fx += kv * cv * (t2 * wx - uvx * vw)
        fy += kv * cv * (t2 * wy - uvy * vw)
        fz += kv * cv * (t2 * wz - uvz * vw)
        # zeta_dot = (ki / kI) e_p inside the window, except frozen, or at the clamp and growing
        if integrate and ki > 0.0 and ne2 < self._w2 and not (
                nz2 >= ZETA_MAX * ZETA_MAX and zx * ex + zy * ey + zz * ez > 0.0):
            gi = ki / kI
            vg = self._kis
            if rec and nv2 > vg * vg:     # (26u') the taper on |e_v| while recovering
                gi *= max(0.0, 2.0 - math.sqrt(nv2) / vg)
            zdx, zdy, zdz = gi * ex, gi * ey, gi * ez
            cz = sz * sz * sz
            zd = zx * zdx + zy * zdy + zz * zdz
            t3 = 1.0 + nz2
            fx -= kI * cz * (t3 * zdx - zx * zd)
            fy -= kI * cz * (t3 * zdy - zy * zd)
            fz -= kI * cz * (t3 * zdz - zz * zd)
        else:
            zdx = zdy = zdz = 0.0

        # R_d x = x + 2 q x (q x x) - 2 eta q x x   (3);  R_d^T x flips the sign of the eta term.
        # With q_d3 = 0:  q x x = (qy x3, -qx x3, qx x2 - qy x1).
        # d = R_d^T (b2 + u_t e3); with a heading, R_d^chi^T (b2 + u_t e3) = R_d^T (Z b2 + u_t e3) (34'')
        dx, dy, dz = ax, ay, az + u_t
        if yaw:
            dx, dy = zc * ax - zs * ay, zs * ax + zc * ay
        cx, cy, cz = qy * dz, -qx * dz, qx * dy - qy * dx
        ccx, ccy, ccz = qy * cz, -qx * cz, qx * cy - qy * cx
        Dx = dx + 2.0 * ccx + 2.0 * eta * cx
        Dy = dy + 2.0 * ccy + 2.0 * eta * cy
        Dz = dz + 2.0 * ccz + 2.0 * eta * cz
        # x = f_mu_d - kv phi(e_v) d
        vD = uvx * Dx + uvy * Dy + uvz * Dz
        xx = fx - kv * cv * (t2 * Dx - uvx * vD)
        xy = fy - kv * cv * (t2 * Dy - uvy * vD)
        xz = fz - kv * cv * (t2 * Dz - uvz * vD)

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
        if yaw:     # (34'') Z^T M(mu_d) (...): the tracking term of the turned attitude
            ox, oy = zc * ox + zs * oy, zc * oy - zs * ox
        oz += chi_dot   # ... + chi_dot e3: the heading's rate, fed forward (Y4)

        # (35) beta = gamma1 S(R_d r1) b1 + gamma2 k1 S(R_d (v - v_hat)) b2
        r1x, r1y, r1z = self.r1
        cx, cy, cz = qy * r1z, -qx * r1z, qx * r1y - qy * r1x
        ccx, ccy, ccz = qy * cz, -qx * cz, qx * cy - qy * cx
        Rr_x = r1x + 2.0 * ccx - 2.0 * eta * cx
        Rr_y = r1y + 2.0 * ccy - 2.0 * eta * cy
        Rr_z = r1z + 2.0 * ccz - 2.0 * eta * cz
        if yaw:     # R_d^chi r1 = Z^T (R_d r1)  (Y2)
            Rr_x, Rr_y = zc * Rr_x + zs * Rr_y, zc * Rr_y - zs * Rr_x
        vhx, vhy, vhz = self._vh
        tx, ty, tz = vx - vhx, vy - vhy, vz - vhz
        cx, cy, cz = qy * tz, -qx * tz, qx * ty - qy * tx
        ccx, ccy, ccz = qy * cz, -qx * cz, qx * cy - qy * cx
        Rt_x = tx + 2.0 * ccx - 2.0 * eta * cx
        Rt_y = ty + 2.0 * ccy - 2.0 * eta * cy
        Rt_z = tz + 2.0 * ccz - 2.0 * eta * cz
        if yaw:
            Rt_x, Rt_y = zc * Rt_x + zs * Rt_y, zc * Rt_y - zs * Rt_x
        gk = gamma2 * k1
        if self._g2s is not None:     # beta's gains scheduled on |v_tilde| (docs/gains.md)
            lo, vs = self._g2s
            nt = math.sqrt(tx * tx + ty * ty + tz * tz)
            sg = lo + (1.0 - lo) * (nt / vs if nt < vs else 1.0)
            gk *= sg
            gamma1 *= sg
        bx = gamma1 * (Rr_y * m3 - Rr_z * m2) + gk * (Rt_y * az - Rt_z * ay)
        by = gamma1 * (Rr_z * m1 - Rr_x * m3) + gk * (Rt_z * ax - Rt_x * az)
        bz = gamma1 * (Rr_x * m2 - Rr_y * m1)
        if not self._gh:
            bz += gk * (Rt_x * ay - Rt_y * ax)
        else:
            # (35h) takes the heading over from the accelerometer term's yaw part, which reads a
            # drag's or a deceleration's body-horizontal b2 as a heading (15 deg/s on PX4 SIH as a
            # leg stops): the heading is then the magnetometer's, about the specific force
            ux, uy, uz = -arx, -ary, g - arz     # the reference's specific force, up (g e3 - a_ref)
            nu = math.sqrt(ux * ux + uy * uy + uz * uz)
            bz += self._gh * _heading_sine(m1, m2, m3, ax, ay, az, Rr_x, Rr_y, Rr_z, eta, qx, qy,
                                           zc if yaw else 1.0, zs if yaw else 0.0, ux / nu, uy / nu, uz / nu)

        # (34') omega = M(mu_d) (f_mu_d - kv phi(e_v) R_d^T (b2 + u_t e3)) + beta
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
        if yaw:     # R_d^chi^T x = R_d^T (Z x)
            dx, dy = zc * dx - zs * dy, zs * dx + zc * dy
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
        self._rec = rec
        z_used = self._z
        if zdx or zdy or zdz:
            nzx, nzy, nzz = zx + zdx * dt, zy + zdy * dt, zz + zdz * dt
            n2 = nzx * nzx + nzy * nzy + nzz * nzz
            if n2 > ZETA_MAX * ZETA_MAX:
                c = ZETA_MAX / math.sqrt(n2)
                nzx, nzy, nzz = nzx * c, nzy * c, nzz * c
            self._z = (nzx, nzy, nzz)
        q_d = (eta, qx, qy, 0.0)
        if yaw:     # Q_d^chi = Q_d (x) (cos chi/2, 0, 0, sin chi/2)  (Y3)
            hc, hs = math.cos(0.5 * chi), math.sin(0.5 * chi)
            q_d = (eta * hc, hc * qx + hs * qy, hc * qy - hs * qx, eta * hs)
        return ControlCommand(u_t, omega, (mux, muy, muz), q_d, vh,
                              (tx, ty, tz), (bx, by, bz), (ex, ey, ez), dt,
                              (uvx, uvy, uvz), z_used, (mix, miy, miz), (arx, ary, arz))
