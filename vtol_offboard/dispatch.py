"""The message dispatch table: which handler of the daemon an incoming message goes to.

Owns:

- the table (``ROUTES``: MAVLink type -> handler name) and its conditions (``route``): with the
  raw GPS (``position.source = "gps"``) the autopilot's estimator messages are recorded but
  never used; LOCAL_POSITION_NED is the position only with ``position.source = "local"``;
  HOME_POSITION matters only while a home is needed; the MISSION_* messages only with an
  autopilot mission;
- which heartbeat is the autopilot's (``is_autopilot``: not a GCS, an onboard controller or
  another non-vehicle, and of the configured system and component when they are given);
- the small decodings the handlers share: a text field, the heading of a quaternion, whether
  a SET_POSITION_TARGET_LOCAL_NED is a target for this daemon (``gcs_target``).

Pure: no state; the daemon calls the handler ``_on_<name>``.
"""
from __future__ import annotations

import math

# the autopilot's estimator: recorded, never used with the raw GPS
ESTIMATOR_ONLY = frozenset(("GLOBAL_POSITION_INT", "HOME_POSITION", "ESTIMATOR_STATUS", "EXTENDED_SYS_STATE"))

ROUTES = {
    "LOCAL_POSITION_NED": "local_position",
    "GLOBAL_POSITION_INT": "global",
    "HOME_POSITION": "home_position",
    "GPS_RAW_INT": "gps_raw",
    "HEARTBEAT": "heartbeat",
    "COMMAND_ACK": "command_ack",
    "PARAM_VALUE": "param_value",
    "EXTENDED_SYS_STATE": "extended_sys_state",
    "ESTIMATOR_STATUS": "estimator_status",
    "STATUSTEXT": "statustext",
    "SET_POSITION_TARGET_LOCAL_NED": "gcs_target",
    "ATTITUDE": "attitude",                     # the autopilot's heading, for the console only
    "ATTITUDE_QUATERNION": "attitude_quaternion",
}

NOT_VEHICLES = (6, 18, 26, 27)   # MAV_TYPE GCS, onboard controller, gimbal, ADS-B
AUTOPILOT_INVALID = 8            # MAV_AUTOPILOT_INVALID: not a flight controller


def route(typ: str, *, position_source: str, raw_gps: bool, home_needed: bool, mission: bool) -> str | None:
    """The handler name for a message of type ``typ`` (after it was recorded), None: none."""
    if raw_gps and typ in ESTIMATOR_ONLY:
        return None
    if typ.startswith("MISSION_"):
        return "mission" if mission else None
    if (typ == "LOCAL_POSITION_NED" and position_source != "local") or (typ == "HOME_POSITION" and not home_needed):
        return None
    return ROUTES.get(typ)


def is_autopilot(msg, target_system: int = 0, target_component: int = 0) -> bool:
    """A HEARTBEAT from the autopilot to bind to (``target_*`` 0: any)."""
    if target_system and msg.get_srcSystem() != target_system:
        return False
    if target_component and msg.get_srcComponent() != target_component:
        return False
    return msg.type not in NOT_VEHICLES and msg.autopilot != AUTOPILOT_INVALID


def text(field) -> str:
    """A MAVLink char[] field as text (bytes or str, NUL padding removed)."""
    return (field if isinstance(field, str) else field.decode("ascii", "replace")).rstrip("\x00")


def quaternion_yaw(w: float, x: float, y: float, z: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def gcs_target(msg, system_id: int, component_id: int):
    """(the NED target of a SET_POSITION_TARGET_LOCAL_NED, or None; the counter to count or None)."""
    if msg.target_system != system_id or msg.target_component not in (0, component_id):
        return None, None
    if msg.coordinate_frame != 1 or (msg.type_mask & 0x7):
        return None, "gcs_target_ignored"
    p = (msg.x, msg.y, msg.z)
    if not all(math.isfinite(x) for x in p):
        return None, "gcs_target_nonfinite"
    return p, None
