"""Vehicle inputs: what the autopilot's samples say about the vehicle, between the messages and
the law.

Owns:

- the decoding of a HIGHRES_IMU sample (``decode_imu``): which fields are fresh
  (``fields_updated`` bits 0-2 the accelerometer, 6-8 the magnetometer; no fresh accelerometer,
  no sample; a stale magnetometer is not a new b1), non-finite values, the barometer;
- the latest position and velocity the law flies on (``p``, ``v``: the velocity blended by
  ``velocity.ComplementaryVelocity``; ``v_est`` the estimate's own), their vehicle times and
  rates, the position consistency check, and the non-finite, rejected-sample and reboot flags
  the safety monitor judges (``safety_inputs``);
- what a control step's outcome means before a setpoint goes out (``on_step``): skipped,
  rebooted, a gap, rejected, lift-off seen; the counters of each;
- the largest sample ages the watchdogs saw while commanding and the first failsafe's reaction
  time (for the summary);
- the fields of one recorded control step (``step_record``).

Pure: wall times are arguments (the vehicle clock is ``vehicle_clock.VehicleClock``); the
handlers return ``effects`` for the daemon to carry out, and the daemon sends and records.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

from . import effects as fx
from .autopilot.sequence import Phase
from .gps_position import pressure_altitude, pressure_hpa
from .link import RateMeter
from .safety import PositionConsistency, Reason, SafetyInputs
from .takeoff import LiftoffState
from .vehicle_clock import VehicleClock
from .velocity import ComplementaryVelocity, VelocityBlendConfig

ACC_BITS, MAG_BITS = 0x7, 0x1C0
ABS_PRESSURE_BIT, PRESSURE_ALT_BIT = 0x200, 0x800
NONFINITE = "nonfinite"


@dataclass(frozen=True)
class ImuSample:
    time_usec: int
    acc: tuple
    mag: tuple | None       # None: the magnetometer is not fresh in this sample
    fields_updated: int


def decode_imu(msg):
    """An ``ImuSample``; None without a fresh accelerometer; ``NONFINITE`` for a non-finite one."""
    fu = msg.fields_updated
    if not fu & ACC_BITS:
        return None
    acc = (msg.xacc, msg.yacc, msg.zacc)
    mag = (msg.xmag, msg.ymag, msg.zmag)
    if not all(math.isfinite(x) for x in acc) or (fu & MAG_BITS and not all(math.isfinite(x) for x in mag)):
        return NONFINITE
    return ImuSample(int(msg.time_usec), acc, mag if fu & MAG_BITS else None, fu)


def baro_altitude(msg) -> float | None:
    """The barometer's height of a HIGHRES_IMU sample, m up, None when it has none.  The raw
    pressure, not pressure_alt: ArduPilot's pressure_alt jumps by the field elevation (488 m
    on its SITL) once its EKF sets an origin, an estimator's doing."""
    fu = msg.fields_updated
    if fu & ABS_PRESSURE_BIT and math.isfinite(msg.abs_pressure) and msg.abs_pressure > 0:
        return pressure_altitude(pressure_hpa(msg.abs_pressure))
    if fu & PRESSURE_ALT_BIT and math.isfinite(msg.pressure_alt):
        return float(msg.pressure_alt)
    return None


@dataclass
class VehicleInputs:
    """See the module docstring.  Times are vehicle-clock seconds unless named ``wall``."""

    clock: VehicleClock = field(default_factory=VehicleClock)
    vel_blend: ComplementaryVelocity = field(default_factory=lambda: ComplementaryVelocity(VelocityBlendConfig()))
    p: tuple | None = None
    v: tuple | None = None
    v_est: tuple | None = None          # the estimate's own velocity; v is what the law flies on
    last_imu_t: float | None = None
    last_pos_t: float | None = None
    last_hb_wall: float | None = None   # wall time of the autopilot's last heartbeat
    non_finite: str = ""
    bad_samples: int = 0
    rebooted: bool = False
    autopilot_yaw: float | None = None  # rad, the autopilot's ATTITUDE(_QUATERNION) heading (console)
    last_cmd: object = None
    last_thrust: float = 0.0
    failsafe_reaction: tuple | None = None   # (reason, vehicle-time delay from the last good sample)
    failsafe_t: float | None = None          # vehicle time when the first failsafe fired
    counters: collections.Counter = field(default_factory=collections.Counter)
    imu_rate: RateMeter = field(default_factory=RateMeter)
    pos_rate: RateMeter = field(default_factory=RateMeter)
    pos_check: PositionConsistency = field(default_factory=PositionConsistency)
    watchdog_max_age: dict = field(default_factory=lambda: {"imu": 0.0, "position": 0.0})   # s, while commanding

    def imu_nonfinite(self, commanding: bool) -> None:
        if commanding:
            self.non_finite = "IMU"
        self.counters["nonfinite_imu"] += 1

    def on_position(self, t_s: float, p, v, wall: float, commanding: bool) -> float | None:
        """A position sample (its own stamp ``t_s``); its vehicle time, None when not used."""
        if not all(math.isfinite(x) for x in (*p, *v)):
            if commanding:
                self.non_finite = "position"
            self.counters["nonfinite_position"] += 1
            return None
        t = self.clock.align("pos", t_s, wall)
        self.pos_rate.add(t_s)
        self.pos_check.update(t_s, p, v)
        self.v_est = v
        self.p, self.v = p, self.vel_blend.update(t_s, p, v)
        self.last_pos_t = self.clock.now(wall)
        return t

    def on_step(self, r, tus: int, prev, wall: float, seq, step, streams) -> tuple[list, bool]:
        """After ``ControlStep.sample`` gave ``r`` for the sample at ``tus`` (the one before at
        ``prev``): (effects, whether its setpoint goes out when ``r.send``)."""
        out = []
        kind = r.kind
        if kind in ("repeat", "reboot"):
            self.counters["imu_backwards"] += 1
            if self.counters["imu_backwards"] <= 5:
                out.append(fx.say(4, f"IMU time_usec went backwards or repeated ({prev} -> {tus}): sample skipped"))
            if kind == "reboot":   # the autopilot restarted: restart the vehicle clock too
                self.clock.forget("imu", "pos")
                self.pos_check.reset()
                self.vel_blend.reset()
                if seq.commanding:
                    self.rebooted = True
                    out.append(fx.CHECK_SAFETY)
            return out, False
        self.clock.align("imu", tus * 1e-6, wall)
        self.imu_rate.add(tus * 1e-6)
        now = self.clock.now(wall)
        streams.on_imu(now)
        self.last_imu_t = now
        seq.on_imu(now)
        seq.ground_contact_s = step.contact_s
        out += [fx.say(sev, text, True) for sev, text in r.notes]
        if kind == "gap":
            self.counters["imu_gaps"] += 1
            return out + [fx.say(4, f"IMU gap of {r.dt * 1e3:.0f} ms: no step over it")], False
        if kind == "rejected":
            self.bad_samples += 1
            self.counters["rejected_samples"] += 1
            if self.bad_samples <= 3:
                out.append(fx.say(4, f"sample rejected: {r.error}"))
            return out, False
        if kind == "nonfinite_command":
            self.non_finite = "command"
            return out, False
        if kind == "liftoff":
            out += self.liftoff_progress(seq, step, now)
        return out, r.send

    def liftoff_progress(self, seq, step, now: float) -> list:
        """The lift-off ramp's verdict, told to the sequencer (then it acts: ``TICK``)."""
        ramp = step.ramp
        if ramp is None or seq.phase is not Phase.LIFTOFF:
            return []
        if ramp.state is LiftoffState.LIFTED:
            est = step.estimator
            seq.on_liftoff(now, self.p, self.v)
            return [fx.say(6, f"lift-off seen at thrust {ramp.liftoff_thrust:.2f} after {ramp.t:.1f} s: "
                              f"hover about {est.hover_thrust:.2f} (prior {ramp.hover_prior:.2f})", True), fx.TICK]
        if ramp.state is LiftoffState.FAILED:
            seq.on_liftoff_failed(now, ramp.reason)
            return [fx.TICK]
        return []

    def on_sent(self, r) -> None:
        """A step's setpoint went out (or was superseded): its thrust and command are the last."""
        self.last_thrust = r.thrust
        if r.cmd is not None:
            self.bad_samples = 0
            self.last_cmd = r.cmd

    def safety_inputs(self, now: float, seq, wall: float, gps=None) -> SafetyInputs:
        """What the safety monitor judges now (``wall``: the wall clock of the heartbeat);
        while commanding, the largest sample ages are kept."""
        if seq.commanding:   # the largest ages the watchdogs saw: the thresholds' margin, in the summary
            w = self.watchdog_max_age
            if self.last_imu_t is not None:
                w["imu"] = max(w["imu"], now - self.last_imu_t)
            if self.last_pos_t is not None:
                w["position"] = max(w["position"], now - self.last_pos_t)
        return SafetyInputs(
            now=now, commanding=seq.commanding, last_imu=self.last_imu_t, last_position=self.last_pos_t,
            position=self.p, in_control_mode=seq.in_control_mode, wall_now=wall,
            last_heartbeat_wall=self.last_hb_wall if seq.phase is not Phase.LINK_LOST else None,
            non_finite=self.non_finite, bad_samples=self.bad_samples,
            position_jump=self.pos_check.value if gps is None else gps.jump, rebooted=self.rebooted,
            position_why=gps.why if gps is not None else "")

    def on_failsafe(self, d, now: float) -> None:
        """A failsafe decision ``d``: the first one's reaction time is kept."""
        last_good = {Reason.IMU_STALE: self.last_imu_t, Reason.POSITION_STALE: self.last_pos_t}.get(d.reason)
        if self.failsafe_reaction is None:
            self.failsafe_reaction = (d.reason.value, None if last_good is None else now - last_good)
            self.failsafe_t = now


def step_record(inputs: VehicleInputs, step, seq, r, acc, tus: int, latency_s: float) -> dict:
    """The controller-state fields of one control step (what /controller/state records)."""
    ref, est = r.ref, step.estimator
    return {"p": inputs.p, "v": inputs.v, "v_est": inputs.v_est, "b1": step.b1, "b2": acc,
            "p_ref": ref.p, "v_ref": ref.v, "a_ref": ref.a, "j_ref": ref.j, "target": seq.goal, "thrust": r.thrust,
            "chi_ref": ref.chi, "chi_dot_ref": ref.chi_dot, "heading_goal": seq.heading_goal,
            "sat_thrust": r.sat_thrust, "sat_rate": r.sat_rate, "imu_time_usec": tus,
            "latency": latency_s, "phase": seq.phase.value, "integrate": r.integrated,
            "hover_thrust": est.hover_thrust, "thrust_map_rel_std": est.rel_std,
            "a_delta": r.a_delta, "drag_c": step.disturbance.c, "dist_b": step.disturbance.b}
