"""u_t [m/s^2] <-> the normalised thrust 0..1 that SET_ATTITUDE_TARGET carries.

The law commands u_t = T/m_b (eq. (10)); a flight stack wants a normalised throttle.  The map is
a thrust curve anchored at hover, the hover throttle h (PX4's MPC_THR_HOVER, ArduPilot's
MOT_THST_HOVER) giving u_t = g:

    u_t = k F_e(thrust),   F_e(x) = (1 - e) x + e x^2,   k = g / F_e(h)

- e = 0, "linear":     force proportional to the command (thrust = h u_t / g)
- e = 1, "quadratic":  force proportional to the command squared (thrust = h sqrt(u_t / g);
                       the command is rotor speed)
- 0 < e < 1, "expo":   ArduPilot's MOT_THST_EXPO curve shape (AP_MotorsMulticopter).
The result is clipped to [0, 1] and the clip is reported as saturation.  ``ThrustModel`` is the
fixed map; ``thrust_estimator.HoverThrustEstimator`` learns k in flight and builds one of these.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .gains import GRAVITY

MODELS = ("linear", "quadratic", "expo")


def curve(x: float, e: float) -> float:
    """F_e(x) = (1 - e) x + e x^2: thrust force (per unit of its maximum) at command x."""
    return (1.0 - e) * x + e * x * x


def curve_inverse(y: float, e: float) -> float:
    """x >= 0 with F_e(x) = y (y >= 0): the command that gives the relative force y."""
    if e <= 1e-9:
        return y
    b = 1.0 - e
    return (-b + math.sqrt(b * b + 4.0 * e * y)) / (2.0 * e)


@dataclass(frozen=True)
class ThrustModel:
    hover_thrust: float = 0.5
    g: float = GRAVITY
    model: str = "linear"
    expo: float | None = None     # the curve's e for model "expo" (0..1)

    def __post_init__(self):
        if not (0.0 < self.hover_thrust < 1.0):
            raise ValueError(f"hover_thrust must be in (0, 1), got {self.hover_thrust!r}")
        if self.model not in MODELS:
            raise ValueError(f"thrust model must be one of {MODELS}, got {self.model!r}")
        if not (self.g > 0 and math.isfinite(self.g)):
            raise ValueError(f"g must be a positive finite number, got {self.g!r}")
        if self.model == "expo" and not (self.expo is not None and 0.0 <= self.expo <= 1.0):
            raise ValueError(f"thrust model 'expo' needs expo in [0, 1], got {self.expo!r}")

    @property
    def e(self) -> float:
        """The curve's exponent e of F_e."""
        return {"linear": 0.0, "quadratic": 1.0}.get(self.model, self.expo or 0.0)

    @property
    def k(self) -> float:
        """u_t per unit F_e, m/s^2: k = g / F_e(hover)."""
        return self.g / curve(self.hover_thrust, self.e)

    def normalised(self, u_t: float) -> tuple[float, bool]:
        """(thrust in [0, 1], saturated) for u_t in m/s^2; non-finite u_t gives (0, True)."""
        u_t = float(u_t)
        if not math.isfinite(u_t):
            return 0.0, True
        e = self.e
        th = curve_inverse(max(u_t, 0.0) / self.k, e)
        if th > 1.0:
            return 1.0, True
        if u_t < 0.0:
            return 0.0, True
        return th, False

    def acceleration(self, thrust: float) -> float:
        """u_t in m/s^2 produced by a normalised thrust (inverse of ``normalised`` inside 0..1)."""
        x = min(max(float(thrust), 0.0), 1.0)
        return self.k * curve(x, self.e)
