"""The vehicle side of the sense-to-act benchmark: a fake autopilot on a UDP socket.

It sends HEARTBEAT (1 Hz, a PX4 quadrotor that arms and enters the PX4 mode it is asked for,
so the daemon's flight sequence runs as on a vehicle), HIGHRES_IMU at a fixed rate with
time_usec = sample time, LOCAL_POSITION_NED, GLOBAL_POSITION_INT and HOME_POSITION, acknowledges
every COMMAND_LONG, and waits with select() (never a sleep) until the next sample is due, so an answer
is timestamped the moment it arrives.  Each SET_ATTITUDE_TARGET is paired with the sample it
answers by a decoder (time_boot_ms, or an encoding in the rates for clients that own that field).
"""
from __future__ import annotations

import math
import os
import select
import socket
import statistics
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

PX4_OFFBOARD_CUSTOM_MODE = 6 << 16
BASE_MODE_ARMED_OFFBOARD = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)


PAIRING_MODULUS_MS = 100_000  # sample times are paired modulo 100 s (longer than any run)
GRAVITY = 9.80665
HOVER_THRUST = 0.5            # the fake's thrust curve: specific force g x thrust / HOVER_THRUST
CLIMB_M_S = 0.5               # ... and it climbs at this speed while the thrust is above the hover
CLIMB_MAX_M = 1.0             # ... up to this height above where it stood


def decode_time_boot_ms(m) -> int:
    return int(m.time_boot_ms) % PAIRING_MODULUS_MS


def decode_yaw_rate_ms(m) -> int:
    return int(round(math.degrees(m.body_yaw_rate) * 1000.0)) % PAIRING_MODULUS_MS


@dataclass
class LatencyResult:
    rate_hz: float
    duration_s: float
    sent: int
    latencies_us: list = field(default_factory=list)

    @property
    def answered(self) -> int:
        return len(self.latencies_us)

    @property
    def unanswered(self) -> int:
        return self.sent - self.answered

    def pct(self, q: float) -> float:
        xs = sorted(self.latencies_us)
        if not xs:
            return float("nan")
        return xs[min(len(xs) - 1, int(round(q / 100.0 * (len(xs) - 1))))]

    @property
    def p50(self):
        return statistics.median(self.latencies_us) if self.latencies_us else float("nan")

    @property
    def p99(self):
        return self.pct(99)

    @property
    def max(self):
        return max(self.latencies_us) if self.latencies_us else float("nan")


class FakeVehicle:
    """A UDP endpoint that sends to ``peer`` (the responder's udpin port) and hears its answers."""

    def __init__(self, peer: tuple[str, int], *, mag_gauss=(0.2, 0.0, 0.45)):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.peer = peer
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.mag = mag_gauss
        self._boot = time.perf_counter()
        self.armed = False
        self.custom_mode = 3 << 16  # POSCTL until asked for another mode
        self.t_us = 1_000_000_000   # the vehicle's sensor clock, continuous across phases
        # the daemon's take-off looks for lift-off on two signals (vtol_offboard/takeoff.py): the
        # specific force above g and a climb.  A fake that never moved failed every take-off after
        # its 8.8 s ramp, and the daemon stopped commanding: 12,499 of 15,000 samples unanswered.
        self.thrust = 0.0
        self.z0 = -5.0
        self.z = self.z0
        self.vz = 0.0
        self._pos_ms = None

    @property
    def offboard(self) -> bool:
        return self.armed and (self.custom_mode >> 16) & 0xFF == 6

    def _command(self, msg) -> None:
        if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 > 0.5
        elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            self.custom_mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
        self.send(self.mav.command_ack_encode(msg.command, mavlink.MAV_RESULT_ACCEPTED))

    def close(self):
        self.sock.close()

    def send(self, msg) -> None:
        try:
            self.sock.sendto(msg.pack(self.mav), self.peer)
        except OSError:
            pass  # responder not up yet: the datagram is lost, as on a real link

    def heartbeat(self):
        base = BASE_MODE_ARMED_OFFBOARD if self.armed else mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                            base, self.custom_mode,
                                            mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY))
        lat, lon = 473977418, 85455938
        self.send(self.mav.home_position_encode(lat, lon, 488000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0))
        self.send(self.mav.global_position_int_encode(self._ms(), lat, lon, 493000, 5000, 0, 0, 0, 0))
        self.send(self.mav.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR if self.armed
                                                     else mavlink.MAV_LANDED_STATE_ON_GROUND))

    def _ms(self) -> int:
        return int((time.perf_counter() - self._boot) * 1000)

    def specific_force(self) -> float:
        """-zacc, m/s^2: g on the ground or below the hover thrust, g x thrust / hover above it."""
        return GRAVITY * max(1.0, self.thrust / HOVER_THRUST) if self.armed else GRAVITY

    def imu(self, time_usec: int):
        m = self.mag
        self.send(self.mav.highres_imu_encode(time_usec, 0.0, 0.0, -self.specific_force(), 0.0, 0.0, 0.0,
                                              m[0], m[1], m[2], 1013.0, 0.0, 0.0, 25.0, 0x1FF))

    def local_position(self, time_boot_ms: int):
        dt = 0.0 if self._pos_ms is None else max(0.0, (time_boot_ms - self._pos_ms) * 1e-3)
        self._pos_ms = time_boot_ms
        climbing = self.armed and self.thrust > HOVER_THRUST and self.z > self.z0 - CLIMB_MAX_M
        self.vz = -CLIMB_M_S if climbing else 0.0
        self.z = max(self.z0 - CLIMB_MAX_M, self.z + self.vz * dt)
        self.send(self.mav.local_position_ned_encode(time_boot_ms, 0.0, 0.0, self.z, 0.0, 0.0, self.vz))

    def receive(self):
        """Parse whatever is waiting; yield messages."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            try:
                msgs = self.parser.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            for msg in msgs:
                if msg.get_type() == "COMMAND_LONG":
                    self._command(msg)
                elif msg.get_type() == "SET_ATTITUDE_TARGET" and math.isfinite(msg.thrust):
                    self.thrust = msg.thrust
                yield msg

    def warm_up(self, seconds: float, until=None) -> bool:
        """Heartbeats, a 250 Hz IMU and position until ``until(self, msg)`` holds (or time is up).

        Answers to these samples are never paired: only ``measure`` records send times.
        """
        end = time.perf_counter() + seconds
        next_hb = 0.0
        next_imu = time.perf_counter()
        while time.perf_counter() < end:
            now = time.perf_counter()
            if now >= next_hb:
                self.heartbeat()
                next_hb = now + 0.25
            if now >= next_imu:  # paced by the wall clock: the sensor clock must not race ahead
                self.t_us += 4000
                self.imu(self.t_us)
                self.local_position(self.t_us // 1000)
                next_imu += 0.004
            select.select([self.sock], [], [], max(0.0, min(next_imu, next_hb) - time.perf_counter()))
            for msg in self.receive():
                if until is not None and until(self, msg):
                    return True
        return until is None

    def measure(self, rate_hz: float, duration_s: float, decode, *, position_hz: float = 50.0,
                grace_s: float = 0.5) -> LatencyResult:
        """Send ``rate_hz`` IMU samples for ``duration_s``; pair answers by ``decode(msg) -> ms``."""
        period = 1.0 / rate_hz
        period_us = int(round(period * 1e6))
        t0_us = self.t_us + period_us
        sent_at: dict[int, float] = {}
        result = LatencyResult(rate_hz, duration_s, 0)
        clock = time.perf_counter
        start = clock()
        n_total = int(duration_s * rate_hz)
        next_hb = start
        next_pos = start
        k = 0
        end = start + duration_s + grace_s
        while True:
            now = clock()
            if k < n_total and now >= start + k * period:
                t_us = t0_us + k * period_us
                self.t_us = t_us
                sent_at[(t_us // 1000) % PAIRING_MODULUS_MS] = clock()
                self.imu(t_us)
                result.sent += 1
                k += 1
            if now >= next_pos and k < n_total:
                self.local_position(self.t_us // 1000)
                next_pos += 1.0 / position_hz
            if now >= next_hb:
                self.heartbeat()
                next_hb += 1.0
            if now >= end:
                break
            wake = start + k * period if k < n_total else end
            timeout = max(0.0, min(wake, next_hb) - clock())
            r, _, _ = select.select([self.sock], [], [], timeout)
            if r:
                arrived = clock()
                for msg in self.receive():
                    if msg.get_type() != "SET_ATTITUDE_TARGET":
                        continue
                    t_sent = sent_at.pop(decode(msg), None)
                    if t_sent is not None:
                        result.latencies_us.append((arrived - t_sent) * 1e6)
        return result
