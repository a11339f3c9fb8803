"""Autopilot dialects (PX4, ArduPilot) and the pure flight-sequence state machine.

``dialect_for(autopilot)`` picks the dialect from HEARTBEAT.autopilot (MAV_AUTOPILOT_PX4 = 12,
MAV_AUTOPILOT_ARDUPILOTMEGA = 3).
"""
from __future__ import annotations

from .base import Command, Dialect
from .px4 import PX4
from .ardupilot import ArduPilot

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12


def dialect_for(autopilot: int) -> Dialect:
    """The dialect for a HEARTBEAT.autopilot value (PX4 for anything but ArduPilot)."""
    if int(autopilot) == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ArduPilot()
    return PX4()


__all__ = ["Command", "Dialect", "PX4", "ArduPilot", "dialect_for"]
