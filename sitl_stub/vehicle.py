"""The simulated flight stack's logic, PX4 personality: arming, modes, offboard, failsafes.

Pure and synchronous: no sockets, no wall clock. Everything steps on simulation time `t` that
the caller passes in, so it is unit-tested without a network (tests/test_sitl_vehicle.py).

What the link layer calls:
  * `command(cmd, params, t) -> MAV_RESULT` for COMMAND_LONG / COMMAND_INT,
  * `on_attitude_target(...)`, `on_position_target_local(...)` for offboard setpoints,
  * `step(VehicleInputs) -> Actuation` once per control period: what goes into the plant,
  * `heartbeat()`, `landed_state`, `pop_statustext()` for what goes out.

Behaviour follows PX4 v1.15 where it matters to a companion computer:
  * HEARTBEAT base_mode / custom_mode as PX4's `get_mavlink_navigation_mode()` sets them:
    CUSTOM_MODE_ENABLED always, SAFETY_ARMED when armed, AUTO|GUIDED|STABILIZE in AUTO and
    OFFBOARD, MANUAL_INPUT|STABILIZE in POSCTL; main mode in bits 16-23, sub mode in 24-31.
  * OFFBOARD is granted as soon as one keep-alive setpoint arrived within COM_OF_LOSS_T (as
    PX4's HealthAndArmingChecks/checks/offboardCheck.cpp: the offboard signal is "lost" only when
    the last offboard_control_mode is older than COM_OF_LOSS_T), else MAV_RESULT_DENIED; leaving
    it on offboard loss after COM_OF_LOSS_T: Hold, or Land when the position estimate is invalid.
  * SET_ATTITUDE_TARGET as mavlink_receiver.cpp reads it: type_mask bit 7 (128) ignores the
    attitude, then roll and pitch rates are required and yaw rate may be ignored; bit 6 (64)
    ignores thrust and such a setpoint does not keep offboard alive.
  * Auto-disarm COM_DISARM_LAND after landing, COM_DISARM_PRFLT after arming without takeoff.

AUTO modes (takeoff, hold, land, RTL) and position setpoints fly through a simple cascaded
position controller (P on position, P on velocity, thrust vector, attitude P) producing the
same body-rate + thrust command that SET_ATTITUDE_TARGET gives the plant.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

from .params import ParamStore, px4_params

Vec3 = Tuple[float, float, float]
Quat = Tuple[float, float, float, float]

GRAVITY = 9.80665

# --- MAVLink constants used here (common.xml / minimal.xml) -------------------------------
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128

MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5

MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_LANDED_STATE_TAKEOFF = 3
MAV_LANDED_STATE_LANDING = 4

MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6

MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_NAV_LOITER_UNLIM = 17
MAV_CMD_DO_REPOSITION = 192

# SET_ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK)
ATT_BODY_ROLL_RATE_IGNORE = 1
ATT_BODY_PITCH_RATE_IGNORE = 2
ATT_BODY_YAW_RATE_IGNORE = 4
ATT_THRUST_IGNORE = 64
ATT_ATTITUDE_IGNORE = 128

# POSITION_TARGET_TYPEMASK
POS_IGNORE = 1 | 2 | 4
VEL_IGNORE = 8 | 16 | 32
ACC_IGNORE = 64 | 128 | 256
YAW_IGNORE = 1024
YAW_RATE_IGNORE = 2048

FORCE_MAGIC = 21196  # param2 of ARM_DISARM that bypasses checks (PX4 and ArduPilot)

# --- PX4 custom modes (px4_custom_mode.h) --------------------------------------------------
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
PX4_SUB_AUTO_READY = 1
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6

# nav states: names as PX4's vehicle_status NAVIGATION_STATE_*; value (main, sub)
NAV_POSCTL = "POSCTL"
NAV_ALTCTL = "ALTCTL"
NAV_OFFBOARD = "OFFBOARD"
NAV_AUTO_TAKEOFF = "AUTO_TAKEOFF"
NAV_AUTO_LOITER = "AUTO_LOITER"
NAV_AUTO_LAND = "AUTO_LAND"
NAV_AUTO_RTL = "AUTO_RTL"
NAV_DESCEND = "DESCEND"  # land without position (PX4's NAVIGATION_STATE_DESCEND)

PX4_MODE_OF_NAV = {
    NAV_POSCTL: (PX4_MAIN_POSCTL, 0),
    NAV_ALTCTL: (PX4_MAIN_ALTCTL, 0),
    NAV_OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
    NAV_AUTO_TAKEOFF: (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF),
    NAV_AUTO_LOITER: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
    NAV_AUTO_LAND: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
    NAV_AUTO_RTL: (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL),
    NAV_DESCEND: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
}

AUTO_FLAGS = MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
MANUAL_FLAGS = MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """union px4_custom_mode: reserved byte 0-15, main_mode bits 16-23, sub_mode bits 24-31."""
    return ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)


# --- plain-float rotation helpers (MAVLink quaternion [w,x,y,z], body -> NED) ---------------

def quat_mul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_conj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """Body vector -> NED vector."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 q_vec x v ; v' = v + w t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


def quat_from_dcm_columns(xb: Vec3, yb: Vec3, zb: Vec3) -> Quat:
    """Quaternion of the body->NED matrix with body axes xb, yb, zb (NED) as columns."""
    m00, m10, m20 = xb
    m01, m11, m21 = yb
    m02, m12, m22 = zb
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    n = math.sqrt(sum(c * c for c in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def yaw_of(q: Quat) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def euler_of(q: Quat) -> Vec3:
    """(roll, pitch, yaw) [rad], ZYX as MAVLink ATTITUDE."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    return (roll, math.asin(s), yaw_of(q))


def as_int(x: float, default: int = 0) -> int:
    """Command params are floats and may be NaN ("unused" in MAVLink): read one as an int."""
    try:
        return int(round(x)) if math.isfinite(x) else default
    except (TypeError, ValueError):
        return default


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _norm(v: Sequence[float]) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


# --- inputs and outputs of one step --------------------------------------------------------

@dataclass
class VehicleInputs:
    """What the flight stack knows at time t (its estimate, not the truth)."""

    t: float
    p: Vec3 = (0.0, 0.0, 0.0)         # NED m (estimate)
    v: Vec3 = (0.0, 0.0, 0.0)         # NED m/s (estimate)
    quat: Quat = (1.0, 0.0, 0.0, 0.0)  # attitude estimate body->NED
    omega: Vec3 = (0.0, 0.0, 0.0)     # FRD rad/s
    landed: bool = True               # land detector
    on_ground: bool = True            # ground contact (land detector's first stage)
    position_valid: bool = True       # estimator has a usable horizontal position
    imu_ok: bool = True
    gps_ok: bool = True
    horizontal_aiding: bool = True    # the estimator fuses the GPS (EKF2_GPS_CTRL / EK3_SRC1_POSXY)


@dataclass
class Actuation:
    """The plant command: body rates (FRD rad/s) and normalised collective thrust 0..1."""

    body_rate: Vec3 = (0.0, 0.0, 0.0)
    thrust: float = 0.0
    armed: bool = False


@dataclass
class OffboardSetpoint:
    """Latest offboard setpoint, as PX4's offboard_control_mode + setpoint topics hold it."""

    kind: str = "none"  # "rates" | "attitude" | "position" | "velocity"
    body_rate: Vec3 = (0.0, 0.0, 0.0)
    yaw_rate_valid: bool = True
    q: Quat = (1.0, 0.0, 0.0, 0.0)
    thrust: float = 0.0
    position: Optional[Vec3] = None
    velocity: Optional[Vec3] = None
    yaw: Optional[float] = None
    yaw_rate: Optional[float] = None


@dataclass
class ControllerGains:
    """Internal position controller (PX4 MPC_* / MC_* defaults, rounded)."""

    pos_p_xy: float = 0.95   # MPC_XY_P
    pos_p_z: float = 1.0     # MPC_Z_P
    vel_p_xy: float = 1.8    # MPC_XY_VEL_P_ACC
    vel_p_z: float = 4.0     # MPC_Z_VEL_P_ACC
    vel_max_xy: float = 5.0  # m/s
    vel_max_up: float = 3.0
    vel_max_down: float = 1.5
    tilt_max: float = math.radians(35.0)  # MPC_TILTMAX_AIR
    rate_max: Vec3 = (math.radians(220.0), math.radians(220.0), math.radians(200.0))


@dataclass
class StatusText:
    severity: int
    text: str


# --- the PX4 flight stack -------------------------------------------------------------------

class Px4Vehicle:
    """PX4 v1.15 commander/navigator behaviour as seen over MAVLink."""

    autopilot = 12  # MAV_AUTOPILOT_PX4
    mav_type = 2    # MAV_TYPE_QUADROTOR

    def __init__(self, params: Optional[ParamStore] = None, hover_thrust: float = 0.5,
                 gains: Optional[ControllerGains] = None, reported_hover: Optional[float] = None):
        self.params = params if params is not None else px4_params()
        # reported_hover: what the stack's hover parameter says when it is not the truth (the
        # real stacks' MPC_THR_HOVER 0.5 / MOT_THST_HOVER 0.39 while they hover at 0.49 / 0.36);
        # the vehicle's own controller then uses the true hover_thrust, as the stacks' hover
        # estimators learn it
        self._true_hover = float(hover_thrust) if reported_hover is not None else None
        if "MPC_THR_HOVER" in self.params:
            self.params.set("MPC_THR_HOVER", hover_thrust if reported_hover is None else reported_hover)
        self.gains = gains or ControllerGains()
        self.armed = False
        self.nav_state = self.initial_nav_state()
        self.home: Vec3 = (0.0, 0.0, 0.0)
        self.home_set = False
        self.sp = OffboardSetpoint()
        self.sp_last_t = -1e9        # last keep-alive offboard setpoint
        self.hold_target: Optional[Vec3] = None
        self.hold_yaw = 0.0
        self.takeoff_alt = 2.5
        self.t = 0.0
        self.arm_t = -1e9
        self.was_airborne = False
        self.landed_since: Optional[float] = None
        self.landed_state = MAV_LANDED_STATE_ON_GROUND
        self.failsafe = False
        self.last_inputs = VehicleInputs(t=0.0)
        self._texts: List[StatusText] = []
        self.last_actuation = Actuation()

    # ----- identity and reports ----------------------------------------------------------
    def initial_nav_state(self) -> str:
        # PX4 SITL without RC boots into Position mode (user intention POSCTL).
        return NAV_POSCTL

    def text(self, severity: int, msg: str) -> None:
        self._texts.append(StatusText(severity, msg[:50]))

    def pop_statustext(self) -> List[StatusText]:
        out, self._texts = self._texts, []
        return out

    def heartbeat(self) -> Tuple[int, int, int]:
        """(base_mode, custom_mode, system_status) exactly as PX4 fills them."""
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED
        if self.nav_state in (NAV_POSCTL, NAV_ALTCTL):
            base |= MANUAL_FLAGS
        else:
            base |= AUTO_FLAGS
        main, sub = PX4_MODE_OF_NAV[self.nav_state]
        status = MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY
        if self.failsafe and self.armed:
            status = MAV_STATE_CRITICAL
        return base, px4_custom_mode(main, sub), status

    def mode_name(self) -> str:
        return self.nav_state

    @property
    def hover_thrust(self) -> float:
        if self._true_hover is not None:
            return self._true_hover
        return self.params.get("MPC_THR_HOVER", 0.5)

    # ----- pre-arm checks ----------------------------------------------------------------
    def prearm_failure(self, inp: Optional[VehicleInputs] = None) -> Optional[str]:
        """None when armable, else PX4-style reason."""
        inp = inp or self.last_inputs
        if not inp.imu_ok:
            return "Preflight Fail: Accel Sensor 0 missing"
        if not inp.horizontal_aiding and not self.params.get("COM_ARM_WO_GPS", 0):
            # EKF2_GPS_CTRL = 0 (measured, docs/gps.md): a mode that needs a position is not
            # armable; OFFBOARD on attitude/rate setpoints is (measured on PX4 SIH 2026-12-21, docs/gps.md)
            if self._mode_needs_position():
                return "Arming denied: Resolve system health failures first"
        elif not inp.position_valid and not self.params.get("COM_ARM_WO_GPS", 0):
            return "Preflight Fail: horizontal position estimate invalid"
        if self.nav_state == NAV_OFFBOARD and not self.offboard_signal_ok(inp.t):
            return "Arming denied: offboard signal lost"
        return None

    def _mode_needs_position(self) -> bool:
        nav = self.nav_state
        if nav == NAV_OFFBOARD:
            return self.sp.kind in ("position", "velocity")
        return nav in (NAV_AUTO_LOITER, NAV_AUTO_TAKEOFF, NAV_AUTO_RTL, NAV_POSCTL)

    def home_ready(self, inp: VehicleInputs) -> bool:
        """The home is set at the first valid position (PX4); ArduCopter waits for its origin."""
        return inp.position_valid

    def armable(self) -> bool:
        return self.prearm_failure() is None

    # ----- offboard signal ------------------------------------------------------------------
    def _keepalive(self, t: float) -> None:
        self.sp_last_t = t

    def offboard_signal_ok(self, t: float) -> bool:
        return t - self.sp_last_t <= self.params.get("COM_OF_LOSS_T", 1.0)

    def offboard_entry_ok(self, t: float) -> bool:
        """PX4 offboardCheck.cpp: a keep-alive setpoint within COM_OF_LOSS_T, no pre-stream."""
        return self.offboard_signal_ok(t)

    def on_attitude_target(self, t: float, type_mask: int, q: Quat, rates: Vec3, thrust: float) -> bool:
        """SET_ATTITUDE_TARGET as PX4 v1.15 mavlink_receiver reads it. Returns True if used."""
        ignore_att = bool(type_mask & ATT_ATTITUDE_IGNORE)
        rp_rates = not (type_mask & (ATT_BODY_ROLL_RATE_IGNORE | ATT_BODY_PITCH_RATE_IGNORE))
        yaw_rate_ok = not (type_mask & ATT_BODY_YAW_RATE_IGNORE)
        has_thrust = not (type_mask & ATT_THRUST_IGNORE)
        if ignore_att and not rp_rates:
            return False  # neither attitude nor body rates: PX4 ignores the message
        sp = self.sp
        if ignore_att:
            sp.kind = "rates"
            sp.body_rate = (rates[0], rates[1], rates[2] if yaw_rate_ok else 0.0)
            sp.yaw_rate_valid = yaw_rate_ok
        else:
            n = math.sqrt(sum(c * c for c in q))
            if not (n > 0.5) or any(math.isnan(c) for c in q):
                return False
            sp.kind = "attitude"
            sp.q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
            sp.yaw_rate = rates[2] if yaw_rate_ok else None
        if has_thrust:
            if math.isnan(thrust):
                return False
            sp.thrust = _clamp(thrust, 0.0, 1.0)
            self._keepalive(t)  # only a setpoint with thrust keeps offboard alive
        return True

    def on_position_target_local(self, t: float, type_mask: int, pos: Vec3, vel: Vec3,
                                 yaw: float, yaw_rate: float, frame: int = 1) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED): position and/or velocity."""
        use_pos = (type_mask & POS_IGNORE) != POS_IGNORE
        use_vel = (type_mask & VEL_IGNORE) != VEL_IGNORE
        use_acc = (type_mask & ACC_IGNORE) != ACC_IGNORE
        if not (use_pos or use_vel or use_acc):
            return False
        sp = self.sp
        sp.kind = "position" if use_pos else "velocity"
        sp.position = tuple(pos) if use_pos else None
        sp.velocity = tuple(vel) if use_vel else None
        sp.yaw = None if type_mask & YAW_IGNORE else yaw
        sp.yaw_rate = None if type_mask & YAW_RATE_IGNORE else yaw_rate
        self._keepalive(t)
        return True

    # ----- commands ----------------------------------------------------------------------
    def command(self, cmd: int, params: Sequence[float], t: float) -> int:
        """Handle one COMMAND_LONG/INT; return the MAV_RESULT for the COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        if cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p[0] > 0.5, as_int(p[1]) == FORCE_MAGIC, t)
        if cmd == MAV_CMD_DO_SET_MODE:
            return self._set_mode_cmd(p, t)
        if cmd == MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p[6], t)
        if cmd == MAV_CMD_NAV_LAND:
            return self._set_nav(NAV_AUTO_LAND, t)
        if cmd == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._set_nav(NAV_AUTO_RTL, t)
        if cmd == MAV_CMD_NAV_LOITER_UNLIM:
            return self._set_nav(NAV_AUTO_LOITER, t)
        return MAV_RESULT_UNSUPPORTED

    def _arm_disarm(self, arm: bool, force: bool, t: float) -> int:
        if arm:
            if self.armed:
                return MAV_RESULT_ACCEPTED
            reason = None if force else self.prearm_failure()
            if reason:
                self.text(MAV_SEVERITY_CRITICAL, reason)
                # PX4's health-check refusal is TEMPORARILY_REJECTED (1, measured: docs/gps.md)
                return 1 if reason.startswith("Arming denied: Resolve") else MAV_RESULT_DENIED
            self.arm(t)
            return MAV_RESULT_ACCEPTED
        if not self.armed:
            return MAV_RESULT_ACCEPTED
        if not self.last_inputs.landed and not force:
            self.text(MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return MAV_RESULT_DENIED
        self.disarm("commanded")
        return MAV_RESULT_ACCEPTED

    def arm(self, t: float) -> None:
        self.armed = True
        self.arm_t = t
        self.was_airborne = False
        self.landed_since = None
        self.failsafe = False
        inp = self.last_inputs
        self.home = inp.p
        self.home_set = True
        self.hold_target = inp.p
        self.hold_yaw = yaw_of(inp.quat)
        self.text(MAV_SEVERITY_INFO, "Armed by external command")

    def disarm(self, why: str) -> None:
        self.armed = False
        self.was_airborne = False
        self.failsafe = False
        if self.nav_state in (NAV_AUTO_LAND, NAV_DESCEND, NAV_AUTO_TAKEOFF, NAV_AUTO_RTL):
            self.nav_state = NAV_AUTO_LOITER
        self.text(MAV_SEVERITY_INFO, f"Disarmed ({why})")

    def _set_mode_cmd(self, p: Sequence[float], t: float) -> int:
        base = as_int(p[0])
        if not base & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV_RESULT_UNSUPPORTED
        main, sub = as_int(p[1]), as_int(p[2])
        nav = None
        for name, (m, s) in PX4_MODE_OF_NAV.items():
            if name == NAV_DESCEND:
                continue
            if m == main and (main != PX4_MAIN_AUTO or s == sub):
                nav = name
                break
        if main == PX4_MAIN_AUTO and sub in (PX4_SUB_AUTO_READY, PX4_SUB_AUTO_MISSION):
            nav = None
        if nav is None:
            return MAV_RESULT_UNSUPPORTED
        return self._set_nav(nav, t)

    def _set_nav(self, nav: str, t: float) -> int:
        inp = self.last_inputs
        if nav == self.nav_state:
            return MAV_RESULT_ACCEPTED
        if nav == NAV_OFFBOARD and not self.offboard_entry_ok(t):
            self.text(MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            return MAV_RESULT_DENIED
        if nav in (NAV_AUTO_LOITER, NAV_AUTO_TAKEOFF, NAV_AUTO_RTL, NAV_POSCTL) and not inp.position_valid \
                and (self.armed or inp.horizontal_aiding):
            # without GPS fusion (EKF2_GPS_CTRL = 0) PX4 SIH accepted AUTO.LOITER on the ground
            # (measured: docs/gps.md) and denied the arming in it (prearm_failure)
            self.text(MAV_SEVERITY_CRITICAL, "Switching to mode not possible: no position")
            return MAV_RESULT_DENIED
        if nav == NAV_AUTO_TAKEOFF and inp.landed is False:
            pass
        self._enter(nav, t)
        return MAV_RESULT_ACCEPTED

    def _enter(self, nav: str, t: float) -> None:
        inp = self.last_inputs
        self.nav_state = nav
        self.failsafe = False
        if nav in (NAV_AUTO_LOITER, NAV_POSCTL, NAV_ALTCTL):
            self.hold_target = inp.p
            self.hold_yaw = yaw_of(inp.quat)
        if nav in (NAV_AUTO_LAND, NAV_DESCEND):
            self.hold_target = inp.p
            self.hold_yaw = yaw_of(inp.quat)
        if nav == NAV_AUTO_TAKEOFF:
            alt = self.takeoff_alt
            self.hold_target = (inp.p[0], inp.p[1], self.home[2] - alt if self.home_set else inp.p[2] - alt)
            self.hold_yaw = yaw_of(inp.quat)

    def _takeoff(self, alt_param: float, t: float) -> int:
        inp = self.last_inputs
        if not inp.position_valid:
            return MAV_RESULT_DENIED
        self.takeoff_alt = self.params.get("MIS_TAKEOFF_ALT", 2.5)
        # PX4 takes param7 as AMSL altitude; NaN or 0 means the default MIS_TAKEOFF_ALT.
        if alt_param and not math.isnan(alt_param) and alt_param > 0:
            self.takeoff_alt = max(1.0, alt_param - self.home_amsl)
        if not self.armed:
            res = self._arm_disarm(True, False, t)
            if res != MAV_RESULT_ACCEPTED:
                return res
        self._enter(NAV_AUTO_TAKEOFF, t)
        return MAV_RESULT_ACCEPTED

    home_amsl = 0.0  # set by the simulator to the home altitude (m AMSL)

    # ----- one control step ----------------------------------------------------------------
    def step(self, inp: VehicleInputs) -> Actuation:
        self.t = inp.t
        self.last_inputs = inp
        if not self.home_set and self.home_ready(inp):
            self.home = inp.p
            self.home_set = True
        self._supervise(inp)
        act = self._control(inp) if self.armed else Actuation()
        act.armed = self.armed
        self._update_landed_state(inp, act)
        self.last_actuation = act
        return act

    def _supervise(self, inp: VehicleInputs) -> None:
        t = inp.t
        if not self.armed:
            return
        # Offboard loss -> failsafe (COM_OBL_RC_ACT here: Hold; Land when no position).
        if self.nav_state == NAV_OFFBOARD and not self.offboard_signal_ok(t):
            self._failsafe(inp, "Failsafe: no offboard signal")
        # Position lost in a mode that needs it -> land without position (descend).
        if not inp.position_valid and self.nav_state in (NAV_AUTO_LOITER, NAV_POSCTL, NAV_AUTO_TAKEOFF,
                                                         NAV_AUTO_RTL, NAV_AUTO_LAND):
            self.text(MAV_SEVERITY_CRITICAL, "Failsafe: no position estimate, descending")
            self._enter(NAV_DESCEND, t)
            self.failsafe = True
        if self.nav_state == NAV_OFFBOARD and self.sp.kind in ("position", "velocity") and not inp.position_valid:
            self._failsafe(inp, "Failsafe: no position estimate")
        # Land detector driven auto-disarm.
        if not inp.landed:
            self.was_airborne = True
            self.landed_since = None
        else:
            if self.landed_since is None:
                self.landed_since = t
            dl = self.params.get("COM_DISARM_LAND", 2.0)
            if self.was_airborne and dl > 0 and t - self.landed_since >= dl:
                self.disarm("auto disarm on land")
                return
            pf = self.params.get("COM_DISARM_PRFLT", 10.0)
            if not self.was_airborne and pf > 0 and t - self.arm_t >= pf:
                self.disarm("auto preflight disarming")
                return
        if self.nav_state == NAV_AUTO_TAKEOFF and self.hold_target is not None:
            if abs(inp.p[2] - self.hold_target[2]) < 0.3:
                self._enter(NAV_AUTO_LOITER, t)

    def _failsafe(self, inp: VehicleInputs, why: str) -> None:
        if inp.position_valid:
            self.text(MAV_SEVERITY_CRITICAL, why + ", activating Hold")
            self._enter(NAV_AUTO_LOITER, inp.t)
        else:
            self.text(MAV_SEVERITY_CRITICAL, why + ", activating Land")
            self._enter(NAV_DESCEND, inp.t)
        self.failsafe = True

    def _update_landed_state(self, inp: VehicleInputs, act: Actuation) -> None:
        if not self.armed or inp.landed:
            self.landed_state = MAV_LANDED_STATE_ON_GROUND
        elif self.nav_state in (NAV_AUTO_LAND, NAV_DESCEND):
            self.landed_state = MAV_LANDED_STATE_LANDING
        elif self.nav_state == NAV_AUTO_TAKEOFF:
            self.landed_state = MAV_LANDED_STATE_TAKEOFF
        else:
            self.landed_state = MAV_LANDED_STATE_IN_AIR

    def _control(self, inp: VehicleInputs) -> Actuation:
        nav = self.nav_state
        if nav == NAV_OFFBOARD:
            return self._offboard_control(inp)
        if nav == NAV_AUTO_LAND:
            return self._land_control(inp, use_position=inp.position_valid)
        if nav == NAV_DESCEND:
            return self._land_control(inp, use_position=False)
        if nav == NAV_AUTO_RTL:
            return self._rtl_control(inp)
        # Hold-like modes: on the ground, stay there with idle thrust (PX4 does not take off
        # in Hold/Position without a command); in the air, hold the stored target.
        if inp.landed and nav != NAV_AUTO_TAKEOFF:
            return Actuation(thrust=0.0)
        tgt = self.hold_target or inp.p
        return self.position_control(inp, tgt, (0.0, 0.0, 0.0), self.hold_yaw,
                                     vz_limits=(self.params.get("MPC_TKO_SPEED", 1.5) if nav == NAV_AUTO_TAKEOFF else None))

    def _offboard_control(self, inp: VehicleInputs) -> Actuation:
        sp = self.sp
        if sp.kind == "rates":
            return Actuation(body_rate=sp.body_rate, thrust=sp.thrust)
        if sp.kind == "attitude":
            rates = self.attitude_control(inp.quat, sp.q, sp.yaw_rate)
            return Actuation(body_rate=rates, thrust=sp.thrust)
        if sp.kind in ("position", "velocity"):
            if inp.landed and sp.position is not None and sp.position[2] > inp.p[2] - 0.1 and sp.velocity is None:
                return Actuation(thrust=0.0)
            tgt = sp.position
            vff = sp.velocity or (0.0, 0.0, 0.0)
            yaw = sp.yaw if sp.yaw is not None else yaw_of(inp.quat)
            return self.position_control(inp, tgt, vff, yaw)
        return Actuation(thrust=0.0)

    def _land_control(self, inp: VehicleInputs, use_position: bool) -> Actuation:
        if inp.landed or inp.on_ground:
            # Ground contact: PX4 lowers the thrust so the land detector can confirm.
            return Actuation(thrust=0.0)
        vland = self.params.get("MPC_LAND_SPEED", 0.7)
        if use_position and self.hold_target is not None:
            tgt = (self.hold_target[0], self.hold_target[1], None)
            return self.position_control(inp, tgt, (0.0, 0.0, vland), self.hold_yaw)
        # No position: level attitude, descend on the velocity estimate (or open loop).
        tgt = (None, None, None)
        return self.position_control(inp, tgt, (0.0, 0.0, vland), self.hold_yaw, horizontal=False)

    def _rtl_control(self, inp: VehicleInputs) -> Actuation:
        h = self.home
        dx, dy = h[0] - inp.p[0], h[1] - inp.p[1]
        if math.hypot(dx, dy) < 0.5:
            self.hold_target = (h[0], h[1], inp.p[2])
            self._enter(NAV_AUTO_LAND, inp.t)
            self.hold_target = (h[0], h[1], inp.p[2])
            return self._land_control(inp, True)
        alt = min(inp.p[2], h[2] - 10.0)  # climb to 10 m above home first (RTL_RETURN_ALT-ish)
        return self.position_control(inp, (h[0], h[1], alt), (0.0, 0.0, 0.0), self.hold_yaw)

    # ----- the internal controller ---------------------------------------------------------
    def attitude_control(self, q: Quat, q_sp: Quat, yaw_rate_ff: Optional[float] = None) -> Vec3:
        """PX4's quaternion attitude P controller (MC_*_P), output FRD body rates."""
        qe = quat_mul(quat_conj(q), q_sp)
        s = 2.0 if qe[0] >= 0.0 else -2.0
        kr = self.params.get("MC_ROLL_P", 6.5)
        kp = self.params.get("MC_PITCH_P", 6.5)
        ky = self.params.get("MC_YAW_P", 2.8)
        rm = self.gains.rate_max
        r = (_clamp(s * kr * qe[1], -rm[0], rm[0]),
             _clamp(s * kp * qe[2], -rm[1], rm[1]),
             _clamp(s * ky * qe[3] + (yaw_rate_ff or 0.0), -rm[2], rm[2]))
        return r

    def position_control(self, inp: VehicleInputs, target, v_ff: Vec3, yaw: float,
                         vz_limits: Optional[float] = None, horizontal: bool = True) -> Actuation:
        """Cascaded P-P position/velocity control -> thrust vector -> attitude -> rates.

        `target` components may be None (velocity control on that axis, from v_ff).
        """
        g = self.gains
        p, v = inp.p, inp.v
        vsp = [v_ff[0], v_ff[1], v_ff[2]]
        if target is not None:
            if target[0] is not None:
                vsp[0] += g.pos_p_xy * (target[0] - p[0])
                vsp[1] += g.pos_p_xy * (target[1] - p[1])
            if target[2] is not None:
                vsp[2] += g.pos_p_z * (target[2] - p[2])
        vxy = math.hypot(vsp[0], vsp[1])
        if vxy > g.vel_max_xy:
            vsp[0] *= g.vel_max_xy / vxy
            vsp[1] *= g.vel_max_xy / vxy
        up = vz_limits if vz_limits is not None else g.vel_max_up
        vsp[2] = _clamp(vsp[2], -up, g.vel_max_down)
        if horizontal:
            ax = g.vel_p_xy * (vsp[0] - v[0])
            ay = g.vel_p_xy * (vsp[1] - v[1])
        else:
            ax = ay = 0.0
        az = g.vel_p_z * (vsp[2] - v[2])
        # Specific force needed: f = a - g e3 (NED, z down); body z axis along -f.
        fx, fy, fz = ax, ay, az - GRAVITY
        fz = min(fz, -0.1 * GRAVITY)  # always keep some upward thrust (no inverted flight)
        # Tilt limit: |horizontal| <= tan(tilt_max) * |vertical|
        fh = math.hypot(fx, fy)
        fh_max = math.tan(g.tilt_max) * -fz
        if fh > fh_max and fh > 0:
            fx *= fh_max / fh
            fy *= fh_max / fh
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        zb = (-fx / fn, -fy / fn, -fz / fn)
        xc = (math.cos(yaw), math.sin(yaw), 0.0)
        yb = _cross(zb, xc)
        yn = _norm(yb)
        yb = (yb[0] / yn, yb[1] / yn, yb[2] / yn)
        xb = _cross(yb, zb)
        q_sp = quat_from_dcm_columns(xb, yb, zb)
        rates = self.attitude_control(inp.quat, q_sp)
        # Collective along the current body z axis, as PX4 projects it.
        zb_cur = quat_rotate(inp.quat, (0.0, 0.0, 1.0))
        proj = max(0.3, -(fx * zb_cur[0] + fy * zb_cur[1] + fz * zb_cur[2]))
        thrust = _clamp(self.hover_thrust * proj / GRAVITY, 0.05, 1.0)
        return Actuation(body_rate=rates, thrust=thrust)
