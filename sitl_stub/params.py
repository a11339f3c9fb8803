"""Parameters of the simulated flight stack: a small, ordered, typed store.

Speaks the MAVLink parameter protocol's vocabulary (16-character ids, MAV_PARAM_TYPE
REAL32 / INT32, an index per parameter) without knowing about sockets: the link layer turns
PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET into calls on `ParamStore` and sends the
PARAM_VALUE answers it returns.

Two default sets exist, one per personality. Names are the flight stack's own (PX4:
COM_OF_LOSS_T, MPC_THR_HOVER, COM_DISARM_LAND, ...; ArduCopter: GUID_OPTIONS, GUID_TIMEOUT,
MOT_THST_HOVER, ...). The simulator's own knobs start with SIM_ (both personalities), the
fault injection ones with SIM_FLT_ (see faults.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Iterator, List, Optional, Tuple

# MAV_PARAM_TYPE values (common.xml): only these two are used by PX4 for its parameters.
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass
class ParamSpec:
    """One parameter: id (<= 16 chars), default, MAVLink type, one-line meaning."""

    name: str
    default: float
    ptype: int = MAV_PARAM_TYPE_REAL32
    doc: str = ""
    minimum: Optional[float] = None
    maximum: Optional[float] = None


# Parameters shared by both personalities: simulation and fault injection.
SIM_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec("SIM_SEED", 0, MAV_PARAM_TYPE_INT32, "random seed of plant and sensors (read-only at run time)"),
    ParamSpec("SIM_IMU_RATE", 250, MAV_PARAM_TYPE_INT32, "IMU sample rate [Hz]; lockstep advances 1/SIM_IMU_RATE per setpoint", 50, 1000),
    ParamSpec("SIM_LOCKSTEP_TO", 0.5, MAV_PARAM_TYPE_REAL32, "lockstep wall-clock timeout [s]: advance anyway when no setpoint arrives", 0.001, 10.0),
    ParamSpec("SIM_FLT_GPS_LOSS", 0, MAV_PARAM_TYPE_INT32, "1: GPS lost (no fix, no GPS_RAW_INT position) while set"),
    ParamSpec("SIM_FLT_GPS_JUMP", 0.0, MAV_PARAM_TYPE_REAL32, "GPS glitch: position offset north [m] while non-zero"),
    ParamSpec("SIM_FLT_MAG_DIST", 0.0, MAV_PARAM_TYPE_REAL32, "magnetometer disturbance [gauss] added on body x while non-zero"),
    ParamSpec("SIM_FLT_IMU_DROP", 0, MAV_PARAM_TYPE_INT32, "1: IMU dropout (no HIGHRES_IMU) while set"),
    ParamSpec("SIM_FLT_ACC_BIAS", 0.0, MAV_PARAM_TYPE_REAL32, "accelerometer bias step [m/s^2] on body x"),
    ParamSpec("SIM_FLT_LOSS_PCT", 0.0, MAV_PARAM_TYPE_REAL32, "packet loss [%] on both links, both directions", 0.0, 100.0),
    ParamSpec("SIM_FLT_LAT_MS", 0.0, MAV_PARAM_TYPE_REAL32, "added one-way latency [ms] on both links (outgoing)", 0.0, 5000.0),
    ParamSpec("SIM_FLT_GUST", 0.0, MAV_PARAM_TYPE_REAL32, "wind gust [m/s] from the north while non-zero"),
    ParamSpec("SIM_FLT_ROTOR", 0.0, MAV_PARAM_TYPE_REAL32, "loss of thrust on rotor 1 [%]", 0.0, 100.0),
    ParamSpec("SIM_FLT_SAG", 0.0, MAV_PARAM_TYPE_REAL32, "battery sag: loss of thrust per unit command on every rotor [%] while non-zero", 0.0, 90.0),
    ParamSpec("SIM_FLT_GPS_EPH", 0.0, MAV_PARAM_TYPE_REAL32, "degraded GPS: reported eph/h_acc [m] and noise of that size while non-zero", 0.0, 1000.0),
    ParamSpec("SIM_FLT_GPS_FIX", -1, MAV_PARAM_TYPE_INT32, "GPS_RAW_INT fix_type forced to this while >= 0 (< 3: the estimator ignores the GPS)", -1, 8),
)

# PX4 v1.15 names and defaults (parameter reference of PX4 v1.15).
PX4_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec("MAV_SYS_ID", 1, MAV_PARAM_TYPE_INT32, "MAVLink system id"),
    ParamSpec("MAV_TYPE", 2, MAV_PARAM_TYPE_INT32, "MAV_TYPE (2 = quadrotor)"),
    ParamSpec("COM_OF_LOSS_T", 1.0, MAV_PARAM_TYPE_REAL32, "offboard loss timeout [s]", 0.0, 60.0),
    ParamSpec("COM_OBL_RC_ACT", 5, MAV_PARAM_TYPE_INT32, "offboard loss action (here: 5 hold; land without valid position)"),
    ParamSpec("COM_DISARM_LAND", 2.0, MAV_PARAM_TYPE_REAL32, "auto-disarm after landing [s] (<= 0 disables)"),
    ParamSpec("COM_DISARM_PRFLT", 10.0, MAV_PARAM_TYPE_REAL32, "auto-disarm if no takeoff after arming [s] (<= 0 disables)"),
    ParamSpec("COM_ARM_WO_GPS", 0, MAV_PARAM_TYPE_INT32, "1: allow arming without a valid position"),
    ParamSpec("MPC_THR_HOVER", 0.5, MAV_PARAM_TYPE_REAL32, "hover thrust (normalised); SET_ATTITUDE_TARGET thrust that hovers", 0.1, 0.8),
    ParamSpec("MPC_LAND_SPEED", 0.7, MAV_PARAM_TYPE_REAL32, "landing descent speed [m/s]"),
    ParamSpec("MPC_TKO_SPEED", 1.5, MAV_PARAM_TYPE_REAL32, "takeoff climb speed [m/s]"),
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, MAV_PARAM_TYPE_REAL32, "default takeoff altitude above home [m]"),
    ParamSpec("MC_ROLL_P", 6.5, MAV_PARAM_TYPE_REAL32, "attitude P gain roll"),
    ParamSpec("MC_PITCH_P", 6.5, MAV_PARAM_TYPE_REAL32, "attitude P gain pitch"),
    ParamSpec("MC_YAW_P", 2.8, MAV_PARAM_TYPE_REAL32, "attitude P gain yaw"),
    ParamSpec("EKF2_GPS_CTRL", 7, MAV_PARAM_TYPE_INT32, "GPS fusion bits (1 lon/lat, 2 alt, 4 3D velocity); without 1 and 4 no horizontal aiding (docs/gps.md)", 0, 15),
    ParamSpec("SYS_FAILURE_EN", 0, MAV_PARAM_TYPE_INT32, "failure injection enabled (MAV_CMD_INJECT_FAILURE: unanswered on SIH, docs/gps.md)", 0, 1),
)

# ArduCopter names and defaults (ArduCopter 4.x parameter list; GUID_TIMEOUT 3 s observed).
ARDUPILOT_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec("SYSID_THISMAV", 1, MAV_PARAM_TYPE_INT32, "MAVLink system id"),
    ParamSpec("GUID_OPTIONS", 0, MAV_PARAM_TYPE_INT32, "guided options; bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust, not climb rate"),
    ParamSpec("GUID_TIMEOUT", 3.0, MAV_PARAM_TYPE_REAL32, "guided attitude/rate command timeout [s]: then level and hold altitude"),
    ParamSpec("MOT_THST_HOVER", 0.5, MAV_PARAM_TYPE_REAL32, "hover thrust (normalised)"),
    ParamSpec("WPNAV_SPEED_UP", 250.0, MAV_PARAM_TYPE_REAL32, "climb rate [cm/s] at thrust 1 (climb-rate reading of thrust)"),
    ParamSpec("WPNAV_SPEED_DN", 150.0, MAV_PARAM_TYPE_REAL32, "descent rate [cm/s] at thrust 0 (climb-rate reading of thrust)"),
    ParamSpec("LAND_SPEED", 50.0, MAV_PARAM_TYPE_REAL32, "final landing speed [cm/s]"),
    ParamSpec("DISARM_DELAY", 10.0, MAV_PARAM_TYPE_REAL32, "auto-disarm delay on the ground [s]"),
    ParamSpec("EK3_SRC1_POSXY", 3, MAV_PARAM_TYPE_INT32, "EKF3 horizontal position source (0 none, 3 GPS); 0 with EK3_SRC1_VELXY 0: no position estimate (docs/gps.md)", 0, 6),
    ParamSpec("EK3_SRC1_VELXY", 3, MAV_PARAM_TYPE_INT32, "EKF3 horizontal velocity source (0 none, 3 GPS)", 0, 6),
    ParamSpec("SIM_EKF_ORIGIN", 2.0, MAV_PARAM_TYPE_REAL32, "sim: seconds until the EKF has an origin (LOCAL_POSITION_NED starts, home is set); never before SIM_GPS_FIX"),
    ParamSpec("SIM_GPS_FIX", 0.0, MAV_PARAM_TYPE_REAL32, "sim: seconds until the GPS has a 3D fix; before it GPS_RAW_INT says no GPS and GLOBAL_POSITION_INT is at lat = lon = 0 (real SITL ~10)"),
    ParamSpec("SIM_ARM_READY", 3.0, MAV_PARAM_TYPE_REAL32, "sim: seconds until arming checks pass (position estimate)"),
    ParamSpec("SIM_MAG_QUIRK", 1, MAV_PARAM_TYPE_INT32, "sim: 1 = HIGHRES_IMU magnetometer scaled x1000 as ArduPilot does"),
)


def _to_wire(value: float, ptype: int) -> float:
    """PX4 sends INT32 parameters bytewise-cast into the float field; we send the number.

    Most clients (QGC, MAVSDK, pymavlink's param fetch) cope with both conventions for small
    integers only when the value is sent as a plain float, so this keeps it simple.
    """
    return float(int(value)) if ptype == MAV_PARAM_TYPE_INT32 else float(value)


class ParamStore:
    """Ordered typed parameters with change callbacks. Pure; no I/O."""

    def __init__(self, specs: Tuple[ParamSpec, ...] | List[ParamSpec]):
        self._specs: Dict[str, ParamSpec] = {}
        self._order: List[str] = []
        self._values: Dict[str, float] = {}
        self._listeners: List[Callable[[str, float], None]] = []
        for s in specs:
            if len(s.name) > 16:
                raise ValueError(f"parameter id longer than 16 chars: {s.name}")
            if s.name in self._specs:
                continue
            self._specs[s.name] = s
            self._order.append(s.name)
            self._values[s.name] = _to_wire(s.default, s.ptype)

    def __contains__(self, name: str) -> bool:
        return name in self._specs

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def get(self, name: str, default: float = 0.0) -> float:
        return self._values.get(name, default)

    def __len__(self) -> int:
        return len(self._order)

    def names(self) -> List[str]:
        return list(self._order)

    def index(self, name: str) -> int:
        return self._order.index(name)

    def by_index(self, i: int) -> Optional[str]:
        return self._order[i] if 0 <= i < len(self._order) else None

    def ptype(self, name: str) -> int:
        return self._specs[name].ptype

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def on_change(self, fn: Callable[[str, float], None]) -> None:
        self._listeners.append(fn)

    def set(self, name: str, value: float) -> bool:
        """Set a parameter (clamped to its range); returns False for an unknown id."""
        s = self._specs.get(name)
        if s is None:
            return False
        v = float(value)
        if s.minimum is not None:
            v = max(v, s.minimum)
        if s.maximum is not None:
            v = min(v, s.maximum)
        v = _to_wire(v, s.ptype)
        self._values[name] = v
        for fn in self._listeners:
            fn(name, v)
        return True

    def items(self) -> Iterator[Tuple[int, str, float, int]]:
        """(index, name, value, ptype) in order: what PARAM_REQUEST_LIST answers."""
        for i, n in enumerate(self._order):
            yield i, n, self._values[n], self._specs[n].ptype

    def describe(self) -> str:
        return "\n".join(f"  {s.name:<16} default {s.default:<8g} {s.doc}" for s in self._specs.values())


def px4_params() -> ParamStore:
    return ParamStore(PX4_PARAMS + SIM_PARAMS)


def ardupilot_params() -> ParamStore:
    return ParamStore(ARDUPILOT_PARAMS + SIM_PARAMS)
