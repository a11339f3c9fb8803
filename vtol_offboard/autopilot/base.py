"""What every dialect provides: mode decoding and the commands the sequence needs.

Commands are plain data (``Command``); the service turns them into COMMAND_LONG / PARAM_SET
messages for the bound autopilot.  Nothing here touches a socket.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512      # param1 = message id: both stacks answer it (docs/ardupilot.md)
MAV_CMD_NAV_LAND = 21
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

# message ids
HIGHRES_IMU = 105
LOCAL_POSITION_NED = 32
GLOBAL_POSITION_INT = 33
ATTITUDE = 30
ATTITUDE_QUATERNION = 31
ATTITUDE_TARGET = 83
EXTENDED_SYS_STATE = 245
HOME_POSITION = 242
GPS_RAW_INT = 24
SYS_STATUS = 1


@dataclass(frozen=True)
class Command:
    """A COMMAND_LONG (``kind="command"``) or a parameter operation (``"param_set"``,
    ``"param_read"``) for the autopilot."""

    kind: str
    command: int = 0
    params: tuple = (0, 0, 0, 0, 0, 0, 0)
    name: str = ""          # param name, or a label for the console
    value: float = 0.0
    param_type: int = 6     # MAV_PARAM_TYPE_INT32

    @staticmethod
    def long(command: int, *params, name: str = "") -> "Command":
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        return Command("command", int(command), p[:7], name)


@dataclass
class Dialect:
    name: str = "generic"
    control_mode: str = "OFFBOARD"
    arm_before_mode: bool = True       # PX4: arm, then OFFBOARD; ArduPilot: GUIDED, then arm
    arm_retries_forever: bool = False  # ArduPilot: keep retrying while the estimator settles
    params_to_set: dict = field(default_factory=dict)   # name -> bits that must be set
    hover_params: tuple = ()           # parameters that give the thrust map's prior (read at start)
    truth_message: int = 115           # the simulator's ground truth ([streams] truth_hz): HIL_STATE_QUATERNION
    # position.source = "gps": the autopilot may have no position at all, so nothing is asked of
    # it that needs one: its hold (LOITER) becomes its land, and ArduPilot flies GUIDED_NOGPS
    without_position: bool = False

    def for_position_source(self, source: str) -> "Dialect":
        """This dialect for a daemon whose position is ``source``: with "gps", one that asks
        the autopilot for nothing that needs its own position estimate."""
        return replace(self, without_position=source == "gps")

    def hover_prior(self, params: dict) -> tuple:
        """(hover throttle or None, where it came from) from the parameters read."""
        return None, ""

    def mode_name(self, base_mode: int, custom_mode: int) -> str:  # pragma: no cover - abstract
        raise NotImplementedError

    def in_control_mode(self, base_mode: int, custom_mode: int) -> bool:
        return self.mode_name(base_mode, custom_mode) == self.control_mode

    @staticmethod
    def armed(base_mode: int) -> bool:
        return bool(int(base_mode) & MAV_MODE_FLAG_SAFETY_ARMED)

    def cmd_arm(self, arm: bool = True, force: bool = False) -> Command:
        return Command.long(MAV_CMD_COMPONENT_ARM_DISARM, 1 if arm else 0, 21196 if force else 0,
                            name="arm" if arm else "disarm")

    def cmd_control_mode(self) -> Command:  # pragma: no cover - abstract
        raise NotImplementedError

    def cmd_hold(self) -> Command:  # pragma: no cover - abstract
        raise NotImplementedError

    def cmd_land(self) -> Command:  # pragma: no cover - abstract
        raise NotImplementedError

    def stream_requests(self, imu_hz: float, position_hz: float) -> list:
        """(message id, rate Hz) pairs to request with MAV_CMD_SET_MESSAGE_INTERVAL.  GPS_RAW_INT:
        its fix type decides whether a GLOBAL_POSITION_INT may be the home (``home.py``);
        ArduPilot sends nothing unasked, PX4 streams it at 5 Hz on the onboard link anyway."""
        return [(HIGHRES_IMU, imu_hz), (LOCAL_POSITION_NED, position_hz),
                (GLOBAL_POSITION_INT, min(position_hz, 10.0)), (EXTENDED_SYS_STATE, 5.0),
                (HOME_POSITION, 1.0), (GPS_RAW_INT, 5.0)]

    @staticmethod
    def cmd_request_message(msg_id: int) -> Command:
        """MAV_CMD_REQUEST_MESSAGE: send ``msg_id`` once (HOME_POSITION until it arrives)."""
        return Command.long(MAV_CMD_REQUEST_MESSAGE, msg_id, name=f"request {msg_id}")

    @staticmethod
    def cmd_interval(msg_id: int, hz: float) -> Command:
        return Command.long(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz if hz > 0 else -1,
                            name=f"interval {msg_id}")
