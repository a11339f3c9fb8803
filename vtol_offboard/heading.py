"""The heading reference chi(t): a smooth, rate- and acceleration-limited yaw for the law.

The law turns its desired attitude by chi about the thrust axis (R_d^chi = Z(chi)^T R_d, eq. (Y2)
of docs/tracking.md) and feeds chi_dot forward into omega (34'').  A step in chi would be a step
in the attitude the law steers to, so chi is shaped here: |chi_dot| <= rate, |chi_ddot| <= accel,
braking so that it stops on the goal without overshoot, always the short way round.

Pure, deterministic, no clock, no I/O: ``HeadingReference.step(dt, goal)`` advances by the IMU
sample's dt.  Angles in radians, NED: 0 = north, pi/2 = east; chi is kept in (-pi, pi].

``YawLoopLag``: the heading the law steers to, chi_s, is chi passed through a first-order lag
of time constant tau (the autopilot's yaw-rate loop: it turns the vehicle ~tau behind the rate it
is given), while chi_dot, unlagged, is what is fed forward.  A rate loop with that lag then turns
the vehicle along chi_s and the law's heading feedback has nothing to undo; without it the
vehicle ends a turn ~chi_dot tau behind the attitude reference, the feedback adds rate, and the
lagged loop overshoots the turn (PX4 SIH: delay 0.14 s + tau 0.26 s, 15 deg past 90, then a
creep the weak feedback at hover leaves for tens of seconds; docs/tracking.md (Y5)).  tau = 0
is chi itself, to the last bit.

``travel_heading(v)``: the direction of a horizontal velocity (the heading that faces the
direction of travel), or None below a minimum speed (the heading then holds).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

TWO_PI = 2.0 * math.pi


def wrap_pi(x: float) -> float:
    """x wrapped into (-pi, pi]."""
    y = math.fmod(x + math.pi, TWO_PI)
    if y <= 0.0:
        y += TWO_PI
    return y - math.pi


@dataclass(frozen=True)
class HeadingLimits:
    """rate [rad/s] and accel [rad/s^2] bounds of the heading reference (both > 0)."""
    rate: float = math.radians(45.0)
    accel: float = math.radians(90.0)

    def __post_init__(self):
        for name in ("rate", "accel"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0.0:
                raise ValueError(f"HeadingLimits.{name}: must be a finite number > 0, got {v!r}")
            object.__setattr__(self, name, float(v))


class HeadingReference:
    """chi, chi_dot chasing a goal heading with |chi_dot| <= rate and |chi_ddot| <= accel.

    Each step picks the rate that would still stop on the goal at full deceleration,
    sign(e) min(rate, sqrt(2 accel |e|)) (e = goal - chi, wrapped: the short way), and moves
    chi_dot towards it by at most accel dt; within one step's reach of the goal, at a rate
    one step could stop, it lands exactly on the goal at rest.  ``goal`` None holds the current goal.
    """

    __slots__ = ("limits", "chi", "chi_dot", "goal")

    def __init__(self, chi0: float = 0.0, limits: HeadingLimits | None = None):
        self.limits = limits or HeadingLimits()
        self.chi = wrap_pi(float(chi0)) if chi0 else 0.0
        self.chi_dot = 0.0
        self.goal = self.chi

    @property
    def at_goal(self) -> bool:
        return self.chi == self.goal and self.chi_dot == 0.0

    def set_goal(self, goal: float | None) -> None:
        if goal is None:
            return
        goal = float(goal)
        if not math.isfinite(goal):
            raise ValueError(f"heading goal must be finite, got {goal!r}")
        self.goal = wrap_pi(goal) if goal else 0.0

    def step(self, dt: float, goal: float | None = None) -> tuple[float, float]:
        """Advance by dt [s] (ignored unless finite and > 0); returns (chi, chi_dot)."""
        self.set_goal(goal)
        if not (0.0 < dt < math.inf) or self.at_goal:
            return self.chi, self.chi_dot
        W, A = self.limits.rate, self.limits.accel
        e = wrap_pi(self.goal - self.chi)
        w = self.chi_dot
        adt = A * dt
        if abs(e) <= abs(w) * dt + 0.5 * adt * dt and abs(w) <= adt:
            self.chi, self.chi_dot = self.goal, 0.0      # one step reaches it: arrive at rest
            return self.chi, self.chi_dot
        # braking distance of the rate after this step, with the step's own travel
        w_des = math.copysign(min(W, math.sqrt(2.0 * A * max(abs(e) - abs(w) * dt, 0.0))), e)
        dw = min(max(w_des - w, -adt), adt)
        w_new = w + dw
        self.chi = wrap_pi(self.chi + 0.5 * (w + w_new) * dt)
        self.chi_dot = w_new
        return self.chi, self.chi_dot


class YawLoopLag:
    """chi_s, the reference heading lagged by the yaw-rate loop's time constant (module docstring).

    ``step(dt, chi)``: chi_s += (1 - exp(-dt / tau)) wrap(chi - chi_s), the short way round;
    tau = 0 returns chi unchanged."""

    __slots__ = ("tau", "chi_s")

    def __init__(self, tau: float = 0.0, chi0: float = 0.0):
        tau = float(tau)
        if not (0.0 <= tau < math.inf):
            raise ValueError(f"YawLoopLag.tau: must be a finite number >= 0, got {tau!r}")
        self.tau = tau
        self.chi_s = float(chi0)

    def step(self, dt: float, chi: float) -> float:
        if self.tau == 0.0:
            self.chi_s = chi
            return chi
        if 0.0 < dt < math.inf:
            e = wrap_pi(chi - self.chi_s)
            self.chi_s = wrap_pi(self.chi_s + (1.0 - math.exp(-dt / self.tau)) * e)
        return self.chi_s


def travel_heading(v, min_speed: float) -> float | None:
    """atan2(v_e, v_n) of the horizontal velocity v (NED), or None below ``min_speed`` m/s."""
    vn, ve = float(v[0]), float(v[1])
    if not (math.isfinite(vn) and math.isfinite(ve)) or math.hypot(vn, ve) < min_speed:
        return None
    return math.atan2(ve, vn)


def heading_deg(chi: float) -> float:
    """chi [rad] as a compass heading in [0, 360) degrees."""
    d = math.degrees(chi) % 360.0
    return 0.0 if d >= 360.0 else d
