"""Measure the raw GPS and the barometer of a real stack, against its simulator's truth (issue 18).

    python -m bench.measure_gps --kind px4 [--instance 1] [--json out.json] [--raw rec.json.gz]
    python -m bench.measure_gps --kind arducopter --instance 1 --json out.json
    python -m bench.measure_gps --analyse rec.json.gz --json out.json     # re-analyse a recording

Progress lines on stderr; the numbers (JSON) on stdout or in ``--json``.

What it does, on one fresh instance of the stack (``bench/real_stacks.py``):
1. asks GPS_RAW_INT (24) at 10 Hz, HIGHRES_IMU (105) at 100 Hz, the truth (PX4 SIH:
   HIL_STATE_QUATERNION 115; ArduCopter: SIM_STATE 108) at 50 Hz, LOCAL_POSITION_NED,
   GLOBAL_POSITION_INT, ATTITUDE, ESTIMATOR_STATUS (PX4) / EKF_STATUS_REPORT (ArduCopter);
2. **rest**: records on the ground (after the fix) for ``--rest`` s;
3. **flight**: the stack's own position controller (PX4 OFFBOARD position setpoints,
   ArduCopter GUIDED + NAV_TAKEOFF) climbs to 8 m, hovers, flies a setpoint moving at 5 m/s to
   (20, 0, -8) about the start and back, hovers, lands;
4. **no position** experiments after landing:
   PX4: ``SYS_FAILURE_EN = 1``, MAV_CMD_INJECT_FAILURE(GPS, OFF) then (GPS, OK); then
   ``EKF2_GPS_CTRL = 0``: what LOCAL_POSITION_NED / GLOBAL_POSITION_INT / ESTIMATOR_STATUS show,
   and whether AUTO.LOITER and arming are accepted;
   ArduCopter: ``EK3_SRC1_POSXY = EK3_SRC1_VELXY = 0``: the same messages (EKF_STATUS_REPORT),
   arming in GUIDED (the refusal text), LOITER, then GUIDED_NOGPS (20) with GUID_OPTIONS = 8:
   arming, SET_ATTITUDE_TARGET (thrust above hover: does it climb), LAND (9), disarm.

Every message is stamped on arrival (``time.monotonic()``): PX4 SIH's HIL_STATE_QUATERNION has
time_usec 0 and SIM_STATE has no time at all, so the comparison is "what the companion sees
when": GPS and truth both cross the same link.  The analysis (``analyse``) is pure: the latency
is the shift of the truth (interpolated at arrival - lag) that best explains the GPS position
(resp. velocity from vel/cog) while moving faster than 1 m/s.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import gzip
import json
import math
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
LEG = (20.0, 0.0)           # north, east of the start, at ALT
ALT = 8.0
SPEED = 5.0
KEEP = {
    "GPS_RAW_INT": ("time_usec", "fix_type", "lat", "lon", "alt", "eph", "epv", "vel", "cog",
                    "satellites_visible", "h_acc", "v_acc", "vel_acc", "hdg_acc"),
    "HIGHRES_IMU": ("time_usec", "abs_pressure", "pressure_alt", "temperature", "fields_updated", "zacc"),
    "HIL_STATE_QUATERNION": ("lat", "lon", "alt", "vx", "vy", "vz"),
    "SIM_STATE": ("lat_int", "lon_int", "alt", "vn", "ve", "vd"),
    "LOCAL_POSITION_NED": ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"),
    "GLOBAL_POSITION_INT": ("time_boot_ms", "lat", "lon", "alt", "relative_alt", "vx", "vy", "vz"),
    "ESTIMATOR_STATUS": ("flags", "pos_horiz_ratio", "vel_ratio", "pos_vert_ratio", "pos_horiz_accuracy"),
    "EKF_STATUS_REPORT": ("flags", "velocity_variance", "pos_horiz_variance", "pos_vert_variance"),
    "HEARTBEAT": ("base_mode", "custom_mode", "system_status"),
    "COMMAND_ACK": ("command", "result"),
    "STATUSTEXT": ("severity", "text"),
    "PARAM_VALUE": ("param_id", "param_value", "param_type"),
    "ATTITUDE_TARGET": ("time_boot_ms", "body_roll_rate", "thrust"),
    "EXTENDED_SYS_STATE": ("landed_state",),
    "GPS_GLOBAL_ORIGIN": ("latitude", "longitude", "altitude"),
    "SYSTEM_TIME": ("time_boot_ms",),
    "ATTITUDE": ("time_boot_ms", "roll", "pitch", "yaw"),
}


def _progress(text: str) -> None:
    print(f"[measure_gps] {text}", file=sys.stderr, flush=True)


# ====================================================================== recording (shell)
class Rec:
    def __init__(self, conn, sysid):
        self.conn, self.sysid = conn, sysid
        self.t0 = time.monotonic()
        self.msgs: dict = {k: [] for k in KEEP}
        self.marks: list = []         # (t, label)
        self.last: dict = {}
        self._hb = 0.0
        self.setpoint = None          # callable -> None, called every 50 ms
        self._sp_t = 0.0

    def now(self):
        return time.monotonic() - self.t0

    def mark(self, label):
        self.marks.append((self.now(), label))
        _progress(f"{self.now():7.1f} s  {label}")

    def pump(self, timeout=0.01):
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        while m is not None:
            self._one(m)
            m = self.conn.recv_match(blocking=False)
        t = time.monotonic()
        if t - self._hb >= 1.0:
            self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)
            self._hb = t
        if self.setpoint is not None and t - self._sp_t >= 0.05:
            self.setpoint()
            self._sp_t = t

    def _one(self, m):
        typ = m.get_type()
        if typ not in KEEP or m.get_srcSystem() != self.sysid:
            return
        if typ == "HEARTBEAT" and m.get_srcComponent() != 1:
            return
        d = {"t": self.now()}
        for f in KEEP[typ]:
            v = getattr(m, f, None)
            if isinstance(v, bytes):
                v = v.decode("utf-8", "replace")
            if isinstance(v, str):
                v = v.rstrip("\x00")
            if isinstance(v, float) and not math.isfinite(v):
                v = None if math.isnan(v) else str(v)
            d[f] = v
        self.msgs[typ].append(d)
        self.last[typ] = d
        if typ == "STATUSTEXT":
            _progress(f"{self.now():7.1f} s  STATUSTEXT {d['text']!r}")
        if typ == "COMMAND_ACK":
            _progress(f"{self.now():7.1f} s  COMMAND_ACK {d['command']} -> {d['result']}")

    def run(self, seconds, until=None, every=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.pump()
            if every:
                every()
            if until is not None and until():
                return True
        return until is None

    @property
    def armed(self):
        hb = self.last.get("HEARTBEAT")
        return bool(hb and hb["base_mode"] & 128)

    @property
    def mode(self):
        hb = self.last.get("HEARTBEAT")
        return hb["custom_mode"] if hb else None

    def pos(self):
        lp = self.last.get("LOCAL_POSITION_NED")
        return None if lp is None else np.array([lp["x"], lp["y"], lp["z"]])


def _cmd(rec, command, *params):
    p = list(params) + [0.0] * (7 - len(params))
    rec.conn.mav.command_long_send(rec.sysid, 1, command, 0, *p)


def _arm_tries(rec, tries: int, wait_s: float) -> list:
    """Arm up to ``tries`` times, ``wait_s`` apart, until armed; the COMMAND_ACK results."""
    acks = []
    for _ in range(tries):
        _cmd(rec, 400, 1)
        acks.append(_ack(rec, 400))
        rec.run(wait_s)
        if rec.armed:
            break
    return acks


def _ack(rec, command, timeout=3.0):
    n0 = len(rec.msgs["COMMAND_ACK"])
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        rec.pump()
        for a in rec.msgs["COMMAND_ACK"][n0:]:
            if a["command"] == command:
                return a["result"]
    return None


def _param_set(rec, name, value, int32):
    """PARAM_SET; PX4 (int32 True) packs INT32 values bytewise, ArduPilot sends every value as a float."""
    if int32:
        v = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        rec.conn.mav.param_set_send(rec.sysid, 1, name.encode(), v, 6)
    else:
        rec.conn.mav.param_set_send(rec.sysid, 1, name.encode(), float(value), 9)
    end = time.monotonic() + 3.0
    n0 = len(rec.msgs["PARAM_VALUE"])
    while time.monotonic() < end:
        rec.pump()
        for p in rec.msgs["PARAM_VALUE"][n0:]:
            if p["param_id"] == name:
                val = p["param_value"]
                if int32 and p["param_type"] == 6 and isinstance(val, float):
                    val = struct.unpack("<i", struct.pack("<f", val))[0]
                rec.mark(f"param {name} = {val}")
                return val
    rec.mark(f"param {name}: no PARAM_VALUE")
    return None


def _streams(rec, kind):
    truth = 115 if kind == "px4" else 108
    est = 230 if kind == "px4" else 193
    for mid, hz in ((24, 10.0), (105, 100.0), (truth, 50.0), (32, 20.0), (33, 10.0), (30, 20.0),
                    (est, 5.0), (245, 5.0), (83, 10.0), (2, 1.0)):
        _cmd(rec, 511, mid, 1e6 / hz)


def _moving_setpoint(rec, kind, a, b, speed, t_start):
    """A SET_POSITION_TARGET_LOCAL_NED from a to b at speed (position + velocity), from t_start."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a)) or 1e-9
    d = (b - a) / length

    def send():
        s = min(speed * max(rec.now() - t_start, 0.0), length)
        x, y, z = a + s * d
        v = speed * d if s < length else np.zeros(3)
        mask = 0x0FC0 if s < length else 0x0FF8
        rec.conn.mav.set_position_target_local_ned_send(0, rec.sysid, 1, 1, mask, x, y, z,
                                                        float(v[0]), float(v[1]), float(v[2]),
                                                        0, 0, 0, 0, 0)
    return send, length / speed


def record(kind: str, instance: int, rest_s: float, nogps_flight: bool = False) -> dict:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    from bench.real_stacks import RealStack

    _progress(f"starting {kind} instance {instance}")
    st = RealStack.start(kind, instance=instance)
    out = {"kind": kind, "instance": instance, "url": st.url}
    try:
        conn = mavutil.mavlink_connection(st.url, source_system=255, source_component=190,
                                          dialect="common" if kind == "px4" else "ardupilotmega")
        if conn.wait_heartbeat(timeout=30) is None:
            raise RuntimeError(f"no heartbeat from {st.url}")
        rec = Rec(conn, st.sysid)
        rec.nogps_flight = nogps_flight
        rec.mark("connected")
        last_req = [-1e9]

        def req():
            if time.monotonic() - last_req[0] > 3.0:
                _streams(rec, kind)
                last_req[0] = time.monotonic()

        def have_fix():
            g = rec.last.get("GPS_RAW_INT")
            return g is not None and g["fix_type"] >= 3 and rec.last.get("LOCAL_POSITION_NED") is not None \
                and rec.last.get("HIGHRES_IMU") is not None
        if not rec.run(120, have_fix, req):
            raise TimeoutError("no GPS fix / position estimate in 120 s")
        _cmd(rec, 512, 49)   # GPS_GLOBAL_ORIGIN
        rec.mark("rest start")
        rec.run(rest_s, None, req if kind == "arducopter" else None)
        rec.mark("rest end")
        p0 = rec.pos()
        top = (float(p0[0]), float(p0[1]), -ALT)
        if kind == "px4":
            rec.setpoint = lambda: rec.conn.mav.set_position_target_local_ned_send(
                0, rec.sysid, 1, 1, 0x0FF8, *top, 0, 0, 0, 0, 0, 0, 0, 0)
            t_try = [-1e9]

            def arm():
                if time.monotonic() - t_try[0] > 1.0:
                    _cmd(rec, 176, 1, 6)
                    _cmd(rec, 400, 1)
                    t_try[0] = time.monotonic()
            if not rec.run(30, lambda: rec.armed and rec.mode == (6 << 16), arm):
                raise TimeoutError("PX4: OFFBOARD + arm")
        else:
            t_try = [-1e9]

            def arm():
                req()
                if time.monotonic() - t_try[0] > 2.5:
                    _cmd(rec, 176, 1, 4)
                    _cmd(rec, 400, 1)
                    t_try[0] = time.monotonic()
            if not rec.run(120, lambda: rec.armed and rec.mode == 4, arm):
                raise TimeoutError("ArduCopter: GUIDED + arm")
            _cmd(rec, 22, 0, 0, 0, 0, 0, 0, ALT)
        rec.mark("armed, climbing")

        def at(p, tol=0.4):
            q = rec.pos()
            return q is not None and np.linalg.norm(q - np.asarray(p)) < tol
        rec.run(40, lambda: at(top))
        if kind == "arducopter":
            rec.setpoint = lambda: rec.conn.mav.set_position_target_local_ned_send(
                0, rec.sysid, 1, 1, 0x0FF8, *top, 0, 0, 0, 0, 0, 0, 0, 0)
        rec.mark("hover start")
        rec.run(10)
        rec.mark("hover end; leg out")
        far = (top[0] + LEG[0], top[1] + LEG[1], -ALT)
        rec.setpoint, dur = _moving_setpoint(rec, kind, top, far, SPEED, rec.now())
        rec.run(dur + 6)
        rec.mark("leg back")
        rec.setpoint, dur = _moving_setpoint(rec, kind, far, top, SPEED, rec.now())
        rec.run(dur + 6)
        rec.mark("landing")
        t_try = [-1e9]
        land_mode = (4 << 16) | (6 << 24) if kind == "px4" else 9

        def land():
            if rec.mode == land_mode:
                rec.setpoint = None
            elif time.monotonic() - t_try[0] > 1.0:
                _cmd(rec, 176, 1, 4, 6) if kind == "px4" else _cmd(rec, 176, 1, 9)
                t_try[0] = time.monotonic()
        rec.run(60, lambda: not rec.armed, land)
        rec.setpoint = None
        rec.mark("disarmed")
        rec.run(5)
        out["experiments"] = (_px4_experiments if kind == "px4" else _ardu_experiments)(rec)
        out["msgs"], out["marks"] = rec.msgs, rec.marks
        conn.close()
    finally:
        st.stop()
    return out


def _px4_experiments(rec) -> dict:
    ex = {}
    rec.mark("exp: SYS_FAILURE_EN = 1")
    ex["SYS_FAILURE_EN"] = _param_set(rec, "SYS_FAILURE_EN", 1, True)
    rec.mark("exp: inject GPS off")
    _cmd(rec, 420, 7, 1)
    ex["inject_gps_off_ack"] = _ack(rec, 420)
    rec.run(12)
    rec.mark("exp: inject GPS ok")
    _cmd(rec, 420, 7, 0)
    ex["inject_gps_ok_ack"] = _ack(rec, 420)
    rec.run(12)
    rec.mark("exp: EKF2_GPS_CTRL = 0")
    ex["EKF2_GPS_CTRL"] = _param_set(rec, "EKF2_GPS_CTRL", 0, True)
    rec.run(15)
    rec.mark("exp: AUTO.LOITER without GPS fusion")
    _cmd(rec, 176, 1, 4, 3)
    ex["loiter_ack"] = _ack(rec, 176)
    rec.run(2)
    rec.mark("exp: arm in LOITER without GPS fusion")
    _cmd(rec, 400, 1)
    ex["arm_loiter_ack"] = _ack(rec, 400)
    rec.run(3)
    if rec.armed:
        _cmd(rec, 400, 0)
        _ack(rec, 400)
    rec.mark("exp: AUTO.LAND without GPS fusion")
    _cmd(rec, 176, 1, 4, 6)
    ex["land_ack"] = _ack(rec, 176)
    rec.run(3)
    if getattr(rec, "nogps_flight", False):
        ex.update(_px4_nogps_flight(rec))
    rec.mark("exp: end")
    return ex


def _quat(roll, pitch, yaw):
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def _px4_nogps_flight(rec) -> dict:
    """EKF2_GPS_CTRL = 0, then OFFBOARD on attitude + thrust setpoints: a 3 m hop with a pitch
    forward and back (the vertical loop closed here on LOCAL_POSITION_NED z, which the baro
    keeps valid): what LOCAL_POSITION_NED's horizontal part does in flight without GPS fusion."""
    ex = {}
    lp = rec.last.get("LOCAL_POSITION_NED")
    att = rec.last.get("ATTITUDE")
    if lp is None or att is None:
        return {"nogps_flight": "no LOCAL_POSITION_NED / ATTITUDE"}
    z0, yaw = lp["z"], att["yaw"]
    st = {"z_ref": z0 - 3.0, "pitch": 0.0, "thr_max": 0.7}

    def send():
        l = rec.last["LOCAL_POSITION_NED"]
        thr = 0.49 + 0.06 * (l["z"] - st["z_ref"]) + 0.08 * l["vz"]
        thr = min(max(thr, 0.25), st["thr_max"])
        rec.conn.mav.set_attitude_target_send(0, rec.sysid, 1, 0b00000111, _quat(0.0, st["pitch"], yaw),
                                              0.0, 0.0, 0.0, thr)
    rec.setpoint = send
    rec.run(0.5)
    rec.mark("exp: no-GPS flight: OFFBOARD on attitude setpoints")
    _cmd(rec, 176, 1, 6)
    ex["nogps_offboard_ack"] = _ack(rec, 176)
    _cmd(rec, 400, 1)
    ex["nogps_arm_ack"] = _ack(rec, 400)
    if not rec.armed:
        rec.run(1.0)
    ex["nogps_armed"] = rec.armed
    if not rec.armed:
        rec.setpoint = None
        return ex
    rec.run(8.0)
    rec.mark("exp: no-GPS flight: pitch forward 5 deg")
    st["pitch"] = math.radians(-5.0)
    rec.run(2.5)
    rec.mark("exp: no-GPS flight: pitch back 5 deg")
    st["pitch"] = math.radians(5.0)
    rec.run(2.5)
    rec.mark("exp: no-GPS flight: level")
    st["pitch"] = 0.0
    rec.run(6.0)
    rec.mark("exp: no-GPS flight: descend")
    t_d = time.monotonic()

    def descend():
        st["z_ref"] = min(z0 + 0.5, (z0 - 3.0) + 0.5 * (time.monotonic() - t_d))
    rec.run(25.0, lambda: not rec.armed, descend)
    if rec.armed:
        st["thr_max"] = 0.2
        rec.run(5.0, lambda: not rec.armed)
        _cmd(rec, 400, 0, 21196)
        _ack(rec, 400)
    rec.setpoint = None
    ex["nogps_disarmed"] = not rec.armed
    rec.mark("exp: no-GPS flight: done")
    return ex


def _ardu_experiments(rec) -> dict:
    ex = {}
    rec.mark("exp: EK3_SRC1_POSXY = EK3_SRC1_VELXY = 0")
    ex["EK3_SRC1_POSXY"] = _param_set(rec, "EK3_SRC1_POSXY", 0, False)
    ex["EK3_SRC1_VELXY"] = _param_set(rec, "EK3_SRC1_VELXY", 0, False)
    rec.run(15)
    rec.mark("exp: GUIDED arm without a position")
    _cmd(rec, 176, 1, 4)
    ex["guided_ack"] = _ack(rec, 176)
    ex["guided_arm_acks"] = _arm_tries(rec, 4, 2.5)
    ex["guided_armed"] = rec.armed
    if rec.armed:
        _cmd(rec, 400, 0, 21196)
        _ack(rec, 400)
    rec.mark("exp: LOITER without a position")
    _cmd(rec, 176, 1, 5)
    ex["loiter_ack"] = _ack(rec, 176)
    rec.run(2)
    ex["mode_after_loiter"] = rec.mode
    rec.mark("exp: GUIDED_NOGPS with GUID_OPTIONS = 8")
    ex["GUID_OPTIONS"] = _param_set(rec, "GUID_OPTIONS", 8, False)
    _cmd(rec, 176, 1, 20)
    ex["guided_nogps_ack"] = _ack(rec, 176)
    rec.run(1)
    ex["mode_after_guided_nogps"] = rec.mode
    ex["guided_nogps_arm_acks"] = _arm_tries(rec, 4, 2.0)
    ex["guided_nogps_armed"] = rec.armed
    if rec.armed:
        rec.mark("exp: SET_ATTITUDE_TARGET thrust 0.50 (hover 0.39) for 3 s")
        thr = [0.5]
        rec.setpoint = lambda: rec.conn.mav.set_attitude_target_send(
            0, rec.sysid, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, thr[0])
        rec.run(3.0)
        thr[0] = 0.36
        rec.mark("exp: thrust 0.36 for 3 s")
        rec.run(3.0)
        rec.mark("exp: LOITER in flight without a position")
        _cmd(rec, 176, 1, 5)
        ex["loiter_in_flight_ack"] = _ack(rec, 176)
        rec.run(1.5)
        ex["mode_after_loiter_in_flight"] = rec.mode
        rec.mark("exp: GUIDED in flight without a position")
        _cmd(rec, 176, 1, 4)
        ex["guided_in_flight_ack"] = _ack(rec, 176)
        rec.run(1.5)
        ex["mode_after_guided_in_flight"] = rec.mode
        rec.mark("exp: ALT_HOLD in flight without a position")
        _cmd(rec, 176, 1, 2)
        ex["althold_in_flight_ack"] = _ack(rec, 176)
        rec.run(1.5)
        ex["mode_after_althold_in_flight"] = rec.mode
        rec.mark("exp: LAND without a position")
        _cmd(rec, 176, 1, 9)
        ex["land_ack"] = _ack(rec, 176)
        rec.setpoint = None
        rec.run(45, lambda: not rec.armed)
        ex["land_disarmed"] = not rec.armed
        ex["mode_after_land"] = rec.mode
    rec.mark("exp: end")
    return ex


# ====================================================================== analysis (pure)
def _arr(msgs, typ, *fields):
    rows = msgs.get(typ, [])
    return np.array([[r["t"]] + [np.nan if r.get(f) is None or isinstance(r.get(f), str) else r[f]
                                 for f in fields] for r in rows], float).reshape(-1, 1 + len(fields))


def _ned(lat_deg, lon_deg, lat0, lon0):
    """Local north, east [m] of lat/lon about lat0/lon0 (equirectangular; < 1 mm error over 100 m)."""
    r = 6378137.0
    n = np.radians(lat_deg - lat0) * r
    e = np.radians(lon_deg - lon0) * r * math.cos(math.radians(lat0))
    return n, e


def _pct(x, q):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if len(x) else None


def _mark(marks, label, default=None):
    for t, m in marks:
        if m.startswith(label):
            return t
    return default


def _truth(rec):
    msgs = rec["msgs"]
    if rec["kind"] == "px4":
        a = _arr(msgs, "HIL_STATE_QUATERNION", "lat", "lon", "alt", "vx", "vy", "vz")
        return a[:, 0], a[:, 1] * 1e-7, a[:, 2] * 1e-7, a[:, 3] * 1e-3, a[:, 4:7] * 1e-2
    a = _arr(msgs, "SIM_STATE", "lat_int", "lon_int", "alt", "vn", "ve", "vd")
    return a[:, 0], a[:, 1] * 1e-7, a[:, 2] * 1e-7, a[:, 3], a[:, 4:7]


def _autocorr_time(x, dt):
    """Lag [s] where the autocorrelation of x (mean removed) first falls below 1/e; lag-1 value."""
    x = np.asarray(x, float) - np.mean(x)
    if len(x) < 10 or np.var(x) == 0:
        return None, None
    c = np.correlate(x, x, "full")[len(x) - 1:] / (np.var(x) * len(x))
    below = np.nonzero(c < 1 / math.e)[0]
    return (float(below[0] * dt) if len(below) else float(len(x) * dt)), float(c[1])


def _best_lag(t_meas, meas, t_ref, ref, mask, lags):
    """The lag minimising rms(meas(t) - ref(t - lag)) over mask; (lag, rms at it, rms at 0)."""
    best = (None, math.inf)
    rms0 = None
    for lag in lags:
        r = np.column_stack([np.interp(t_meas[mask] - lag, t_ref, ref[:, k]) for k in range(ref.shape[1])])
        e = float(np.sqrt(np.mean(np.sum((meas[mask] - r) ** 2, axis=1))))
        if abs(lag) < 1e-9:
            rms0 = e
        if e < best[1]:
            best = (float(lag), e)
    return best[0], best[1], rms0


def analyse(rec: dict) -> dict:
    msgs, marks = rec["msgs"], rec["marks"]
    kind = rec["kind"]
    res = {"kind": kind}
    tt, tlat, tlon, talt, tv = _truth(rec)
    lat0, lon0 = tlat[0], tlon[0]
    tn, te = _ned(tlat, tlon, lat0, lon0)
    tp = np.column_stack([tn, te])
    g = _arr(msgs, "GPS_RAW_INT", "time_usec", "fix_type", "lat", "lon", "alt", "eph", "epv", "vel", "cog",
             "satellites_visible", "h_acc", "v_acc", "vel_acc")
    t_exp = _mark(marks, "exp:", g[-1, 0] + 1)
    t_rest0, t_rest1 = _mark(marks, "rest start"), _mark(marks, "rest end")
    t_hover0, t_hover1 = _mark(marks, "hover start"), _mark(marks, "hover end")
    fl = (g[:, 0] < t_exp) & (g[:, 2] >= 3)
    gf = g[fl]
    gt = gf[:, 0]
    # ---- rate, gaps
    dt_arr = np.diff(gt)
    stamp = gf[:, 1] * 1e-6
    dstamp = np.diff(stamp)
    res["gps_rate_hz"] = float((len(gt) - 1) / (gt[-1] - gt[0]))
    res["gps_gap_s"] = {"p50": _pct(dt_arr, 50), "p99": _pct(dt_arr, 99), "max": float(dt_arr.max())}
    res["gps_time_usec_step_s"] = {"p50": _pct(dstamp, 50), "p1": _pct(dstamp, 1), "p99": _pct(dstamp, 99)}
    # position change between messages: is each message a new fix?
    moved = np.abs(np.diff(gf[:, 3])) + np.abs(np.diff(gf[:, 4]))
    res["gps_repeated_fraction"] = float(np.mean(moved == 0))
    # fixes: a new fix has a new time_usec (ArduPilot SITL sends each 5 Hz fix twice at 10 Hz)
    new = np.concatenate([[True], np.diff(gf[:, 1]) != 0])
    tn_ = gt[new]
    res["gps_fix_rate_hz"] = float((len(tn_) - 1) / (tn_[-1] - tn_[0]))
    res["gps_fix_gap_s"] = {"p50": _pct(np.diff(tn_), 50), "p99": _pct(np.diff(tn_), 99)}
    res["gps_messages_per_fix"] = float(len(gt) / len(tn_))
    # ---- position / velocity against the truth
    gn, ge = _ned(gf[:, 3] * 1e-7, gf[:, 4] * 1e-7, lat0, lon0)
    gp = np.column_stack([gn, ge])
    cog = np.radians(gf[:, 9] * 1e-2)
    gv = np.column_stack([gf[:, 8] * 1e-2 * np.cos(cog), gf[:, 8] * 1e-2 * np.sin(cog)])
    speed_truth = np.hypot(np.interp(gt, tt, tv[:, 0]), np.interp(gt, tt, tv[:, 1]))
    moving = speed_truth > 1.0
    lags = np.arange(-0.1, 0.8001, 0.005)
    lag_p, rms_p, rms_p0 = _best_lag(gt, gp, tt, tp, moving, lags)
    lag_v, rms_v, rms_v0 = _best_lag(gt, gv, tt, tv[:, :2], moving, lags)
    lag_pn, rms_pn, _ = _best_lag(gt, gp, tt, tp, moving & new, lags)
    lag_vn, rms_vn, _ = _best_lag(gt, gv, tt, tv[:, :2], moving & new, lags)
    res["gps_latency_s"] = {"position": lag_p, "velocity": lag_v,
                            "position_new_fixes": lag_pn, "velocity_new_fixes": lag_vn,
                            "position_rms_new_fixes_m": rms_pn, "velocity_rms_new_fixes_m_s": rms_vn,
                            "position_rms_at_lag_m": rms_p, "position_rms_at_0_m": rms_p0,
                            "velocity_rms_at_lag_m_s": rms_v, "velocity_rms_at_0_m_s": rms_v0,
                            "moving_samples": int(moving.sum()),
                            "how": "lag minimising rms |gps(t_arrival) - truth(t_arrival - lag)| while |v_truth| > 1 m/s; "
                                   "both stamped on arrival at the companion"}
    # stack-clock age: GPS time_usec against the stack's clock at arrival (HIGHRES_IMU time_usec)
    imu = _arr(msgs, "HIGHRES_IMU", "time_usec", "abs_pressure", "pressure_alt", "temperature", "fields_updated")
    if len(imu) > 10 and np.nanmedian(gf[:, 1]) > 1e6:
        clock = np.interp(gt, imu[:, 0], imu[:, 1] * 1e-6)
        res["gps_time_usec_age_at_arrival_s"] = {"p50": _pct(clock - stamp, 50), "p5": _pct(clock - stamp, 5),
                                                 "p95": _pct(clock - stamp, 95)}
    # ---- errors at the best lag, at rest (ground) and in hover
    tpl = np.column_stack([np.interp(gt - (lag_p or 0), tt, tp[:, k]) for k in range(2)])
    tvl = np.column_stack([np.interp(gt - (lag_v or 0), tt, tv[:, k]) for k in range(2)])
    err_p = gp - tpl
    err_v = gv - tvl
    alt_err = gf[:, 5] * 1e-3 - np.interp(gt - (lag_p or 0), tt, talt)

    def stats(sel, name):
        if sel.sum() < 10:
            return None
        e = err_p[sel]
        eh = np.hypot(e[:, 0], e[:, 1])
        dtm = float(np.median(np.diff(gt[sel])))
        tau_n, r1_n = _autocorr_time(e[:, 0], dtm)
        tau_e, r1_e = _autocorr_time(e[:, 1], dtm)
        ev = err_v[sel]
        # white noise test: the std of fix-to-fix differences vs sqrt(2) x std
        d = np.diff(e, axis=0)
        return {"samples": int(sel.sum()), "window": name,
                "horiz_err_m": {"p50": _pct(eh, 50), "p95": _pct(eh, 95), "max": float(eh.max())},
                "mean_ne_m": [float(e[:, 0].mean()), float(e[:, 1].mean())],
                "std_ne_m": [float(e[:, 0].std()), float(e[:, 1].std())],
                "diff_std_ne_m": [float(d[:, 0].std()), float(d[:, 1].std())],
                "autocorr_1e_s": [tau_n, tau_e], "lag1_autocorr": [r1_n, r1_e],
                "alt_err_m": {"mean": float(np.mean(alt_err[sel])), "std": float(np.std(alt_err[sel]))},
                "vel_err_m_s": {"p50": _pct(np.hypot(ev[:, 0], ev[:, 1]), 50),
                                "p95": _pct(np.hypot(ev[:, 0], ev[:, 1]), 95),
                                "std_ne": [float(ev[:, 0].std()), float(ev[:, 1].std())]},
                "vel_reported_m_s": {"p50": _pct(gf[sel, 8] * 1e-2, 50), "p95": _pct(gf[sel, 8] * 1e-2, 95)}}
    res["gps_noise_rest"] = stats((gt >= t_rest0) & (gt <= t_rest1), "on the ground before take-off")
    res["gps_noise_hover"] = stats((gt >= t_hover0) & (gt <= t_hover1), "10 s hover at 8 m")
    res["gps_err_moving"] = stats(moving, "|v| > 1 m/s, at the best lag")
    res["gps_reported"] = {
        "fix_type": sorted(set(int(x) for x in g[:, 2] if np.isfinite(x))),
        "fix_type_in_flight": sorted(set(int(x) for x in gf[:, 2])),
        "satellites": sorted(set(int(x) for x in gf[:, 10] if np.isfinite(x))),
        "eph_m": sorted(set(float(x) * 1e-2 for x in gf[:, 6] if np.isfinite(x))),
        "epv_m": sorted(set(float(x) * 1e-2 for x in gf[:, 7] if np.isfinite(x)))[:10],
        "h_acc_m": {"p50": _pct(gf[:, 11] * 1e-3, 50), "min": _pct(gf[:, 11] * 1e-3, 0), "max": _pct(gf[:, 11] * 1e-3, 100)},
        "v_acc_m": {"p50": _pct(gf[:, 12] * 1e-3, 50), "min": _pct(gf[:, 12] * 1e-3, 0), "max": _pct(gf[:, 12] * 1e-3, 100)},
        "vel_acc_m_s": {"p50": _pct(gf[:, 13] * 1e-3, 50), "min": _pct(gf[:, 13] * 1e-3, 0), "max": _pct(gf[:, 13] * 1e-3, 100)},
        "alt_minus_truth_m_rest": None,
    }
    rest = (gt >= t_rest0) & (gt <= t_rest1)
    if rest.any():
        res["gps_reported"]["alt_minus_truth_m_rest"] = float(np.mean(alt_err[rest]))
    # ---- barometer
    imu = imu[imu[:, 0] < t_exp]
    fu = imu[:, 5].astype(np.int64)
    bits = {str(b): float(np.mean((fu >> b) & 1)) for b in range(9, 13)}
    ti = imu[:, 0]
    span = ti[-1] - ti[0]
    pa = imu[:, 3]
    ch = np.nonzero(np.diff(pa) != 0)[0] + 1
    res["baro"] = {
        "highres_imu_rate_hz": float((len(ti) - 1) / span),
        "fields_updated_bit_fraction": bits,
        "fields_updated_values": sorted(set(int(x) for x in fu))[:12],
        "pressure_alt_change_rate_hz": float(len(ch) / span),
        "abs_pressure_change_rate_hz": float(np.count_nonzero(np.diff(imu[:, 2]) != 0) / span),
        "bit11_set_rate_hz": float(np.sum((fu >> 11) & 1) / span),
        "changes_when_bit11_clear": float(np.mean(((fu[1:] >> 11) & 1) == 0)) if len(ch) == 0 else
        float(np.mean(((fu[ch] >> 11) & 1) == 0)),
    }
    talt_i = np.interp(ti, tt, talt)
    restb = (ti >= t_rest0) & (ti <= t_rest1)
    if restb.any():
        pr = pa[restb]
        res["baro"]["pressure_alt_rest_mean_m"] = float(pr.mean())
        res["baro"]["truth_alt_amsl_rest_m"] = float(talt_i[restb].mean())
        res["baro"]["pressure_alt_minus_truth_amsl_rest_m"] = float((pr - talt_i[restb]).mean())
        # noise: on the distinct values only (a held value is not a new sample)
        idx = np.nonzero(restb)[0]
        chs = set(ch.tolist())
        distinct = [i for i in idx if i in chs]
        res["baro"]["changes_at_rest"] = len(distinct)
        if not distinct:        # the value never changed at rest: no noise at all
            distinct = list(idx)
        vals = pa[distinct] - talt_i[distinct]
        res["baro"]["noise_rest_std_m"] = float(np.std(vals))
        dd = np.diff(vals)
        res["baro"]["noise_rest_diff_std_m"] = float(np.std(dd)) if len(dd) else None
        if len(vals) > 20:
            dtc = span / max(len(ch), 1)
            tau, r1 = _autocorr_time(vals, dtc)
            res["baro"]["noise_rest_autocorr_1e_s"] = tau
            res["baro"]["noise_rest_lag1_autocorr"] = r1
        res["baro"]["abs_pressure_rest_mean_hpa"] = float(imu[restb, 2].mean())
        res["baro"]["temperature_rest_c"] = float(np.nanmean(imu[restb, 4]))
    # lag of pressure_alt against truth altitude while climbing/descending (|vd| > 0.5 m/s)
    if len(ch) > 20:
        tc, vc = ti[ch], pa[ch]
        vd = np.interp(tc, tt, tv[:, 2])
        mv = np.abs(vd) > 0.5
        off = res["baro"].get("pressure_alt_minus_truth_amsl_rest_m", 0.0) or 0.0
        if mv.sum() > 10:
            lag_b, rms_b, rms_b0 = _best_lag(tc, (vc - off)[:, None], tt, talt[:, None], mv, lags)
            res["baro"]["lag_s"] = {"value": lag_b, "rms_at_lag_m": rms_b, "rms_at_0_m": rms_b0,
                                    "samples": int(mv.sum()),
                                    "how": "pressure_alt minus its rest offset vs truth AMSL altitude, |vd| > 0.5 m/s"}
        vdi = np.interp(ti, tt, tv[:, 2])
        mvi = np.abs(vdi) > 0.5
        res["baro"]["pressure_alt_change_rate_moving_hz"] = float(np.sum(mvi[ch]) / (mvi.sum() / res["baro"]["highres_imu_rate_hz"]))
        alld = vc - off - np.interp(tc, tt, talt)
        res["baro"]["err_flight_m"] = {"mean": float(alld.mean()), "std": float(alld.std())}
    # ---- estimate messages (before the experiments)
    lp = _arr(msgs, "LOCAL_POSITION_NED", "x", "y", "z")
    res["local_position_ned_rate_hz"] = float(np.sum(lp[:, 0] < t_exp) / (t_exp - lp[0, 0])) if len(lp) else 0.0
    res["nogps_flight"] = _nogps_flight_analysis(rec, tt, tp, talt)
    res["experiments"] = rec.get("experiments")
    res["experiment_windows"] = _experiment_windows(rec)
    res["marks"] = rec["marks"]
    return res


def _nogps_flight_analysis(rec, tt, tp, talt):
    """LOCAL_POSITION_NED against the truth's displacement during the no-GPS flight."""
    t0 = _mark(rec["marks"], "exp: no-GPS flight: OFFBOARD")
    t1 = _mark(rec["marks"], "exp: no-GPS flight: done")
    if t0 is None or t1 is None:
        return None
    lp = _arr(rec["msgs"], "LOCAL_POSITION_NED", "x", "y", "z", "vx", "vy", "vz")
    sel = (lp[:, 0] >= t0) & (lp[:, 0] <= t1)
    if sel.sum() < 10:
        return {"lpn_samples": int(sel.sum())}
    l = lp[sel]
    trn = np.column_stack([np.interp(l[:, 0], tt, tp[:, k]) for k in range(2)])
    tra = np.interp(l[:, 0], tt, talt)
    d_truth = trn - trn[0]
    d_est = l[:, 1:3] - l[0, 1:3]
    err = d_est - d_truth
    steps = np.hypot(np.diff(l[:, 1]), np.diff(l[:, 2]))
    es = [r for r in rec["msgs"].get("ESTIMATOR_STATUS", []) if t0 <= r["t"] <= t1]
    return {"lpn_samples": int(sel.sum()), "lpn_rate_hz": float(sel.sum() / (t1 - t0)),
            "truth_xy_travel_m": [float(np.ptp(d_truth[:, 0])), float(np.ptp(d_truth[:, 1]))],
            "lpn_xy_travel_m": [float(np.ptp(d_est[:, 0])), float(np.ptp(d_est[:, 1]))],
            "lpn_minus_truth_displacement_m": {"p50": _pct(np.hypot(err[:, 0], err[:, 1]), 50),
                                               "max": _pct(np.hypot(err[:, 0], err[:, 1]), 100)},
            "lpn_xy_step_max_m": float(steps.max()) if len(steps) else None,
            "lpn_vxy_max_m_s": float(np.max(np.hypot(l[:, 4], l[:, 5]))),
            "truth_vxy_max_m_s": None,
            "lpn_z_minus_truth_rel_m": {"std": float(np.std((l[:, 3] - l[0, 3]) + (tra - tra[0])))},
            "estimator_flags": sorted(set(r["flags"] for r in es))}


def _window_summary(msgs, t0, t1):
    out = {}
    for typ in ("GPS_RAW_INT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ESTIMATOR_STATUS",
                "EKF_STATUS_REPORT", "HIGHRES_IMU"):
        rows = [r for r in msgs.get(typ, []) if t0 <= r["t"] < t1]
        s = {"count": len(rows), "rate_hz": len(rows) / max(t1 - t0, 1e-9)}
        if rows:
            first, lastr = rows[0], rows[-1]
            keep = [k for k in KEEP[typ] if k not in ("time_usec", "time_boot_ms")]
            s["first"] = {k: first.get(k) for k in keep}
            s["last"] = {k: lastr.get(k) for k in keep}
            if typ == "GPS_RAW_INT":
                s["fix_types"] = sorted(set(r["fix_type"] for r in rows))
                s["satellites"] = sorted(set(r["satellites_visible"] for r in rows))
                s["eph"] = sorted(set(r["eph"] for r in rows))[:5]
                s["lat_zero"] = sum(1 for r in rows if r["lat"] == 0)
            if typ in ("ESTIMATOR_STATUS", "EKF_STATUS_REPORT"):
                s["flags"] = sorted(set(r["flags"] for r in rows))
            if typ == "LOCAL_POSITION_NED":
                xs = np.array([[r["x"], r["y"], r["z"], r["vx"], r["vy"], r["vz"]] for r in rows], float)
                s["xy_range_m"] = [float(np.ptp(xs[:, 0])), float(np.ptp(xs[:, 1]))]
                s["vxy_max"] = float(np.max(np.abs(xs[:, 3:5])))
            if typ == "HIGHRES_IMU":
                s = {"count": len(rows), "rate_hz": s["rate_hz"]}
        out[typ] = s
    texts = [r["text"] for r in msgs.get("STATUSTEXT", []) if t0 <= r["t"] < t1]
    out["statustext"] = texts
    out["acks"] = [(r["command"], r["result"]) for r in msgs.get("COMMAND_ACK", []) if t0 <= r["t"] < t1]
    out["modes"] = sorted(set((r["custom_mode"], bool(r["base_mode"] & 128))
                              for r in msgs.get("HEARTBEAT", []) if t0 <= r["t"] < t1))
    return out


def _experiment_windows(rec):
    marks = [(t, m) for t, m in rec["marks"] if m.startswith("exp:")]
    msgs = rec["msgs"]
    out = []
    for i, (t, m) in enumerate(marks):
        t1 = marks[i + 1][0] if i + 1 < len(marks) else t + 1e9
        w = _window_summary(msgs, t, t1)
        w["label"] = m[5:]
        w["duration_s"] = (t1 - t) if t1 < 1e8 else None
        out.append(w)
    # ArduCopter GUIDED_NOGPS: did the truth climb under SET_ATTITUDE_TARGET?
    if rec["kind"] == "arducopter":
        t_a = _mark(rec["marks"], "exp: SET_ATTITUDE_TARGET")
        t_b = _mark(rec["marks"], "exp: LAND")
        if t_a is not None and t_b is not None:
            a = _arr(msgs, "SIM_STATE", "alt")
            sel = (a[:, 0] >= t_a) & (a[:, 0] <= t_b)
            if sel.any():
                out.append({"label": "GUIDED_NOGPS climb under SET_ATTITUDE_TARGET",
                            "truth_alt_gain_m": float(a[sel, 1].max() - a[sel, 1][0])})
            at = _arr(msgs, "ATTITUDE_TARGET", "thrust")
            s2 = (at[:, 0] >= t_a) & (at[:, 0] <= t_b)
            if s2.any():
                out[-1]["attitude_target_thrust_echo"] = sorted(set(round(float(x), 3) for x in at[s2, 1]))[:6]
    return out


# ====================================================================== command line
def _git_commit():
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.measure_gps", description=__doc__.split("\n")[0])
    ap.add_argument("--kind", choices=("px4", "arducopter"))
    ap.add_argument("--instance", type=int, default=1)
    ap.add_argument("--rest", type=float, default=25.0, help="seconds on the ground before take-off")
    ap.add_argument("--json", help="write the numbers here (else stdout)")
    ap.add_argument("--raw", help="write the whole recording here (.json.gz)")
    ap.add_argument("--analyse", help="re-analyse a recording written with --raw")
    ap.add_argument("--no-gps-flight", action="store_true",
                    help="px4: after the experiments, fly a 3 m hop on attitude setpoints with EKF2_GPS_CTRL = 0")
    a = ap.parse_args(argv)
    if a.analyse:
        with gzip.open(a.analyse, "rt") as f:
            rec = json.load(f)
        cmdline = rec.get("command", "")
    else:
        if not a.kind:
            ap.error("--kind is required")
        rec = record(a.kind, a.instance, a.rest, a.no_gps_flight)
        cmdline = "python -m bench.measure_gps " + " ".join(argv if argv is not None else sys.argv[1:])
        rec["command"] = cmdline
        rec["date"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        rec["repo_commit"] = _git_commit()
        if a.raw:
            with gzip.open(a.raw, "wt") as f:
                json.dump(rec, f)
            _progress(f"recording written to {a.raw}")
    res = analyse(rec)
    res.update(command=cmdline, date=rec.get("date"), repo_commit=rec.get("repo_commit"),
               instance=rec.get("instance"))
    text = json.dumps(res, indent=1, default=float)
    if a.json:
        Path(a.json).write_text(text + "\n")
        _progress(f"written to {a.json}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
