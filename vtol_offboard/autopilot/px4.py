"""PX4: custom_mode packs main mode in byte 2 and sub mode in byte 3 (px4_custom_mode.h).

OFFBOARD is main mode 6; hold is AUTO (4) / LOITER (3); land is AUTO (4) / LAND (6).  Modes are
selected with MAV_CMD_DO_SET_MODE(base_mode = 1 (custom), main, sub).  OFFBOARD is granted once
a setpoint arrived within COM_OF_LOSS_T (offboardCheck.cpp), and PX4 leaves OFFBOARD by itself
when the stream stops: the sequence streams idle setpoints first.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from .base import MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Command, Dialect

MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
        7: "STABILIZED", 8: "RATTITUDE", 9: "TERMINATION"}
AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
            8: "FOLLOW_TARGET", 9: "PRECLAND"}
MAIN_OFFBOARD, MAIN_AUTO, SUB_LOITER, SUB_LAND = 6, 4, 3, 6


def custom_mode(main: int, sub: int = 0) -> int:
    return (int(main) << 16) | (int(sub) << 24)


@dataclass
class PX4(Dialect):
    name: str = "px4"
    control_mode: str = "OFFBOARD"
    arm_before_mode: bool = True
    hover_params: tuple = ("MPC_THR_HOVER",)

    def hover_prior(self, params: dict) -> tuple:
        """MPC_THR_HOVER: PX4's hover throttle (its own hover-thrust estimator updates it when
        MPC_USE_HTE is on); SET_ATTITUDE_TARGET's thrust is the same normalised collective."""
        h = params.get("MPC_THR_HOVER")
        if h is not None and 0.05 < h < 0.95:
            return float(h), f"MPC_THR_HOVER = {h:.3f}"
        return None, ""

    def mode_name(self, base_mode: int, custom_mode: int) -> str:
        if not int(base_mode) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return "UNKNOWN"
        main = (int(custom_mode) >> 16) & 0xFF
        sub = (int(custom_mode) >> 24) & 0xFF
        name = MAIN.get(main, f"MAIN{main}")
        if main == MAIN_AUTO:
            return f"AUTO.{AUTO_SUB.get(sub, sub)}"
        return name

    def cmd_control_mode(self) -> Command:
        return Command.long(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAIN_OFFBOARD,
                            name="OFFBOARD")

    def for_position_source(self, source: str) -> "PX4":
        """With position.source = "gps": OFFBOARD first, then arm.  PX4 refuses to arm in a
        mode it cannot fly, and the mode it boots in (AUTO.LOITER) needs its own position;
        OFFBOARD with body-rate setpoints needs only its attitude (measured on PX4 SIH with
        EKF2_GPS_CTRL = 0: arming refused in AUTO.LOITER, granted in OFFBOARD)."""
        d = super().for_position_source(source)
        if d.without_position:
            d = replace(d, arm_before_mode=False)
        return d

    def cmd_hold(self) -> Command:
        if self.without_position:    # position.source = "gps": LOITER needs PX4's own position
            return self.cmd_land()
        return Command.long(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAIN_AUTO,
                            SUB_LOITER, name="AUTO.LOITER")

    def cmd_land(self) -> Command:
        return Command.long(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAIN_AUTO,
                            SUB_LAND, name="AUTO.LAND")
