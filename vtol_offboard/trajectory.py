"""Jerk-limited reference trajectories: position, velocity, acceleration and jerk to a goal.

Pure, clock-free, deterministic, no I/O.  Frame: local NED (north, east, down), metres,
seconds; ``p`` m, ``v`` m/s, ``a`` m/s^2, ``j`` m/s^3.  ``plan`` builds a ``Trajectory`` from
the current reference state (p0, v0, a0) to rest at ``goal``; ``Planner`` is the stateful
stepper the daemon calls every IMU sample (the role of ``reference.ReferenceShaper``).

What the control law gets
-------------------------
p, v and a are continuous (C2 position) everywhere, including across a re-plan from a moving
state (the new plan starts from the old one's exact p, v, a).  The jerk j is piecewise
constant, |j| <= J: it jumps at segment boundaries, so the snap is a sum of impulses.  A law
that needs d(mu_d)/dt gets a bounded, piecewise-constant j_ref; it must not differentiate
j_ref.

1. The 1-D profile (one straight line)
--------------------------------------
Along a unit direction u the reference is p(t) = p_s + s(t) u with s(0) = 0,
(s', s'')(0) = (v0.u, a0.u), and s ends at rest at the leg length L.  s is piecewise cubic:
on a segment of duration T with jerk j in {-J, 0, +J} the state (x, v, a) advances exactly as

    a(tau) = a + j tau,   v(tau) = v + a tau + j tau^2/2,   x(tau) = x + v tau + a tau^2/2 + j tau^3/6.

The profile is VC(v0, a0 -> vp) + cruise at vp for Tc >= 0 + VC(vp, 0 -> 0): seven segments
(+J, 0, -J, 0, -J, 0, +J from rest) of which any may be empty.

VC(v, a -> vt), the jerk-limited velocity change ending at acceleration 0.  Bringing a to 0 at
once would end at v_stop = v + a|a|/(2J); the direction is d = sign(vt - v_stop).  In that
direction (a' = d a, Dv = d (vt - v)) the acceleration goes a' -> P (jerk sign(P - a') J,
t1 = |P - a'|/J), holds P for t2, then P -> 0 (jerk -J, t3 = P/J):

    Dv = (a' + P) t1 / 2 + P t2 + P^2/(2J).
    Without a plateau (t2 = 0): P = sqrt((2 J Dv + a'^2)/2).
    If that exceeds A:          P = A,  t2 = (Dv - (a' + A) t1/2 - A^2/(2J)) / A.

(a' > A, a start above the limit, gives a first ramp *down* to A.)

The peak velocity vp.  Let D(vp) be the distance covered by the two VCs.  The problem is
mirrored (s -> -s) so that the goal lies at or beyond the point where the fastest stop
VC(v0, a0 -> 0) ends: then 0 <= vp <= V.  If D(V) <= L the profile cruises at V for
Tc = (L - D(V))/V; otherwise vp solves D(vp) = L (Tc = 0) by a bracketed root search
(Illinois regula falsi, about ten evaluations of D): on [clamp(v_stop, 0, V), V] D is
increasing; below it, the largest bracketed root is taken (a re-plan while braking).  A start
moving away from the goal, or too fast to stop before it, is a mirrored problem in which
the profile stops and comes back (an overshoot).

Closed forms from rest (the tests hold the code against them), with t_j = A/J:

    L >= V (V/A + A/J) and V >= A^2/J:   T = L/V + V/A + A/J              (all seven segments)
    A reached, no cruise (2 A^3/J^2 <= L < V (V/A + A/J)):
                                         vp = (A/2)(sqrt(A^2/J^2 + 4L/A) - A/J),  T = 2 (vp/A + A/J)
    neither (L < 2 A^3/J^2):             T = 4 (L/(2J))^(1/3)              (four jerk segments)

2. Limits along a direction
---------------------------
The speed limit is a cylinder: horizontal speed <= S (``speed``, or the waypoint's), vertical
|v_d| <= Z (``vertical_speed``).  Along u it is R(u) = min(S/|u_h|, Z/|u_d|): a vertical leg
flies at Z, a horizontal one at S.  A (``accel``) and J (``jerk``) bound the Euclidean norms
of a and j.  A straight leg from a state on its line respects all of them exactly.

3. Saturation (``accel_budget``, ``drag``)
-----------------------------------------
``accel_budget`` is the largest |a_ref| the law can deliver; ``drag`` is c [1/m] of the
per-unit-mass drag c|v|v (Assumption 1), which the law must also cancel at speed, so a leg
asks for about A + c R^2.  When that exceeds the budget the planner slows down and says so in
``Trajectory.limited``: first A gives way (A = budget - c R^2, down to half of its request),
then the cruise speed (R = sqrt((budget - A)/c)).  With drag = 0 only A > budget is limited.

4. Re-planning from a moving state
----------------------------------
The leg is the straight line from the current position to the goal.  The part of (v0, a0)
along u enters the 1-D profile.  When v0 or a0 has a part off the line (a new GCS target in
another direction), the trajectory has up to four pieces, each starting from the exact end
state of the previous one:

- piece 0a, unload: the acceleration is ramped down along its own direction at jerk J, to
  |a| = A/2 (t0 = (|a0| - A/2)/J; nothing when |a0| <= A/2), or to 0 when 0b follows, so that
  every component below has acceleration room;
- piece 0b, brake (only when the start is too fast for the blend): the velocity is slowed
  along its own direction, VC(|v|, 0 -> s*), to s* = min(R, S, Z / sum_k |v^.e_k| |e_k,d|) (v^ the
  unit velocity, e_k the basis below): the speed the blend can carry inside the cylinder.
  Braking moves p, so 0a/0b are repeated (at most 4 rounds) against the new line;
- piece 1, blend: in the orthonormal basis (u, w1, w2) (w1 horizontal and perpendicular to u,
  w2 = u x w1) the along-line component runs the 1-D profile towards L while each off-line
  component runs a 1-D profile from (0, v_k, a_k) back to rest *on* the line (target 0).  Each
  component k has its own limits, with the share w_u = 1/2 and 1/2 split between the active
  off-line components:

      J_k^2 = w_k J^2,   A_k^2 = a_k^2 + w_k (A^2 - |a|^2),
      V_k^2 = c_k^2 + w_k max(min(R, S)^2 - sum c^2, 0),   c_k = max(|v_k|, |v_k + a_k|a_k|/(2 J_k)|)

  (c_k: the speed the component cannot avoid), then the V_k are drawn towards the c_k until
  sum_k V_k |e_k,d| <= max(Z, sum_k c_k |e_k,d|).  As each 1-D profile keeps |x_k'| <= V_k,
  |a| <= A (given |a| <= A at the start) and |j| <= J hold exactly, |v_h| <= |v| <= max(min(R, S), sqrt(sum c^2)) and
  |v_d| <= max(Z, sum c_k |e_k,d|).  The piece lasts until the off-line components are at rest
  on the line (the along-line component, if done earlier, waits at the goal);
- piece 2: the 1-D profile along the line from piece 1's end state with the full limits.

So from a state the planner produced itself the limits hold exactly through a re-plan (the
tests check it on random re-plans).  From an arbitrary state |a| <= max(A, |a0|) and |j| <= J
still hold, and the speed exceeds the limits only by what the start forces:
|v| <= max(limit, |v0| + 1.5 |a0|^2/J) (the unload's |a0|^2/2J, then a_k^2/2J_k with J_k >= J/2).  A 90-degree turn at full
speed brakes the old motion, comes back to the line through the re-plan point, then flies the
new leg: continuous and within the limits, not time-optimal.  An off-line part below 1e-9
(m/s, m/s^2) is dropped.

Numerics: invalid limits raise ValueError naming the limit; zero-length legs from rest give a
zero-duration trajectory; ``sample(t)`` for t >= duration is exactly (goal, 0, 0, 0) (the last
segment ends within ~1e-13 L of it: the root search's tolerance).
"""
from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

RESIDUAL = 1e-9        # off-line speed / acceleration below this is dropped (m/s, m/s^2)
UNLOAD_RATIO = 0.5     # re-plan off the line: |a| is first brought down to this share of A
ALONG_SHARE = 0.5      # the along-line component's share of the squared limits in the blend
_TINY = 1e-12


class RefState(NamedTuple):
    """Reference state, NED: p [m], v [m/s], a [m/s^2], j [m/s^3], tuples of 3 floats."""
    p: tuple
    v: tuple
    a: tuple
    j: tuple


def _positive(owner: str, name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{owner}.{name}: must be a finite number > 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class TrajectoryLimits:
    """speed: horizontal cruise speed [m/s]; vertical_speed: |v_d| bound [m/s];
    accel: |a| bound [m/s^2]; jerk: |j| bound [m/s^3]."""
    speed: float = 2.0
    vertical_speed: float = 1.0
    accel: float = 1.0
    jerk: float = 2.0

    def __post_init__(self):
        for name in ("speed", "vertical_speed", "accel", "jerk"):
            object.__setattr__(self, name, _positive("TrajectoryLimits", name, getattr(self, name)))


# ------------------------------------------------------------------ 1-D profiles
def _advance(x, v, a, j, T):
    return (x + T * (v + T * (0.5 * a + T * j / 6.0)), v + T * (a + 0.5 * j * T), a + j * T)


def _vel_change(v, a, vt, A, J) -> list:
    """Segments (duration, jerk) from (v, a) to (vt, 0) with |a| <= max(A, |a|), |j| = J."""
    dv = vt - (v + a * abs(a) / (2.0 * J))
    d = 1.0 if dv > 0.0 else -1.0
    a1, delta = d * a, d * (vt - v)
    P = math.sqrt(max(0.5 * (2.0 * J * delta + a1 * a1), 0.0))
    plateau = P > A
    if plateau:
        P = A
    t1 = abs(P - a1) / J
    t3 = P / J
    t2 = max((delta - 0.5 * (a1 + P) * t1 - 0.5 * P * t3) / P, 0.0) if plateau else 0.0
    return [(t1, d * J if P >= a1 else -d * J), (t2, 0.0), (t3, -d * J)]


def _distance(v, a, segs) -> float:
    x = 0.0
    for T, j in segs:
        x, v, a = _advance(x, v, a, j, T)
    return x


def _position_segments(L, v0, a0, V, A, J) -> list:
    """Segments taking (0, v0, a0) to (L, 0, 0): VC to vp, cruise, VC to rest (section 1)."""
    if abs(L) <= _TINY and abs(v0) <= _TINY and abs(a0) <= _TINY:
        return []
    sign = 1.0 if L >= _distance(v0, a0, _vel_change(v0, a0, 0.0, A, J)) else -1.0
    L, v0, a0 = sign * L, sign * v0, sign * a0

    def dist(vp):
        return _distance(v0, a0, _vel_change(v0, a0, vp, A, J)) + _distance(vp, 0.0, _vel_change(vp, 0.0, 0.0, A, J))

    def root(lo, hi):
        """vp in [lo, hi] with dist(vp) = L, given dist(lo) <= L < dist(hi): Illinois
        (regula falsi that halves a stale end), bisection where it stalls."""
        f_lo, f_hi, side = dist(lo) - L, dist(hi) - L, 0
        x_tol, f_tol = 1e-14 * V, 1e-13 * max(1.0, abs(L))
        for _ in range(200):
            if hi - lo <= x_tol:
                break
            x = (lo * f_hi - hi * f_lo) / (f_hi - f_lo) if f_hi > f_lo else 0.5 * (lo + hi)
            if not lo < x < hi:
                x = 0.5 * (lo + hi)
            fx = dist(x) - L
            if abs(fx) <= f_tol:
                return x
            if fx <= 0.0:
                lo, f_lo = x, fx
                if side < 0:
                    f_hi *= 0.5
                side = -1
            else:
                hi, f_hi = x, fx
                if side > 0:
                    f_lo *= 0.5
                side = 1
        return lo

    cruise = 0.0
    if dist(V) <= L:
        vp = V
        cruise = (L - dist(V)) / V
    else:
        v_lo = min(max(v0 + a0 * abs(a0) / (2.0 * J), 0.0), V)
        if dist(v_lo) <= L:
            vp = root(v_lo, V)
        else:  # braking towards a goal a little further: the largest bracketed root below v_lo
            n = 16
            k = n - 1
            while k > 0 and dist(v_lo * k / n) > L:
                k -= 1
            vp = root(v_lo * k / n, v_lo * (k + 1) / n)
    segs = _vel_change(v0, a0, vp, A, J) + [(cruise, 0.0)] + _vel_change(vp, 0.0, 0.0, A, J)
    return [(T, sign * j) for T, j in segs if T > 0.0]


class _Profile:
    """x(t) from (x0, v0, a0) through (duration, jerk) segments; after them, jerk 0."""
    __slots__ = ("starts", "states", "jerks", "duration", "end")

    def __init__(self, x0, v0, a0, segs):
        self.starts, self.states, self.jerks = [], [], []
        t, x, v, a = 0.0, x0, v0, a0
        for T, j in segs:
            if T > 0.0:
                self.starts.append(t)
                self.states.append((x, v, a))
                self.jerks.append(j)
                x, v, a = _advance(x, v, a, j, T)
                t += T
        self.duration, self.end = t, (x, v, a)

    def at(self, t) -> tuple:
        """(x, v, a, j) at t, j of the segment starting at t (right-continuous)."""
        if t >= self.duration:
            x, v, a = self.end
            tau, j = t - self.duration, 0.0
        else:
            i = bisect_right(self.starts, t) - 1
            (x, v, a), j, tau = self.states[i], self.jerks[i], t - self.starts[i]
        x, v2, a2 = _advance(x, v, a, j, tau)
        return x, v2, a2, j


# ------------------------------------------------------------------ vectors
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _norm(a):
    return math.sqrt(_dot(a, a))


def _scale(a, k):
    return (a[0] * k, a[1] * k, a[2] * k)


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _vector(name, x) -> tuple:
    try:
        out = tuple(float(c) for c in x)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be 3 finite numbers (NED), got {x!r}") from None
    if len(out) != 3 or not all(math.isfinite(c) for c in out):
        raise ValueError(f"{name}: must be 3 finite numbers (NED), got {x!r}")
    return out


def direction_speed(u, speed, vertical_speed) -> float:
    """R(u) = min(S/|u_h|, Z/|u_d|): the speed along the unit vector u inside the cylinder."""
    h, z = math.hypot(u[0], u[1]), abs(u[2])
    return min(speed / h if h > _TINY else math.inf, vertical_speed / z if z > _TINY else math.inf)


# ------------------------------------------------------------------ the limits of a leg
@dataclass(frozen=True)
class _Leg:
    R: float           # speed along the line, m/s
    A: float           # m/s^2, after the budget
    J: float           # m/s^3
    reasons: tuple     # budget limitations, human-readable


def _leg_limits(limits: TrajectoryLimits, speed, u, budget, drag) -> _Leg:
    S = limits.speed if speed is None else speed
    R = direction_speed(u, S, limits.vertical_speed)
    A, J, reasons = limits.accel, limits.jerk, []
    if budget is not None and A > budget:
        reasons.append(f"accel {A:.2f} m/s^2 limited to {budget:.2f} m/s^2 by the accel budget")
        A = budget
    if budget is not None and drag > 0.0 and A + drag * R * R > budget:
        # the law cancels drag c R^2 at the cruise too: A gives way first, to half, then R
        A2 = budget - drag * R * R
        if A2 >= 0.5 * A:
            reasons.append(f"accel {A:.2f} m/s^2 limited to {A2:.2f} m/s^2: drag at the cruise "
                           f"{R:.1f} m/s takes {drag * R * R:.2f} of the accel budget {budget:.2f} m/s^2")
            A = A2
        else:
            A = 0.5 * A
            R2 = math.sqrt((budget - A) / drag)
            reasons.append(f"cruise {R:.1f} m/s limited to {R2:.1f} m/s by the accel budget "
                           f"{budget:.2f} m/s^2 (drag {drag * R2 * R2:.2f} + accel {A:.2f} m/s^2)")
            R = R2
    return _Leg(R, A, J, tuple(reasons))


# ------------------------------------------------------------------ trajectories
def _eval(seg, tau) -> RefState:
    px, py, pz, vx, vy, vz, ax, ay, az, jx, jy, jz = seg
    h2 = 0.5 * tau * tau
    h3 = h2 * tau / 3.0
    return RefState((px + vx * tau + ax * h2 + jx * h3, py + vy * tau + ay * h2 + jy * h3,
                     pz + vz * tau + az * h2 + jz * h3),
                    (vx + ax * tau + jx * h2, vy + ay * tau + jy * h2, vz + az * tau + jz * h2),
                    (ax + jx * tau, ay + jy * tau, az + jz * tau), (jx, jy, jz))


class Trajectory:
    """A planned reference: ``sample(t)`` (t in s from the plan's start) -> RefState.

    Attributes: ``duration`` [s]; ``goal``; ``start`` (RefState at 0); ``end`` (at rest at
    the goal); ``breakpoints`` (segment start times); ``max_speed``, ``max_accel``,
    ``max_jerk`` actually reached; ``cruise_speed``, ``accel_limit``, ``jerk_limit`` (what
    the final line was planned with, after the budget); ``limited`` (None, or why the budget
    slowed the leg: for the console); ``notes`` (all remarks, including legs too short to
    reach the cruise).
    """

    def __init__(self, goal, pieces, leg: _Leg, along_peak: float):
        self.goal = goal
        self._starts, self._segs = [], []
        t0 = 0.0
        for origin, comps, T in pieces:           # comps: [(unit vector, _Profile)]
            if T <= 0.0:
                continue
            cuts = sorted({0.0, *(s for _, pr in comps for s in (*pr.starts, pr.duration) if s < T)})
            for c in cuts:
                self._starts.append(t0 + c)
                self._segs.append(tuple(x for vec in _compose(origin, comps, c) for x in vec))
            t0 += T
        self.duration = t0
        self.end = RefState(goal, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        if not self._segs:
            self._starts, self._segs = [0.0], [(*goal, *[0.0] * 9)]
        self.start = _eval(self._segs[0], 0.0)
        self.cruise_speed, self.accel_limit, self.jerk_limit = leg.R, leg.A, leg.J
        notes = list(leg.reasons)
        if self.duration > 0.0 and along_peak < leg.R * (1.0 - 1e-6):
            notes.append(f"peak {along_peak:.2f} m/s below the cruise {leg.R:.2f} m/s: the leg is too short")
        self.limited = "; ".join(leg.reasons) or None
        self.notes = tuple(notes)

    @property
    def breakpoints(self) -> tuple:
        """Start times of the constant-jerk segments, s (j jumps there; p, v, a do not)."""
        return tuple(self._starts)

    @property
    def max_speed(self) -> float:
        """Largest |v| reached, m/s (segments sampled at 9 points and where |a| is smallest:
        exact on a straight line, within ~1e-3 relative on a blend)."""
        return self._extrema[0]

    @property
    def max_accel(self) -> float:
        """Largest |a| reached, m/s^2 (exact: |a| is convex on a segment)."""
        return self._extrema[1]

    @property
    def max_jerk(self) -> float:
        return self._extrema[2]

    @cached_property
    def _extrema(self):
        vmax = amax = jmax = 0.0
        ends = self._starts[1:] + [self.duration]
        for seg, t0, t1 in zip(self._segs, self._starts, ends):
            T = t1 - t0
            a, j = seg[6:9], seg[9:12]
            taus = [T * k / 8.0 for k in range(9)]
            jj = _dot(j, j)
            if jj > 0.0 and 0.0 < -_dot(a, j) / jj < T:   # |a| smallest: |v| extreme on a line
                taus.append(-_dot(a, j) / jj)
            for tau in taus:
                s = _eval(seg, tau)
                vmax = max(vmax, _norm(s.v))
                amax = max(amax, _norm(s.a))
            jmax = max(jmax, math.sqrt(jj)) if T > 0.0 else jmax
        return vmax, amax, jmax

    def sample(self, t: float) -> RefState:
        if t != t:
            raise ValueError("Trajectory.sample: t is NaN")
        if t >= self.duration:
            return self.end
        i = bisect_right(self._starts, t) - 1
        if i < 0:
            return self.start
        return _eval(self._segs[i], t - self._starts[i])


def _basis(u) -> tuple:
    """(w1, w2): w1 horizontal and perpendicular to u (north-ish for a vertical u), w2 = u x w1."""
    w = _cross(u, (0.0, 0.0, 1.0))
    if _norm(w) < 1e-6:
        w = _sub((1.0, 0.0, 0.0), _scale(u, u[0]))
    w1 = _scale(w, 1.0 / _norm(w))
    return w1, _cross(u, w1)


def plan(p0, v0, a0, goal, limits: TrajectoryLimits, *, speed: float | None = None,
         accel_budget: float | None = None, drag: float = 0.0) -> Trajectory:
    """A jerk-limited trajectory from (p0, v0, a0) to rest at ``goal`` (NED, see the module
    docstring).  ``speed`` replaces ``limits.speed`` (horizontal cruise) for this leg;
    ``accel_budget`` [m/s^2] and ``drag`` [1/m] make the planner slow down when the law could
    not follow (``Trajectory.limited`` says why)."""
    if not isinstance(limits, TrajectoryLimits):
        raise ValueError(f"limits: must be a TrajectoryLimits, got {limits!r}")
    p, v, a, goal = (_vector(n, x) for n, x in (("p0", p0), ("v0", v0), ("a0", a0), ("goal", goal)))
    if speed is not None:
        speed = _positive("plan", "speed", speed)
    if accel_budget is not None and accel_budget != math.inf:
        accel_budget = _positive("plan", "accel_budget", accel_budget)
    else:
        accel_budget = None
    if isinstance(drag, bool) or not isinstance(drag, (int, float)) or not math.isfinite(drag) or drag < 0:
        raise ValueError(f"plan.drag: must be a finite number >= 0, got {drag!r}")

    def direction():
        d = _sub(goal, p)
        for x in (d, v, a):
            n = _norm(x)
            if n > _TINY:
                return _scale(x, 1.0 / n), _dot(d, x) / n
        return None, 0.0

    def off_line(u):
        return max(_norm(_sub(v, _scale(u, _dot(v, u)))), _norm(_sub(a, _scale(u, _dot(a, u))))) > RESIDUAL

    pieces = []
    u, L = direction()
    if u is None:
        leg = _leg_limits(limits, speed, (1.0, 0.0, 0.0), accel_budget, drag)
        return Trajectory(goal, [], leg, 0.0)
    leg = _leg_limits(limits, speed, u, accel_budget, drag)

    S, Z = (limits.speed if speed is None else speed), limits.vertical_speed
    for _ in range(4):                                        # piece 0: unload, brake
        if u is None or not off_line(u):
            break
        # braking moves p, hence u: a few rounds until the blend has room
        leg = _leg_limits(limits, speed, u, accel_budget, drag)
        brake = _blend_parts(v, a, u, L, leg, S, Z).too_fast
        na, a_to = _norm(a), (0.0 if brake else UNLOAD_RATIO * leg.A)
        if na > a_to:
            ua = _scale(a, 1.0 / na)
            T = (na - a_to) / leg.J
            comps = [(ua, _Profile(0.0, _dot(v, ua), na, [(T, -leg.J)]))]
            rest = _sub(v, _scale(ua, _dot(v, ua)))
            if _norm(rest) > 0.0:
                comps.append((_scale(rest, 1.0 / _norm(rest)), _Profile(0.0, _norm(rest), 0.0, [(T, 0.0)])))
            pieces.append((p, comps, T))
            p, v, a = _piece_end(p, comps, T)
        room = _blend_room(v, u, leg, S, Z)
        if brake and room < _norm(v):
            nv = _norm(v)
            pr = _Profile(0.0, nv, 0.0, _vel_change(nv, 0.0, room, leg.A, leg.J))
            comps = [(_scale(v, 1.0 / nv), pr)]
            pieces.append((p, comps, pr.duration))
            p, v, a = _piece_end(p, comps, pr.duration)
        u, L = direction()
        if not brake:
            break

    if u is not None and off_line(u):                         # piece 1: blend back onto the line
        leg = _leg_limits(limits, speed, u, accel_budget, drag)
        comps, T = _blend(v, a, u, L, leg, S, Z)
        pieces.append((p, comps, T))
        p = _piece_end(p, comps, T)[0]
        # the blend ends on the same line: go on along u from the line component's own state
        # (re-projecting onto a direction computed from p near the goal would be rounding noise)
        x, vu, au, _ = comps[0][1].at(T)
        L, v, a = L - x, _scale(u, vu), _scale(u, au)

    if u is None:
        return Trajectory(goal, pieces, leg, 0.0)
    leg = _leg_limits(limits, speed, u, accel_budget, drag)   # piece 2: the line, full limits
    pr = _Profile(0.0, _dot(v, u), _dot(a, u), _position_segments(L, _dot(v, u), _dot(a, u), leg.R, leg.A, leg.J))
    pieces.append((p, [(u, pr)], pr.duration))
    peak = max([abs(st[1]) for st in pr.states] + [0.0])   # |s'| peaks where a = 0: a segment start
    return Trajectory(goal, pieces, leg, peak)


def _blend_room(v, u, leg: _Leg, S, Z) -> float:
    """The largest speed along v at which a blend towards u (a = 0) keeps |v| <= min(R, S)
    and sum_k |v_k| |e_k,d| <= Z (section 4)."""
    nv = _norm(v)
    if nv <= RESIDUAL:
        return math.inf
    vert = sum(abs(_dot(v, e)) * abs(e[2]) for e in (u, *_basis(u))) / nv
    return min(leg.R, S, Z / vert if vert > _TINY else math.inf)


class _BlendParts(NamedTuple):
    comps: list      # (unit vector, target, v_k, a_k): the line first, then active off-line ones
    shares: list     # w_k
    jerks: list      # J_k
    forced: list     # c_k, m/s
    r_ball: float    # min(R, S), m/s
    z: float         # Z, m/s

    @property
    def too_fast(self) -> bool:
        """The start forces more speed than the blend may carry: brake first (piece 0b)."""
        return (math.sqrt(sum(c * c for c in self.forced)) > self.r_ball * (1 + 1e-12)
                or sum(c * abs(e[2]) for c, (e, *_) in zip(self.forced, self.comps)) > self.z * (1 + 1e-12))


def _blend_parts(v, a, u, L, leg: _Leg, S, Z) -> _BlendParts:
    w1, w2 = _basis(u)
    comps = [(u, L, _dot(v, u), _dot(a, u))]
    comps += [(e, 0.0, _dot(v, e), _dot(a, e)) for e in (w1, w2)
              if abs(_dot(v, e)) > 0.5 * RESIDUAL or abs(_dot(a, e)) > 0.5 * RESIDUAL]
    n_off = max(len(comps) - 1, 1)
    shares = [ALONG_SHARE] + [(1.0 - ALONG_SHARE) / n_off] * (len(comps) - 1)
    jerks = [leg.J * math.sqrt(w) for w in shares]
    # the speed a component cannot avoid: its start, or where its acceleration runs out
    c = [max(abs(ve), abs(ve + ae * abs(ae) / (2.0 * jk))) for (_, _, ve, ae), jk in zip(comps, jerks)]
    return _BlendParts(comps, shares, jerks, c, min(leg.R, S), Z)


def _blend(v, a, u, L, leg: _Leg, S, Z) -> tuple:
    """Piece 1 (module docstring, section 4): components along (u, w1, w2), each a 1-D
    profile with its share of the limits; returns ([(unit vector, _Profile)], duration)."""
    comps, shares, jerks, c, r_ball, _ = _blend_parts(v, a, u, L, leg, S, Z)
    v_slack = max(r_ball * r_ball - sum(x * x for x in c), 0.0)
    a_slack = max(leg.A * leg.A - _dot(a, a), 0.0)
    speeds = [math.sqrt(ck * ck + w * v_slack) for ck, w in zip(c, shares)]
    # vertical: sum V_k |e_k,d| <= max(Z, what the start forces), shrinking the margins above c_k
    ez = [abs(e[2]) for e, *_ in comps]
    forced = sum(ck * z for ck, z in zip(c, ez))
    extra = sum((vk - ck) * z for vk, ck, z in zip(speeds, c, ez))
    if forced + extra > max(Z, forced) and extra > 0.0:
        lam = max(Z - forced, 0.0) / extra
        speeds = [ck + lam * (vk - ck) for vk, ck in zip(speeds, c)]
    out, t_blend = [], 0.0
    for k, ((e, target, ve, ae), w, jk, vk) in enumerate(zip(comps, shares, jerks, speeds)):
        ak = math.sqrt(ae * ae + w * a_slack)
        if vk > _TINY and ak > _TINY:
            segs = _position_segments(target, ve, ae, vk, ak, jk)
        elif ak > _TINY:
            segs = _vel_change(ve, ae, 0.0, ak, jk)       # no speed room: stop, piece 2 goes on
        else:
            segs = []                                     # no acceleration room (ae = 0): coast
        pr = _Profile(0.0, ve, ae, segs)
        out.append((e, pr))
        if k > 0:
            t_blend = max(t_blend, pr.duration)
    return out, t_blend


def _compose(origin, comps, t) -> tuple:
    """(p, v, a, j) of a piece at t: origin + sum_k x_k(t) e_k (and the derivatives)."""
    p, v, a, j = list(origin), [0.0] * 3, [0.0] * 3, [0.0] * 3
    for e, pr in comps:
        x, xv, xa, xj = pr.at(t)
        for k in range(3):
            p[k] += x * e[k]
            v[k] += xv * e[k]
            a[k] += xa * e[k]
            j[k] += xj * e[k]
    return tuple(p), tuple(v), tuple(a), tuple(j)


def _piece_end(origin, comps, T) -> tuple:
    return _compose(origin, comps, T)[:3]


# ------------------------------------------------------------------ the stepper
class Planner:
    """The reference the daemon steps every IMU sample (in the role of ReferenceShaper).

    ``set_goal(goal, state=None, speed=None)`` re-plans from the reference's own current
    state (continuous p, v, a) or from ``state`` = (p, v, a); an unchanged goal and speed is a
    no-op (GCS targets repeat).  ``step(dt)`` advances by dt (s; ignored unless finite and
    > 0, capped at ``max_dt`` like ReferenceShaper) and returns the RefState.  ``reset(p)``:
    at rest at p, heading for the current goal.  ``set_limits`` re-plans with new limits
    (e.g. the landing's vertical speed).  ``limited`` / ``notes`` of the current plan.
    """

    def __init__(self, p0, limits: TrajectoryLimits | None = None, *, accel_budget: float | None = None,
                 drag: float = 0.0, max_dt: float = 0.1):
        self.limits = limits if limits is not None else TrajectoryLimits()
        self.accel_budget, self.drag = accel_budget, drag
        self.max_dt = _positive("Planner", "max_dt", max_dt)
        p0 = _vector("p0", p0)
        self.goal = p0
        self.speed = None
        self._replan(RefState(p0, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3))

    # the current reference (RefState fields), the plan's clock and its remarks
    p = property(lambda self: self._state.p, doc="reference position, NED m")
    v = property(lambda self: self._state.v, doc="reference velocity, NED m/s")
    a = property(lambda self: self._state.a, doc="reference acceleration, NED m/s^2")
    j = property(lambda self: self._state.j, doc="reference jerk, NED m/s^3")
    state = property(lambda self: self._state, doc="RefState(p, v, a, j)")
    t = property(lambda self: self._t, doc="time since the current plan started, s")
    limited = property(lambda self: self.trajectory.limited, doc="why the budget slowed the leg, or None")
    notes = property(lambda self: self.trajectory.notes, doc="all remarks on the current plan")

    @property
    def at_goal(self) -> bool:
        return self._t >= self.trajectory.duration

    @property
    def distance_to_goal(self) -> float:
        return math.dist(self.goal, self._state.p)

    # commands
    def set_goal(self, goal, state=None, speed: float | None = None) -> bool:
        """Plan to ``goal``; returns False (nothing done) for the same goal and speed."""
        goal = _vector("goal", goal)
        if state is None and goal == self.goal and speed == self.speed:
            return False
        prev = (self.goal, self.speed)
        self.goal, self.speed = goal, speed
        try:
            self._replan(self._state if state is None else state)
        except ValueError:
            self.goal, self.speed = prev
            raise
        return True

    def reset(self, p) -> None:
        self._replan(RefState(_vector("p", p), (0.0,) * 3, (0.0,) * 3, (0.0,) * 3))

    def set_limits(self, limits: TrajectoryLimits | None = None, *, accel_budget=..., drag=...) -> None:
        old = (self.limits, self.accel_budget, self.drag)
        if limits is not None:
            self.limits = limits
        if accel_budget is not ...:
            self.accel_budget = accel_budget
        if drag is not ...:
            self.drag = drag
        try:
            self._replan(self._state)
        except ValueError:
            self.limits, self.accel_budget, self.drag = old
            raise

    def _replan(self, state) -> None:
        p, v, a = state[0], state[1], state[2]
        self.trajectory = plan(p, v, a, self.goal, self.limits, speed=self.speed,
                               accel_budget=self.accel_budget, drag=self.drag)
        tr = self.trajectory
        self._t, self._i = 0.0, 0
        self._next = tr._starts[1] if len(tr._starts) > 1 else tr.duration
        self._state = tr.end if tr.duration <= 0.0 else tr.start

    def step(self, dt: float) -> RefState:
        if not 0.0 < dt < math.inf:
            return self._state
        tr = self.trajectory
        t = self._t + (dt if dt < self.max_dt else self.max_dt)
        self._t = t
        if t >= tr.duration:
            self._state = tr.end
            return self._state
        if t >= self._next:
            starts, i, n = tr._starts, self._i, len(tr._starts)
            while t >= self._next:
                i += 1
                self._next = starts[i + 1] if i + 1 < n else tr.duration
            self._i = i
        self._state = _eval(tr._segs[self._i], t - tr._starts[self._i])
        return self._state
