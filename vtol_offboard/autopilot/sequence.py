"""The flight sequence as a pure state machine: messages and times in, commands and a setpoint
mode out.  No sockets, no clock: the service feeds it and applies ``Out``.

PX4:       wait estimate -> hover parameter read -> idle setpoints (>= 1 s) -> arm -> OFFBOARD
           -> lift-off ramp -> take-off -> mission -> hold -> land -> touchdown -> disarm -> done
ArduPilot: wait estimate -> GUID_OPTIONS bit 3 (read back), hover parameters read -> idle
           setpoints -> GUIDED -> arm (retried every 2.5 s) -> the same flight.
The lift-off ramp (``takeoff.LiftoffRamp``, run by the control step) raises thrust until lift-off
is seen; a vehicle that does not lift off is disarmed and the flight ends with exit code 7.
The reference is the jerk-limited ``trajectory.Planner``; a waypoint whose hold cannot be met
is given up ``reference.waypoint_timeout_s`` (plus its hold time) after the reference reached it,
with a warning, and
a flight that landed after such a timeout ends with exit code 8.
Every command is confirmed by COMMAND_ACK *and* by the heartbeat (armed flag, mode), with a
timeout and a bounded number of retries.  A failsafe (``failsafe(decision)``) is latched: the
control stops and the autopilot is asked to hold or land; a pilot takeover stops at once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum

from ..control_step import Reference
from ..heading import HeadingLimits, HeadingReference, YawLoopLag, travel_heading
from ..reference import Geofence, MissionTracker, Waypoint
from ..safety import Action, Decision, Reason
from ..trajectory import Planner, TrajectoryLimits
from .base import Command, Dialect

MAV_RESULT = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported",
              4: "failed", 5: "in progress", 6: "cancelled"}
MAV_LANDED_STATE_ON_GROUND = 1


GPS_DISARM_WAIT_S = 3.0   # position.source = "gps": zero thrust this long before the first disarm


class Phase(str, Enum):
    WAIT_HEARTBEAT = "wait_heartbeat"
    WAIT_ESTIMATE = "wait_estimate"
    CONFIGURE = "configure"
    DRY_RUN = "dry_run"
    IDLE = "idle_setpoints"
    ARMING = "arming"
    MODE = "mode"
    LIFTOFF = "liftoff"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    HOLD = "hold"
    LAND = "land"
    DISARM = "disarm"
    DONE = "done"
    FAILSAFE = "failsafe"
    STOPPING = "stopping"
    STOPPED = "stopped"
    LINK_LOST = "link_lost"
    ERROR = "error"


CONTROL_PHASES = {Phase.LIFTOFF, Phase.TAKEOFF, Phase.MISSION, Phase.HOLD, Phase.LAND}
AIRBORNE_PHASES = {Phase.TAKEOFF, Phase.MISSION, Phase.HOLD, Phase.LAND}
LAND_BELOW_M = 1.0
EXIT_TAKEOFF_FAILED = 7
EXIT_WAYPOINT_TIMEOUT = 8
IDLE_PHASES = {Phase.IDLE, Phase.ARMING, Phase.MODE, Phase.DISARM}
TERMINAL = {Phase.DONE, Phase.STOPPED, Phase.ERROR}


@dataclass
class Out:
    commands: list = field(default_factory=list)
    notes: list = field(default_factory=list)    # (severity 0..7, text)
    reset_controller: bool = False


class Sequencer:
    """Feed with ``on_*`` and call ``tick(t)``; read ``phase``, ``setpoints`` and ``exit_code``.

    ``t`` is the watchdog clock in seconds (vehicle time in lockstep).
    """

    def __init__(self, dialect: Dialect, cfg, waypoints, *, land: bool = True, dry_run: bool = False,
                 accel_budget: float | None = None):
        self.d = dialect
        self.cfg = cfg
        self.fence = Geofence.from_config(cfg.geofence)
        self.land = land
        self.dry_run = dry_run
        self._notes: list = []
        self.waypoints = []
        self.set_waypoints(waypoints)
        self.phase = Phase.WAIT_HEARTBEAT
        self.phase_since = 0.0
        self.t = 0.0
        self.exit_code: int | None = None
        self.reason = ""
        # vehicle state
        self.armed = False
        self.mode = ""
        self.in_control_mode = False
        self.p = None
        self.v = None
        self.position_since = None
        self.imu_seen = False
        self.landed_state = 0
        self.home = None
        self.params: dict = {}
        self._param_verified: set = set()
        self._param_attempts = 0
        # command bookkeeping
        self._pending: Command | None = None
        self._sent_at = -math.inf
        self._tries = 0
        self._last_result = None
        self._stream_acks: dict = {}
        self._stream_sent_at = -math.inf
        self._stream_tries = 0
        self._last_wait_note = -math.inf
        self._touch_since = None
        self._land_extensions = 0    # how often the descent went on below its goal (LAND)
        self._detector_since = None
        self._failsafe: Decision | None = None
        self._fallback_cmd: Command | None = None
        self._reset = False
        # reference
        r = cfg.reference
        self.limits = TrajectoryLimits(speed=r.max_speed, vertical_speed=r.max_vertical_speed,
                                       accel=r.max_accel, jerk=r.max_jerk)
        self.planner = Planner((0.0, 0.0, 0.0), self.limits, accel_budget=accel_budget)
        # the heading reference chi (heading.py): north at the start, a waypoint's yaw from its
        # leg on; "travel" legs wait at their start (_leg_pending) until the nose points along them
        self.heading = HeadingReference(0.0, HeadingLimits(math.radians(r.yaw_rate_max_deg_s),
                                                           math.radians(r.yaw_accel_max_deg_s2)))
        # what the law steers to: chi through the autopilot's yaw-rate loop lag
        self.heading_lag = YawLoopLag(r.yaw_lag_s)
        self.travel = False
        self._leg_pending = None     # (goal, speed) of a "travel" leg waiting for the heading
        self._legs = _HeadingGate(self)
        self.ground_contact_s = 0.0  # the control step's accelerometer ground contact (fed in)
        self.pos_accuracy = None     # m, the autopilot's own horizontal position accuracy, if it says
        self.hold_radius = cfg.reference.arrive_radius_m
        self._radius_said = None
        self.warnings: list = []    # holds given up (exit code 8): for the summary
        self.notices: list = []     # the planner slowed a leg down (said once each)
        self._abort = None          # (exit code, reason) once disarmed after a failed take-off
        self._hover_read_since = None
        self._hover_sent = -math.inf
        self.hover_prior = None       # the thrust map's prior hover throttle, once decided
        self.hover_source = ""
        self.tracker: MissionTracker | None = None   # settling / final error: settling.py, not here
        self.extra_wait = ""        # something else the service still waits for (the home for r1):
                                    # WAIT_ESTIMATE holds, so nothing is armed, until it is ""
        self.mission_wait = ""      # likewise the mission from the autopilot (--mission autopilot)

    def set_waypoints(self, waypoints, land: bool | None = None) -> None:
        """The waypoints to fly (clamped into the geofence), e.g. a mission downloaded from the
        autopilot before arming; ``land``: the flight ends on the ground (a NAV_LAND item)."""
        self.waypoints = []
        for w in waypoints:
            c = self.fence.clamp(w.p)
            if tuple(c) != tuple(w.p):
                self._note(4, f"target {w.p} outside the geofence: clamped to {c}")
            self.waypoints.append(replace(w, n=c[0], e=c[1], d=c[2]))
        if land is not None:
            self.land = self.land or bool(land)

    def refuse(self, code: int, reason: str) -> None:
        """End before anything is armed (a mission that cannot be flown): ``code`` and why."""
        if self.phase in TERMINAL:
            return
        self._finish(Phase.ERROR, code, reason)      # "phase error (reason)", to the GCS too

    # ---------------------------------------------------------------- inputs
    def on_heartbeat(self, t, base_mode, custom_mode):
        self.armed = self.d.armed(base_mode)
        self.mode = self.d.mode_name(base_mode, custom_mode)
        self.in_control_mode = self.d.in_control_mode(base_mode, custom_mode)
        if self.phase is Phase.WAIT_HEARTBEAT:
            self._enter(Phase.WAIT_ESTIMATE, t)
            self._note(6, f"autopilot {self.d.name}: mode {self.mode}, {'armed' if self.armed else 'disarmed'}")
        elif self.phase is Phase.LINK_LOST:
            self._note(4, "link back: fresh autopilot heartbeat; not resuming the flight on its own "
                          f"(mode {self.mode}, {'armed' if self.armed else 'disarmed'})")
            self._finish(Phase.ERROR, 3, "link lost")

    def on_ack(self, t, command, result):
        if command == 511:
            self._stream_acks[command] = result
        if self._pending is not None and command == self._pending.command and self._pending.kind == "command":
            self._last_result = result
            if result not in (0, 5):
                self._note(4, f"{self._pending.name} {MAV_RESULT.get(result, result)} by the autopilot")

    def on_stream_ack(self, msg_id, result):
        self._stream_acks[msg_id] = result

    def on_param(self, name, value):
        self.params[name] = value

    def on_position(self, t, p, v):
        self.p, self.v = tuple(p), tuple(v)
        if self.position_since is None:
            self.position_since = t

    def on_imu(self, t):
        self.imu_seen = True

    def on_position_accuracy(self, horizontal_m: float) -> None:
        """The autopilot's own estimate of its horizontal position accuracy (PX4
        ESTIMATOR_STATUS.pos_horiz_accuracy): a hold tolerance tighter than that cannot be met."""
        if horizontal_m is not None and math.isfinite(horizontal_m) and 0.0 < horizontal_m < 50.0:
            self.pos_accuracy = float(horizontal_m)
            r = self.cfg.reference
            self.hold_radius = max(r.arrive_radius_m, r.accuracy_factor * self.pos_accuracy)
            if self.tracker is not None and self.phase is Phase.MISSION:
                self.tracker.radius = self.hold_radius
                self.tracker.restart_margin = self.hold_margin

    @property
    def hold_margin(self) -> float:
        """How far beyond the hold tolerance the estimate may stray before a hold starts again:
        the accuracy the autopilot reports (x accuracy_factor), 0 when it reports none."""
        return self.cfg.reference.accuracy_factor * self.pos_accuracy if self.pos_accuracy else 0.0

    def on_landed_state(self, state):
        self.landed_state = int(state)

    def on_statustext(self, text):
        if self.phase in (Phase.ARMING, Phase.WAIT_ESTIMATE, Phase.MODE) and text:
            self._note(6, f"autopilot says: {text}")

    def set_goal(self, p):
        """A live target (GCS SET_POSITION_TARGET_LOCAL_NED): clamped, then held."""
        c = self.fence.clamp(p)
        if self.phase in (Phase.MISSION, Phase.HOLD):
            self._leg_pending, self.travel = None, False   # a GCS target: the heading holds
            self.planner.set_goal(c)         # re-planned from the reference's own state
            self.tracker = None
            if self.phase is not Phase.HOLD:
                self._enter(Phase.HOLD, self.t)
            self._note(6, f"new target from the GCS: N {c[0]:.1f} E {c[1]:.1f} D {c[2]:.1f}")
            return True
        return False

    def failsafe(self, t, decision: Decision):
        """Latch a failsafe: stop commanding and ask the autopilot for its own hold/land."""
        if self._failsafe is not None or self.phase in TERMINAL or self.phase is Phase.LINK_LOST:
            return
        self._failsafe = decision
        self.reason = f"{decision.reason.value}: {decision.detail}"
        self._note(2, f"FAILSAFE {decision.reason.value}: {decision.detail} -> {decision.action.value}")
        if decision.action is Action.RECONNECT:
            self._enter(Phase.LINK_LOST, t)
            self._failsafe = None  # a link can be lost once more later; no mode command here
            return
        if decision.action is Action.STOP:
            if self.cfg.failsafe.reenter_offboard and decision.reason is Reason.TAKEOVER:
                self._failsafe = None
                self._note(4, f"re-entering {self.d.control_mode} (failsafe.reenter_offboard = true)")
                self._enter(Phase.MODE, t)
                return
            self._finish(Phase.ERROR, 2, self.reason)
            return
        self._fallback_cmd = self.d.cmd_land() if decision.action is Action.LAND else self.d.cmd_hold()
        self._enter(Phase.FAILSAFE, t)

    def request_stop(self, t, why="stop requested"):
        """Ctrl-C / SIGTERM: hand the vehicle to the autopilot's hold, then stop."""
        if self.phase in TERMINAL or self.phase in (Phase.STOPPING, Phase.FAILSAFE):
            return
        self.reason = why
        if self.armed and self.phase in CONTROL_PHASES | IDLE_PHASES:
            what = "land (it may have no position to hold)" if self.d.without_position else "hold"
            self._note(5, f"{why}: handing the vehicle to the autopilot's {what}")
            self._fallback_cmd = self.d.cmd_hold()
            self._enter(Phase.STOPPING, t)
        else:
            self._note(5, f"{why}: nothing armed, stopping")
            self._finish(Phase.STOPPED, 0 if not self.land else 1, why)

    # ---------------------------------------------------------------- outputs
    @property
    def setpoints(self) -> str:
        """'control' (run the law), 'idle' (zero rates, zero thrust) or 'none' (send nothing)."""
        if self.phase is Phase.LIFTOFF:
            return "liftoff"
        if self.phase in CONTROL_PHASES:
            return "control"
        if self.phase in IDLE_PHASES:
            return "idle"
        if self.cfg.link.lockstep and self.phase in (Phase.WAIT_ESTIMATE, Phase.CONFIGURE):
            # a lockstep simulator free-runs on the wall clock until the first setpoint: answering
            # from the first samples puts the wait and the parameter reads on its clock too
            return "idle"
        return "none"

    @property
    def commanding(self) -> bool:
        return self.phase in CONTROL_PHASES

    @property
    def finished(self) -> bool:
        return self.phase in TERMINAL

    def step_reference(self, dt):
        """The reference at this IMU sample: ``control_step.Reference`` (p, v, a, j, NED; chi,
        chi_dot the heading)."""
        if self._leg_pending is not None and self.heading.at_goal:
            goal, speed = self._leg_pending      # the nose points along the leg: fly it
            self._leg_pending = None
            self.planner.set_goal(goal, speed=speed)
        ref = self.planner.step(dt)
        goal = None
        if self.travel and self._leg_pending is None:
            goal = travel_heading(ref.v, self.cfg.reference.yaw_travel_min_speed)
        chi, chi_dot = self.heading.step(dt, goal)
        # the attitude reference lags chi by the yaw loop's lag; chi_dot, fed forward, leads it
        return Reference(ref.p, ref.v, ref.a, ref.j, self.heading_lag.step(dt, chi), chi_dot)

    def _start_leg(self, goal, speed=None) -> None:
        """The mission tracker starts the leg to its current waypoint: its yaw decides the
        heading (degrees: turn to it on the way; "travel": turn to the leg's direction first,
        then fly it facing the reference's velocity; none: hold)."""
        wp = self.tracker.current if self.tracker is not None else None
        self._leg_pending = None
        if wp is not None and wp.yaw_travel:
            self.travel = True
            p = self.planner.p
            dn, de = goal[0] - p[0], goal[1] - p[1]
            if math.hypot(dn, de) > self.cfg.reference.arrive_radius_m:
                self.heading.set_goal(math.atan2(de, dn))
                if not self.heading.at_goal:
                    self._leg_pending = (tuple(goal), speed)
                    return
        elif wp is not None and wp.yaw_deg is not None:
            self.travel = False
            self.heading.set_goal(math.radians(wp.yaw_deg))
        else:
            self.travel = False
        self.planner.set_goal(goal, speed=speed)

    @property
    def heading_goal(self) -> float:
        """The heading the reference turns to [rad] (a travel leg: the latest direction)."""
        return self.heading.goal

    @property
    def goal(self) -> tuple:
        return tuple(self.planner.goal)

    @property
    def airborne(self) -> bool:
        """The vehicle flies (not on the ground, not in the lift-off ramp): the thrust map may
        learn and the integral may run.  Landing is airborne until the vehicle is near the ground."""
        if self.phase is Phase.LAND:
            return self.p is not None and self.home is not None and self.p[2] < self.home[2] - 0.5
        return self.phase in AIRBORNE_PHASES

    @property
    def integrating(self) -> bool:
        """The law's integral may advance: at a waypoint, or at the take-off point, with the
        reference at rest on it (in wind the take-off point is reached only with it).  Frozen
        for the lift-off ramp and the landing, and along a leg, where the error is the
        trajectory's tracking lag: integrating it winds up and overshoots the waypoint (0.19 m on
        ArduCopter SITL), while the value it holds from the last waypoint keeps compensating
        the steady forces (wind, a weak rotor) on the way."""
        return self.phase in (Phase.TAKEOFF, Phase.MISSION, Phase.HOLD) and self.planner.at_goal

    def on_liftoff(self, t, p, v) -> None:
        """The control step saw lift-off: the law takes over, its reference starting at the
        vehicle's own state (continuous hand-over) and heading for the take-off altitude."""
        if self.phase is not Phase.LIFTOFF:
            return
        self._note(6, f"lift-off at D {p[2]:.2f} (climbing {-v[2]:.2f} m/s)")
        # the reference starts at rest where the vehicle is: a vehicle that slid or jumped in the
        # ramp is caught by the law, not carried on by a reference started at its velocity
        self.planner.reset(tuple(p))
        self.planner.set_goal(self.tracker.current.p)
        self._enter(Phase.TAKEOFF, t)

    def on_liftoff_failed(self, t, reason) -> None:
        """The ramp gave up: disarm, then end with exit code 7 and the reason."""
        if self.phase is not Phase.LIFTOFF:
            return
        self._note(2, f"TAKE-OFF FAILED: {reason}")
        self._abort = (EXIT_TAKEOFF_FAILED, f"take-off failed: {reason}")
        self.reason = self._abort[1]
        self._enter(Phase.DISARM, t)

    # ---------------------------------------------------------------- machine
    def _note(self, sev, text):
        self._notes.append((sev, text))

    def _enter(self, phase, t):
        self.phase = phase
        self.phase_since = t
        self._pending = None
        self._tries = 0
        self._last_result = None
        self._sent_at = -math.inf
        self._note(6, f"phase {phase.value}")

    def _finish(self, phase, code, reason=""):
        self.phase = phase
        self.exit_code = code
        if reason:
            self.reason = reason
        self._note(6 if code == 0 else 3, f"phase {phase.value}" + (f" ({reason})" if reason else ""))

    def _command(self, out, cmd, t, *, timeout=None, retries=None, forever=False) -> bool:
        """(Re)send cmd when due; False once the retries are spent."""
        timeout = self.cfg.sequence.command_timeout_s if timeout is None else timeout
        retries = self.cfg.sequence.command_retries if retries is None else retries
        if self._pending is None or self._pending != cmd or t - self._sent_at >= timeout:
            if self._pending == cmd and not forever and self._tries > retries:
                return False
            if self._pending == cmd and self._tries:
                self._note(5, f"{cmd.name}: no confirmation yet, retry {self._tries}")
            self._pending = cmd
            self._sent_at = t
            self._tries += 1
            self._last_result = None
            out.commands.append(cmd)
        return True

    def tick(self, t) -> Out:
        self.t = t
        out = Out()
        ph = self.phase
        seq = self.cfg.sequence
        if ph is Phase.WAIT_ESTIMATE:
            self._streams(out, t)
            if self.p is not None and self.imu_seen and not self.extra_wait and not self.mission_wait:
                self.home = self.p
                self._note(6, f"position estimate OK at N {self.p[0]:.2f} E {self.p[1]:.2f} D {self.p[2]:.2f}")
                if self.d.params_to_set or self._hover_params():
                    self._enter(Phase.CONFIGURE, t)
                elif self.dry_run:
                    self._enter(Phase.DRY_RUN, t)
                else:
                    self._enter(Phase.IDLE, t)
            else:
                estimate = self.p is not None and self.imu_seen
                if t - self._last_wait_note >= 5.0:
                    self._last_wait_note = t
                    what = [] if estimate else [
                        "the position estimate" if self.imu_seen else "the IMU and position streams"]
                    if self.extra_wait:
                        what.append(self.extra_wait)
                    if self.mission_wait:
                        what.append(self.mission_wait)
                    self._note(5, f"waiting for {'; and for '.join(what)} ({t - self.phase_since:.0f} s"
                                  f"{'; ArduPilot needs tens of seconds' if self.d.name == 'ardupilot' else ''})")
                if t - self.phase_since > seq.estimate_timeout_s:
                    self._finish(Phase.ERROR, 4, "no position estimate" if not estimate
                                 else f"still waiting for {self.extra_wait or self.mission_wait}")
        elif ph is Phase.CONFIGURE:
            self._streams(out, t)
            todo = [(n, bits) for n, bits in self.d.params_to_set.items() if n not in self._param_verified]
            if not todo:
                if self._read_hover_params(out, t):
                    self._enter(Phase.DRY_RUN if self.dry_run else Phase.IDLE, t)
            else:
                name, bits = todo[0]
                cur = self.params.get(name)
                if cur is not None and (int(cur) & bits) == bits:
                    self._param_verified.add(name)
                    self._note(6, f"{name} = {int(cur)} (read back, bit mask {bits} set)")
                else:
                    if cur is None:
                        cmd = Command("param_read", name=name)
                    else:
                        cmd = Command("param_set", name=name, value=float(int(cur) | bits))
                        self.params.pop(name, None)  # the PARAM_VALUE answer is the read-back
                    if self._pending != cmd or t - self._sent_at >= seq.command_timeout_s:
                        self._param_attempts += 1
                        if self._param_attempts > 2 * (seq.command_retries + 1):
                            self._finish(Phase.ERROR, 4, f"could not set {name} (no read-back)")
                        else:
                            self._pending, self._sent_at = cmd, t
                            out.commands.append(cmd)
        elif ph is Phase.DRY_RUN:
            self._streams(out, t)
        elif ph is Phase.IDLE:
            if t - self.phase_since >= seq.idle_setpoints_s:
                self._enter(Phase.ARMING if self.d.arm_before_mode else Phase.MODE, t)
        elif ph is Phase.ARMING:
            if self.armed:
                self._note(6, "armed")
                if self.d.arm_before_mode and not self.in_control_mode:
                    self._enter(Phase.MODE, t)
                else:
                    self._start_flight(out, t)
            else:
                self.home = self.p or self.home
                forever = self.d.arm_retries_forever
                if not self._command(out, self.d.cmd_arm(True), t,
                                     timeout=seq.arm_retry_s if forever else None, forever=forever):
                    self._finish(Phase.ERROR, 4, "arming refused")
                if forever and t - self.phase_since > seq.estimate_timeout_s:
                    self._finish(Phase.ERROR, 4, "arming refused until the timeout")
        elif ph is Phase.MODE:
            if self.in_control_mode:
                self._note(6, f"mode {self.mode} confirmed")
                if self.armed:
                    self._start_flight(out, t)
                else:
                    self._enter(Phase.ARMING, t)
            elif self.d.arm_before_mode and not self.armed and t - self.phase_since > 0.5:
                self._note(4, "disarmed while switching mode: arming again")
                self._enter(Phase.ARMING, t)
            elif not self._command(out, self.d.cmd_control_mode(), t):
                self._finish(Phase.ERROR, 4, f"{self.d.control_mode} refused")
        elif ph in CONTROL_PHASES:
            self._fly(out, t)
        elif ph is Phase.DISARM:
            if not self.armed:
                if self._abort is not None:
                    self._finish(Phase.ERROR, *self._abort)
                elif self.warnings:
                    self._finish(Phase.DONE, EXIT_WAYPOINT_TIMEOUT,
                                 f"landed and disarmed, with {len(self.warnings)} warning(s): {self.warnings[0]}")
                else:
                    self._finish(Phase.DONE, 0, "landed and disarmed")
            elif self.landed_state not in (0, MAV_LANDED_STATE_ON_GROUND) and t - self.phase_since < 3.0:
                pass  # zero thrust now: let the autopilot's land detector agree before asking
            elif self.d.without_position and t - self.phase_since < GPS_DISARM_WAIT_S:
                pass  # not read with the raw GPS (EXTENDED_SYS_STATE is the estimator's): give
                      # its land detector the time it takes (PX4 SIH ~2 s, ArduCopter ~4 s)
            else:
                force = self._tries >= seq.command_retries
                if not self._command(out, self.d.cmd_arm(False, force=force), t,
                                     retries=seq.command_retries + 3):
                    self._finish(Phase.ERROR, 4, "disarm refused")
        elif ph in (Phase.FAILSAFE, Phase.STOPPING):
            cmd = self._fallback_cmd
            confirmed = self.mode == cmd.name or (not self.armed and ph is Phase.STOPPING)
            if confirmed or (cmd.name == "AUTO.LAND" and not self.armed):
                self._note(5, f"autopilot in {self.mode}")
                if ph is Phase.FAILSAFE:
                    self._finish(Phase.ERROR, 2, self.reason)
                else:
                    self._finish(Phase.STOPPED, 0 if not self.land else 1, self.reason)
            elif not self._command(out, cmd, t):
                self._note(2, f"the autopilot did not confirm {cmd.name}")
                self._finish(Phase.ERROR, 2, self.reason or "fallback mode refused")
        out.notes, self._notes = self._notes, []
        out.reset_controller, self._reset = self._reset, False
        return out

    def _hover_params(self) -> tuple:
        return tuple(self.d.hover_params) if self.cfg.thrust.prior == "autopilot" else ()

    def _read_hover_params(self, out, t) -> bool:
        """Ask for the autopilot's hover parameters (the thrust map's prior); True once they
        are known or ``sequence.param_timeout_s`` has passed (then the configuration's)."""
        names = self._hover_params()
        missing = [n for n in names if n not in self.params]
        if self._hover_read_since is None:
            self._hover_read_since = t
            self._hover_sent = -math.inf
        waited = t - self._hover_read_since
        if missing and waited < self.cfg.sequence.param_timeout_s:
            if t - self._hover_sent >= 1.0:
                self._hover_sent = t
                out.commands.extend(Command("param_read", name=n) for n in missing)
            return False
        self.hover_prior, self.hover_source = self.d.hover_prior(self.params)
        if self.hover_prior is None:
            self.hover_prior = self.cfg.thrust.hover_thrust
            self.hover_source = "the configuration" + (
                f" ({', '.join(missing)} not answered in {waited:.0f} s)" if names else "")
        self._note(6, f"thrust map prior: hover {self.hover_prior:.3f} from {self.hover_source}"
                      + (" (learned in flight)" if self.cfg.thrust.learn else ""))
        return True

    def _streams(self, out, t):
        pass  # stream requests are the link's (service.request_streams); kept for symmetry

    def _start_flight(self, out, t):
        self.home = self.home or self.p
        h = self.home
        goal = self.fence.clamp((h[0], h[1], h[2] - self.cfg.reference.takeoff_altitude_m))
        self.tracker = MissionTracker([Waypoint(*goal, 0.0)], arrive_radius=max(0.5, self.cfg.reference.arrive_radius_m),
                                      timeout_s=self.cfg.reference.waypoint_timeout_s)
        self.planner.reset(self.p)
        self.planner.set_goal(self.p)   # at rest where it stands until lift-off
        self._reset = True
        self._enter(Phase.LIFTOFF, t)

    def _fly(self, out, t):
        ph = self.phase
        if not self.armed:
            self._note(3, "the autopilot disarmed during the flight")
            if ph is Phase.LAND:
                self._finish(Phase.DONE, 0, "landed and disarmed (autopilot)")
            else:
                self._finish(Phase.ERROR, 2, "disarmed in flight")
            return
        if ph is Phase.LIFTOFF:
            pass    # the control step's ramp decides: on_liftoff / on_liftoff_failed
        elif ph is Phase.TAKEOFF:
            n_timeouts = len(self.tracker.timeouts)
            if self.tracker.update(t, self.p, self.planner):
                if len(self.tracker.timeouts) > n_timeouts:
                    _, best, _ = self.tracker.timeouts[-1]
                    w = (f"take-off: the take-off point was not reached within 0.5 m after "
                         f"{self.cfg.reference.waypoint_timeout_s:.0f} s (best {best:.2f} m); going on")
                    self.warnings.append(w)
                    self._note(4, w)
                self._note(6, f"take-off done at D {self.p[2]:.2f}")
                self.tracker = MissionTracker(self.waypoints, self.hold_radius,
                                              timeout_s=self.cfg.reference.waypoint_timeout_s,
                                              restart_margin=self.hold_margin)
                if self.hold_radius > self.cfg.reference.arrive_radius_m:
                    whose = ("the GPS fixes scatter by" if self.d.without_position
                             else "the autopilot reports its position accurate to")
                    self._note(5, f"hold tolerance {self.hold_radius:.2f} m: {whose} "
                                  f"{self.pos_accuracy:.2f} m (x "
                                  f"{self.cfg.reference.accuracy_factor:g}; reference.arrive_radius_m "
                                  f"{self.cfg.reference.arrive_radius_m:.2f} m)")
                self._enter(Phase.MISSION, t)
        elif ph is Phase.MISSION:
            i = self.tracker.index
            n_timeouts = len(self.tracker.timeouts)
            done = self.tracker.update(t, self.p, self._legs)
            if len(self.tracker.timeouts) > n_timeouts:
                k, best, held = self.tracker.timeouts[-1]
                w = (f"waypoint {k + 1}/{len(self.waypoints)}: hold not met within "
                     f"{self.tracker.radius_of(self.waypoints[k]):.2f} m after {self.cfg.reference.waypoint_timeout_s:.0f} s "
                     f"(best {best:.2f} m, held {held:.1f} s of {self.waypoints[k].hold_s:.1f} s); going on")
                self.warnings.append(w)
                self._note(4, w)
            self._leg_notice()
            if self.tracker.index != i or done:
                self._note(6, f"waypoint {i + 1}/{len(self.waypoints)} done")
            if done:
                if self.land:
                    self._start_land(t)
                else:
                    self._enter(Phase.HOLD, t)
        elif ph is Phase.HOLD:
            if self.land and self.tracker is None:
                pass  # a GCS target holds until the operator ends it
        elif ph is Phase.LAND:
            h = self.home
            if self.planner.at_goal:
                # the reference reached LAND_BELOW_M under home and nothing has touched down: the
                # ground is lower than the estimate says (PX4 SIH's height drifts 0.5 m down on
                # the ground, while its velocity still reads a 0.2 m/s descent the law brakes).
                # Descend on, as an autopilot's land mode does, until a witness sees the ground.
                g = self.planner.goal
                self.planner.set_goal((g[0], g[1], g[2] + LAND_BELOW_M))
                self._land_extensions += 1
                if self._land_extensions == 1:
                    self._note(5, f"landing: no touchdown at D {g[2]:.2f} ({LAND_BELOW_M:g} m under home); "
                                  f"descending on until the ground is felt")
            near_ground = self.p[2] > h[2] - 0.15
            still = self.v is not None and math.sqrt(sum(x * x for x in self.v)) < 0.15
            # Three witnesses of touchdown: the autopilot's land detector (EXTENDED_SYS_STATE; it
            # refuses to disarm before: "Disarming denied: not landed"), the accelerometer (the
            # ground carries what the thrust does not: ControlStep.contact_s, which needs neither
            # the attitude nor the estimate, whose height wanders 0.5 m on PX4 SIH), and our own
            # "near the ground and still" when neither is available.  Zero thrust follows (the
            # disarm phase), which is also what the autopilot's detector needs to agree.
            detector = self.landed_state != 0
            on_ground = self.landed_state == MAV_LANDED_STATE_ON_GROUND
            ts = self.cfg.sequence.touchdown_s
            # (the accelerometer witness counts only at the end of the descent: the reference at
            # the ground and the estimate within 1.5 m of it, so a wrong thrust map in the air
            # can never read as a touchdown)
            low = self.planner.p[2] > h[2] - 0.3 and self.p[2] > h[2] - 1.5
            if low and self.ground_contact_s >= ts:
                self._note(6, f"touchdown (the accelerometer feels the ground) at D {self.p[2]:.2f}")
                self._enter(Phase.DISARM, t)
                return
            quiet = near_ground and still
            if on_ground or quiet:
                if self._touch_since is None:
                    self._touch_since = t
                if not on_ground:
                    self._detector_since = None
                elif self._detector_since is None:
                    self._detector_since = t
                if detector:
                    ok = (self._detector_since is not None and t - self._detector_since >= ts) \
                        or t - self._touch_since >= max(5.0, 10 * ts)
                else:
                    ok = t - self._touch_since >= ts
                if ok:
                    self._note(6, f"touchdown at D {self.p[2]:.2f}")
                    self._enter(Phase.DISARM, t)
            else:
                self._touch_since = None
                self._detector_since = None

    def _leg_notice(self) -> None:
        """Say once per leg when the plan cannot give the speed asked: the planner slowed the
        cruise (its own reason), or the leg is too short for its mean speed to come near the
        cruise (a rest-to-rest jerk-limited leg of length L at cruise V, acceleration A, jerk J
        takes L/V + V/A + A/J: its mean reaches 90 % of V only from L = 9 V (V/A + A/J))."""
        k = self.tracker.index
        if k >= len(self.waypoints) or getattr(self, "_leg_noted", None) == k:
            return
        tr = self.planner.trajectory
        if self.planner.t > 0.02 or tr.duration <= 0.0:
            return                      # only a plan just made for this leg
        self._leg_noted = k
        wp = self.waypoints[k]
        asked = wp.speed if wp.speed is not None else self.limits.speed
        length = math.dist(tr.start.p, self.planner.goal)
        mean = length / tr.duration
        why = self.planner.limited
        if why:
            text = f"planner: leg {k + 1} ({length:.0f} m): {why}"
        elif mean < 0.9 * asked and length > 1.0:
            A, J = tr.accel_limit, tr.jerk_limit
            text = (f"planner: leg {k + 1} ({length:.0f} m): cruise {asked:.1f} m/s limited to {mean:.1f} m/s "
                    f"on average by the acceleration {A:.1f} m/s^2 and jerk {J:.1f} m/s^3 (its mean "
                    f"reaches 90 % of the cruise from {9 * asked * (asked / A + A / J):.0f} m)")
        else:
            return
        self.notices.append(text)
        self._note(5, text)

    def _start_land(self, t):
        self._leg_pending, self.travel = None, False     # the heading holds for the landing
        g = self.planner.goal
        lim = self.limits
        self.planner.set_limits(TrajectoryLimits(speed=lim.speed, vertical_speed=min(
            lim.vertical_speed, self.cfg.reference.land_speed), accel=lim.accel, jerk=lim.jerk))
        # the descent aims below the ground (LAND_BELOW_M under home): the estimate's height
        # wanders (0.5 m on PX4 SIH), so the reference must not stop above a ground it cannot
        # see; on contact the law's error grows, the thrust falls under the map's hover and the
        # accelerometer witness (ControlStep.contact_s) ends the descent
        self.planner.set_goal((g[0], g[1], self.home[2] + LAND_BELOW_M))
        self._land_extensions = 0
        self._touch_since = None
        self._enter(Phase.LAND, t)


class _HeadingGate:
    """The planner as the mission tracker sees it: ``set_goal`` goes through the sequencer's
    ``_start_leg`` (which holds a "travel" leg back until the heading faces it), and the
    waypoint is not reached while its leg waits."""

    __slots__ = ("seq",)

    def __init__(self, seq: Sequencer):
        self.seq = seq

    def set_goal(self, goal, speed=None) -> None:
        self.seq._start_leg(goal, speed)

    @property
    def at_goal(self) -> bool:
        return self.seq._leg_pending is None and self.seq.planner.at_goal
