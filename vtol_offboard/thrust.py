"""u_t [m/s^2] <-> the normalised thrust 0..1 that SET_ATTITUDE_TARGET carries.

The law commands u_t = T/m_b (eq. (10)); a flight stack wants a normalised throttle.  The map
is anchored at hover: the configured hover throttle (PX4's MPC_THR_HOVER, ArduPilot's
MOT_THST_HOVER) produces u_t = g.
- linear:    thrust = hover * u_t / g           (force proportional to the command)
- quadratic: thrust = hover * sqrt(u_t / g)     (force proportional to the command squared,
                                                 i.e. the command is rotor speed)
The result is clipped to [0, 1] and the clip is reported as saturation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .gains import GRAVITY

MODELS = ("linear", "quadratic")


@dataclass(frozen=True)
class ThrustModel:
    hover_thrust: float = 0.5
    g: float = GRAVITY
    model: str = "linear"

    def __post_init__(self):
        if not (0.0 < self.hover_thrust < 1.0):
            raise ValueError(f"hover_thrust must be in (0, 1), got {self.hover_thrust!r}")
        if self.model not in MODELS:
            raise ValueError(f"thrust model must be one of {MODELS}, got {self.model!r}")
        if not (self.g > 0 and math.isfinite(self.g)):
            raise ValueError(f"g must be a positive finite number, got {self.g!r}")

    def normalised(self, u_t: float) -> tuple[float, bool]:
        """(thrust in [0, 1], saturated) for u_t in m/s^2; non-finite u_t gives (0, True)."""
        u_t = float(u_t)
        if not math.isfinite(u_t):
            return 0.0, True
        x = max(u_t, 0.0) / self.g
        th = self.hover_thrust * (x if self.model == "linear" else math.sqrt(x))
        if th > 1.0:
            return 1.0, True
        if u_t < 0.0:
            return 0.0, True
        return th, False

    def acceleration(self, thrust: float) -> float:
        """u_t in m/s^2 produced by a normalised thrust (inverse of ``normalised`` inside 0..1)."""
        x = min(max(float(thrust), 0.0), 1.0) / self.hover_thrust
        return self.g * (x if self.model == "linear" else x * x)
