"""ArduCopter (docs/ardupilot.md): custom_mode is the flight-mode number.

GUIDED (4) accepts SET_ATTITUDE_TARGET; with GUID_OPTIONS bit 3 (8) its ``thrust`` is thrust,
not climb rate, so the parameter is set (OR-ed into the current value) and read back before
arming.  Every stream rate starts at 0: all streams are requested.  LOCAL_POSITION_NED starts
only once the EKF has an origin (~20 s) and arming is refused until GPS is used (~41 s):
arming is retried every 2.5 s while the console says why.  Hold is LOITER (5), land LAND (9).
With position.source = "gps" the daemon needs no EKF position: GUIDED_NOGPS (20) and LAND as hold.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

from .base import (ATTITUDE, ATTITUDE_TARGET, MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                   SYS_STATUS, Command, Dialect)

MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
         7: "CIRCLE", 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS"}
GUIDED, LOITER, LAND, GUIDED_NOGPS = 4, 5, 9, 20
GUID_OPTIONS_THRUST = 8


@dataclass
class ArduPilot(Dialect):
    name: str = "ardupilot"
    control_mode: str = "GUIDED"
    arm_before_mode: bool = False
    arm_retries_forever: bool = True
    params_to_set: dict = field(default_factory=lambda: {"GUID_OPTIONS": GUID_OPTIONS_THRUST})
    hover_params: tuple = ("MOT_THST_HOVER", "MOT_THST_EXPO")
    truth_message: int = 108           # SIM_STATE (ArduPilot SITL's truth; it has no HIL_STATE_QUATERNION)

    def hover_prior(self, params: dict) -> tuple:
        """MOT_THST_HOVER: ArduCopter's hover throttle in its linearised thrust space (the motor
        library applies the MOT_THST_EXPO curve after it), which is where SET_ATTITUDE_TARGET's
        thrust lands with GUID_OPTIONS bit 3: so the map stays linear (docs/ardupilot.md)."""
        h = params.get("MOT_THST_HOVER")
        if h is not None and 0.05 < h < 0.95:
            e = params.get("MOT_THST_EXPO")
            extra = "" if e is None else f", MOT_THST_EXPO = {e:.2f} applied by ArduPilot"
            return float(h), f"MOT_THST_HOVER = {h:.3f}{extra}"
        return None, ""

    def mode_name(self, base_mode: int, custom_mode: int) -> str:
        return MODES.get(int(custom_mode), f"MODE{int(custom_mode)}")

    def _mode(self, number: int) -> Command:
        return Command.long(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number,
                            name=MODES[number])

    def for_position_source(self, source: str) -> "ArduPilot":
        """With position.source = "gps": GUIDED_NOGPS (20), which takes SET_ATTITUDE_TARGET (and
        GUID_OPTIONS) as GUIDED does but arms and flies without an EKF position; hold is LAND,
        which lands without one (LOITER needs a position)."""
        d = super().for_position_source(source)
        if d.without_position:
            d = replace(d, control_mode="GUIDED_NOGPS")
        return d

    def cmd_control_mode(self) -> Command:
        return self._mode(GUIDED_NOGPS if self.without_position else GUIDED)

    def cmd_hold(self) -> Command:
        return self._mode(LAND if self.without_position else LOITER)

    def cmd_land(self) -> Command:
        return self._mode(LAND)

    def stream_requests(self, imu_hz: float, position_hz: float) -> list:
        return super().stream_requests(imu_hz, position_hz) + [
            (ATTITUDE, 10.0), (ATTITUDE_TARGET, 10.0), (SYS_STATUS, 2.0)]
