"""Controller gains and the conditions the paper puts on them.

Condition (27), k_p + k_v < g, keeps the desired acceleration mu_d away from the extraction
singularity L of eq. (18), so the thrust u_t stays inside the band (28).  Theorem 1 then asks
for k_1, gamma_1, gamma_2 "large enough", with no closed-form bound usable in the field: that
part is checked by simulation in ``certify.py``.

Pure: no I/O, imported by the controller.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

GRAVITY = 9.80665  # m/s^2, standard gravity (g of eq. (10))


@dataclass(frozen=True)
class Gains:
    """Gains of eqs. (26), (34)-(36).

    kp [1/s^2 . m] and kv [1/s] scale the bounded position and velocity terms of mu_d (26);
    k1 [1/s] is the bandwidth of the adaptive state v_hat (36); gamma1 weights the
    magnetometer and gamma2 the accelerometer correction in beta (35).

    Defaults chosen by campaign (docs/gains.md) on the iris plant and on the presets identified
    on the real stacks (sitl_stub presets px4-sih and arducopter, docs/real_stacks.md), then
    flown on PX4 SIH and ArduCopter SITL (tests/test_real_sitl.py, BENCHMARKS.md):
    kp=2, kv=3 keep the tilt demand of mu_d (26) moderate (|mu_d| < 5 m/s^2).  The attitude loop
    is the delicate part: in beta (35) gamma2 is multiplied by k1 |b2|^2 (~ 15 x 96), and with the
    rate loop of PX4 SIH (27-31 ms dead time, half the step at 80 ms) the old gamma2 = 0.3,
    k1 = 20 limit-cycled at 1.9 Hz (tilt p50 12 deg), while a constant gamma2 of 0.1 or less lost
    random upside-down starts on the iris.  So beta's gains are scheduled on |v_tilde|: x0.15 near
    equilibrium, the full gamma1 = 3, gamma2 = 0.3 for |v_tilde| >= 1.2 m/s (a large attitude
    error; both terms alike, so a magnetometer disturbance tilts no more than with constant gains);
    k1 = 15 (k1 = 10 lost seeds); ki = 0.5 with ki_bound = 1.5 m/s^2 removes the steady errors of
    wind (8 m/s on the iris: 1.3 m/s^2 of drag), weak rotors and accelerometer bias.
    Far from the reference (an upset, a start 20 m off) kp, kv grow to kp_far = 4.5, kv_far = 3.5
    beyond 3 m (full at 10 m), and the integral is tapered with the speed error until the vehicle
    is back at rest (26u), (26u'): the 0.89 m/s cruise of kp = 2 < kv = 3 and the integral's
    wind-up on arrival were what made recovery slow (docs/gains.md, campaign 4).
    """

    kp: float = 2.0
    kv: float = 3.0
    k1: float = 15.0
    gamma1: float = 3.0
    gamma2: float = 0.3
    # Integral action (26'): zeta_dot = (ki / ki_bound) e_p, mu_d gets -ki_bound h(zeta), so the
    # integral's part of mu_d never exceeds ki_bound [m/s^2]; ki [m/s^2 per m s] is its gain near
    # zero.  ki = 0 is the paper's law.
    ki: float = 0.5
    ki_bound: float = 1.5
    # The integral only runs while |e_p| < ki_window_m [m]: far from the reference kp h(e_p)
    # already saturates, and integrating there would only wind up (docs/tracking.md).  2 m: 8 m/s
    # of wind on the iris (1.3 m/s^2 of drag) holds the vehicle 0.86 m off before the integral acts.
    ki_window_m: float = 2.0
    # beta's gains (gamma1, gamma2) scheduled on |v_tilde| = |v - v_hat| (a proxy of the attitude
    # error: v_hat follows R_d^T b2 + g e3, v the true acceleration): x gamma2_floor near
    # equilibrium, the full gains once |v_tilde| >= gamma2_vtilde [m/s].  gamma2_floor = 1 is the
    # paper's constant gains.  (Named after gamma2, the gain whose size the rate loop limits.)
    gamma2_floor: float = 0.15
    gamma2_vtilde: float = 1.2
    # (35h) a heading feedback about the specific force's axis, gamma_h [1/s] per unit sine of
    # the heading error, unscheduled; on, it also takes the yaw part off beta's accelerometer
    # term (which reads a drag's or a deceleration's horizontal b2 as a heading).  The heading
    # feedback at hover is otherwise ~0.03 /s, and an autopilot's yaw-rate bias (PX4 SIH's rate
    # loop holds EKF2's bias-corrected rate: ~1 deg/s off) creeps the heading 5 deg in a hold
    # (BENCHMARKS.md "The heading on the real stacks").  0 is the paper's beta, to the last bit.
    gamma_heading: float = 0.5
    # Far from the reference (an upset, a large step without a planner) kp, kv are scheduled on
    # |e_p| (26u): kp(s) = kp + s (kp_far - kp), kv(s) likewise, s = 0 for |e_p| <= far_from_m
    # [m], 1 for |e_p| >= far_to_m, a C1 smoothstep between (docs/gains.md, campaign 4).  Near the
    # reference (holds, legs on the planner) it is the law as before, to the last bit.
    # kp_far <= kp and kv_far <= kv (e.g. 0) switch it off; (27) is checked on the far gains.
    # Recovering from far away (26u': since |e_p| last reached far_from_m, until back at rest within
    # 0.5 m) the integral is tapered off with the speed error: zeta_dot x 1 for |e_v| <=
    # ki_speed_m_s, x 0 from 2 ki_speed_m_s, linear between; 0 = no taper.  Integrating the
    # arrival from far wound zeta up into an overshoot and a slow tail; a hold or a leg that never
    # left far_from_m is not touched.
    ki_speed_m_s: float = 0.2
    kp_far: float = 4.5
    kv_far: float = 3.5
    far_from_m: float = 3.0
    far_to_m: float = 10.0

    _NON_NEGATIVE = ("ki", "ki_bound", "kp_far", "kv_far", "ki_speed_m_s", "far_from_m", "gamma_heading")

    def validate(self, g: float = GRAVITY) -> "Gains":
        """Raise ``ValueError`` naming the violated condition; return self when valid."""
        for name, value in asdict(self).items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"gain {name} must be a finite number, got {value!r}")
            if name in self._NON_NEGATIVE:
                if value < 0.0:
                    raise ValueError(f"gain {name} must be >= 0, got {value}")
            elif value <= 0.0:
                raise ValueError(f"gain {name} must be positive (Theorem 1), got {value}")
        if self.gamma2_floor > 1.0:
            raise ValueError(f"gain gamma2_floor is a fraction of gamma2 in (0, 1], got {self.gamma2_floor}")
        if self.ki > 0.0 and self.ki_bound <= 0.0:
            raise ValueError(f"gain ki = {self.ki:g} > 0 needs ki_bound > 0 (the integral's bound in m/s^2)")
        if self.scheduled and not 0.0 <= self.far_from_m < self.far_to_m:
            raise ValueError(f"gains far_from_m, far_to_m must satisfy 0 <= far_from_m < far_to_m, got "
                             f"{self.far_from_m:g}, {self.far_to_m:g}")
        kp_hi, kv_hi = self.far_gains
        if not kp_hi + kv_hi + self.integral_bound < g:
            far = " (the far gains of (26u))" if self.scheduled else ""
            raise ValueError(
                f"gains violate condition (27) kp + kv{' + ki_bound' if self.ki > 0 else ''} < g{far}: kp + kv"
                f"{' + ki_bound' if self.ki > 0 else ''} = {kp_hi + kv_hi + self.integral_bound:g} "
                f">= g = {g:g} (the thrust could vanish and the attitude extraction (19)-(21) "
                f"would reach its singularity)"
            )
        return self

    @property
    def scheduled(self) -> bool:
        """Whether kp, kv are scheduled on |e_p| (26u): a far gain above its near one."""
        return self.kp_far > self.kp or self.kv_far > self.kv

    @property
    def far_gains(self) -> tuple[float, float]:
        """(kp, kv) far from the reference, (26u): the largest the law uses (they bound (28))."""
        return max(self.kp, self.kp_far), max(self.kv, self.kv_far)

    @property
    def integral_bound(self) -> float:
        """kI of (26'): the most the integral adds to |mu_d|, m/s^2 (0 without integral)."""
        return self.ki_bound if self.ki > 0.0 else 0.0

    def thrust_bounds(self, g: float = GRAVITY, a_ref_max: float = 0.0,
                      a_ref_down_max: float = 0.0) -> tuple[float, float]:
        """(c_t_lower, c_t_upper) of eq. (28), m/s^2: u_t never leaves this band.  With the
        integral and a feedforward of at most ``a_ref_max`` (down component at most
        ``a_ref_down_max``) it is (28'); the defaults give the paper's (28)."""
        b = self.kp + self.kv + self.integral_bound
        kp_hi, kv_hi = self.far_gains
        b_hi = kp_hi + kv_hi + self.integral_bound
        # far from the reference the controller's down guard shrinks by the gains' growth (26u)
        lo = min(g - b - a_ref_down_max, g - b_hi - max(0.0, a_ref_down_max - (b_hi - b)))
        return lo, g + b_hi + a_ref_max
