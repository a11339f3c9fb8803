"""A synthetic flight, recorded through ``FlightRecorder`` exactly as the daemon records one.

Not a simulator of record (that is ``sitl_stub``): an *ideal* vehicle (body rates and thrust
followed instantly, no drag, no noise unless asked) flown by the real ``ObserverFreeController``
at 250 Hz, so a log exists to try ``vtol-offboard review`` / ``replay`` on before any SITL flight,
and so the tests have a flight whose recorded commands the replay must reproduce.

The law sees what the daemon would: float32 sensor values, the position held between
LOCAL_POSITION_NED samples (50 Hz).  The log holds what a real one holds: HEARTBEAT (PX4 custom modes, armed flag), HIGHRES_IMU,
LOCAL_POSITION_NED, ATTITUDE_QUATERNION, HIL_STATE_QUATERNION (truth), GLOBAL_POSITION_INT,
STATUSTEXT in; HEARTBEAT and SET_ATTITUDE_TARGET out; /controller/state per step (its target
the waypoint the reference is heading for); phase events.  Times as the daemon gives them: the
vehicle time (the flight's t) for the log_time, a wall clock t0_ns + t (+ 60 us for what the
step sends) for the publish_time.  Its metadata says ``"synthetic": "true"``.
"""
from __future__ import annotations

import math
import random
import struct

from ..gains import GRAVITY, Gains

PX4_OFFBOARD = 6 << 16
PX4_POSCTL = 3 << 16
PX4_AUTO_LOITER = (4 << 16) | (3 << 24)


def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _rotate(q, v):
    """R_mav v: body -> NED."""
    w, x, y, z = q
    p = _qmul(_qmul(q, (0.0, *v)), (w, -x, -y, -z))
    return p[1], p[2], p[3]


def _rotate_inv(q, v):
    w, x, y, z = q
    return _rotate((w, -x, -y, -z), v)


def _f32(v) -> tuple:
    """The values as a receiver decodes them from MAVLink's float32 fields."""
    return struct.unpack(f"<{len(v)}f", struct.pack(f"<{len(v)}f", *v))


def current_target(waypoints, t: float) -> tuple:
    """The waypoint the reference is heading for (or resting on) at t."""
    target = waypoints[0][1]
    for t_start, wp in waypoints[1:]:
        if t < t_start:
            break
        target = wp
    return tuple(target)


def shaped_reference(waypoints, t: float, speed: float = 2.0):
    """Piecewise-linear reference through (t_start, (n, e, d)) waypoints at ``speed`` m/s."""
    pos = waypoints[0][1]
    for t_start, target in waypoints[1:]:
        if t < t_start:
            break
        d = [b - a for a, b in zip(pos, target)]
        dist = math.sqrt(sum(c * c for c in d))
        travelled = min(speed * (t - t_start), dist)
        if travelled >= dist or dist == 0:
            pos = target
        else:
            pos = tuple(a + c * travelled / dist for a, c in zip(pos, d))
            break
    return tuple(pos)


DEFAULT_WAYPOINTS = [(0.0, (0.0, 0.0, 0.0)), (1.0, (0.0, 0.0, -5.0)), (8.0, (10.0, 5.0, -8.0)),
                     (22.0, (10.0, 5.0, -8.0))]


def record_synthetic_flight(log_dir: str, *, duration: float = 30.0, waypoints=None,
                            gains: Gains | None = None, r1=(0.2, 0.0, 0.45), seed: int = 0,
                            noise: float = 0.0, name: str | None = "synthetic-flight",
                            t0_ns: int = 1_700_000_000_000_000_000, imu_hz: int = 250) -> str:
    """Fly the ideal vehicle and record it; returns the .mcap path."""
    from pymavlink.dialects.v20 import common as mavlink

    from ..controller import InvalidMeasurement, ObserverFreeController
    from ..recording import FlightRecorder
    from ..thrust import ThrustModel

    rnd = random.Random(seed)
    gains = gains or Gains()
    waypoints = waypoints or DEFAULT_WAYPOINTS
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    cc = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    parser = mavlink.MAVLink(None)
    tm = ThrustModel(hover_thrust=0.5)
    meta = {"synthetic": "true", "gains": gains.__dict__, "r1": list(r1),
            "thrust": {"hover_thrust": 0.5, "model": "linear"},
            "note": "ideal-vehicle synthetic flight from vtol_offboard.review.synthetic"}
    rec = FlightRecorder(log_dir, metadata=meta, name=name)
    ctrl = ObserverFreeController(gains=gains, r1=r1)
    n1 = math.sqrt(sum(c * c for c in r1))
    r1n = tuple(c / n1 for c in r1)

    vt = None   # the vehicle time of the current step (None before the first sample)

    def rx(msg, t_ns):  # a message from the autopilot, as received: decoded from its bytes
        buf = msg.pack(ap)
        ap.seq = (ap.seq + 1) % 256  # as MAVLink.send would
        rec.mavlink_in(parser.decode(bytearray(buf)), t_ns, vt)

    def tx(msg, t_ns):
        msg.pack(cc)
        cc.seq = (cc.seq + 1) % 256
        rec.mavlink_out(msg, t_ns, vt)

    dt = 1.0 / imu_hz
    p, v, q = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], (1.0, 0.0, 0.0, 0.0)
    u_t = GRAVITY
    gyro = (0.0, 0.0, 0.0)
    steps = int(duration * imu_hz)
    pos_every = max(imu_hz // 50, 1)
    phase = None
    mode = PX4_POSCTL
    rx(ap.statustext_encode(6, b"synthetic vehicle ready"), t0_ns)
    for k in range(steps + 1):
        t = vt = k * dt
        t_ns = t0_ns + int(round(t * 1e9))
        new_phase = "takeoff" if t < waypoints[2][0] else "mission" if t < waypoints[-1][0] else "hold"
        if t >= 0.5 and mode != PX4_OFFBOARD:
            mode = PX4_OFFBOARD
            rec.event("info", "OFFBOARD accepted", t_ns, vt)
        if new_phase != phase:
            phase = new_phase
            rec.phase(phase, t_ns, vt)
        if k % imu_hz == 0:
            rx(ap.heartbeat_encode(2, 12, 128 | 1 | 8 | 16, mode, 4), t_ns)  # QUADROTOR, PX4, armed
            tx(cc.heartbeat_encode(18, 8, 0, 0, 4), t_ns)
        a_body = (0.0, 0.0, -u_t)
        b2 = _f32([c + noise * rnd.gauss(0, 0.05) for c in a_body])
        b1 = _f32([c + noise * rnd.gauss(0, 0.002) for c in _rotate_inv(q, r1n)])
        time_usec = int(round(t * 1e6)) + 1_000_000
        rx(ap.highres_imu_encode(time_usec, *b2, *gyro, *b1, 1013.25, 0.0, -p[2], 25.0,
                                 0b111111111), t_ns)
        if k % pos_every == 0:
            rx(ap.local_position_ned_encode(time_usec // 1000, *p, *v), t_ns)
            p_meas, v_meas = _f32(p), _f32(v)  # what the daemon would hold until the next one
            rx(ap.attitude_quaternion_encode(time_usec // 1000, *q, 0.0, 0.0, 0.0, [0, 0, 0, 0]), t_ns)
            rx(ap.hil_state_quaternion_encode(time_usec, list(q), 0.0, 0.0, 0.0,
                                              473_977_000 + int(p[0] * 90), 85_455_000 + int(p[1] * 132),
                                              int(488_000 - p[2] * 1000), int(v[0] * 100), int(v[1] * 100),
                                              int(v[2] * 100), 0, 0, 0, 0, 0), t_ns)
            if k % (pos_every * 5) == 0:
                rx(ap.global_position_int_encode(time_usec // 1000, 473_977_000 + int(p[0] * 90),
                                                 85_455_000 + int(p[1] * 132), int(488_000 - p[2] * 1000),
                                                 int(-p[2] * 1000), int(v[0] * 100), int(v[1] * 100),
                                                 int(v[2] * 100), 0), t_ns)
        p_ref = shaped_reference(waypoints, t)
        dt_step = dt
        try:
            cmd = ctrl.update(dt_step, p_meas, v_meas, b1, b2, p_ref, integrate=phase in ("mission", "hold"))
        except InvalidMeasurement as exc:
            rec.event("error", f"sample rejected: {exc}", t_ns, vt)
            continue
        thrust, sat = tm.normalised(cmd.thrust)
        rates = tuple(min(max(w, -4.0), 4.0) for w in cmd.body_rate)
        tx(cc.set_attitude_target_encode(time_usec // 1000, 1, 1, 128, [1.0, 0.0, 0.0, 0.0],
                                         *rates, thrust), t_ns + 60_000)
        rec.controller_state({"cmd": cmd, "p": p_meas, "v": v_meas, "b1": b1, "b2": b2,
                              "p_ref": p_ref, "target": current_target(waypoints, t), "thrust": thrust,
                              "sat_thrust": sat, "sat_rate": rates != tuple(cmd.body_rate),
                              "imu_time_usec": time_usec, "latency": 60e-6 + 20e-6 * rnd.random(),
                              "phase": phase, "integrate": phase in ("mission", "hold")}, t_ns + 60_000, vt)
        # the ideal vehicle follows the command exactly over the next interval
        u_t = tm.acceleration(thrust)
        wx, wy, wz = gyro = rates
        ang = math.sqrt(wx * wx + wy * wy + wz * wz) * dt
        if ang > 0:
            s = math.sin(ang / 2) / (ang / dt)
            q = _qmul(q, (math.cos(ang / 2), wx * s, wy * s, wz * s))
            nq = math.sqrt(sum(c * c for c in q))
            q = tuple(c / nq for c in q)
        f = _rotate(q, (0.0, 0.0, -u_t))
        acc = (f[0], f[1], f[2] + GRAVITY)
        for i in range(3):
            p[i] += v[i] * dt + 0.5 * acc[i] * dt * dt
            v[i] += acc[i] * dt
    vt = duration
    rx(ap.statustext_encode(6, b"synthetic flight complete"), t0_ns + int(duration * 1e9))
    rec.close()
    return rec.path
