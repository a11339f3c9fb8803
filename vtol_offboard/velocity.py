"""The velocity the law flies on: the estimate's velocity, made to agree with its own position.

Why.  The law (26) damps on the measured velocity v and holds the measured position p.  If the
two disagree at low frequency, v = dp/dt + delta with a slowly wandering delta, then at rest
the damping kv h(e_v) must be balanced by the position term, and the vehicle settles where
kp e_p = -kv delta: an offset of (kv / kp) |delta| = 1.5 |delta| with the default gains, which
no integral of e_p removes faster than delta moves.  PX4 SIH's estimate does exactly this:
its LOCAL_POSITION_NED velocity differs from the derivative of its own position by 0.14 /
0.32 / 0.11 m/s (N/E/D, std, correlation ~4 s; docs/real_stacks.md), and in the real flights
the hold error followed that difference (correlation 0.7-0.8 on N and E), p50 0.3-0.8 m
against 0.3-0.5 m for PX4's own controller.
ArduCopter's EKF has a constant 2 cm/s of it.

What.  A second-order complementary filter: the estimate's velocity v_est is trusted at high
frequency (it is what the accelerometer integrates to, and it is smooth), its position p_est
at low frequency.  With a velocity correction c,

    p_f' = v_est + c + k_a (p_est - p_f),     c' = k_b (p_est - p_f),     v = v_est + c,

so that c = k_b / (s^2 + k_a s + k_b) (s p_est - v_est): the disagreement, low-passed with unit
gain at DC.  At rest v therefore averages to dp_est/dt, and e_p is driven to zero on the
estimate.  Only the part of c beyond ``c_dead`` (0.1 m/s per axis, a soft threshold, so v stays
continuous) corrects v.  A small disagreement is as likely the position's own noise (a
GPS-following estimate smoothed over 1 s, sitl_stub's iris, has ~0.045 m/s of it), and following
it moves the true vehicle more, not less: the law's response to position noise near 1 rad/s is
(kp + kv s) / (s^2 + kv s + kp) instead of kp / (...), 1.14 against 0.63.  Without the threshold
the iris's true hold error grew from p99 0.14 to 0.21 m, with 0.05 m/s to 0.16 m (and an
end-to-end 5 s hold in 8 m/s gusts left 0.2 m); with 0.1 m/s it stays (0.14 m), and px4-sih
keeps about half of the full blend's gain (estimate p50 0.21 m, against 0.41 m off and 0.10 m
without the threshold; docs/gains.md, campaign 3).

k_b = omega^2, k_a = 2 zeta omega.  A position step enters v only through the double
integration (no jump in v); a step larger than ``jump_m`` (a GPS glitch, an estimator
reset) re-anchors p_f instead, and the position-consistency failsafe (safety.py) is what reacts
to it.  |c| is kept below ``c_max`` m/s: more disagreement than that is not for a filter to
paper over.  A non-finite sample passes through untouched and leaves the state as it was (the
caller rejects it).  ``omega = 0`` switches it off (v = v_est, the paper's measurement).

Pure and deterministic; t in seconds of the vehicle clock; p, v in local NED (m, m/s).
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class VelocityBlendConfig:
    omega: float = 3.0        # rad/s, crossover of the complementary filter (0: off)
    zeta: float = 0.7
    jump_m: float = 0.5       # |p_est - p_f| beyond this re-anchors p_f
    c_max: float = 1.0        # m/s, bound on |c|
    max_dt: float = 0.5       # s, a longer gap between samples restarts the filter
    c_dead: float = 0.1       # m/s, per axis: only the part of c beyond this corrects v


class ComplementaryVelocity:
    """``update(t, p_est, v_est) -> v`` per position sample; ``correction`` is the last c."""

    def __init__(self, cfg: VelocityBlendConfig | None = None):
        self.cfg = cfg or VelocityBlendConfig()
        self.reset()

    def reset(self) -> None:
        self._t = None
        self._p_f = None
        self._c = [0.0, 0.0, 0.0]
        self.reanchors = 0

    @property
    def correction(self) -> tuple[float, float, float]:
        return tuple(self._c)

    def update(self, t: float, p_est, v_est) -> tuple[float, float, float]:
        cfg = self.cfg
        p_est, v_est = tuple(float(x) for x in p_est), tuple(float(x) for x in v_est)
        if cfg.omega <= 0.0:
            return v_est
        if not all(math.isfinite(x) for x in (t, *p_est, *v_est)):
            return v_est   # not folded into the state: the caller's checks reject the sample
        prev_t, self._t = self._t, t
        if prev_t is None or not (0.0 < t - prev_t <= cfg.max_dt):
            if prev_t is not None and t - prev_t > cfg.max_dt:
                self._c = [0.0, 0.0, 0.0]
            self._p_f = list(p_est)
            return self._velocity(v_est)
        dt = t - prev_t
        k_a, k_b = 2.0 * cfg.zeta * cfg.omega, cfg.omega * cfg.omega
        # the prediction with the previous correction, then the innovation against p_est
        pf = [self._p_f[i] + (v_est[i] + self._c[i]) * dt for i in range(3)]
        r = [p_est[i] - pf[i] for i in range(3)]
        if math.sqrt(sum(x * x for x in r)) > cfg.jump_m:
            self.reanchors += 1
            self._p_f = list(p_est)
            return self._velocity(v_est)
        self._p_f = [pf[i] + k_a * dt * r[i] for i in range(3)]
        c = [self._c[i] + k_b * dt * r[i] for i in range(3)]
        n = math.sqrt(sum(x * x for x in c))
        if n > cfg.c_max:
            c = [x * cfg.c_max / n for x in c]
        self._c = c
        return self._velocity(v_est)

    def _velocity(self, v_est):
        d = self.cfg.c_dead
        c = [math.copysign(max(abs(x) - d, 0.0), x) for x in self._c] if d > 0.0 else self._c
        return (v_est[0] + c[0], v_est[1] + c[1], v_est[2] + c[2])
