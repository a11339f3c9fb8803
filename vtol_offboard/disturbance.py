"""The horizontal disturbance the law meets, learned in flight, fed forward (issue 19).

The law (26') assumes the vehicle's acceleration is what it asks for, v_dot = mu_d.  A real
multirotor also meets drag and wind, v_dot = mu_d + delta, and the bound (27) leaves
|kp h(e_p) + kv h(e_v)| < kp + kv = 5 m/s^2 to fight delta with: PX4 SIH's linear drag at
5 m/s is all of it, and a 12 m/s wind on the iris pushes harder than kp alone.  This room
learns delta from what the law already has, the velocity it is given and the mu_d it sent,
with no attitude, and hands back the acceleration the reference will cost:

    (D1)  delta = b - c v                    (horizontal, NED; b: the velocity-independent
                                              part, wind c w or any bias; c >= 0: linear drag, 1/s)
    (D2)  y = s F(s) v - F(s) L(s) mu_d = F(s) delta,   F = 1/(tau_f s + 1),  L = 1/(tau_l s + 1)
          (s F v = (v - F v)/tau_f: the velocity is never differentiated; L models the attitude
          loop's lag from mu_d to the acceleration it makes)
    (D3)  y_hat = b_hat - c_hat F v,   eps = y - y_hat,
          b_hat_dot = gamma_b eps,   c_hat_dot = -gamma_c (eps . F v)     (gradient of eps^2 / 2),
          each projected onto its box: c_hat in [0, c_max], |b_hat| <= b_max; which of them
          moves is chosen by the reference: cruising (|v_r| >= cruise_speed, |a_r| small) c;
          at rest b, and only with learn_push and the vehicle push_error_m or more off (where
          the integral's window cannot help); accelerating, neither
    (D4)  a_delta = c_hat v_r - b_hat,   j_delta = c_hat a_r   (the feedforward: mu_d = a_r +
          a_delta - ... cancels delta on the reference; the estimates' own rates are left out
          of j_delta: they are bounded by gamma and the box, and slow)

The vertical axis is left out on purpose: there the thrust map (thrust_estimator.py) already
learns the thrust's scale from -b2_z, and the integral the rest; a second vertical estimate
would fight them.  b and c never learn at the same time, so a leg's drag goes to c and does
not linger in b once the vehicle stops (what made an earlier drag estimate overshoot).  b is
off by default (``learn_push``): every gating of it tried made some lockstep hold worse
(docs/tracking.md, "The learning's own stability").

Nothing here winds up: the estimates follow a residual of the model, not the position error,
and stay in their box whatever the flight does.  Frozen (``adapt=False``: on the ground, in
the lift-off ramp, with the thrust saturated, i.e. whenever mu_d was not what the vehicle got)
the filters restart from the present, so no stale residual is learned from later.

Pure: no clock (dt is passed in), no I/O.  docs/tracking.md "Disturbance feedforward" has the
derivation and what is proven and what is only checked by campaign.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class DisturbanceConfig:
    """The [disturbance] section.

    enabled:   learn and feed forward (False: a_delta = 0, the law as before).
    learn_push: let b learn (False by default, so only the drag c is learned and fed forward).
               Measured in the lockstep e2e flights (docs/tracking.md): with it the iris holds
               a steady 12 m/s wind (truth within 0.16 m) that it cannot hold without, but b
               learned in a windy take-off and then frozen made the 8 m/s gusty hold worse
               (p50 0.10 -> 0.19 m), and a b learning in every hold limit-cycled.  Until that is
               solved the default flies the holds exactly as before.
    filter_s:  tau_f of F (D2), s: the residual's smoothing.
    lag_s:     tau_l of L (D2), s: mu_d to acceleration through the stack's attitude loop.
    bias_time_s: 1/gamma_b, s: how fast b follows a residual (a gust, a wind change).
    drag_time_s: the time c takes to follow a residual at drag_ref_speed, s
               (gamma_c = 1 / (drag_time_s drag_ref_speed^2)).
    drag_ref_speed: m/s, see drag_time_s.
    drag_max:  c_max, 1/s;  bias_max: b_max, m/s^2.
    """

    enabled: bool = True
    learn_push: bool = False      # b learns at all (off by default: see the class docstring)
    filter_s: float = 0.1
    lag_s: float = 0.3
    bias_time_s: float = 1.0
    drag_time_s: float = 1.0
    drag_ref_speed: float = 3.0
    drag_max: float = 2.0
    bias_max: float = 6.0
    rest_speed: float = 0.3       # m/s: b learns while the reference is slower than this (a hold)
    push_error_m: float = 1.0     # m: ... and the vehicle is at least this far off it horizontally,
                                  # where the integral (inside ki_window_m) cannot bring it back
    cruise_speed: float = 1.0     # m/s: c learns while the reference is at least this fast ...
    cruise_accel: float = 0.3     # m/s^2: ... and (b and c alike) accelerates less than this

    def validate(self) -> "DisturbanceConfig":
        for name in ("filter_s", "bias_time_s", "drag_time_s", "drag_ref_speed"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"disturbance.{name} must be a positive number of its unit, got {v!r}")
        for name in ("lag_s", "drag_max", "bias_max"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"disturbance.{name} must be a number >= 0, got {v!r}")
        return self


class DisturbanceEstimator:
    """(D1)-(D4) on the two horizontal axes; ``update`` once per control step, then
    ``feedforward(v_r, a_r)`` for the reference of that step."""

    __slots__ = ("cfg", "gamma_b", "gamma_c", "b", "c", "_vf", "_vp", "_ml", "_mf", "_live", "eps")

    def __init__(self, cfg: DisturbanceConfig | None = None, c0: float = 0.0):
        self.cfg = (cfg or DisturbanceConfig()).validate()
        k = self.cfg
        self.gamma_b = 1.0 / k.bias_time_s
        self.gamma_c = 1.0 / (k.drag_time_s * k.drag_ref_speed * k.drag_ref_speed)
        self.b = (0.0, 0.0)            # b_hat, m/s^2, (north, east)
        self.c = min(max(float(c0), 0.0), k.drag_max)   # c_hat, 1/s
        self._live = False
        self._vf = self._vp = self._ml = self._mf = (0.0, 0.0)
        self.eps = (0.0, 0.0)          # the last residual eps of (D3), m/s^2

    def update(self, dt: float, v, mu_d, adapt: bool, v_r=(0.0, 0.0, 0.0), a_r=(0.0, 0.0, 0.0),
               e_p=(math.inf, 0.0, 0.0)) -> None:
        """One step: v the velocity the law was given (NED, m/s), mu_d the desired
        acceleration that acted over the last dt (NED, m/s^2; the previous command's), v_r and
        a_r the reference's velocity and acceleration, e_p the position error p - p_r (NED, m):
        which of b, c may learn."""
        vn, ve = float(v[0]), float(v[1])
        mn, me = float(mu_d[0]), float(mu_d[1])
        if not (adapt and self.cfg.enabled) or (vn - vn) + (ve - ve) + (mn - mn) + (me - me) != 0.0:
            self._live = False
            self.eps = (0.0, 0.0)
            return
        if not self._live:             # restart the filters from the present: y starts at 0
            self._live = True
            self._vf, self._vp, self._ml, self._mf = (vn, ve), (vn, ve), (mn, me), (mn, me)
            return
        k = self.cfg
        af = 1.0 - math.exp(-dt / k.filter_s)
        al = 1.0 - math.exp(-dt / k.lag_s) if k.lag_s > 0.0 else 1.0
        ml = (self._ml[0] + (mn - self._ml[0]) * al, self._ml[1] + (me - self._ml[1]) * al)
        mf = (self._mf[0] + (ml[0] - self._mf[0]) * af, self._mf[1] + (ml[1] - self._mf[1]) * af)
        # v is continuous (the integral of what mu_d made), mu_d is held over dt: F takes v's
        # mid-interval value, so that (v - F v)/tau_f of a ramp is its slope exactly, not 2 %
        # short (dt/(2 tau_f) at 250 Hz)
        un, ue = 0.5 * (vn + self._vp[0]), 0.5 * (ve + self._vp[1])
        vf = (self._vf[0] + (un - self._vf[0]) * af, self._vf[1] + (ue - self._vf[1]) * af)
        self._ml, self._mf, self._vf, self._vp = ml, mf, vf, (vn, ve)
        # (D2) y = (v - F v)/tau_f - F L mu_d ;  (D3) eps = y - (b_hat - c_hat F v)
        bn, be = self.b
        c = self.c
        en = (vn - vf[0]) / k.filter_s - mf[0] - (bn - c * vf[0])
        ee = (ve - vf[1]) / k.filter_s - mf[1] - (be - c * vf[1])
        self.eps = (en, ee)
        # which part learns is chosen by the reference, not by the error: a reference at rest
        # teaches b (the hover's wind), one cruising teaches c; while it accelerates neither
        # does, since the attitude loop's transient would be taken for a disturbance
        sr2 = v_r[0] * v_r[0] + v_r[1] * v_r[1] + v_r[2] * v_r[2]
        steady = a_r[0] * a_r[0] + a_r[1] * a_r[1] + a_r[2] * a_r[2] < k.cruise_accel * k.cruise_accel
        if steady and sr2 < k.rest_speed * k.rest_speed:
            # b only where the integral cannot help: pushed off by more than push_error_m.  Inside
            # it the hold is the integral's, and b stays what it was (a b learning in every hold
            # made the lockstep holds limit-cycle, docs/tracking.md)
            if k.learn_push and e_p[0] * e_p[0] + e_p[1] * e_p[1] >= k.push_error_m * k.push_error_m:
                self._set_b(bn + dt * self.gamma_b * en, be + dt * self.gamma_b * ee)
        elif steady and v_r[0] * v_r[0] + v_r[1] * v_r[1] >= k.cruise_speed * k.cruise_speed:
            c -= dt * self.gamma_c * (en * vf[0] + ee * vf[1])
            self.c = min(max(c, 0.0), k.drag_max)

    def summary(self) -> dict:
        """What the flight taught, for the flight summary."""
        return {"enabled": self.cfg.enabled, "learn_push": self.cfg.learn_push, "drag_c_per_s": round(self.c, 4),
                "push_b_m_s2": [round(x, 4) for x in self.b]}

    def _set_b(self, bn: float, be: float) -> None:
        """b_hat, projected onto |b| <= b_max (D3)."""
        nb = math.sqrt(bn * bn + be * be)
        if nb > self.cfg.bias_max:
            s = self.cfg.bias_max / nb
            bn, be = bn * s, be * s
        self.b = (bn, be)

    def feedforward(self, v_r, a_r) -> tuple[tuple, tuple]:
        """(a_delta, j_delta) of (D4), NED (down component 0), for the reference (v_r, a_r)."""
        if not self.cfg.enabled:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        c = self.c
        bn, be = self.b
        return (c * v_r[0] - bn, c * v_r[1] - be, 0.0), (c * a_r[0], c * a_r[1], 0.0)
