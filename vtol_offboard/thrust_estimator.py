"""The thrust map learned in flight from the accelerometer, without the attitude.

The law commands u_t = T/m_b; the flight stack takes a normalised thrust.  The map between them
(``thrust.ThrustModel``: u_t = k F_e(thrust), hover h where k F_e(h) = g) is never known exactly
on a real vehicle: the hover throttle drifts with battery voltage and payload, and a wrong one
turns into a climb, a sink or a steady height error.  It can be measured, because the
accelerometer sees the thrust directly: along the body z axis the specific force is

    b2_z = -u_t + (R delta)_z                      (eq. (12), b2 = -u_t e3 + R delta)

and the drag term is small (|delta| = c |v|^2, mostly horizontal).  So y = -b2_z measures the
u_t the rotors deliver; no attitude enters.  This is the idea of PX4's mc_hover_thrust_estimator
moved into the body frame (PX4 uses the NED vertical acceleration and its attitude estimate).

Model and filter, per IMU sample (clock-free: dt is the caller's sample interval):

    thrust_eff <- rotor lag (first order, ``rotor_tau_s``) of the command that was acting
    x = LP(F_e(thrust_eff)),  y = LP(-b2_z)        (the same low-pass ``filter_tau_s`` on both)
    predict: P += q k^2 dt                          (k drifts: battery sag, payload)
    update:  K = P x / (x^2 P + r);  k += clip(K (y - k x), +-rate_limit k dt);  P -= K x P
    k clipped so that the hover throttle stays in [hover_min, hover_max]

The prior k0 comes from the autopilot's hover parameter (MPC_THR_HOVER, MOT_THST_HOVER) or the
configuration.  Frozen (no update, filters restarted) on the ground (the accelerometer then
reads the ground's reaction, not the thrust), while the command saturates, and for implausible
samples (y outside [0.2 g, 3 g]).  ``converged`` turns True once, after ``min_airborne_s`` in the
air with a relative standard deviation and a filtered innovation below ``converged_rel_std``.  Pure and deterministic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .gains import GRAVITY
from .thrust import ThrustModel, curve, curve_inverse


@dataclass(frozen=True)
class ThrustEstimatorConfig:
    """Tuning of ``HoverThrustEstimator`` (``[thrust]`` keys of the configuration)."""

    rotor_tau_s: float = 0.04         # s, command -> thrust lag (motors + ESC)
    filter_tau_s: float = 0.2         # s, low-pass on both the regressor and the measurement
    process_noise: float = 1e-6       # (relative std of k)^2 per second of random walk: a
                                      # tracking time constant of ~3 s at hover
    meas_noise: float = 0.5           # m/s^2, std of the filtered -b2_z about k x
    rate_limit: float = 0.4           # most |dk/dt| / k, 1/s
    hover_min: float = 0.05           # the learned hover throttle stays inside these
    hover_max: float = 0.95
    prior_rel_std: float = 0.25       # the prior's relative standard deviation
    converged_rel_std: float = 0.02
    min_airborne_s: float = 1.0


class HoverThrustEstimator:
    """Learns k of u_t = k F_e(thrust) from -b2_z; see the module docstring.

    >>> est = HoverThrustEstimator(ThrustModel(0.5))
    >>> for _ in range(2000):
    ...     _ = est.update(0.004, 0.4, 9.80665 * 0.4 / 0.39, airborne=True)
    >>> round(est.hover_thrust, 3), est.converged
    (0.39, True)
    """

    def __init__(self, prior: ThrustModel, cfg: ThrustEstimatorConfig | None = None, *,
                 g: float = GRAVITY, prior_source: str = "config"):
        self.cfg = cfg or ThrustEstimatorConfig()
        self.g = float(g)
        self.e = prior.e
        self.prior = prior
        self.prior_source = prior_source
        c = self.cfg
        self.k_min = self.g / curve(c.hover_max, self.e)
        self.k_max = self.g / curve(c.hover_min, self.e)
        self.k = min(max(prior.k, self.k_min), self.k_max)
        self.P = (c.prior_rel_std * self.k) ** 2
        self.converged = False
        self.airborne_s = 0.0
        self.samples = 0
        self._th_eff = None
        self._x = None
        self._y = None

    # ---------------------------------------------------------------- outputs
    @property
    def hover_thrust(self) -> float:
        """The normalised thrust that hovers under the current estimate."""
        return curve_inverse(self.g / self.k, self.e)

    @property
    def rel_std(self) -> float:
        return math.sqrt(self.P) / self.k

    def model(self) -> ThrustModel:
        """The current map as a ``ThrustModel`` (for u_t -> normalised thrust)."""
        if self.e == 0.0:
            return ThrustModel(self.hover_thrust, self.g, "linear")
        if self.e == 1.0:
            return ThrustModel(self.hover_thrust, self.g, "quadratic")
        return ThrustModel(self.hover_thrust, self.g, "expo", self.e)

    def normalised(self, u_t: float) -> tuple[float, bool]:
        """(thrust in [0, 1], saturated) for u_t under the current k."""
        u_t = float(u_t)
        if not math.isfinite(u_t):
            return 0.0, True
        th = curve_inverse(max(u_t, 0.0) / self.k, self.e)
        if th > 1.0:
            return 1.0, True
        if u_t < 0.0:
            return 0.0, True
        return th, False

    # ---------------------------------------------------------------- inputs
    def seed(self, k: float, rel_std: float | None = None) -> None:
        """Replace the estimate (e.g. with the lift-off measurement of ``takeoff.LiftoffRamp``)."""
        if math.isfinite(k) and k > 0.0:
            self.k = min(max(float(k), self.k_min), self.k_max)
            if rel_std is not None:
                self.P = (rel_std * self.k) ** 2

    def freeze(self) -> None:
        """Stop learning until the next airborne, unsaturated sample (filters restart then)."""
        self._th_eff = self._x = self._y = None

    def update(self, dt: float, thrust_cmd: float, specific_force_up: float, *,
               airborne: bool, saturated: bool = False) -> bool:
        """One IMU sample: ``thrust_cmd`` the normalised thrust acting over the last dt (the one
        sent at the previous sample), ``specific_force_up`` = -b2_z [m/s^2].  Returns True when
        the estimate moved."""
        c = self.cfg
        if not (dt > 0.0 and math.isfinite(dt) and math.isfinite(thrust_cmd) and math.isfinite(specific_force_up)):
            return False
        if not airborne or saturated or not (0.2 * self.g <= specific_force_up <= 3.0 * self.g):
            self.freeze()
            if not airborne:
                self.airborne_s = 0.0
            return False
        self.airborne_s += dt
        th = min(max(float(thrust_cmd), 0.0), 1.0)
        if self._th_eff is None:
            self._th_eff = th
            self._x = curve(th, self.e)
            self._y = specific_force_up
            return False
        self._th_eff += (th - self._th_eff) * (1.0 - math.exp(-dt / c.rotor_tau_s))
        a = 1.0 - math.exp(-dt / c.filter_tau_s)
        self._x += (curve(self._th_eff, self.e) - self._x) * a
        self._y += (specific_force_up - self._y) * a
        x, y = self._x, self._y
        if x < 0.02:
            return False
        k = self.k
        self.P += c.process_noise * k * k * dt
        K = self.P * x / (x * x * self.P + c.meas_noise ** 2)
        step = K * (y - k * x)
        lim = c.rate_limit * k * dt
        if -lim <= step <= lim:
            self.P = max((1.0 - K * x) * self.P, 1e-12)
        else:   # rate-limited: the innovation was not taken in, so the variance is not reduced
            step = lim if step > 0.0 else -lim
        self.k = min(max(k + step, self.k_min), self.k_max)
        self.samples += 1
        if (not self.converged and self.airborne_s >= c.min_airborne_s and self.rel_std < c.converged_rel_std
                and abs(y - self.k * x) < c.converged_rel_std * y):
            self.converged = True
        return True
