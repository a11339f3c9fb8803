"""Take-off that finds lift-off: a thrust ramp from the armed idle until the vehicle is seen to fly.

The hover throttle is not known before the first flight of a battery or a payload, so the law
cannot simply be switched on at the prior: with a prior too low (kp h(e_p) only adds ~20 % to
hover thrust from rest) the vehicle never leaves the ground; too high, it leaps.  Instead the
thrust is ramped, body rates held at zero, through the thrust map's uncertainty:

    thrust(t) = start + fast_rate t  up to ``fast_fraction`` x prior hover,  then + ``ramp_rate`` t

until lift-off is seen on two independent signals (an estimate glitch alone, or a gust on the
accelerometer alone, must not count):
- climb: the position estimate rose ``liftoff_height_m`` above where the ramp began, or climbs
  faster than ``liftoff_climb_m_s``;
- thrust: the specific force along body z, -b2_z (low-passed), exceeded g by ``liftoff_accel``
  at some time in the last second (on the ground it reads g: the ground carries the rest).
Then the law takes over, and the thrust estimator is seeded with the thrust that lifted it
(``k_seed`` = -b2_z / F_e(thrust), the lag of the rotors accounted for).

The body rates during the ramp are the law's (``ControlStep``: it steers the attitude towards
level while the vehicle gets light), and a tilt beyond ``max_tilt_deg`` (from the accelerometer:
the vehicle is not accelerating yet) ends the ramp: a weak rotor must not slide the vehicle
along the ground.  No lift-off by ``max_thrust`` (held ``max_hold_s``) or within ``timeout_s``:
``FAILED`` with a reason for the operator (the vehicle needs more than ``max_thrust`` to hover, which leaves no
control authority: too heavy, a weak rotor or battery).  Pure and clock-free: fed with dt.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from .gains import GRAVITY
from .thrust import curve


@dataclass(frozen=True)
class TakeoffConfig:
    """``[takeoff]`` of the configuration."""

    start_fraction: float = 0.5    # the ramp starts at this fraction of the prior hover thrust
    fast_fraction: float = 0.8     # ... rises to this fraction within ``fast_time_s``
    fast_time_s: float = 1.0
    ramp_rate: float = 0.08        # then climbs by this much normalised thrust per second
    max_thrust: float = 0.9        # the ramp's top: needing more to hover leaves no margin
    max_hold_s: float = 1.5        # held at the top this long before giving up
    timeout_s: float = 15.0        # and never longer than this in all
    liftoff_height_m: float = 0.25
    liftoff_climb_m_s: float = 0.25
    liftoff_accel: float = 0.15    # m/s^2 above g in the filtered -b2_z
    rotor_tau_s: float = 0.04      # command -> thrust lag, for the seed
    max_tilt_deg: float = 30.0     # tipping on the ground (a weak rotor): give up, thrust off


class LiftoffState(str, Enum):
    RAMP = "ramp"
    LIFTED = "lifted"
    FAILED = "failed"


class LiftoffRamp:
    """Feed ``step`` every IMU sample from the moment the thrust may rise; read ``state``."""

    def __init__(self, cfg: TakeoffConfig, hover_prior: float, expo: float = 0.0, g: float = GRAVITY):
        if not (0.0 < hover_prior < 1.0):
            raise ValueError(f"hover_prior must be in (0, 1), got {hover_prior!r}")
        self.cfg = cfg
        self.g = float(g)
        self.e = float(expo)
        self.hover_prior = float(hover_prior)
        self.start = min(cfg.start_fraction * hover_prior, cfg.max_thrust)
        self.fast_top = min(max(cfg.fast_fraction * hover_prior, self.start), cfg.max_thrust)
        self.t = 0.0
        self.thrust = self.start
        self.state = LiftoffState.RAMP
        self.reason = ""
        self.k_seed = math.nan
        self.liftoff_thrust = math.nan
        self._z0 = None
        self._sf = None
        self._sf_high_t = -math.inf
        self._th_eff = 0.0
        self._at_top_since = None
        self._tilt_s = 0.0

    def step(self, dt: float, p, v, specific_force_up: float, tilt_deg: float = 0.0) -> float:
        """Advance by dt (s) with the estimate p, v (NED), -b2_z (m/s^2) and the tilt the
        accelerometer shows (deg; the vehicle is not accelerating yet); returns the normalised
        thrust to command now (0 once failed)."""
        c = self.cfg
        if self.state is not LiftoffState.RAMP:
            return self.thrust if self.state is LiftoffState.LIFTED else 0.0
        if not (dt > 0.0 and math.isfinite(dt)):
            return self.thrust
        self.t += dt
        # tipping: the accelerometer's tilt (the vehicle still on the ground: not yet climbing)
        # beyond the limit for a quarter of a second, not one shaken sample
        still_down = self._z0 is None or (self._z0 - p[2]) < c.liftoff_height_m
        if math.isfinite(tilt_deg) and tilt_deg > c.max_tilt_deg and still_down:
            self._tilt_s += dt
        else:
            self._tilt_s = 0.0
        if self._tilt_s >= 0.25:
            self.state = LiftoffState.FAILED
            self.reason = (f"tipping over on the ground: {tilt_deg:.0f} deg of tilt at thrust "
                           f"{self.thrust:.2f} (limit {c.max_tilt_deg:.0f} deg); a weak rotor or an "
                           f"uneven surface")
            self.thrust = 0.0
            return 0.0
        if self._z0 is None:
            self._z0 = p[2]
        # what the rotors deliver lags the command: the seed must use the lagged thrust
        self._th_eff += (self.thrust - self._th_eff) * (1.0 - math.exp(-dt / c.rotor_tau_s))
        if math.isfinite(specific_force_up):
            a = 1.0 - math.exp(-dt / 0.05)
            self._sf = specific_force_up if self._sf is None else self._sf + (specific_force_up - self._sf) * a
            if self._sf > self.g + c.liftoff_accel:
                self._sf_high_t = self.t
        climbed = (self._z0 - p[2]) >= c.liftoff_height_m or -v[2] >= c.liftoff_climb_m_s
        if climbed and self.t - self._sf_high_t <= 1.0:
            self.state = LiftoffState.LIFTED
            self.liftoff_thrust = self._th_eff
            f = curve(self._th_eff, self.e)
            self.k_seed = (self._sf / f) if f > 0.0 and self._sf else math.nan
            return self.thrust
        # the ramp
        if self.t < c.fast_time_s:
            th = self.start + (self.fast_top - self.start) * self.t / c.fast_time_s
        else:
            th = self.fast_top + c.ramp_rate * (self.t - c.fast_time_s)
        if th >= c.max_thrust:
            th = c.max_thrust
            if self._at_top_since is None:
                self._at_top_since = self.t
        self.thrust = th
        at_top = self._at_top_since is not None and self.t - self._at_top_since >= c.max_hold_s
        if at_top or self.t >= c.timeout_s:
            self.state = LiftoffState.FAILED
            self.reason = (f"no lift-off: thrust ramped to {self.thrust:.2f} over {self.t:.1f} s "
                           f"(prior hover {self.hover_prior:.2f}); the vehicle needs more than "
                           f"{self.thrust:.2f} to fly, which leaves no control margin: too heavy, "
                           f"or a rotor or the battery is weak")
            self.thrust = 0.0
        return self.thrust
