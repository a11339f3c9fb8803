"""Reference responders for the sense-to-act benchmark, each run as its own process.

    python -m bench.responders floor  --connect udpin:127.0.0.1:PORT
    python -m bench.responders mavsdk --connect udpin://0.0.0.0:PORT

floor:  bare pymavlink: block on the socket, parse each HIGHRES_IMU and answer at once with a
        SET_ATTITUDE_TARGET (no law, no logging, no event loop).  time_boot_ms carries the sample's time (time_usec // 1000).
mavsdk: the same loop written with MAVSDK (subscribe to the IMU, send set_attitude_rate on each
        sample).  MAVSDK fills time_boot_ms with its own clock, so the sample time (ms) is
        encoded in the yaw rate: yaw_deg_s = (ms % 100000) * 0.001 (exact after rounding).
"""
from __future__ import annotations

import argparse
import asyncio
import os
import sys

os.environ.setdefault("MAVLINK20", "1")


def floor(url: str) -> int:
    """The tightest pymavlink loop: block in recvfrom, parse, answer on the same socket.

    (``recv_match(blocking=True)`` would add pymavlink's own polling between datagrams, which
    is not the floor the daemon should be compared with.)
    """
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(url, source_system=1, source_component=191, dialect="common")
    mav, sock = conn.mav, conn.port
    sock.setblocking(True)
    while True:
        data, addr = sock.recvfrom(65536)
        for m in mav.parse_buffer(data) or ():
            if m.get_type() == "HIGHRES_IMU":
                out = mav.set_attitude_target_encode(int(m.time_usec // 1000), 1, 1, 128, [1.0, 0.0, 0.0, 0.0],
                                                     0.0, 0.0, 0.0, 0.5)
                sock.sendto(out.pack(mav), addr)


async def _mavsdk(url: str) -> None:
    # MAVSDK v4 (PyPI `mavsdk`) is the native binding: Mavsdk + plugins built on a System.
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.offboard import AttitudeRate, OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(url)
        system = await sdk.first_autopilot(timeout_s=-1)
        telemetry, offboard = TelemetryAsync(system), OffboardAsync(system)
        print("mavsdk connected", flush=True)
        async for imu in telemetry.subscribe_imu():
            ms = int(imu.timestamp_us // 1000)
            await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, (ms % 100000) * 0.001, 0.5))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.responders", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kind", choices=["floor", "mavsdk"])
    p.add_argument("--connect", required=True)
    a = p.parse_args(argv)
    try:
        if a.kind == "floor":
            return floor(a.connect)
        asyncio.run(_mavsdk(a.connect))
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
