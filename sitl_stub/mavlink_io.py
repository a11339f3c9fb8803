"""The I/O shell: UDP links like PX4 SITL's, message streams, and the real-time / lockstep loop.

Links (as PX4's px4-rc.mavlink starts them for instance 0):
  * companion ("onboard" mode): bound to local port 14580, sending to 127.0.0.1:14540;
  * GCS ("normal" mode): bound to local port 18570, sending to 127.0.0.1:14550.
Each link answers whoever last sent to its port (PX4 switches its UDP remote to the sender).
Messages are MAVLink 2 from system 1, component 1 (MAV_COMP_ID_AUTOPILOT1).

Streams are scheduled on simulation ticks (1/imu_rate s) per link and per message id, changed
by MAV_CMD_SET_MESSAGE_INTERVAL on the link the command arrived on (as PX4 does per instance).
The ArduPilot personality starts with every stream off (only HEARTBEAT), as ArduCopter does
until a GCS asks; REQUEST_DATA_STREAM is honoured there too.

Time: `Server.run()` paces ticks to the wall clock (x `speed`), or, with `lockstep`, advances
one tick per SET_ATTITUDE_TARGET received on the companion link. The clock holds at t = 0
until the companion link hears its client's first message (a HEARTBEAT goes out every 0.1 s
wall meanwhile, so a client can discover the vehicle): how long a client takes to start cannot
shift a lockstep run in simulation time.  From then until the first setpoint, and again after
a wall-clock timeout without one (counted in `lockstep_timeouts`, reported in
NAMED_VALUE_INT "LS_TMO" and on exit), it free-runs at `speed`, so a silent client never
freezes the vehicle. Sockets are non-blocking and waited on with select(); nothing sleeps.

GPS_RAW_INT follows the receiver's fixes (Server._gps_stream): PX4 sends only new fixes, at most
at the asked rate; ArduPilot sends at the asked rate, repeating the newest fix (docs/gps.md).
ESTIMATOR_STATUS (PX4) reports whether the estimator fuses the GPS. MAV_CMD_INJECT_FAILURE goes
unanswered on PX4, as on PX4 SIH.

Fault effects on links (packet loss %, added latency) come from the simulation's active faults,
with latency counted in simulation time (so lockstep runs stay reproducible).
"""
from __future__ import annotations

import bisect
import math
import random
import select
import socket
import struct
import sys
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Deque, Dict, List, Optional, Tuple

from pymavlink.dialects.v20 import common as mavlink

from .fastpack import Prepacked, packer, parse_datagram
from .missions import MissionStore, mission_current
from .params import MAV_PARAM_TYPE_INT32
from .sim import Simulation
from .vehicle import (
    MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_FAILED, MAV_RESULT_UNSUPPORTED, GRAVITY, as_int, euler_of,
    yaw_of,
)

Addr = Tuple[str, int]

# MAV_SYS_STATUS_SENSOR bits
S_GYRO = 1
S_ACCEL = 2
S_MAG = 4
S_BARO = 8
S_GPS = 32
S_RATE_CTL = 1024
S_ATT_STAB = 2048
S_YAW_POS = 4096
S_Z_CTL = 8192
S_XY_CTL = 16384
S_MOTORS = 32768
S_AHRS = 0x200000
S_BATTERY = 0x2000000
S_PREARM = 0x10000000

ID = mavlink  # shorthand for message ids below
HEARTBEAT = ID.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = ID.MAVLINK_MSG_ID_SYS_STATUS
EXTENDED_SYS_STATE = ID.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
HOME_POSITION = ID.MAVLINK_MSG_ID_HOME_POSITION
HIGHRES_IMU = ID.MAVLINK_MSG_ID_HIGHRES_IMU
LOCAL_POSITION_NED = ID.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = ID.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
ATTITUDE_QUATERNION = ID.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
ATTITUDE = ID.MAVLINK_MSG_ID_ATTITUDE
GPS_RAW_INT = ID.MAVLINK_MSG_ID_GPS_RAW_INT
BATTERY_STATUS = ID.MAVLINK_MSG_ID_BATTERY_STATUS
ATTITUDE_TARGET = ID.MAVLINK_MSG_ID_ATTITUDE_TARGET
HIL_STATE_QUATERNION = ID.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
SIM_STATE = ID.MAVLINK_MSG_ID_SIM_STATE    # ArduPilot SITL's ground truth (the ardupilot personality)
AUTOPILOT_VERSION = ID.MAVLINK_MSG_ID_AUTOPILOT_VERSION
VFR_HUD = ID.MAVLINK_MSG_ID_VFR_HUD
NAMED_VALUE_INT = ID.MAVLINK_MSG_ID_NAMED_VALUE_INT
ESTIMATOR_STATUS = ID.MAVLINK_MSG_ID_ESTIMATOR_STATUS
MISSION_CURRENT = ID.MAVLINK_MSG_ID_MISSION_CURRENT
MISSION_MESSAGES = ("MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_COUNT",
                    "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_CLEAR_ALL")   # served by missions.py
# broadcasts forwarded between the links (a companion's word to the GCS, its mission progress)
FORWARDED = ("STATUSTEXT", "MISSION_CURRENT", "MISSION_ITEM_REACHED")
MAV_CMD_INJECT_FAILURE = 420

# Default stream rates [Hz]: PX4 "onboard" (companion) and "normal" (GCS) instances.
PX4_COMPANION_STREAMS = {
    HEARTBEAT: 1.0, SYS_STATUS: 5.0, EXTENDED_SYS_STATE: 5.0, HOME_POSITION: 0.5,
    HIGHRES_IMU: 250.0, LOCAL_POSITION_NED: 50.0, GLOBAL_POSITION_INT: 50.0,
    ATTITUDE_QUATERNION: 50.0, GPS_RAW_INT: 5.0, BATTERY_STATUS: 1.0, ATTITUDE_TARGET: 50.0,
}
PX4_GCS_STREAMS = {
    HEARTBEAT: 1.0, SYS_STATUS: 1.0, EXTENDED_SYS_STATE: 1.0, HOME_POSITION: 0.5,
    LOCAL_POSITION_NED: 10.0, GLOBAL_POSITION_INT: 10.0, ATTITUDE_QUATERNION: 10.0,
    ATTITUDE: 10.0, GPS_RAW_INT: 1.0, BATTERY_STATUS: 0.5, VFR_HUD: 4.0, MISSION_CURRENT: 1.0,
}
ARDUPILOT_STREAMS = {HEARTBEAT: 1.0}  # everything else is 0 until requested
STREAMABLE = (HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION, HIGHRES_IMU,
              LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE_QUATERNION, ATTITUDE, GPS_RAW_INT,
              BATTERY_STATUS, ATTITUDE_TARGET, HIL_STATE_QUATERNION, VFR_HUD, ESTIMATOR_STATUS, SIM_STATE,
              MISSION_CURRENT)

# REQUEST_DATA_STREAM groups as ArduCopter maps them (GCS_MAVLink streams), reduced to ours.
DATA_STREAM_GROUPS = {
    1: (HIGHRES_IMU,),                               # RAW_SENSORS
    2: (SYS_STATUS, GPS_RAW_INT, BATTERY_STATUS, MISSION_CURRENT),    # EXTENDED_STATUS
    6: (LOCAL_POSITION_NED, GLOBAL_POSITION_INT),    # POSITION
    10: (ATTITUDE, ATTITUDE_QUATERNION),             # EXTRA1
    11: (VFR_HUD,),                                  # EXTRA2
    12: (EXTENDED_SYS_STATE, HOME_POSITION),         # EXTRA3
}

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_GET_MESSAGE_INTERVAL = 510
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_GET_HOME_POSITION = 410
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

# PX4 v1.15.0 release: major<<24 | minor<<16 | patch<<8 | FIRMWARE_VERSION_TYPE_OFFICIAL(255)
PX4_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
ARDUPILOT_SW_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | 0  # 4.7.0-dev
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)


_PACK_IMU = packer(mavlink.MAVLink_highres_imu_message)
_PACK_LPOS = packer(mavlink.MAVLink_local_position_ned_message)


@dataclass
class ServerConfig:
    """Where to talk and how to pace; see `python -m sitl_stub --help`."""

    bind: str = "127.0.0.1"
    companion_port: int = 14580
    companion_remote: Addr = ("127.0.0.1", 14540)
    gcs_port: int = 18570
    gcs_remote: Addr = ("127.0.0.1", 14550)
    speed: float = 1.0
    lockstep: bool = False
    lockstep_timeout: float = 0.2   # wall s without a SET_ATTITUDE_TARGET -> free-run again
    duration: Optional[float] = None  # stop after this much simulation time (s)
    sysid: int = 1
    compid: int = 1
    verbose: bool = False
    signing_key: Optional[bytes] = None   # MAVLink 2 signing: sign everything, accept only signed


class _Sink:
    """pymavlink wants a file to write to; we take the bytes ourselves."""

    def write(self, b):  # pragma: no cover - never used (we call pack())
        pass


@dataclass
class LinkStats:
    sent: int = 0
    dropped_out: int = 0
    received: int = 0
    dropped_in: int = 0
    bad: int = 0


class Link:
    """One UDP MAVLink link: a bound socket, an encoder, a parser, loss and latency."""

    def __init__(self, name: str, bind: str, port: int, remote: Addr, sysid: int, compid: int, seed: int,
                 signing_key: Optional[bytes] = None):
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self.sock.bind((bind, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.remote: Addr = remote
        self.mav = mavlink.MAVLink(_Sink(), srcSystem=sysid, srcComponent=compid)
        self.parser = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser.robust_parsing = True
        if signing_key:
            # As PX4 with MAV_SIGN_CFG set: outgoing messages signed, unsigned or wrongly signed
            # incoming ones dropped (counted in stats.bad).  Timestamps: 10 us since 2015-01-01.
            stamp = int((time.time() - 1420070400) * 100_000)
            for m in (self.mav, self.parser):
                m.signing.secret_key = bytes(signing_key)
                m.signing.link_id = 0
                m.signing.timestamp = stamp
            self.mav.signing.sign_outgoing = True
        self.rng = random.Random(f"link-{name}-{seed}")
        self.delayed: Deque[Tuple[float, int, bytes]] = deque()
        self._seq_out = 0
        self.loss_pct = 0.0
        self.latency_s = 0.0
        self.jitter_s = 0.0
        self.stats = LinkStats()
        self.heard = False

    def send(self, msg, t: float) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF  # pack() does not advance it; PX4 numbers every packet
        self.send_raw(buf, t)

    def send_raw(self, buf: bytes, t: float) -> None:
        """Send packed bytes (a forwarded message keeps its source ids) with loss, latency and
        jitter (a random extra delay; datagrams may overtake each other, as on a real network)."""
        if self.loss_pct > 0.0 and self.rng.random() * 100.0 < self.loss_pct:
            self.stats.dropped_out += 1
            return
        delay = self.latency_s
        if self.jitter_s > 0.0:
            delay += self.rng.random() * self.jitter_s
        if delay > 0.0 or self.delayed:
            self._seq_out += 1
            item = (t + delay, self._seq_out, buf)
            if not self.delayed or item >= self.delayed[-1]:
                self.delayed.append(item)
            else:
                bisect.insort(self.delayed, item)
            return
        self._sendto(buf)

    def _sendto(self, buf: bytes) -> None:
        try:
            self.sock.sendto(buf, self.remote)
            self.stats.sent += 1
        except OSError:  # nobody listening yet (ECONNREFUSED) or buffer full: UDP drops it
            self.stats.dropped_out += 1

    def flush(self, t: float) -> None:
        """Release delayed datagrams whose simulated latency has passed."""
        d = self.delayed
        while d and d[0][0] <= t + 1e-12:
            self._sendto(d.popleft()[2])

    def receive(self) -> List:
        """All messages waiting on the socket (non-blocking)."""
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if self.loss_pct > 0.0 and self.rng.random() * 100.0 < self.loss_pct:
                self.stats.dropped_in += 1
                continue
            self.remote = addr  # answer whoever sends to this port, as PX4 does
            self.heard = True
            try:
                msgs = parse_datagram(self.parser, data) or self.parser.parse_buffer(data)
            except Exception:
                self.stats.bad += 1
                continue
            for m in msgs or ():
                if m.get_type() == "BAD_DATA":
                    self.stats.bad += 1
                    continue
                self.stats.received += 1
                out.append(m)
        return out

    def close(self) -> None:
        self.sock.close()


class Streams:
    """Per-link message intervals in ticks; `due(tick)` lists the ids to send now.

    Intervals are kept as fractional tick counts with a running due time, so a rate that does
    not divide the IMU rate (100 Hz from 250 Hz) is met on average (ticks 2, 3, 2, 3, ...).
    """

    def __init__(self, rates_hz: Dict[int, float], imu_rate: int):
        self.imu_rate = imu_rate
        self.defaults = dict(rates_hz)
        self.period: Dict[int, float] = {}
        self.next_due: Dict[int, float] = {}
        self.tick = 0
        for mid, hz in rates_hz.items():
            self.set_rate(mid, hz)

    def set_rate(self, msg_id: int, hz: float) -> None:
        if hz <= 0:
            self.period.pop(msg_id, None)
            self.next_due.pop(msg_id, None)
            return
        self.period[msg_id] = max(1.0, self.imu_rate / float(hz))
        self.next_due[msg_id] = float(self.tick + 1)

    def set_interval_us(self, msg_id: int, interval_us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL param2: -1 off, 0 default, > 0 interval."""
        if interval_us < 0:
            self.set_rate(msg_id, 0.0)
        elif interval_us == 0:
            self.set_rate(msg_id, self.defaults.get(msg_id, 0.0))
        else:
            self.set_rate(msg_id, 1e6 / interval_us)

    def interval_us(self, msg_id: int) -> int:
        p = self.period.get(msg_id)
        return -1 if p is None else int(round(p * 1e6 / self.imu_rate))

    def due(self, tick: int) -> List[int]:
        self.tick = tick
        out = []
        nd = self.next_due
        for mid, p in self.period.items():
            if mid == GPS_RAW_INT:     # follows the fixes: Server._gps_stream
                continue
            if tick + 1e-9 >= nd[mid]:
                out.append(mid)
                n = nd[mid] + p
                nd[mid] = n if n > tick else tick + p
        return out


class Server:
    """The SITL process: a Simulation and two Links, paced by the wall clock or lockstep."""

    def __init__(self, sim: Simulation, cfg: ServerConfig = ServerConfig(), log: Callable[[str], None] = None):
        self.sim = sim
        self.cfg = cfg
        self.v = sim.vehicle
        self.ardupilot = sim.cfg.autopilot == "ardupilot"
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        seed = sim.cfg.seed
        key = cfg.signing_key
        self.companion = Link("companion", cfg.bind, cfg.companion_port, cfg.companion_remote, cfg.sysid, cfg.compid,
                              seed, signing_key=key)
        self.gcs = Link("gcs", cfg.bind, cfg.gcs_port, cfg.gcs_remote, cfg.sysid, cfg.compid, seed, signing_key=key)
        self.links = (self.companion, self.gcs)
        rate = sim.cfg.imu_rate
        if self.ardupilot:
            self.streams = {self.companion: Streams(ARDUPILOT_STREAMS, rate), self.gcs: Streams(ARDUPILOT_STREAMS, rate)}
        else:
            comp = dict(PX4_COMPANION_STREAMS)
            comp[HIGHRES_IMU] = min(comp[HIGHRES_IMU], float(rate))
            self.streams = {self.companion: Streams(comp, rate), self.gcs: Streams(PX4_GCS_STREAMS, rate)}
        if cfg.lockstep:
            for s in self.streams.values():
                s.set_rate(NAMED_VALUE_INT, 1.0)
        self.lockstep_engaged = False
        self.missions = MissionStore(ardupilot=self.ardupilot)    # missions.py: on every link
        self.lockstep_steps = 0
        self.lockstep_timeouts = 0
        self._last_lockstep_wall = 0.0
        self.running = True
        self._after_ack: List[Callable[[], None]] = []
        self._texts_sent = 0
        self._boot_wall = time.monotonic()
        self._home_announced = None
        self._gps_sent: Dict[Link, Tuple[int, object]] = {}   # link -> (tick, fix) of the last GPS_RAW_INT

    # ----- message builders ------------------------------------------------------------------
    def _sensor_bits(self) -> Tuple[int, int, int]:
        sim, f = self.sim, self.sim.faults
        present = (S_GYRO | S_ACCEL | S_MAG | S_BARO | S_GPS | S_RATE_CTL | S_ATT_STAB | S_YAW_POS
                   | S_Z_CTL | S_XY_CTL | S_MOTORS | S_AHRS | S_BATTERY | S_PREARM)
        enabled = present
        health = present
        if f.imu_dropped:
            health &= ~(S_GYRO | S_ACCEL | S_AHRS)
        if f.gps_lost:
            health &= ~S_GPS
        if not sim.position_valid:
            health &= ~(S_XY_CTL | S_GPS)
        if not self.v.armable():
            health &= ~S_PREARM
        return present, enabled, health

    def build(self, link: Link, mid: int):
        sim, v, mav = self.sim, self.v, link.mav
        if mid == HEARTBEAT:
            base, custom, status = v.heartbeat()
            return mav.heartbeat_encode(v.mav_type, v.autopilot, base, custom, status)
        if mid == SYS_STATUS:
            pr, en, he = self._sensor_bits()
            return mav.sys_status_encode(pr, en, he, 250, int(sim.battery_voltage * 1000), int(sim.current_a * 100),
                                         int(math.ceil(sim.battery_remaining * 100)), 0, 0, 0, 0, 0, 0)
        if mid == EXTENDED_SYS_STATE:
            return mav.extended_sys_state_encode(0, v.landed_state)
        if mid == HOME_POSITION:
            if not v.home_set:
                return None
            lat, lon, alt = sim.geodetic(v.home)
            h = v.home
            return mav.home_position_encode(int(lat * 1e7), int(lon * 1e7), int(alt * 1000), h[0], h[1], h[2],
                                            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, sim.time_usec)
        if mid == HIGHRES_IMU:
            s = sim.imu
            if s is None:
                return None
            fields = sim.imu_fields_pending
            sim.imu_fields_pending = 0
            mag = s.mag
            if self.ardupilot and v.params.get("SIM_MAG_QUIRK", 0):
                # ArduPilot's quirk: milligauss scaled by 1000 again (docs/ardupilot.md: ~2.2e5).
                mag = (mag[0] * 1e6, mag[1] * 1e6, mag[2] * 1e6)
            args = (s.time_usec, s.acc[0], s.acc[1], s.acc[2], s.gyro[0], s.gyro[1], s.gyro[2],
                    mag[0], mag[1], mag[2], s.abs_pressure, s.diff_pressure, s.pressure_alt, s.temperature, fields, 0)
            buf = _PACK_IMU(mav, *args) if _PACK_IMU is not None else None  # same bytes, ~4x cheaper
            return Prepacked(buf) if buf is not None else mav.highres_imu_encode(*args)
        if mid == LOCAL_POSITION_NED:
            if not sim.lpos_published:
                return None
            if self.ardupilot and not v.ekf_origin(sim.t):
                return None
            p, vel = sim.est_p, sim.est_v
            args = (sim.time_boot_ms, p[0], p[1], p[2], vel[0], vel[1], vel[2])
            buf = _PACK_LPOS(mav, *args) if _PACK_LPOS is not None else None
            return Prepacked(buf) if buf is not None else mav.local_position_ned_encode(*args)
        if mid == GLOBAL_POSITION_INT:
            if self.ardupilot and v.gps_fix(sim.t) and not sim.horizontal_aiding and sim.gps is not None:
                # ArduCopter without a horizontal source (docs/gps.md): GLOBAL_POSITION_INT goes
                # on, lat/lon the GPS's (its AHRS falls back to it), altitude the estimate's
                fx = sim.gps
                lat, lon, _ = sim.geodetic(fx.p)
                _, _, alt = sim.geodetic(sim.est_p)
                hdg = int(math.degrees(yaw_of(sim.plant.quat)) % 360.0 * 100)
                return mav.global_position_int_encode(sim.time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                      int(round(alt * 1000)), int(round(-(sim.est_p[2] - v.home[2]) * 1000)),
                                                      int(fx.v[0] * 100), int(fx.v[1] * 100), int(sim.est_v[2] * 100), hdg)
            if self.ardupilot and not (v.gps_fix(sim.t) and sim.position_valid):
                # ArduCopter before its GPS fix (real SITL, docs/ardupilot.md): lat = lon = 0
                return mav.global_position_int_encode(sim.time_boot_ms, 0, 0, 0, 0, 0, 0, 0, 65535)
            if not sim.lpos_published:
                return None
            p, vel = sim.est_p, sim.est_v
            lat, lon, alt = sim.geodetic(p)
            hdg = int(math.degrees(yaw_of(sim.plant.quat)) % 360.0 * 100)
            return mav.global_position_int_encode(sim.time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                  int(round(alt * 1000)), int(round(-(p[2] - v.home[2]) * 1000)),
                                                  int(vel[0] * 100), int(vel[1] * 100), int(vel[2] * 100), hdg)
        if mid == ATTITUDE_QUATERNION:
            q, w = sim.plant.quat, sim.plant.omega
            return mav.attitude_quaternion_encode(sim.time_boot_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0] * 4)
        if mid == ATTITUDE:
            r, p_, y = euler_of(sim.plant.quat)
            w = sim.plant.omega
            return mav.attitude_encode(sim.time_boot_ms, r, p_, y, w[0], w[1], w[2])
        if mid == GPS_RAW_INT:
            fx = sim.gps
            if self.ardupilot and not v.gps_fix(sim.t):   # as the real SITL before its fix: no GPS
                return mav.gps_raw_int_encode(0, 0, 0, 0, 0, 65535, 65535, 0, 65535, 0)
            if sim.faults.gps_lost or fx is None:
                return mav.gps_raw_int_encode(sim.time_usec, 1, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
            lat, lon, alt = sim.geodetic(fx.p)
            vel = math.hypot(fx.v[0], fx.v[1])
            cog = int(math.degrees(math.atan2(fx.v[1], fx.v[0])) % 360.0 * 100) if vel > 0.1 else 65535
            # eph / epv carry HDOP / VDOP x 100 on both stacks; h_acc / v_acc the accuracies [mm]
            eph = fx.hdop if fx.hdop is not None else fx.eph
            epv = fx.vdop if fx.vdop is not None else fx.epv
            return mav.gps_raw_int_encode(fx.time_usec, fx.fix_type, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                          int(round(alt * 1000)), min(65535, int(round(eph * 100))),
                                          min(65535, int(round(epv * 100))), int(vel * 100), cog,
                                          fx.satellites_visible, int(round(alt * 1000)),
                                          int(round(fx.eph * 1000)), int(round(fx.epv * 1000)),
                                          int(round((fx.vel_acc or 0.0) * 1000)), 0, 0)
        if mid == ESTIMATOR_STATUS:      # PX4's EKF2 only (ArduPilot: EKF_STATUS_REPORT, not modelled)
            return None if self.ardupilot else self._estimator_status(mav)
        if mid == BATTERY_STATUS:
            cell = int(sim.battery_voltage / 4 * 1000)
            return mav.battery_status_encode(0, 0, 1, 2500, [cell] * 4 + [65535] * 6, int(sim.current_a * 100),
                                             int(sim.battery_mah), -1, int(math.ceil(sim.battery_remaining * 100)),
                                             0, 1, [0, 0, 0, 0], 0, 0)
        if mid == ATTITUDE_TARGET:
            a, sp = sim.actuation, v.sp
            q = sp.q if sp.kind == "attitude" else sim.plant.quat
            tm = 128 if sp.kind != "attitude" else 0
            return mav.attitude_target_encode(sim.time_boot_ms, tm, list(q), a.body_rate[0], a.body_rate[1],
                                              a.body_rate[2], a.thrust)
        if mid == SIM_STATE:
            if not self.ardupilot:
                return None          # PX4 has no SIM_STATE (its truth is HIL_STATE_QUATERNION)
            pl = sim.plant
            lat, lon, alt = sim.geodetic(pl.p)
            q, w, vv = pl.quat, pl.omega, pl.v
            r, p_, y = euler_of(q)
            f = pl.specific_force
            return mav.sim_state_encode(q[0], q[1], q[2], q[3], r, p_, y, f[0], f[1], f[2], w[0], w[1], w[2],
                                        lat, lon, alt, 0.0, 0.0, vv[0], vv[1], vv[2],
                                        int(round(lat * 1e7)), int(round(lon * 1e7)))
        if mid == HIL_STATE_QUATERNION:
            pl = sim.plant
            lat, lon, alt = sim.geodetic(pl.p)
            q, w, vv = pl.quat, pl.omega, pl.v
            f = pl.specific_force
            wind = pl.wind_velocity
            air = math.sqrt(sum((vv[i] - wind[i]) ** 2 for i in range(3)))
            mg = 1000.0 / GRAVITY
            return mav.hil_state_quaternion_encode(sim.time_usec, list(q), w[0], w[1], w[2], int(round(lat * 1e7)),
                                                   int(round(lon * 1e7)), int(round(alt * 1000)), int(vv[0] * 100),
                                                   int(vv[1] * 100), int(vv[2] * 100), int(air * 100), int(air * 100),
                                                   int(f[0] * mg), int(f[1] * mg), int(f[2] * mg))
        if mid == VFR_HUD:
            vv = sim.est_v
            hdg = int(math.degrees(yaw_of(sim.plant.quat)) % 360.0)
            return mav.vfr_hud_encode(math.hypot(vv[0], vv[1]), math.hypot(vv[0], vv[1]), hdg,
                                      int(sim.actuation.thrust * 100), sim.cfg.home[2] - sim.est_p[2], -vv[2])
        if mid == MISSION_CURRENT:
            ms = self.missions
            state = 2 if ms.stored.get(0) else 1          # MISSION_STATE_NOT_STARTED / NO_MISSION
            # ArduCopter's MISSION_CURRENT stops at mission_mode (GCS_Common.cpp send_mission_current)
            return mission_current(mav, ms.current, ms.total(), state, 0 if self.ardupilot else ms.mission_id,
                                   signed=self.cfg.signing_key is not None)
        if mid == NAMED_VALUE_INT:
            return mav.named_value_int_encode(sim.time_boot_ms, b"LS_TMO", self.lockstep_timeouts)
        if mid == AUTOPILOT_VERSION:
            sw = ARDUPILOT_SW_VERSION if self.ardupilot else PX4_SW_VERSION
            return mav.autopilot_version_encode(CAPABILITIES, sw, sw, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                0x26AC, 0x0011, 0x5354554253494D31)  # uid "STUBSIM1"
        return None

    def _estimator_status(self, mav):
        """ESTIMATOR_STATUS as PX4 SIH's EKF2 sends it (docs/gps.md): flags 1023 and small test
        ratios while the GPS is fused; without horizontal aiding flags 229 (attitude, vertical
        velocity and position, constant-position mode) on the ground, 101 once airborne, 37
        landed again, and NaN horizontal ratios."""
        sim = self.sim
        s = sim.sensors
        if sim.horizontal_aiding and sim.position_valid:
            acc = s.params.estimate_h_accuracy
            if acc is None:        # an idealised preset: no ESTIMATOR_STATUS, as before issue 18
                return None
            return mav.estimator_status_encode(sim.time_usec, 1023, 0.045, 0.03, 0.015, 0.05, 0.0, 0.0, acc, 0.35)
        # once it has flown the constant-position mode is gone: 101 in the air, 37 landed again,
        # and the accuracy it claims grows as 0.042 t^2 (measured: 1.4 m after 7 s, 95 m after 48 s)
        flags, acc = 229, 0.012
        if s.noaid_airborne:
            flags = 37 if sim.plant.on_ground else 101
            acc += 0.042 * (sim.t - s.noaid_airborne_t) ** 2
        return mav.estimator_status_encode(sim.time_usec, flags, math.nan, math.nan, 0.0013, 0.05, 0.0, 0.0, acc, 0.35)

    def send(self, link: Link, mid: int) -> bool:
        m = self.build(link, mid)
        if m is None:
            return False
        link.send(m, self.sim.t)
        return True

    # ----- one tick of simulation + streams ---------------------------------------------------
    def tick(self) -> None:
        sim = self.sim
        sim.tick()
        f = sim.faults
        tick = sim.ticks
        # ArduPilot sends HOME_POSITION on every link whenever its home is set (AP_AHRS::set_home)
        home = self.v.home if self.v.home_set else None
        announce = self.ardupilot and home is not None and home != self._home_announced
        if announce:
            self._home_announced = home
        imu_due = []
        for link in self.links:
            link.loss_pct = f.loss_pct.get(link.name, 0.0)
            link.latency_s = f.latency_s.get(link.name, 0.0)
            link.jitter_s = f.jitter_s.get(link.name, 0.0)
            for mid in self.streams[link].due(tick):
                if mid == HIGHRES_IMU:
                    imu_due.append(link)
                else:
                    self.send(link, mid)
            self._gps_stream(link, tick)
            if announce:
                self.send(link, HOME_POSITION)
        texts = self.v.pop_statustext()
        for st in texts:
            for link in self.links:
                link.send(link.mav.statustext_encode(st.severity, st.text.encode()[:50]), sim.t)
            if self.cfg.verbose:
                self.log(f"[{sim.t:8.3f}] {st.text}")
        # the IMU sample goes last: a client stepping on it has the rest of the tick before it
        # (in lockstep, what reaches its step then does not depend on how its reads fall)
        for link in self.links:
            if link in imu_due:
                self.send(link, HIGHRES_IMU)
            link.flush(sim.t)

    def _gps_stream(self, link: Link, tick: int) -> None:
        """GPS_RAW_INT at the asked interval, following the receiver's fixes (docs/gps.md).

        PX4 sends one only when a fix newer than the last one sent exists and the interval has
        passed (its stream sends on a uORB update): 8 Hz of SIH fixes give 7.94 Hz when 10 Hz is
        asked, each at once. ArduPilot sends at the asked rate whatever the GPS does, repeating
        the newest fix (5 Hz fixes, 10 Hz asked: each fix twice, the same time_usec); a new fix
        goes out as soon as half an interval has passed, so the copies keep their phase to the
        fixes (first copy 150-155 ms, its repeat 100 ms later, as measured).  Without a
        fix (GPS lost, ArduPilot before its fix) the no-fix message goes at the interval."""
        p = self.streams[link].period.get(GPS_RAW_INT)
        if p is None:
            return
        sim = self.sim
        last_tick, last_fix = self._gps_sent.get(link, (-10 ** 9, None))
        since = tick - last_tick
        fx = sim.gps
        no_fix = fx is None or sim.faults.gps_lost or (self.ardupilot and not self.v.gps_fix(sim.t))
        if no_fix:
            send = since + 1e-9 >= p
        elif fx is not last_fix:
            send = since + 1e-9 >= (0.5 * p if self.ardupilot else p)
        else:
            send = self.ardupilot and since + 1e-9 >= p
        if send:
            self.send(link, GPS_RAW_INT)
            self._gps_sent[link] = (tick, None if no_fix else fx)

    def lockstep_advance(self) -> None:
        """One IMU period per companion SET_ATTITUDE_TARGET: tick up to and including the next
        scheduled HIGHRES_IMU of the companion link (one tick when that stream is off), so a
        client answering each HIGHRES_IMU with one setpoint is never starved, whatever the
        HIGHRES_IMU rate relative to --imu-rate. An IMU dropout (fault) does not change the
        count; a sample the vehicle preset's loss model did not send (sensors.imu_loss_*,
        imu_stall_*) does: the simulation runs on to the next sample that is sent (at most 1 s
        of simulation time), so the client sees the gap in time stamps, as on the real stack,
        instead of a starved lockstep.
        """
        st = self.streams[self.companion]
        limit = self.sim.ticks + self.sim.cfg.imu_rate
        while True:
            due = st.next_due.get(HIGHRES_IMU)
            n = 1 if due is None else max(1, int(math.ceil(due - 1e-9)) - self.sim.ticks)
            for _ in range(n):
                self.tick()
            if due is None or self.sim.imu is not None or not self.sim.sensors.imu_lost \
                    or self.sim.ticks >= limit:
                return

    # ----- incoming ----------------------------------------------------------------------------
    def _for_us(self, m) -> bool:
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        return ts in (0, self.cfg.sysid) and tc in (0, self.cfg.compid)

    def ack(self, link: Link, m, cmd: int, result: int) -> None:
        link.send(link.mav.command_ack_encode(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()), self.sim.t)

    def forward(self, link: Link, m) -> None:
        """Forward like PX4's ``mavlink start -f`` (both SITL links have it): a message that is
        broadcast (no target), or addressed to another component of this system or to another
        system, goes out unchanged on the other links.  Limited to what a companion and a GCS
        exchange through the autopilot: STATUSTEXT (the companion telling the operator), its
        MISSION_CURRENT and MISSION_ITEM_REACHED (a plan view following its flight) and
        messages targeted at a component other than the autopilot (a GCS setpoint for the
        companion, component 191)."""
        typ = m.get_type()
        if typ in FORWARDED:
            pass
        elif hasattr(m, "target_component"):
            ts, tc = m.target_system, m.target_component
            if (ts == self.cfg.sysid and tc in (0, self.cfg.compid)) or ts == 0:
                return
        else:
            return
        buf = m.get_msgbuf()
        for other in self.links:
            if other is not link:
                other.send_raw(bytes(buf), self.sim.t)

    def handle(self, link: Link, m) -> bool:
        """Process one message; return True if it was a lockstep trigger (companion SAT)."""
        typ = m.get_type()
        sim, v = self.sim, self.v
        if typ in FORWARDED or getattr(m, "target_component", None) not in (None, 0, self.cfg.compid):
            self.forward(link, m)
        if self.cfg.verbose and typ not in ("SET_ATTITUDE_TARGET", "HEARTBEAT", "TIMESYNC"):
            self.log(f"[{sim.t:8.3f}] {link.name} <- {m}")
        if typ == "SET_ATTITUDE_TARGET":
            if self._for_us(m):
                v.on_attitude_target(sim.t, m.type_mask, tuple(m.q), (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate), m.thrust)
            return link is self.companion
        if typ == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(m):
                v.on_position_target_local(sim.t, m.type_mask, (m.x, m.y, m.z), (m.vx, m.vy, m.vz), m.yaw, m.yaw_rate, m.coordinate_frame)
            return False
        if typ in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(m):
                return False
            if typ == "COMMAND_LONG":
                params = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
            else:
                params = [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z]
            self._after_ack = []
            result = self.command(link, m.command, params)
            if result is None:          # unanswered, as the real stack leaves it (INJECT_FAILURE on PX4 SIH)
                return False
            self.ack(link, m, m.command, result)
            for fn in self._after_ack:  # requested messages follow their COMMAND_ACK
                fn()
            return False
        if typ in MISSION_MESSAGES:
            if self._for_us(m):
                home = sim.geodetic(v.home) if v.home_set else None
                for reply in self.missions.handle(link, m, link.mav, home):
                    link.send(reply, sim.t)
            return False
        if typ == "TIMESYNC":
            if m.tc1 == 0:
                link.send(link.mav.timesync_encode(int(sim.t * 1e9), m.ts1), sim.t)
            return False
        if typ == "PARAM_REQUEST_LIST":
            if self._for_us(m):
                for i, name, val, pt in v.params.items():
                    link.send(link.mav.param_value_encode(name.encode(), val, pt, len(v.params), i), sim.t)
            return False
        if typ == "PARAM_REQUEST_READ":
            if self._for_us(m):
                pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="ignore")
                name = pid.rstrip("\x00") if m.param_index < 0 else v.params.by_index(m.param_index)
                if name and name in v.params:
                    self._param_value(link, name)
            return False
        if typ == "PARAM_SET":
            if self._for_us(m):
                pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="ignore")
                name = pid.rstrip("\x00")
                if v.params.set(name, self._param_in(name, m.param_value, m.param_type)):
                    self._param_value(link, name)
            return False
        if typ == "REQUEST_DATA_STREAM" and self.ardupilot:
            if self._for_us(m):
                ids = sum((DATA_STREAM_GROUPS[k] for k in DATA_STREAM_GROUPS), ()) if m.req_stream_id == 0 \
                    else DATA_STREAM_GROUPS.get(m.req_stream_id, ())
                for mid in ids:
                    self.streams[link].set_rate(mid, m.req_message_rate if m.start_stop else 0)
            return False
        return False

    def _param_in(self, name: str, value: float, ptype: int) -> float:
        """A PARAM_SET value as the stack reads it.  PX4 clients (QGC, MAVSDK, a PX4-aware
        companion) pack an INT32 value bytewise into the float field (1 -> 1.4e-45); others send
        the number as a float (1 -> 1.0).  An INT32 parameter whose float is not a whole number
        is read bytewise, so both conventions set the same value."""
        if name in self.v.params and self.v.params.ptype(name) == MAV_PARAM_TYPE_INT32 and math.isfinite(value) \
                and value != int(value):
            return float(struct.unpack("<i", struct.pack("<f", value))[0])
        return value

    def _param_value(self, link: Link, name: str) -> None:
        p = self.v.params
        link.send(link.mav.param_value_encode(name.encode(), p[name], p.ptype(name), len(p), p.index(name)), self.sim.t)

    def command(self, link: Link, cmd: int, p: List[float]) -> int:
        streams = self.streams[link]
        if cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = as_int(p[0], -1)
            if mid not in STREAMABLE:
                # ArduCopter acknowledges every id (docs/ardupilot.md); PX4 refuses unknown streams.
                return MAV_RESULT_ACCEPTED if self.ardupilot else MAV_RESULT_DENIED
            streams.set_interval_us(mid, p[1])
            return MAV_RESULT_ACCEPTED
        if cmd == MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = as_int(p[0], -1)
            msg = link.mav.message_interval_encode(mid, streams.interval_us(mid))
            self._after_ack.append(lambda: link.send(msg, self.sim.t))
            return MAV_RESULT_ACCEPTED
        if cmd == MAV_CMD_REQUEST_MESSAGE:
            mid = as_int(p[0], -1)
            if mid in STREAMABLE or mid == AUTOPILOT_VERSION:
                msg = self.build(link, mid)
                if msg is None:
                    # e.g. HOME_POSITION before home is set: PX4 denies; ArduPilot accepts and
                    # sends nothing (GCS_MAVLINK::handle_command_request_message; measured)
                    return MAV_RESULT_ACCEPTED if self.ardupilot else MAV_RESULT_DENIED
                self._after_ack.append(lambda: link.send(msg, self.sim.t))
                return MAV_RESULT_ACCEPTED
            return MAV_RESULT_UNSUPPORTED
        if cmd == MAV_CMD_GET_HOME_POSITION:
            # both stacks: HOME_POSITION once home is set; before, ArduPilot answers FAILED
            # (measured on the real SITL), PX4 (a request for message 242) DENIED
            msg = self.build(link, HOME_POSITION)
            if msg is None:
                return MAV_RESULT_FAILED if self.ardupilot else MAV_RESULT_DENIED
            self._after_ack.append(lambda: link.send(msg, self.sim.t))
            return MAV_RESULT_ACCEPTED
        if cmd == MAV_CMD_INJECT_FAILURE and not self.ardupilot:
            # PX4 SIH (752ecd3d1b), SYS_FAILURE_EN 1 or not: the commander leaves the command to
            # "other parts of the system" and none handles the GPS: no COMMAND_ACK, GPS_RAW_INT
            # unchanged (measured: docs/gps.md).  The stub's own GPS faults: --fault gps_loss,
            # SIM_FLT_GPS_LOSS.
            return None
        if cmd == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            msg = self.build(link, AUTOPILOT_VERSION)
            self._after_ack.append(lambda: link.send(msg, self.sim.t))
            return MAV_RESULT_ACCEPTED
        return self.v.command(cmd, p, self.sim.t)

    def poll(self, timeout: float) -> None:
        """Wait up to `timeout` wall seconds for datagrams and process them all."""
        try:
            r, _, _ = select.select([l.sock for l in self.links], [], [], max(0.0, timeout))
        except InterruptedError:
            return
        for link in self.links:
            if link.sock in r:
                for m in link.receive():
                    try:
                        trigger = self.handle(link, m)
                    except Exception as e:  # a hostile or malformed message must not stop the vehicle
                        link.stats.bad += 1
                        if self.cfg.verbose:
                            self.log(f"[{self.sim.t:8.3f}] {link.name}: error handling {m.get_type()}: {e!r}")
                        trigger = False
                    if trigger and self.cfg.lockstep:
                        self.lockstep_engaged = True
                        self._last_lockstep_wall = time.monotonic()
                        self.lockstep_steps += 1
                        self.lockstep_advance()

    # ----- the loop ------------------------------------------------------------------------------
    def run(self) -> None:
        cfg, sim = self.cfg, self.sim
        period = sim.tick_s / max(cfg.speed, 1e-6)
        next_wall = time.monotonic()
        end_ticks = None if cfg.duration is None else int(round(cfg.duration / sim.tick_s))
        next_beacon = 0.0
        while self.running:
            if end_ticks is not None and sim.ticks >= end_ticks:
                break
            now = time.monotonic()
            if cfg.lockstep and not self.companion.heard:
                # Hold the clock until the client speaks; beacon so it can find us.
                if now >= next_beacon:
                    for link in self.links:
                        self.send(link, HEARTBEAT)
                        link.flush(sim.t)
                    next_beacon = now + 0.1
                self.poll(next_beacon - now)
                next_wall = time.monotonic()
                continue
            if self.lockstep_engaged:
                wait = self._last_lockstep_wall + cfg.lockstep_timeout - now
                if wait <= 0.0:
                    # Client silent: count it, free-run until its next setpoint.
                    self.lockstep_timeouts += 1
                    self.lockstep_engaged = False
                    self.v.text(4, "lockstep: no setpoint, free-running")
                    next_wall = now
                    continue
                self.poll(wait)
                continue
            self.poll(next_wall - now)
            if self.lockstep_engaged:
                continue
            now = time.monotonic()
            n = 0
            while now >= next_wall and n < 50:
                self.tick()
                next_wall += period
                n += 1
            if now - next_wall > 0.5:  # far behind (machine busy): do not try to catch up
                next_wall = now

    def stats_line(self) -> str:
        s = self.sim
        c, g = self.companion.stats, self.gcs.stats
        return (f"sitl_stub: t={s.t:.3f}s ticks={s.ticks} lockstep_steps={self.lockstep_steps} "
                f"lockstep_timeouts={self.lockstep_timeouts} companion sent={c.sent} recv={c.received} "
                f"gcs sent={g.sent} recv={g.received}")

    def close(self) -> None:
        for l in self.links:
            l.close()
