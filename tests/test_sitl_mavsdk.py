"""MAVSDK (PyPI `mavsdk` v4, the native binding, offline) flies sitl_stub as it would PX4 SITL.

Connects on udpin://0.0.0.0:<free port> (the stub's GCS link sends there, as PX4 SITL sends to
14550), discovers the autopilot, checks health, arms, starts offboard with an attitude-rate
setpoint in MAVSDK's canonical order (one set_attitude_rate, then start at once: no
pre-stream), climbs on thrust 0.75, sees OFFBOARD, lands and sees the auto-disarm after landing.
"""
from __future__ import annotations

import time

import pytest

from sitl_fixtures import free_udp_port, start_stub

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import AttitudeRate, Offboard  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(90)]


def _until(pred, timeout: float, step: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(step)
    return pred()


def test_mavsdk_offboard_attitude_rate_climb_land_disarm():
    port = free_udp_port()
    # --speed 3: MAVSDK's own timeouts are wall-clock and generous; this keeps the test short.
    with start_stub("--speed", "3", gcs_remote_port=port) as stub:
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            assert m.add_any_connection(f"udpin://0.0.0.0:{port}") is not None
            system = m.first_autopilot(10.0)
            assert system is not None, "MAVSDK did not discover the autopilot"
            tel, act, off = Telemetry(system), Action(system), Offboard(system)

            health = _until(lambda: (lambda h: h if h.is_armable and h.is_local_position_ok else None)(tel.health()), 10)
            assert health, tel.health()
            assert health.is_gyrometer_calibration_ok and health.is_global_position_ok
            assert _until(lambda: tel.flight_mode() == FlightMode.POSCTL, 5)

            act.arm()
            assert _until(tel.armed, 5)

            # MAVSDK's canonical flow (its examples/offboard_*.py): one setpoint, then start at
            # once. Current PX4 grants OFFBOARD as soon as a setpoint arrived within
            # COM_OF_LOSS_T (offboardCheck.cpp); the stub must not be stricter.
            off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.75))
            off.start()   # raises OffboardError (COMMAND_DENIED) if the stub refused
            assert _until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5)
            assert _until(lambda: tel.position_velocity_ned().position.down_m < -3.0, 10), "no climb on thrust 0.75"
            assert tel.in_air()

            act.land()
            assert _until(lambda: tel.flight_mode() == FlightMode.LAND, 5)
            assert _until(lambda: not tel.armed(), 40), "not disarmed after landing"
            assert abs(tel.position_velocity_ned().position.down_m) < 0.5
        finally:
            m.destroy()
