"""Watchdogs and failsafe decisions: pure functions of the state, no I/O, no clock of their own.

``SafetyMonitor.check(inputs)`` takes a ``SafetyInputs`` snapshot (times in seconds on the
watchdog clock the service chooses: the vehicle's sensor clock, advanced by the wall clock
when the link is real time) and returns a ``Decision``: ``OK`` or a failsafe with its reason.
The service applies the decision: stop commanding, ask the autopilot to hold or land, tell the
GCS (STATUSTEXT) and the console.

Failsafes (issue 4):
- IMU stale (no fresh HIGHRES_IMU for ``imu_timeout_s``, default 300 ms)
- position stale (no position for ``position_timeout_s``, default 500 ms; with the raw GPS as
  the source, no fix that passes the gate: fix type, accuracy, satellites)
  (defaults from the real stacks' streams: docs/failsafes.md; the service reads what is waiting
  on the link before it asks, so a stall of the daemon itself is not a stale stream)
- a non-finite value anywhere (measurement, reference or command)
- geofence breach
- pilot takeover: the autopilot left OFFBOARD/GUIDED while we were commanding
- link lost: no autopilot heartbeat for ``heartbeat_timeout_s`` (wall clock)
- too many consecutive rejected samples (InvalidMeasurement)
- position jump: the position stream moves unlike its own velocity (a GPS glitch let through by
  the estimator): ``PositionConsistency``, limit ``position_jump_m`` (default 1 m)
- autopilot reboot: its sensor clock went back by more than a second while we flew
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum


class Reason(str, Enum):
    OK = "ok"
    IMU_STALE = "imu_stale"
    POSITION_STALE = "position_stale"
    NON_FINITE = "non_finite"
    GEOFENCE = "geofence"
    TAKEOVER = "takeover"
    LINK_LOST = "link_lost"
    BAD_SAMPLES = "bad_samples"
    POSITION_JUMP = "position_jump"
    REBOOT = "autopilot_reboot"


class Action(str, Enum):
    NONE = "none"
    HOLD = "hold"          # stop commanding, ask the autopilot to hold (AUTO.LOITER / LOITER)
    LAND = "land"          # stop commanding, ask the autopilot to land
    STOP = "stop"          # stop commanding at once, ask nothing (the pilot has the vehicle)
    RECONNECT = "reconnect"  # stop commanding, wait for a fresh heartbeat, do not resume


@dataclass(frozen=True)
class Decision:
    reason: Reason = Reason.OK
    action: Action = Action.NONE
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.reason is Reason.OK


OK = Decision()


@dataclass(frozen=True)
class SafetyInputs:
    now: float                       # watchdog clock, s
    commanding: bool                 # we are flying the vehicle (offboard control active)
    last_imu: float | None           # watchdog-clock time of the last fresh IMU sample
    last_position: float | None
    position: tuple | None = None    # latest NED position
    in_control_mode: bool = True     # the autopilot's heartbeat says OFFBOARD / GUIDED
    wall_now: float = 0.0            # wall (monotonic) clock, s
    last_heartbeat_wall: float | None = None
    non_finite: str = ""             # name of a non-finite quantity seen, "" if none
    bad_samples: int = 0             # consecutive rejected samples
    position_jump: float = 0.0       # |innovation| of the position stream, m (PositionConsistency)
    rebooted: bool = False           # the autopilot's clock restarted while commanding
    position_why: str = ""           # what the position source says is wrong (the raw GPS's gate)


def _finite(p) -> bool:
    return p is not None and all(isinstance(x, (int, float)) and math.isfinite(x) for x in p)


class SafetyMonitor:
    """The failsafe policy.  ``check`` is pure given the configuration; the first failsafe that
    fires is latched by the caller (``latched``), never re-decided into "OK"."""

    def __init__(self, *, imu_timeout_s=0.3, position_timeout_s=0.5, heartbeat_timeout_s=3.0,
                 action="hold", geofence=None, max_bad_samples=5, position_jump_m=1.0):
        self.imu_timeout_s = float(imu_timeout_s)
        self.position_timeout_s = float(position_timeout_s)
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.action = Action.LAND if action == "land" else Action.HOLD
        self.geofence = geofence
        self.max_bad_samples = int(max_bad_samples)
        self.position_jump_m = float(position_jump_m)

    @classmethod
    def from_config(cls, cfg, geofence=None) -> "SafetyMonitor":
        f = cfg.failsafe
        # with the raw GPS the autopilot may have no position to hold: its land, whatever is set
        action = "land" if cfg.position.source == "gps" else f.action
        return cls(imu_timeout_s=f.imu_timeout_s, position_timeout_s=f.position_timeout_s,
                   heartbeat_timeout_s=cfg.link.heartbeat_timeout_s, action=action,
                   geofence=geofence, max_bad_samples=f.max_setpoint_errors,
                   position_jump_m=f.position_jump_m)

    def check(self, s: SafetyInputs) -> Decision:
        # Link first: without a link nothing else can be acted upon.
        if s.last_heartbeat_wall is not None and s.wall_now - s.last_heartbeat_wall > self.heartbeat_timeout_s:
            return Decision(Reason.LINK_LOST, Action.RECONNECT,
                            f"no autopilot heartbeat for {s.wall_now - s.last_heartbeat_wall:.1f} s")
        if not s.commanding:
            return OK
        if s.rebooted:
            return Decision(Reason.REBOOT, Action.STOP, "autopilot rebooted (its clock restarted)")
        if not s.in_control_mode:
            return Decision(Reason.TAKEOVER, Action.STOP, "autopilot left the offboard mode (pilot takeover?)")
        if s.non_finite:
            return Decision(Reason.NON_FINITE, self.action, f"non-finite {s.non_finite}")
        if s.last_imu is None or s.now - s.last_imu > self.imu_timeout_s:
            age = math.inf if s.last_imu is None else s.now - s.last_imu
            return Decision(Reason.IMU_STALE, self.action, f"no fresh IMU for {age * 1e3:.0f} ms")
        if s.last_position is None or s.now - s.last_position > self.position_timeout_s:
            age = math.inf if s.last_position is None else s.now - s.last_position
            why = f" ({s.position_why})" if s.position_why else ""
            return Decision(Reason.POSITION_STALE, self.action, f"no position for {age * 1e3:.0f} ms{why}")
        if s.position is not None:
            if not _finite(s.position):
                return Decision(Reason.NON_FINITE, self.action, "non-finite position")
            if self.geofence is not None and self.geofence.breached(s.position):
                n, e, d = s.position
                return Decision(Reason.GEOFENCE, self.action,
                                f"geofence breach at N {n:.1f} E {e:.1f} D {d:.1f} m")
        if self.position_jump_m > 0 and s.position_jump > self.position_jump_m:
            why = f" ({s.position_why})" if s.position_why else ""
            return Decision(Reason.POSITION_JUMP, self.action,
                            f"position jumped {s.position_jump:.1f} m against its velocity{why}")
        if s.bad_samples > self.max_bad_samples:
            return Decision(Reason.BAD_SAMPLES, self.action,
                            f"{s.bad_samples} consecutive samples rejected by the controller")
        return OK


def finite_command(rates, thrust) -> bool:
    """True when a SET_ATTITUDE_TARGET payload is safe to pack: finite rates, thrust in [0, 1]."""
    try:
        r = tuple(float(x) for x in rates)
        t = float(thrust)
    except (TypeError, ValueError):
        return False
    return len(r) == 3 and all(math.isfinite(x) for x in r) and math.isfinite(t) and 0.0 <= t <= 1.0


class PositionConsistency:
    """Does the position stream move the way its own velocity says?

    Per sample: innovation = p_k - (p_{k-1} + (v_k + v_{k-1}) / 2 * dt), summed with a leak of
    time constant ``tau_s``; ``update`` returns the norm of that sum (m).  An estimator output
    is self-consistent (its velocity is what moves its position), also while it dead-reckons;
    a GPS glitch passed through to the position but not the velocity, or a reset, is not.
    Pure; ``t`` in seconds of the vehicle clock.  A gap longer than ``max_dt`` restarts it.
    """

    def __init__(self, tau_s: float = 0.5, max_dt: float = 0.5):
        self.tau_s = float(tau_s)
        self.max_dt = float(max_dt)
        self.reset()

    def reset(self) -> None:
        self._prev = None
        self._sum = [0.0, 0.0, 0.0]
        self.value = 0.0

    def update(self, t: float, p, v) -> float:
        prev = self._prev
        self._prev = (t, tuple(p), tuple(v))
        if prev is None:
            return self.value
        dt = t - prev[0]
        if not (0.0 < dt <= self.max_dt):
            self._sum = [0.0, 0.0, 0.0]
            self.value = 0.0
            return self.value
        leak = math.exp(-dt / self.tau_s)
        for i in range(3):
            innov = p[i] - (prev[1][i] + 0.5 * (v[i] + prev[2][i]) * dt)
            self._sum[i] = self._sum[i] * leak + innov
        self.value = math.sqrt(sum(x * x for x in self._sum))
        return self.value
