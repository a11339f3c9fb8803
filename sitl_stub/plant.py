"""The one quadrotor plant: what unit tests, Monte Carlo campaigns and the SITL all fly.

Model (the paper's (9)-(11) plus the flight stack below the offboard interface):

* Input: what SET_ATTITUDE_TARGET carries, a body-rate setpoint omega_sp (FRD, rad/s) and a
  normalised collective thrust 0..1 (``set_command``).
* Collective thrust map (linear, as ``vtol_offboard.thrust.ThrustModel(model="linear")``):
  T = thrust * m g / hover_thrust, clipped to the rotors' limit thrust_to_weight * m g.
  So ``params.hover_thrust`` (PX4's MPC_THR_HOVER) hovers exactly.
* Body-rate loop (PX4 mc_rate_control): on the *true* rate, per axis
  u = K (P e + I int(e) - D d(omega)/dt) + FF omega_sp,  e = omega_sp - omega,
  integrator clamped to +-INT_LIM, u clipped to +-1 (normalised torque), torque = u x
  ``params.torque_scale`` (PX4's allocation normalisation, see presets.py).  The derivative acts
  on the measurement, as in PX4.  Integrators are reset while on the ground (PX4 does so while
  landed).
* Mixer (quad X, 4 rotors, inverse effectiveness matrix) with PX4-like priorities when the
  rotors saturate (PX4's non-airmode desaturation):
  1. roll/pitch first: if their spread does not fit the 0..Tmax range it is scaled down;
  2. collective: lowered as needed to fit the upper limit (attitude over climb), raised by at
     most 15 % of one rotor's range to fit the lower limit (bounded thrust boost);
  3. yaw last, scaled so that no rotor leaves 0..Tmax; then each command is clipped.
* Rotors: first-order thrust lag dT/dt = (T_cmd - T)/tau_m (exact discretisation), then scaled
  by ``rotor_efficiency[i]`` (1.0 nominal; 0.7 = the "one rotor at 70 %" fault; all four at 0.85 =
  a 15 % battery sag: the rate loop and mixer do not know).
* Rigid body: Euler's equations I omega_dot = tau - omega x I omega (diagonal inertia);
  quaternion kinematics Q_dot = 1/2 Q (x) (0, omega) (eq. (11)), renormalised each step;
  translation v_dot = g e3 - (T/m) R_mav e3 + delta + F_ext/m (eq. (10), MAVLink R_mav =
  R_paper^T), p_dot = v.  Semi-implicit Euler at fixed dt (1 kHz default).
* Drag: delta(v) = -c |v_a| v_a - k v_a per unit mass with v_a = v - wind, c = rho Cd A / (2 m),
  k = ``params.drag_linear`` (0 by default; PX4 SIH's first-order drag SIH_KDV / SIH_MASS).
  Without wind this satisfies Assumption 1: delta . v = -c |v|^3 - k |v|^2 <= 0.
  Angular damping (``params.angular_damping``, SIH_KDW): torque -k omega.
* Ground: flat, at z = 0 NED (home ground; altitude above ground = -z).  Touching it stops the
  vehicle (inelastic, with friction): p_z = 0, v = 0, omega = 0, attitude frozen, and it stays
  put until the net force points up (thrust above weight).  ``touchdown_speed`` keeps the speed
  at the last contact.  ``landed`` = on the ground with low thrust (below MPC_THR_MIN +
  0.3 (MPC_THR_HOVER - MPC_THR_MIN), as PX4's land detector) for ``land_detect_time``.
* Wind (optional, ``sitl_stub.wind``): evaluated from simulation time every 10 ms and held.
* Disturbance hooks for tests: ``external_force`` (NED, N) and ``external_torque`` (FRD, N m).

Performance: plain floats and locals only on the step path; ``step_n`` loops inside one call
(about 3-5 us per step on one core; see bench/bench_physics.py).  Deterministic: no wall clock,
no global state; time is ``steps * dt``.  The plant itself draws no random numbers; ``seed`` is
kept for the API and for a wind model built by the caller with the same seed.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from vtol_offboard.gains import GRAVITY

from .presets import IRIS, X500, PRESETS, VehicleParams, preset  # noqa: F401  (re-exported)

__all__ = ["Plant", "PlantState", "VehicleParams", "IRIS", "X500", "PRESETS", "preset"]

def _butter2(f_cut: float, dt: float) -> tuple:
    """Second-order Butterworth low-pass (bilinear, as PX4's LowPassFilter2p): b0, b1, b2, a1, a2.
    f_cut <= 0: a pass-through."""
    if f_cut <= 0.0:
        return (1.0, 0.0, 0.0, 0.0, 0.0)
    fr = (1.0 / dt) / f_cut
    ohm = math.tan(math.pi / fr)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    return (b0, 2.0 * b0, b0, 2.0 * (ohm * ohm - 1.0) / c, (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c)


_WIND_PERIOD = 0.01      # s: wind/turbulence is evaluated at 100 Hz and held (bandwidth << 50 Hz)
_BOOST_FRACTION = 0.15   # of one rotor's range: most the mixer may raise thrust to keep torque


@dataclass
class PlantState:
    """A starting (or snapshot) state: any position, velocity, attitude and body rate.

    p, v NED [m, m/s]; quat MAVLink [w, x, y, z] body->NED (normalised on use); omega FRD rad/s.
    ``rotor_thrust`` [N] per rotor: None means "trimmed": each rotor at hover (m g / 4) when
    airborne, 0 when on the ground.  The default state sits on the ground at home, level.
    """

    p: tuple = (0.0, 0.0, 0.0)
    v: tuple = (0.0, 0.0, 0.0)
    quat: tuple = (1.0, 0.0, 0.0, 0.0)
    omega: tuple = (0.0, 0.0, 0.0)
    t: float = 0.0
    rotor_thrust: tuple | None = None


class Plant:
    """Quadrotor below the offboard interface; see the module docstring for the model."""

    def __init__(self, params: VehicleParams = IRIS, state: PlantState | None = None,
                 wind=None, seed: int = 0, dt: float = 0.001):
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite number, got {dt!r}")
        if len(params.rotor_positions) != 4 or len(params.rotor_spin) != 4:
            raise ValueError("the plant models a 4-rotor X quadrotor")
        self._params = params
        self.wind = wind
        self.seed = seed
        self.dt = float(dt)
        self.g = GRAVITY
        self.rotor_efficiency = [1.0, 1.0, 1.0, 1.0]
        self.external_force = (0.0, 0.0, 0.0)    # NED, N (test hook)
        self.external_torque = (0.0, 0.0, 0.0)   # FRD, N m (test hook)
        self._setup_constants()
        self.reset(state)

    # ---- construction ------------------------------------------------------------------
    @property
    def params(self) -> VehicleParams:
        return self._params

    @params.setter
    def params(self, value: VehicleParams):
        """Swap the vehicle parameters in flight (the state is kept, constants recomputed)."""
        self._params = value
        self._setup_constants()

    def _setup_constants(self):
        P = self.params
        self._m = P.mass
        self._Ixx, self._Iyy, self._Izz = P.inertia
        self._tmax = P.rotor_max_thrust
        self._Tmax_total = 4.0 * self._tmax
        if P.thrust_curve is not None:            # a/g = c0 + c1 u + c2 u^2 (measured), else linear
            c0, c1, c2 = (float(c) for c in P.thrust_curve)
            w = P.mass * GRAVITY
            self._tcurve = (w * c0, w * c1, w * c2)
        else:
            self._tcurve = (0.0, P.mass * GRAVITY / P.hover_thrust, 0.0)
        self._thrust_gain = self._tcurve[1]
        self._delay_steps = int(math.ceil(P.command_delay / self.dt - 1e-9)) if P.command_delay > 0 else 0
        self._shape = any(x > 0 for x in P.rate_sp_tc) or any(x > 0 for x in P.rate_sp_accel)
        sk = [1.0 - math.exp(-self.dt / tc) if tc > 0 else 1.0 for tc in P.rate_sp_tc]
        sl = [a * self.dt if a > 0 else math.inf for a in P.rate_sp_accel]
        self._alpha = 1.0 - math.exp(-self.dt / P.motor_time_constant)
        self._c_drag = P.drag_coefficient
        self._mix = [tuple(r) for r in P.allocation_inverse()]
        self._pos = [tuple(r) for r in P.rotor_positions]
        self._km_s = [P.moment_constant * s for s in P.rotor_spin]
        self._tq_scale = P.torque_scale
        self._low_thrust = P.thr_min + 0.3 * (P.hover_thrust - P.thr_min)
        dt = self.dt
        Kr, Kp, Ky = P.rate_k
        # Everything step_n needs, flattened once so that a call unpacks a single tuple
        # (keeps the per-call overhead of step() small).
        self._k = (
            dt, GRAVITY, 1.0 / P.mass, self._Ixx, self._Iyy, self._Izz, self._tmax, self._alpha,
            self._c_drag, *[c for row in self._mix for c in row], *[c for xy in self._pos for c in xy],
            *self._km_s, *self._tq_scale,
            P.rate_p[0] * Kr, P.rate_p[1] * Kp, P.rate_p[2] * Ky,
            P.rate_i[0] * Kr * dt, P.rate_i[1] * Kp * dt, P.rate_i[2] * Ky * dt,
            P.rate_d[0] * Kr / dt, P.rate_d[1] * Kp / dt, P.rate_d[2] * Ky / dt,
            *P.rate_ff, *P.rate_int_lim, _BOOST_FRACTION * self._tmax,
            P.drag_linear, P.angular_damping, self._shape, *sk, *sl,
            any(f > 0 for f in P.rate_out_lpf_hz),
            *[1.0 - math.exp(-2.0 * math.pi * f * self.dt) if f > 0 else 1.0 for f in P.rate_out_lpf_hz],
            P.gyro_lpf_hz > 0, *_butter2(P.gyro_lpf_hz, self.dt),
        )

    def reset(self, state: PlantState | None = None):
        """Start again from ``state`` (default: on the ground at home); clears the rate loop."""
        s = state if state is not None else PlantState()
        vals = [*s.p, *s.v, *s.quat, *s.omega, s.t]
        if len(vals) != 14 or not all(math.isfinite(float(x)) for x in vals):
            raise ValueError(f"PlantState must hold finite 3-vectors p, v, omega and a quaternion: {s!r}")
        w, x, y, z = (float(c) for c in s.quat)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if n < 1e-9:
            raise ValueError("PlantState.quat must be non-zero")
        self._q = [w / n, x / n, y / n, z / n]
        self._p = [float(c) for c in s.p]
        self._v = [float(c) for c in s.v]
        self._w = [float(c) for c in s.omega]
        self._steps = 0
        self._t0 = float(s.t)
        self._acc = [0.0, 0.0, 0.0]               # NED v_dot of the last step
        self._int = [0.0, 0.0, 0.0]               # rate-loop integrators (normalised torque)
        self._w_prev = list(self._w)
        self._torque_cmd = (0.0, 0.0, 0.0)
        self.touchdown_speed = 0.0
        if self._p[2] > 0.0:
            self._p[2] = 0.0                      # never start below the ground
        self._on_ground = self._p[2] >= 0.0 and self._v[2] >= 0.0
        if self._on_ground:
            self._v = [0.0, 0.0, 0.0]
            self._w = [0.0, 0.0, 0.0]
            self._w_prev = [0.0, 0.0, 0.0]
        hover_each = self._m * GRAVITY / 4.0
        if s.rotor_thrust is not None:
            if len(s.rotor_thrust) != 4:
                raise ValueError("PlantState.rotor_thrust needs 4 values")
            self._T = [min(max(float(c), 0.0), self._tmax) for c in s.rotor_thrust]
        else:
            self._T = [0.0] * 4 if self._on_ground else [hover_each] * 4
        # Default command: hold what the rotors do (hover in the air, idle on the ground).
        self._sp = (0.0, 0.0, 0.0)
        self._thrust_cmd = 0.0 if self._on_ground else self.params.hover_thrust
        self._landed_timer = self.params.land_detect_time if self._on_ground else 0.0
        self._landed = self._on_ground
        self._wind = (0.0, 0.0, 0.0)
        self._wind_next = -1.0
        self._pending = deque()                  # delayed commands: (due step, rates, thrust)
        self._spf = [0.0, 0.0, 0.0]              # the shaped rate setpoint the PID sees
        self._u_f = [0.0, 0.0, 0.0]              # low-passed rate-loop output (rate_out_lpf_hz)
        # gyro low-pass (gyro_lpf_hz): filter states, trimmed to the starting rate
        self._gf = [0.0] * 6
        if self.params.gyro_lpf_hz > 0:
            b0, b1, b2, a1, a2 = _butter2(self.params.gyro_lpf_hz, self.dt)
            for i, w in enumerate(self._w):
                d = w / (b0 + b1 + b2)             # steady state: d1 = d2 = d, output = w
                self._gf[2 * i] = self._gf[2 * i + 1] = d
        self._w_meas = tuple(self._w)

    def state(self) -> PlantState:
        """Snapshot of the physical state (rate-loop internals are not part of it)."""
        return PlantState(p=self.p, v=self.v, quat=self.quat, omega=self.omega, t=self.t,
                          rotor_thrust=tuple(self._T))

    # ---- input -------------------------------------------------------------------------
    def set_command(self, body_rate=(0.0, 0.0, 0.0), thrust: float = 0.0):
        """Body-rate setpoint (FRD rad/s) and normalised collective thrust (clipped to 0..1).

        Non-finite values raise ValueError (the SITL must decide what a bad setpoint means).
        """
        p, q, r = body_rate
        p, q, r, th = float(p), float(q), float(r), float(thrust)
        if not (math.isfinite(p) and math.isfinite(q) and math.isfinite(r) and math.isfinite(th)):
            raise ValueError(f"non-finite command: body_rate={body_rate!r}, thrust={thrust!r}")
        th = 0.0 if th < 0.0 else (1.0 if th > 1.0 else th)
        if self._delay_steps:
            self._pending.append((self._steps + self._delay_steps, (p, q, r), th))
        else:
            self._sp = (p, q, r)
            self._thrust_cmd = th

    # ---- outputs -----------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self._t0 + self._steps * self.dt

    @property
    def p(self) -> tuple:
        return tuple(self._p)

    @property
    def v(self) -> tuple:
        return tuple(self._v)

    @property
    def quat(self) -> tuple:
        return tuple(self._q)

    @property
    def omega(self) -> tuple:
        return tuple(self._w)

    @property
    def omega_filtered(self) -> tuple:
        """The body rate the rate loop sees (after ``params.gyro_lpf_hz``; the true rate without)."""
        return self._w_meas

    @property
    def acceleration(self) -> tuple:
        """NED v_dot of the last step, m/s^2 (gravity included)."""
        return tuple(self._acc)

    @property
    def specific_force(self) -> tuple:
        """FRD m/s^2: R_mav^T (v_dot - g e3), i.e. the paper's b2 = R (v_dot - g e3), no noise."""
        w, x, y, z = self._q
        ax, ay, az = self._acc
        az -= self.g
        # R_mav^T applied to (ax, ay, az): rows of R_mav^T are the columns of R_mav.
        return (
            (1 - 2 * (y * y + z * z)) * ax + 2 * (x * y + w * z) * ay + 2 * (x * z - w * y) * az,
            2 * (x * y - w * z) * ax + (1 - 2 * (x * x + z * z)) * ay + 2 * (y * z + w * x) * az,
            2 * (x * z + w * y) * ax + 2 * (y * z - w * x) * ay + (1 - 2 * (x * x + y * y)) * az,
        )

    @property
    def on_ground(self) -> bool:
        return self._on_ground

    @property
    def landed(self) -> bool:
        return self._landed

    @property
    def rotor_thrust(self) -> tuple:
        """Actual thrust of each rotor [N] (after lag and efficiency)."""
        e = self.rotor_efficiency
        return tuple(T * e[i] for i, T in enumerate(self._T))

    @property
    def torque_command(self) -> tuple:
        """The rate loop's last torque demand (FRD, N m), before mixing and saturation."""
        return self._torque_cmd

    @property
    def wind_velocity(self) -> tuple:
        """The wind (NED, m/s) the last step used."""
        return self._wind

    @property
    def thrust_command(self) -> float:
        return self._thrust_cmd

    @property
    def body_rate_command(self) -> tuple:
        return self._sp

    # ---- dynamics ----------------------------------------------------------------------
    def step(self):
        """Advance one fixed step dt."""
        self.step_n(1)

    def step_n(self, n: int):
        """Advance n fixed steps (the loop runs on locals: this is the fast path).

        Delayed commands (``params.command_delay``) take effect at their step: the run is cut
        into blocks between them, so the inner loop never looks at the queue.
        """
        n = int(n)
        pend = self._pending
        if not pend:
            if n > 0:
                self._run(n)
            return
        while n > 0:
            if pend:
                due = pend[0][0]
                if due <= self._steps:
                    _, self._sp, self._thrust_cmd = pend.popleft()
                    continue
                k = min(n, due - self._steps)
            else:
                k = n
            self._run(k)
            n -= k

    def _run(self, n: int):
        (dt, g, inv_m, Ixx, Iyy, Izz, tmax, alpha, cd,
         m00, m01, m02, m03, m10, m11, m12, m13, m20, m21, m22, m23, m30, m31, m32, m33,
         x0, y0, x1, y1, x2, y2, x3, y3, k0, k1, k2, k3, sr, sp_, sy,
         Pr, Pp, Py, Ir, Ip, Iy, Dr, Dp, Dy, Fr, Fp, Fy, Lr, Lp, Ly, boost,
         cl, kdw, shape, skx, sky, skz, slx, sly, slz, olpf, ox, oy, oz,
         glpf, gb0, gb1, gb2, ga1, ga2) = self._k
        e0, e1, e2, e3 = self.rotor_efficiency
        fx_e, fy_e, fz_e = self.external_force
        tx_e, ty_e, tz_e = self.external_torque
        fx_e *= inv_m
        fy_e *= inv_m
        fz_e *= inv_m
        wind = self.wind
        wn, we, wd = self._wind
        wind_next = self._wind_next
        t0 = self._t0
        steps = self._steps

        tx_, ty_, tz_ = self._sp                  # commanded rates
        if shape:
            spx, spy, spz = self._spf             # shaped setpoint (moves toward the command)
        else:
            spx, spy, spz = tx_, ty_, tz_
        fx_o, fy_o, fz_o = self._u_f
        gx1, gx2, gy1, gy2, gz1, gz2 = self._gf
        mx, my, mz = self._w_meas
        c_ = self._thrust_cmd
        T0_, T1_, T2_ = self._tcurve
        T_total = T0_ + (T1_ + T2_ * c_) * c_ if c_ > 0.0 else 0.0
        if T_total < 0.0:
            T_total = 0.0
        if T_total > self._Tmax_total:
            T_total = self._Tmax_total
        Tc0, Tc1, Tc2, Tc3 = m00 * T_total, m10 * T_total, m20 * T_total, m30 * T_total

        px, py, pz = self._p
        vx, vy, vz = self._v
        qw, qx, qy, qz = self._q
        wx, wy, wz = self._w
        wpx, wpy, wpz = self._w_prev
        ix, iy, iz = self._int
        T0, T1, T2, T3 = self._T
        ax = ay = az = 0.0
        ux = uy = uz = 0.0
        on_ground = self._on_ground
        touchdown = self.touchdown_speed
        low_thrust = self._thrust_cmd <= self._low_thrust
        land_t = self._landed_timer

        for _ in range(n):
            if wind is not None:
                t_now = t0 + steps * dt
                if t_now >= wind_next:
                    wn, we, wd = wind.velocity(t_now)
                    wind_next = t_now + _WIND_PERIOD - 1e-12
            if shape:                              # -- rate-setpoint shaping (ArduPilot)
                d = skx * (tx_ - spx)
                spx += slx if d > slx else (-slx if d < -slx else d)
                d = sky * (ty_ - spy)
                spy += sly if d > sly else (-sly if d < -sly else d)
                d = skz * (tz_ - spz)
                spz += slz if d > slz else (-slz if d < -slz else d)
            if glpf:                               # -- gyro low-pass of the rate feedback (2-pole)
                d0 = wx - ga1 * gx1 - ga2 * gx2
                mx = gb0 * d0 + gb1 * gx1 + gb2 * gx2
                gx2 = gx1; gx1 = d0
                d0 = wy - ga1 * gy1 - ga2 * gy2
                my = gb0 * d0 + gb1 * gy1 + gb2 * gy2
                gy2 = gy1; gy1 = d0
                d0 = wz - ga1 * gz1 - ga2 * gz2
                mz = gb0 * d0 + gb1 * gz1 + gb2 * gz2
                gz2 = gz1; gz1 = d0
            else:
                mx, my, mz = wx, wy, wz
            # -- body-rate PID (PX4 RateControl), normalised torque out ------------------
            if on_ground:
                ix = iy = iz = 0.0
                ux = uy = uz = 0.0
                fx_o = fy_o = fz_o = 0.0
            else:
                ex = spx - mx
                ey = spy - my
                ez = spz - mz
                ux = Pr * ex + ix - Dr * (mx - wpx) + Fr * spx
                uy = Pp * ey + iy - Dp * (my - wpy) + Fp * spy
                uz = Py * ez + iz - Dy * (mz - wpz) + Fy * spz
                ix += Ir * ex
                iy += Ip * ey
                iz += Iy * ez
                if ix > Lr: ix = Lr
                elif ix < -Lr: ix = -Lr
                if iy > Lp: iy = Lp
                elif iy < -Lp: iy = -Lp
                if iz > Ly: iz = Ly
                elif iz < -Ly: iz = -Ly
                if ux > 1.0: ux = 1.0
                elif ux < -1.0: ux = -1.0
                if uy > 1.0: uy = 1.0
                elif uy < -1.0: uy = -1.0
                if uz > 1.0: uz = 1.0
                elif uz < -1.0: uz = -1.0
                if olpf:                           # PX4's yaw torque low-pass (MC_YAW_TQ_CUTOFF)
                    fx_o += ox * (ux - fx_o)
                    fy_o += oy * (uy - fy_o)
                    fz_o += oz * (uz - fz_o)
                    ux, uy, uz = fx_o, fy_o, fz_o
            wpx, wpy, wpz = mx, my, mz
            L = ux * sr
            M = uy * sp_
            N = uz * sy
            # -- mixer with priorities ---------------------------------------------------
            r0 = m01 * L + m02 * M
            r1 = m11 * L + m12 * M
            r2 = m21 * L + m22 * M
            r3 = m31 * L + m32 * M
            hi = max(r0, r1, r2, r3)
            lo = min(r0, r1, r2, r3)
            spread = hi - lo
            if spread > tmax:                      # 1. roll/pitch do not fit: scale them
                k = tmax / spread
                r0 *= k; r1 *= k; r2 *= k; r3 *= k
                hi *= k; lo *= k
            c0, c1, c2, c3 = Tc0 + r0, Tc1 + r1, Tc2 + r2, Tc3 + r3
            top = max(c0, c1, c2, c3)
            bot = min(c0, c1, c2, c3)
            if top > tmax:                         # 2. lower the collective to fit the top
                d = top - tmax
                c0 -= d; c1 -= d; c2 -= d; c3 -= d
            elif bot < 0.0:                        #    or raise it a little to fit the bottom
                d = -bot
                if d > boost:
                    d = boost
                if top + d > tmax:
                    d = tmax - top
                c0 += d; c1 += d; c2 += d; c3 += d
            if N != 0.0:                           # 3. yaw with what headroom is left
                y0_ = m03 * N; y1_ = m13 * N; y2_ = m23 * N; y3_ = m33 * N
                s = 1.0
                for c, yy in ((c0, y0_), (c1, y1_), (c2, y2_), (c3, y3_)):
                    if yy > 0.0:
                        room = tmax - c
                        if room < s * yy:
                            s = room / yy if room > 0.0 else 0.0
                    elif yy < 0.0:
                        if c < -s * yy:
                            s = -c / yy if c > 0.0 else 0.0
                c0 += s * y0_; c1 += s * y1_; c2 += s * y2_; c3 += s * y3_
            if c0 < 0.0: c0 = 0.0
            elif c0 > tmax: c0 = tmax
            if c1 < 0.0: c1 = 0.0
            elif c1 > tmax: c1 = tmax
            if c2 < 0.0: c2 = 0.0
            elif c2 > tmax: c2 = tmax
            if c3 < 0.0: c3 = 0.0
            elif c3 > tmax: c3 = tmax
            # -- rotor lag and efficiency -----------------------------------------------
            T0 += alpha * (c0 - T0)
            T1 += alpha * (c1 - T1)
            T2 += alpha * (c2 - T2)
            T3 += alpha * (c3 - T3)
            F0 = T0 * e0; F1 = T1 * e1; F2 = T2 * e2; F3 = T3 * e3
            Ft = F0 + F1 + F2 + F3
            # thrust acts along -z body: NED thrust acceleration = -(Ft/m) * (R_mav e3)
            zbx = 2.0 * (qx * qz + qw * qy)
            zby = 2.0 * (qy * qz - qw * qx)
            zbz = 1.0 - 2.0 * (qx * qx + qy * qy)
            a_t = Ft * inv_m
            ax = fx_e - a_t * zbx
            ay = fy_e - a_t * zby
            az = g + fz_e - a_t * zbz
            if on_ground:
                if az < 0.0:                       # net force up: lift off this step
                    on_ground = False
                else:
                    ax = ay = az = 0.0
                    land_t = land_t + dt if low_thrust else 0.0
                    steps += 1
                    continue
                land_t = 0.0
            # drag on the air-relative velocity
            vax = vx - wn
            vay = vy - we
            vaz = vz - wd
            sa = vax * vax + vay * vay + vaz * vaz
            if sa > 0.0:
                kd = cd * math.sqrt(sa) + cl
                ax -= kd * vax
                ay -= kd * vay
                az -= kd * vaz
            # -- rotation: Euler's equations, then quaternion kinematics ---------------
            tx = -(y0 * F0 + y1 * F1 + y2 * F2 + y3 * F3) + tx_e - kdw * wx
            ty = x0 * F0 + x1 * F1 + x2 * F2 + x3 * F3 + ty_e - kdw * wy
            tz = k0 * F0 + k1 * F1 + k2 * F2 + k3 * F3 + tz_e - kdw * wz
            wx_n = wx + dt * (tx - (Izz - Iyy) * wy * wz) / Ixx
            wy_n = wy + dt * (ty - (Ixx - Izz) * wz * wx) / Iyy
            wz = wz + dt * (tz - (Iyy - Ixx) * wx * wy) / Izz
            wx = wx_n
            wy = wy_n
            hdt = 0.5 * dt
            dw = hdt * (-qx * wx - qy * wy - qz * wz)
            dx = hdt * (qw * wx + qy * wz - qz * wy)
            dy = hdt * (qw * wy + qz * wx - qx * wz)
            dz = hdt * (qw * wz + qx * wy - qy * wx)
            qw += dw; qx += dx; qy += dy; qz += dz
            nn = qw * qw + qx * qx + qy * qy + qz * qz
            s = 1.5 - 0.5 * nn                     # first-order 1/sqrt(nn): exact to O(eps^2)
            qw *= s; qx *= s; qy *= s; qz *= s
            # -- translation --------------------------------------------------------------
            vx += ax * dt
            vy += ay * dt
            vz += az * dt
            px += vx * dt
            py += vy * dt
            pz += vz * dt
            if pz > 0.0:                           # ground contact: inelastic, with friction
                touchdown = math.sqrt(vx * vx + vy * vy + vz * vz)
                pz = 0.0
                vx = vy = vz = 0.0
                wx = wy = wz = 0.0
                wpx = wpy = wpz = 0.0
                ax = ay = az = 0.0
                on_ground = True
                land_t = 0.0
            steps += 1

        self._p = [px, py, pz]
        self._v = [vx, vy, vz]
        self._q = [qw, qx, qy, qz]
        self._w = [wx, wy, wz]
        self._w_prev = [wpx, wpy, wpz]
        self._int = [ix, iy, iz]
        self._spf = [spx, spy, spz] if shape else [tx_, ty_, tz_]
        self._u_f = [fx_o, fy_o, fz_o]
        self._gf = [gx1, gx2, gy1, gy2, gz1, gz2]
        self._w_meas = (mx, my, mz)
        self._T = [T0, T1, T2, T3]
        self._acc = [ax, ay, az]
        self._torque_cmd = (ux * sr, uy * sp_, uz * sy)
        self._wind = (wn, we, wd)
        self._wind_next = wind_next
        self._steps = steps
        self._on_ground = on_ground
        self.touchdown_speed = touchdown
        self._landed_timer = land_t
        # land detector (PX4-like): on the ground with low thrust for land_detect_time
        self._landed = on_ground and land_t >= self.params.land_detect_time - 1e-9
