"""The ArduCopter personality: the same vehicle as ArduCopter SITL shows it to a companion.

Facts from docs/ardupilot.md (ArduCopter master of 2025-07-21 over pymavlink):
  * HEARTBEAT autopilot 3 (MAV_AUTOPILOT_ARDUPILOTMEGA), type 2; custom_mode is the
    ArduCopter mode number (STABILIZE 0, ALT_HOLD 2, GUIDED 4, LOITER 5, RTL 6, LAND 9,
    GUIDED_NOGPS 20); starts in STABILIZE.
  * No streams until asked (the link layer knows; see `default_streams`).
  * The GPS gets its fix after SIM_GPS_FIX s: before it GPS_RAW_INT says fix_type 0 (no GPS) at
    0, 0 and GLOBAL_POSITION_INT arrives with lat = lon = 0 (valid from the fix on).
  * The estimator gets an origin after SIM_EKF_ORIGIN s, never before the GPS fix; the home is
    set then, and HOME_POSITION sent once on every link (LOCAL_POSITION_NED starts then too);
    MAV_CMD_REQUEST_MESSAGE(HOME_POSITION) is accepted but answered only once the home is set,
    MAV_CMD_GET_HOME_POSITION fails until then (measured on the real SITL: docs/ardupilot.md);
    arming is refused with STATUSTEXT "Arm: Need Position Estimate" until SIM_ARM_READY s.
    (Real SITL: about 20 s and 41 s; the defaults here are short so tests stay quick.)
  * SET_ATTITUDE_TARGET is used only in GUIDED / GUIDED_NOGPS and silently ignored (never
    acknowledged) elsewhere. `thrust` is a climb rate (0.5 = hold, 0 = full descent rate,
    1 = full climb rate) unless GUID_OPTIONS bit 3 (8) is set, then it is thrust 0..1.
  * GUID_TIMEOUT (3 s) after the last attitude/rate command: level and hold altitude.
  * LAND disarms by itself on touchdown. MAV_CMD_NAV_TAKEOFF(param7 = altitude above home)
    in GUIDED climbs there.
  * No position source (EK3_SRC1_POSXY = EK3_SRC1_VELXY = 0, `--no-position-estimate`;
    measured, docs/gps.md): LOCAL_POSITION_NED dead-reckons for 15 s after the last fused fix,
    then stops; GLOBAL_POSITION_INT goes on with the GPS's lat/lon; arming in GUIDED, LOITER,
    RTL is refused ("Arm: Need Position Estimate", MAV_RESULT_FAILED); those modes are accepted
    on the ground but refused in the air ("Mode change to LOITER failed: requires position");
    GUIDED_NOGPS arms and takes SET_ATTITUDE_TARGET as GUIDED does (GUID_OPTIONS included);
    LAND and ALT_HOLD work without a position; "EKF variance" 8 s after the loss and, armed in a
    mode that needs a position, the EKF failsafe to LAND (ekf_check.cpp, FS_EKF_ACTION 1).
Pure like vehicle.py: steps on simulation time only.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

from .params import ParamStore, ardupilot_params
from .vehicle import (
    ATT_ATTITUDE_IGNORE, ATT_BODY_PITCH_RATE_IGNORE, ATT_BODY_ROLL_RATE_IGNORE,
    ATT_BODY_YAW_RATE_IGNORE, ATT_THRUST_IGNORE, FORCE_MAGIC, GRAVITY,
    MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_NAV_TAKEOFF, MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_LANDING, MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_TAKEOFF,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_GUIDED_ENABLED,
    MAV_MODE_FLAG_MANUAL_INPUT_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_MODE_FLAG_STABILIZE_ENABLED, MAV_RESULT_ACCEPTED, MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED, MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO, MAV_STATE_ACTIVE,
    MAV_STATE_STANDBY, Actuation, Px4Vehicle, Quat, Vec3, VehicleInputs, _clamp, as_int, yaw_of,
)

# ArduCopter flight modes (ArduCopter/mode.h, enum class Number)
STABILIZE = 0
ACRO = 1
ALT_HOLD = 2
AUTO = 3
GUIDED = 4
LOITER = 5
RTL = 6
CIRCLE = 7
LAND = 9
BRAKE = 17
GUIDED_NOGPS = 20

MODE_NAMES = {STABILIZE: "STABILIZE", ALT_HOLD: "ALT_HOLD", GUIDED: "GUIDED", LOITER: "LOITER",
              RTL: "RTL", LAND: "LAND", BRAKE: "BRAKE", GUIDED_NOGPS: "GUIDED_NOGPS"}
NEEDS_POSITION = (GUIDED, LOITER, RTL, BRAKE)

GUID_OPTION_THRUST_AS_THRUST = 8  # GUID_OPTIONS bit 3: "SetAttitudeTarget interprets Thrust As Thrust"


class ArduCopterVehicle(Px4Vehicle):
    """ArduCopter behaviour over MAVLink, on the same plant and internal controller."""

    autopilot = 3  # MAV_AUTOPILOT_ARDUPILOTMEGA

    def __init__(self, params: Optional[ParamStore] = None, hover_thrust: float = 0.5, gains=None,
                 reported_hover: Optional[float] = None):
        params = params if params is not None else ardupilot_params()
        params.set("MOT_THST_HOVER", hover_thrust if reported_hover is None else reported_hover)
        super().__init__(params=params, hover_thrust=hover_thrust, gains=gains, reported_hover=reported_hover)
        self.mode = STABILIZE
        self.guided_sub = "position"  # "position" | "attitude" | "velocity" | "takeoff"
        self.last_att_cmd_t = -1e9
        self.climb_hold_z: Optional[float] = None
        self.unaided_since: Optional[float] = None   # when the EKF lost its horizontal sources
        self.ekf_variance_sent = False

    # ----- identity ------------------------------------------------------------------------
    def initial_nav_state(self) -> str:
        return "STABILIZE"

    @property
    def hover_thrust(self) -> float:
        if self._true_hover is not None:
            return self._true_hover
        return self.params.get("MOT_THST_HOVER", 0.5)

    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, str(self.mode))

    def heartbeat(self) -> Tuple[int, int, int]:
        # GCS_MAVLINK_Copter::base_mode(): stabilize always (copter), guided in the
        # position-controlled modes, manual input always, custom mode enabled.
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED | MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.mode in (GUIDED, GUIDED_NOGPS, AUTO, RTL, LOITER):
            base |= MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED
        return base, self.mode, MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    # ----- estimator readiness -----------------------------------------------------------
    def gps_fix(self, t: float) -> bool:
        return t >= self.params.get("SIM_GPS_FIX", 0.0)

    def ekf_origin(self, t: float) -> bool:
        return self.gps_fix(t) and t >= self.params.get("SIM_EKF_ORIGIN", 2.0)

    def home_ready(self, inp: VehicleInputs) -> bool:
        return self.position_ok(inp)    # ArduCopter sets home once the EKF has its origin

    def position_ok(self, inp: VehicleInputs) -> bool:
        return inp.position_valid and self.ekf_origin(inp.t)

    def prearm_failure(self, inp: Optional[VehicleInputs] = None) -> Optional[str]:
        inp = inp or self.last_inputs
        if inp.t < self.params.get("SIM_ARM_READY", 3.0) or not self.position_ok(inp):
            if self.mode in NEEDS_POSITION or inp.t < self.params.get("SIM_ARM_READY", 3.0):
                return "Arm: Need Position Estimate"
        if not inp.imu_ok:
            return "PreArm: Gyros inconsistent"
        return None

    # ----- setpoints -----------------------------------------------------------------------
    def on_attitude_target(self, t: float, type_mask: int, q: Quat, rates: Vec3, thrust: float) -> bool:
        if self.mode not in (GUIDED, GUIDED_NOGPS):
            return False  # ignored silently, never acknowledged
        if type_mask & ATT_THRUST_IGNORE or math.isnan(thrust):
            return False
        sp = self.sp
        if type_mask & ATT_ATTITUDE_IGNORE:
            if type_mask & (ATT_BODY_ROLL_RATE_IGNORE | ATT_BODY_PITCH_RATE_IGNORE):
                return False
            sp.kind = "rates"
            sp.body_rate = (rates[0], rates[1], 0.0 if type_mask & ATT_BODY_YAW_RATE_IGNORE else rates[2])
        else:
            n = math.sqrt(sum(c * c for c in q))
            if not n > 0.5:
                return False
            sp.kind = "attitude"
            sp.q = tuple(c / n for c in q)
            sp.yaw_rate = None if type_mask & ATT_BODY_YAW_RATE_IGNORE else rates[2]
        sp.thrust = _clamp(thrust, 0.0, 1.0)
        self.guided_sub = "attitude"
        self.last_att_cmd_t = t
        self.sp_last_t = t
        return True

    def on_position_target_local(self, t, type_mask, pos, vel, yaw, yaw_rate, frame=1) -> bool:
        if self.mode != GUIDED:
            return False
        ok = super().on_position_target_local(t, type_mask, pos, vel, yaw, yaw_rate, frame)
        if ok:
            self.guided_sub = self.sp.kind
        return ok

    def thrust_as_thrust(self) -> bool:
        return bool(int(self.params.get("GUID_OPTIONS", 0)) & GUID_OPTION_THRUST_AS_THRUST)

    def climb_rate_of(self, thrust: float) -> float:
        """ArduCopter's climb-rate reading of SET_ATTITUDE_TARGET thrust [m/s, up positive]."""
        if thrust >= 0.5:
            return (thrust - 0.5) * 2.0 * self.params.get("WPNAV_SPEED_UP", 250.0) / 100.0
        return (thrust - 0.5) * 2.0 * self.params.get("WPNAV_SPEED_DN", 150.0) / 100.0

    # ----- commands --------------------------------------------------------------------------
    def command(self, cmd: int, params: Sequence[float], t: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        if cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            arm = p[0] > 0.5
            force = as_int(p[1]) == FORCE_MAGIC
            if arm and not self.armed:
                reason = None if force else self.prearm_failure()
                if reason:
                    self.text(MAV_SEVERITY_CRITICAL, reason)
                    return MAV_RESULT_FAILED
                self.arm(t)
                return MAV_RESULT_ACCEPTED
            if not arm and self.armed:
                if not self.last_inputs.landed and not force:
                    return MAV_RESULT_FAILED
                self.disarm("commanded")
            return MAV_RESULT_ACCEPTED
        if cmd == MAV_CMD_DO_SET_MODE:
            return self.set_mode(as_int(p[1], -1), t)
        if cmd == MAV_CMD_NAV_TAKEOFF:
            if self.mode != GUIDED or not self.armed or not self.last_inputs.landed:
                return MAV_RESULT_FAILED
            alt = p[6] if math.isfinite(p[6]) and p[6] > 0 else 2.5
            inp = self.last_inputs
            self.hold_target = (inp.p[0], inp.p[1], self.home[2] - alt)
            self.hold_yaw = yaw_of(inp.quat)
            self.guided_sub = "takeoff"
            return MAV_RESULT_ACCEPTED
        if cmd == MAV_CMD_NAV_LAND:
            return self.set_mode(LAND, t)
        if cmd == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.set_mode(RTL, t)
        return MAV_RESULT_UNSUPPORTED

    def set_mode(self, mode: int, t: float) -> int:
        if mode not in MODE_NAMES:
            return MAV_RESULT_UNSUPPORTED
        inp = self.last_inputs
        # ArduCopter checks a mode's position needs only while armed (Copter::set_mode:
        # ignore_checks = !armed); arming in it is refused instead.  Measured without a position
        # source (docs/gps.md): LOITER accepted on the ground; in the air ACK 4 and this text.
        if mode in NEEDS_POSITION and not self.position_ok(inp) and self.armed:
            self.text(MAV_SEVERITY_CRITICAL, f"Mode change to {MODE_NAMES[mode]} failed: requires position")
            return MAV_RESULT_FAILED
        self.mode = mode
        self.nav_state = MODE_NAMES[mode]
        self.hold_target = inp.p
        self.hold_yaw = yaw_of(inp.quat)
        self.climb_hold_z = inp.p[2]
        self.guided_sub = "position" if mode == GUIDED else "attitude"
        self.last_att_cmd_t = -1e9
        return MAV_RESULT_ACCEPTED

    def arm(self, t: float) -> None:
        super().arm(t)
        self.text(MAV_SEVERITY_INFO, "Arming motors")

    def disarm(self, why: str) -> None:
        self.armed = False
        self.was_airborne = False
        self.text(MAV_SEVERITY_INFO, "Disarming motors")

    # ----- one step ----------------------------------------------------------------------
    def _ekf_check(self, inp: VehicleInputs) -> None:
        """ArduCopter's ekf_check without a horizontal source: "EKF variance" 8 s after the loss
        (measured on the ground: docs/gps.md), then failsafe_ekf_event: in a mode that needs a
        position, LAND (FS_EKF_ACTION 1, ArduCopter/ekf_check.cpp; the text as its logs show it)."""
        if inp.horizontal_aiding:
            self.unaided_since, self.ekf_variance_sent = None, False
            return
        if self.unaided_since is None:
            self.unaided_since = inp.t
        if inp.t - self.unaided_since < 8.0:
            return
        if not self.ekf_variance_sent:
            self.text(MAV_SEVERITY_CRITICAL, "EKF variance")
            self.ekf_variance_sent = True
        if self.armed and self.mode in NEEDS_POSITION:
            self.mode = LAND
            self.nav_state = MODE_NAMES[LAND]
            self.hold_target = inp.p
            self.hold_yaw = yaw_of(inp.quat)
            self.text(MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to LAND Mode")

    def _supervise(self, inp: VehicleInputs) -> None:
        self._ekf_check(inp)
        if not self.armed:
            return
        if not inp.landed:
            self.was_airborne = True
            self.landed_since = None
        elif self.landed_since is None:
            self.landed_since = inp.t
        # LAND and RTL disarm by themselves on touchdown (land_complete after ~1 s on ground).
        if self.mode in (LAND, RTL) and inp.landed and self.was_airborne:
            self.disarm("land complete")
            return
        if self.guided_sub == "takeoff" and self.hold_target is not None and abs(inp.p[2] - self.hold_target[2]) < 0.3:
            self.guided_sub = "position"

    def _update_landed_state(self, inp: VehicleInputs, act: Actuation) -> None:
        if not self.armed or inp.landed:
            self.landed_state = MAV_LANDED_STATE_ON_GROUND
        elif self.mode == LAND:
            self.landed_state = MAV_LANDED_STATE_LANDING
        elif self.guided_sub == "takeoff":
            self.landed_state = MAV_LANDED_STATE_TAKEOFF
        else:
            self.landed_state = MAV_LANDED_STATE_IN_AIR

    def _vertical(self, inp: VehicleInputs, climb_rate: float, rates: Vec3) -> Actuation:
        """Climb-rate control for the collective; the attitude follows `rates`."""
        if inp.landed and climb_rate <= 0.05:
            return Actuation(body_rate=(0.0, 0.0, 0.0), thrust=0.0)
        az = self.gains.vel_p_z * (-climb_rate - inp.v[2])
        from .vehicle import quat_rotate
        zb = quat_rotate(inp.quat, (0.0, 0.0, 1.0))
        tilt_cos = max(zb[2], 0.5)
        thrust = _clamp(self.hover_thrust * (GRAVITY - az) / GRAVITY / tilt_cos, 0.0, 1.0)
        return Actuation(body_rate=rates, thrust=thrust)

    def _level_hold(self, inp: VehicleInputs) -> Actuation:
        yaw = yaw_of(inp.quat)
        q_level = (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))
        rates = self.attitude_control(inp.quat, q_level)
        return self._vertical(inp, 0.0, rates)

    def _control(self, inp: VehicleInputs) -> Actuation:
        m = self.mode
        if m in (GUIDED, GUIDED_NOGPS) and self.guided_sub == "attitude":
            if inp.t - self.last_att_cmd_t > self.params.get("GUID_TIMEOUT", 3.0):
                return self._level_hold(inp)
            sp = self.sp
            if sp.kind == "rates":
                rates = sp.body_rate
            else:
                rates = self.attitude_control(inp.quat, sp.q, sp.yaw_rate)
            if self.thrust_as_thrust():
                return Actuation(body_rate=rates, thrust=sp.thrust)
            return self._vertical(inp, self.climb_rate_of(sp.thrust), rates)
        if m == GUIDED_NOGPS or m == ALT_HOLD:
            return self._level_hold(inp)
        if m == STABILIZE:
            # No RC: throttle stick at the bottom; sticks centred -> level, no thrust.
            if inp.landed:
                return Actuation(thrust=0.0)
            yaw = yaw_of(inp.quat)
            rates = self.attitude_control(inp.quat, (math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0)))
            return Actuation(body_rate=rates, thrust=0.0)
        if m == LAND:
            return self._land_control(inp, use_position=self.position_ok(inp))
        if m == RTL:
            return self._rtl_control(inp)
        if m == GUIDED and self.guided_sub in ("position", "velocity") and self.sp.kind in ("position", "velocity") and self.sp_last_t > -1e8:
            return self._offboard_control(inp)
        # GUIDED position hold, LOITER, BRAKE, takeoff
        if inp.landed and self.guided_sub != "takeoff":
            return Actuation(thrust=0.0)
        return self.position_control(inp, self.hold_target or inp.p, (0.0, 0.0, 0.0), self.hold_yaw,
                                     vz_limits=2.5 if self.guided_sub == "takeoff" else None)

    def _rtl_control(self, inp: VehicleInputs) -> Actuation:
        h = self.home
        if math.hypot(h[0] - inp.p[0], h[1] - inp.p[1]) < 0.5:
            self.hold_target = (h[0], h[1], inp.p[2])
            return self._land_control(inp, True)
        return self.position_control(inp, (h[0], h[1], min(inp.p[2], h[2] - 15.0)), (0.0, 0.0, 0.0), self.hold_yaw)
