"""Targets, waypoint missions, geofence clamping and the shaping of a slowly varying reference.

The paper's law assumes a constant (or slowly varying) p_ref; a step of 10 m would saturate the
bounded terms of (26) and tilt the vehicle hard.  ``ReferenceShaper`` moves p_ref towards the
goal with bounded speed and acceleration (a trapezoidal profile with braking), so the reference
the controller sees is C1 and slow.  ``Mission`` is the list of waypoints (with hold times) and
knows which one is active.  Everything is pure: fed with dt and the vehicle position.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


MAX_CRUISE_SPEED = 15.0   # m/s: the most any cruise may ask (reference.max_speed, --speed, a waypoint's)


@dataclass(frozen=True)
class Waypoint:
    n: float
    e: float
    d: float
    hold_s: float = 0.0
    speed: float | None = None   # m/s, cruise of the leg to this waypoint (None: the default)
    radius: float | None = None  # m, acceptance radius (a mission item's param2): the hold tolerance is
                                 # the smaller of it and the daemon's (reference.arrive_radius_m,
                                 # widened by the estimate's accuracy)
    # heading from this waypoint on (vtol_offboard/heading.py; docs/tracking.md "The heading"):
    # yaw_deg NED degrees, 0 north, 90 east, in [-360, 360] (MAV_CMD_NAV_WAYPOINT param4);
    # yaw_travel True: face the direction of travel on the leg to it (yaw_deg is then None);
    # both unset: the heading holds what it was (north at the start)
    yaw_deg: float | None = None
    yaw_travel: bool = False

    def __post_init__(self):
        if self.yaw_travel and self.yaw_deg is not None:
            raise ValueError("a waypoint's yaw is either degrees or travel, not both")
        if not isinstance(self.yaw_travel, bool):
            raise ValueError(f"waypoint yaw_travel: must be True or False, got {self.yaw_travel!r}")
        if self.yaw_deg is not None:
            y = parse_yaw(self.yaw_deg, "waypoint yaw_deg")
            if y == "travel":
                raise ValueError('waypoint yaw_deg: degrees; say "travel" with yaw_travel=True')
            object.__setattr__(self, "yaw_deg", y)

    @property
    def p(self) -> tuple:
        return (self.n, self.e, self.d)


@dataclass(frozen=True)
class Geofence:
    north: tuple = (-50.0, 50.0)
    east: tuple = (-50.0, 50.0)
    down: tuple = (-30.0, 1.0)
    margin_m: float = 2.0
    enabled: bool = True

    @classmethod
    def from_config(cls, gc) -> "Geofence":
        return cls(tuple(gc.north), tuple(gc.east), tuple(gc.down), gc.margin_m, gc.enabled)

    def clamp(self, p) -> tuple:
        """p clamped into the fence (targets never leave it)."""
        if not self.enabled:
            return tuple(float(x) for x in p)
        return tuple(min(max(float(x), lo), hi) for x, (lo, hi) in zip(p, (self.north, self.east, self.down)))

    def breached(self, p) -> bool:
        """True when p is outside the fence by more than the margin."""
        if not self.enabled:
            return False
        m = self.margin_m
        return any(not (lo - m <= x <= hi + m) for x, (lo, hi) in zip(p, (self.north, self.east, self.down)))


def parse_target(text: str) -> tuple:
    """'N,E,D' -> (n, e, d) floats; ValueError with the reason otherwise."""
    parts = [s.strip() for s in str(text).split(",")]
    if len(parts) != 3:
        raise ValueError(f"target must be N,E,D (three numbers in metres), got {text!r}")
    try:
        vals = tuple(float(x) for x in parts)
    except ValueError:
        raise ValueError(f"target must be N,E,D (three numbers in metres), got {text!r}") from None
    if not all(math.isfinite(x) for x in vals):
        raise ValueError(f"target must be finite, got {text!r}")
    return vals


MAX_YAW_DEG = 360.0


def parse_yaw(value, what: str = "--yaw"):
    """A heading in NED degrees (0 north, 90 east) in [-360, 360] -> float, or the word
    "travel" -> "travel"; ValueError naming ``what`` and the rule otherwise."""
    if isinstance(value, str):
        text = value.strip()
        if text.lower() == "travel":
            return "travel"
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{what}: must be a heading in degrees (NED: 0 north, 90 east, within "
                             f"[-360, 360]) or \"travel\", got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{what}: must be a finite heading in degrees (NED: 0 north, 90 east) or "
                         f"\"travel\", got {value!r}")
    if not -MAX_YAW_DEG <= value <= MAX_YAW_DEG:
        raise ValueError(f"{what}: must be within [-360, 360] degrees (NED: 0 north, 90 east), got {value!r}")
    return float(value)


def yaw_fields(value, what: str = "--yaw") -> dict:
    """``Waypoint`` keyword arguments (yaw_deg, yaw_travel) for a --yaw / mission ``yaw`` value
    (None: nothing, the heading holds)."""
    if value is None:
        return {}
    y = parse_yaw(value, what)
    return {"yaw_travel": True} if y == "travel" else {"yaw_deg": y}


def load_mission(path: str) -> list[Waypoint]:
    """A TOML mission: ``[[waypoint]]`` tables with ``n``, ``e``, ``d`` [m] and ``hold`` [s].

    ``d`` may be replaced by ``alt`` (metres above home, positive up); ``speed`` [m/s], the
    cruise of the leg to the waypoint, is optional.  ``yaw`` (optional): the heading from this
    waypoint's leg on, NED degrees (0 north, 90 east, within [-360, 360]), or "travel" to face
    the direction of travel on the leg (the leg starts once the nose points along it; below
    reference.yaw_travel_min_speed the heading holds); absent: the heading holds.
    """
    import tomllib

    with open(path, "rb") as f:
        data = tomllib.load(f)
    return mission_from_dict(data, source=path)


def mission_from_dict(data: dict, source: str = "mission") -> list[Waypoint]:
    wps = data.get("waypoint")
    if not isinstance(wps, list) or not wps:
        raise ValueError(f"{source}: a mission needs at least one [[waypoint]] table")
    out = []
    for i, w in enumerate(wps):
        where = f"{source}: waypoint[{i}]"
        if not isinstance(w, dict):
            raise ValueError(f"{where}: must be a table")
        unknown = set(w) - {"n", "e", "d", "alt", "hold", "speed", "yaw"}
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)} (known: n, e, d, alt, hold, speed, yaw)")
        yaw = yaw_fields(w.get("yaw"), f"{where}.yaw")
        if ("d" in w) == ("alt" in w):
            raise ValueError(f"{where}: give exactly one of d (down, m) or alt (up, m)")
        vals = {}
        for k in ("n", "e", "d", "alt", "hold", "speed"):
            if k in w:
                v = w[k]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"{where}.{k}: must be a finite number, got {v!r}")
                vals[k] = float(v)
        for k in ("n", "e"):
            if k not in vals:
                raise ValueError(f"{where}.{k}: missing")
        hold = vals.get("hold", 0.0)
        if hold < 0:
            raise ValueError(f"{where}.hold: must be >= 0 s, got {hold}")
        speed = vals.get("speed")
        if speed is not None and not 0 < speed <= MAX_CRUISE_SPEED:
            raise ValueError(f"{where}.speed: must be a finite number in (0, {MAX_CRUISE_SPEED:g}] m/s "
                             f"(reference.max_speed's bound), got {speed}")
        d = vals["d"] if "d" in vals else -vals["alt"]
        out.append(Waypoint(vals["n"], vals["e"], d, hold, speed, **yaw))
    return out


class ReferenceShaper:
    """p_ref chasing a goal with |v_ref| <= v_max (horizontal), |v_ref_z| <= vz_max and
    |a_ref| <= a_max, braking so it stops on the goal: a slowly varying reference.

    ``step(dt)`` advances and returns p_ref.  ``set_goal`` may be called at any time (a new
    waypoint, a GCS setpoint); the reference then bends smoothly towards it.
    """

    def __init__(self, p0, *, v_max=2.0, vz_max=1.0, a_max=1.0):
        self.p = [float(x) for x in p0]
        self.v = [0.0, 0.0, 0.0]
        self.goal = list(self.p)
        self.v_max, self.vz_max, self.a_max = float(v_max), float(vz_max), float(a_max)

    def set_goal(self, goal) -> None:
        self.goal = [float(x) for x in goal]

    def reset(self, p) -> None:
        self.p = [float(x) for x in p]
        self.v = [0.0, 0.0, 0.0]

    @property
    def at_goal(self) -> bool:
        return self.distance_to_goal < 1e-3 and math.sqrt(sum(x * x for x in self.v)) < 1e-3

    @property
    def distance_to_goal(self) -> float:
        return math.sqrt(sum((g - p) ** 2 for g, p in zip(self.goal, self.p)))

    def step(self, dt: float) -> tuple:
        if not (dt > 0.0 and math.isfinite(dt)):
            return tuple(self.p)
        dt = min(dt, 0.1)
        e = [g - p for g, p in zip(self.goal, self.p)]
        dist = math.sqrt(sum(x * x for x in e))
        if dist < 1e-6:
            v_des = [0.0, 0.0, 0.0]
        else:
            u = [x / dist for x in e]
            # speed limit of the direction: horizontal and vertical bounds as an ellipse
            h = math.hypot(u[0], u[1])
            lim = math.inf
            if h > 1e-9:
                lim = min(lim, self.v_max / h)
            if abs(u[2]) > 1e-9:
                lim = min(lim, self.vz_max / abs(u[2]))
            # brake so that v^2 = 2 a d (with some margin for the discrete step)
            speed = min(lim, math.sqrt(2.0 * self.a_max * 0.9 * dist), dist / dt)
            v_des = [speed * x for x in u]
        dv = [vd - v for vd, v in zip(v_des, self.v)]
        ndv = math.sqrt(sum(x * x for x in dv))
        amax_dt = self.a_max * dt
        if ndv > amax_dt:
            dv = [x * amax_dt / ndv for x in dv]
        self.v = [v + x for v, x in zip(self.v, dv)]
        self.p = [p + v * dt for p, v in zip(self.p, self.v)]
        if dist < 1e-4 and math.sqrt(sum(x * x for x in self.v)) < amax_dt:
            self.p = list(self.goal)
            self.v = [0.0, 0.0, 0.0]
        return tuple(self.p)


class MissionTracker:
    """Which waypoint is active: the next one starts once the vehicle has been within
    ``arrive_radius`` of the current one (with the reference there) for its hold time.

    ``update(t, p, planner)`` (t: vehicle time, s) returns True once the last hold is over.
    The planner is anything with ``set_goal(goal[, speed])`` and ``at_goal`` (at rest on the
    goal: ``trajectory.Planner``, ``ReferenceShaper``).  ``settle_time`` records, per waypoint, the
    time from its start until the vehicle first stayed inside the radius.

    Holds that end: ``timeout_s`` (plus the hold time) after the reference reached a waypoint, a
    hold that has not completed (the vehicle never stayed within the radius for the hold time)
    is given up: the
    next waypoint starts and ``timeouts`` gets (index, best error [m], hold done [s]) so the
    caller can warn and report it.  None: wait for ever (the old behaviour).

    A hold starts again when the error leaves ``arrive_radius + restart_margin``.  The margin is 0
    (strict: a completed hold was inside the radius throughout) unless the caller knows the
    estimate is uncertain: then it is that uncertainty, since an estimate that moves by its own
    stated accuracy with the vehicle still says nothing about the vehicle.
    """

    def __init__(self, waypoints, arrive_radius=0.2, timeout_s: float | None = None,
                 restart_margin: float = 0.0):
        self.waypoints = list(waypoints)
        self.radius = float(arrive_radius)
        self.restart_margin = float(restart_margin)
        self.timeout_s = timeout_s
        self.index = 0
        self._inside_since = None
        self._started = None
        self._reached = None
        self._best = math.inf
        self._best_hold = 0.0
        self.settle_times: list[float] = []
        self.timeouts: list[tuple] = []
        self.done = not self.waypoints

    @property
    def current(self) -> Waypoint | None:
        return self.waypoints[self.index] if self.index < len(self.waypoints) else None

    def _next(self) -> None:
        self.index += 1
        self._inside_since = None
        self._started = None
        self._reached = None
        self._best = math.inf
        self._best_hold = 0.0
        if self.index >= len(self.waypoints):
            self.done = True

    def radius_of(self, wp) -> float:
        """The hold tolerance at ``wp``: its own acceptance radius when that is tighter than the
        tracker's (a mission item's radius may only tighten it: the tracker's already allows for
        the estimate's accuracy, so "reached" stays within the item's radius on the vehicle too)."""
        r = getattr(wp, "radius", None)
        return self.radius if r is None else min(self.radius, float(r))

    def update(self, t: float, p, planner) -> bool:
        if self.done:
            return True
        wp = self.current
        radius = self.radius_of(wp)
        if self._started is None:
            self._started = t
            if getattr(wp, "speed", None) is not None:
                planner.set_goal(wp.p, speed=wp.speed)
            else:
                planner.set_goal(wp.p)
        err = math.sqrt(sum((a - b) ** 2 for a, b in zip(p, wp.p)))
        # at rest on the goal, not merely within 1 mm of it: a jerk-limited stop is still moving at
        # ~0.02 m/s with 1 mm to go, and the next leg would start from a moving reference
        at_goal = planner.at_goal
        if at_goal:
            if self._reached is None:
                self._reached = t
            self._best = min(self._best, err)
        if err <= radius and at_goal:
            if self._inside_since is None:
                self._inside_since = t
                self.settle_times.append(t - self._started)
            self._best_hold = max(self._best_hold, t - self._inside_since)
            if t - self._inside_since >= wp.hold_s:
                self._next()
                return self.done
        elif self._inside_since is not None and err > radius + self.restart_margin:
            # left the tolerance: the hold restarts, so a completed hold was within the radius
            # (plus the estimate's stated uncertainty, if any) for all of hold_s
            self._inside_since = None
            self.settle_times.pop()
        if self.timeout_s is not None and self._reached is not None and t - self._reached > self.timeout_s + wp.hold_s:
            self.timeouts.append((self.index, self._best, self._best_hold))
            if self._inside_since is not None:
                self.settle_times.pop()
            self._next()
        return self.done
