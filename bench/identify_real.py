"""Identify a real flight stack (PX4 SITL with SIH, or ArduCopter SITL) below the offboard interface.

    python -m bench.identify_real px4 [--instance 1] [--out sitl_stub/data/real_px4-sih.json]
    python -m bench.identify_real arducopter [--instance 2] [--out sitl_stub/data/real_arducopter.json]

What it does, in one real-time flight (9-10 minutes; the stacks run in real time only):

 1. starts the stack with bench/real_stacks.py (own instance, ports, folder, process group),
    reads the parameters that matter (rate gains, filters, hover, SIH/SITL model) and asks for
    the streams it records with MAV_CMD_SET_MESSAGE_INTERVAL (HIGHRES_IMU 250 Hz, ATTITUDE,
    ATTITUDE_TARGET, LOCAL_POSITION_NED, and the simulator's ground truth:
    HIL_STATE_QUATERNION on PX4 SIH, SIM_STATE / SIMSTATE on ArduPilot);
 2. takes off to --alt m with the stack's own position controller (PX4: arm + OFFBOARD with
    SET_POSITION_TARGET_LOCAL_NED; ArduCopter: GUID_OPTIONS |= 8, GUIDED, arm (retried every
    2.5 s while the EKF settles), MAV_CMD_NAV_TAKEOFF, no position target until airborne) and
    holds there;
 3. hover thrust: the mean ATTITUDE_TARGET thrust while the stack's own controller holds;
 4. body-rate doublets: SET_ATTITUDE_TARGET, type_mask 128 (attitude ignored; roll, pitch and
    yaw rates and thrust used), thrust = hover: zero rates for 1 s (PX4 needs 0.15-0.45 s to
    leave its attitude controller), +A for --step-s (yaw: --yaw-step-s), -A as long (the
    attitude comes back), zero for 0.3 s, then the position hold again for 2.5 s.  Per axis,
    amplitudes --amps (default 0.5 and 1 rad/s), both signs, --reps times.  The response is the
    HIGHRES_IMU gyro on the stack clock; the command's time is its send time mapped onto the
    stack clock (see Clocks);
 5. thrust steps: from the hold, 1 s of zero rates at hover, then thrust = each of --levels for
    0.4 s (each twice), back to the hold; -zacc after the rotor lag, corrected for vertical
    drag (fitted; the velocity integrated from the same accelerometer from its true value at
    the step), gives the thrust curve; its normalised rise gives the thrust lag;
 6. a passive hold of --hold-s seconds: HIGHRES_IMU and LOCAL_POSITION_NED timing (rate, dt
    percentiles on the stack clock and at arrival, gaps, losses as a two-state model),
    magnetometer freshness (fields_updated bits 6-8, and whether the values change), its scale
    against the World Magnetic Model, time_usec behaviour, IMU noise, and the estimate's noise
    and wander against ground truth;
 7. lands, stops the stack, writes the numbers as JSON (with the command, date, the stack's
    source commit and the machine load) to --out; --raw keeps every row for --reanalyse.

Progress lines go to stdout as it flies (one per step).

Clocks: every message is stamped on receipt (time.monotonic).  The stack clock (HIGHRES_IMU
time_usec) is mapped to the local one by a line through the lower envelope of (stack time,
receipt time) over the 6 s around each step (offset and rate: the stacks' clocks are simulated,
PX4 SIH's ran 1 % slow), i.e. as if the fastest messages had no latency; so a "delay" here is
from the companion's send to the stack's own sample of the response, plus the fastest downlink
latency (sub-millisecond on localhost).

Safety: the steps are short and symmetric (the attitude returns), the hold is between each, and
--alt (default 12 m) leaves room for the thrust steps' sink.  Ctrl-C lands and stops the stack.
Instances: use 1 or 2 (0 is the acceptance tests', 3-6 other people's).
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from sitl_stub import ident

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "sitl_stub" / "data"
DEFAULT_OUT = {"px4": DATA / "real_px4-sih.json", "arducopter": DATA / "real_arducopter.json"}
PARAMS = {
    "px4": ["MPC_THR_HOVER", "MPC_THR_MIN", "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D", "MC_ROLLRATE_K",
            "MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D", "MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAWRATE_K",
            "MC_ROLLRATE_FF", "MC_YAWRATE_FF", "MC_RR_INT_LIM", "IMU_GYRO_RATEMAX", "IMU_GYRO_CUTOFF",
            "IMU_DGYRO_CUTOFF", "SIH_MASS", "SIH_IXX", "SIH_IYY", "SIH_IZZ", "SIH_T_MAX", "SIH_Q_MAX",
            "SIH_L_ROLL", "SIH_L_PITCH", "SIH_KDV", "SIH_KDW", "SIH_T_TAU", "CA_ROTOR0_KM", "THR_MDL_FAC",
            "COM_OF_LOSS_T", "EKF2_GPS_DELAY"],
    "arducopter": ["MOT_THST_HOVER", "MOT_THST_EXPO", "MOT_SPIN_MIN", "MOT_SPIN_MAX", "MOT_SPIN_ARM",
                   "MOT_HOVER_LEARN", "MOT_BAT_VOLT_MAX", "ATC_ACCEL_R_MAX", "ATC_ACCEL_P_MAX", "ATC_ACCEL_Y_MAX",
                   "ATC_RATE_FF_ENAB", "ATC_INPUT_TC", "ATC_RAT_RLL_P", "ATC_RAT_RLL_I", "ATC_RAT_RLL_D",
                   "ATC_RAT_RLL_FF", "ATC_RAT_RLL_FLTT", "ATC_RAT_RLL_FLTD", "ATC_RAT_RLL_FLTE",
                   "ATC_RAT_PIT_P", "ATC_RAT_YAW_P", "ATC_RAT_YAW_I", "ATC_RAT_YAW_FLTE", "ATC_RAT_YAW_FLTT",
                   "ATC_ANG_RLL_P", "ATC_ANG_PIT_P", "ATC_ANG_YAW_P", "ATC_RAT_RLL_IMAX", "ATC_RAT_YAW_D",
                   "ATC_RAT_YAW_FF", "ATC_RAT_YAW_FLTD", "ATC_RAT_PIT_I", "ATC_RAT_PIT_D", "MOT_SLEW_UP_TIME",
                   "MOT_SLEW_DN_TIME", "MOT_BAT_VOLT_MIN", "GUID_OPTIONS", "GUID_TIMEOUT", "SCHED_LOOP_RATE", "INS_GYRO_FILTER", "INS_ACCEL_FILTER",
                   "SIM_RATE_HZ", "SIM_DRIFT_SPEED", "SIM_GPS_NOISE", "EK3_SRC1_POSXY"],
}

SOURCE = {
    "px4": {"project": "PX4-Autopilot", "commit": "752ecd3d1b", "date": "2025-07-24",
            "model": "SIH sihsim_quadx (airframe 10040)",
            "notes": "UXRCE_DDS_CLIENT and GYRO_FFT modules off in the build"},
    "arducopter": {"project": "ArduPilot", "commit": "265753db8b + 90700977c5",
                   "model": "built-in SITL physics, --model +, copter.parm defaults",
                   "notes": "copter.parm: MOT_THST_HOVER 0.39, MOT_THST_EXPO 0.65"},
}

# message ids
HIGHRES_IMU, ATTITUDE, ATTITUDE_TARGET, LOCAL_POSITION_NED = 105, 30, 83, 32
GLOBAL_POSITION_INT, HIL_STATE_QUATERNION, SIM_STATE, SIMSTATE = 33, 115, 108, 164
HOME_POSITION, GPS_GLOBAL_ORIGIN, EXTENDED_SYS_STATE = 242, 49, 245
MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_DO_SET_MODE, MAV_CMD_ARM = 511, 176, 400
MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND = 22, 21
POS_MASK = 0b110111111000           # position only (velocity, acceleration, yaw rate ignored; yaw used)
RATES_MASK = 128                    # SET_ATTITUDE_TARGET: attitude ignored, rates + thrust used

FIELDS = {
    "HIGHRES_IMU": ("time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag",
                    "zmag", "fields_updated"),
    "ATTITUDE": ("time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "ATTITUDE_TARGET": ("time_boot_ms", "type_mask", "body_roll_rate", "body_pitch_rate",
                        "body_yaw_rate", "thrust"),
    "LOCAL_POSITION_NED": ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz"),
    "HIL_STATE_QUATERNION": ("time_usec", "lat", "lon", "alt", "vx", "vy", "vz", "rollspeed",
                             "pitchspeed", "yawspeed"),
    "SIM_STATE": ("lat_int", "lon_int", "alt", "vn", "ve", "vd", "lat", "lon", "xgyro", "ygyro", "zgyro"),
    "SIMSTATE": ("lat", "lng", "xgyro", "ygyro", "zgyro"),
    "GLOBAL_POSITION_INT": ("time_boot_ms", "lat", "lon", "alt", "relative_alt", "vx", "vy", "vz"),
}


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


class Link:
    """The MAVLink connection, a receiver thread that stamps and keeps what we record."""

    def __init__(self, url: str, sysid: int, bytewise: bool = False):
        from pymavlink import mavutil

        self.bytewise = bytewise
        self.m = mavutil.mavlink_connection(url, source_system=245, source_component=191,
                                            autoreconnect=True)
        self.sysid = sysid
        self.rows = defaultdict(list)         # type -> [(t_local, *fields)]
        self.last = {}                        # type -> newest message
        self.acks = []                        # (t, command, result)
        self.params = {}
        self.recording = True
        self.lock = threading.Lock()
        self.running = True
        self.hb = None
        self.texts = []
        self.th = threading.Thread(target=self._rx, daemon=True)
        self.th.start()

    def _rx(self):
        m = self.m
        while self.running:
            try:
                msg = m.recv_msg()
            except Exception:  # noqa: BLE001 - a broken packet must not kill the recording
                msg = None
            if msg is None:
                time.sleep(0.0005)
                continue
            t = time.monotonic()
            ty = msg.get_type()
            if msg.get_srcSystem() != self.sysid and ty != "BAD_DATA":
                continue
            f = FIELDS.get(ty)
            if f is not None and self.recording:
                self.rows[ty].append((t,) + tuple(getattr(msg, k, 0) for k in f))
            self.last[ty] = msg
            if ty == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.hb = (t, msg.base_mode, msg.custom_mode, msg.system_status)
            elif ty == "COMMAND_ACK":
                self.acks.append((t, msg.command, msg.result))
            elif ty == "PARAM_VALUE":
                v = msg.param_value
                if self.bytewise and msg.param_type in (1, 2, 3, 4, 5, 6):
                    # PX4 sends integer parameters byte-wise in the float field
                    v = struct.unpack("<i", struct.pack("<f", v))[0]
                self.params[msg.param_id] = v
            elif ty == "STATUSTEXT":
                self.texts.append((t, msg.text))
                log(f"  stack: {msg.text}")

    # ---- sending -----------------------------------------------------------------------------
    def command(self, cmd: int, *p, wait: float = 2.0, tries: int = 3) -> int | None:
        p = list(p) + [0.0] * (7 - len(p))
        for _ in range(tries):
            t0 = time.monotonic()
            self.m.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
            while time.monotonic() - t0 < wait:
                for (t, c, r) in self.acks[::-1]:
                    if c == cmd and t >= t0:
                        return r
                time.sleep(0.01)
        return None

    def interval(self, msg_id: int, hz: float) -> int | None:
        return self.command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def param_set(self, name: str, value: float, ptype: int = 9) -> float | None:
        for _ in range(5):
            self.params.pop(name, None)
            self.m.mav.param_set_send(self.sysid, 1, name.encode(), float(value), ptype)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.5:
                if name in self.params:
                    return self.params[name]
                time.sleep(0.02)
        return None

    def param_get(self, name: str, tries: int = 2, wait: float = 1.0) -> float | None:
        for _ in range(tries):
            self.params.pop(name, None)
            self.m.mav.param_request_read_send(self.sysid, 1, name.encode(), -1)
            t0 = time.monotonic()
            while time.monotonic() - t0 < wait:
                if name in self.params:
                    return self.params[name]
                time.sleep(0.02)
        return None

    def position_target(self, n: float, e: float, d: float, yaw: float = 0.0) -> None:
        self.m.mav.set_position_target_local_ned_send(0, self.sysid, 1, 1, POS_MASK, n, e, d,
                                                      0, 0, 0, 0, 0, 0, yaw, 0)

    def rates(self, p: float, q: float, r: float, thrust: float) -> float:
        t = time.monotonic()
        self.m.mav.set_attitude_target_send(0, self.sysid, 1, RATES_MASK, [1.0, 0.0, 0.0, 0.0],
                                            p, q, r, thrust)
        return t

    def armed(self) -> bool:
        return bool(self.hb and self.hb[1] & 128)

    def close(self):
        self.running = False
        self.th.join(1.0)
        try:
            self.m.close()
        except Exception:  # noqa: BLE001
            pass


def _r(v, nd: int = 6):
    return None if v is None else (round(float(v), nd) if isinstance(v, float) else v)


def _arr(rows, cols=None):
    a = np.asarray(rows, dtype=float)
    return a if cols is None else a[:, cols]


class Pacer:
    """Send at a fixed rate from the local monotonic clock (the stack runs in real time)."""

    def __init__(self, hz: float):
        self.period = 1.0 / hz
        self.next = time.monotonic()

    def wait(self):
        self.next += self.period
        d = self.next - time.monotonic()
        if d > 0:
            time.sleep(d)
        else:
            self.next = time.monotonic()


class Flight:
    def __init__(self, kind: str, link: Link, alt: float):
        self.kind = kind
        self.L = link
        self.alt = alt
        self.hold_ned = (0.0, 0.0, -alt)
        self.yaw = 0.0
        self.events = []     # (kind, dict) for the analysis
        self.pre_s = 1.0     # zero-rate hover before each step (the stack's switch to rate control)

    # ---- hold with the stack's own controller -----------------------------------------------
    def hold(self, seconds: float, hz: float = 20.0):
        pace = Pacer(hz)
        t_end = time.monotonic() + seconds
        n, e, d = self.hold_ned
        while time.monotonic() < t_end:
            self.L.position_target(n, e, d, self.yaw)
            pace.wait()

    def local(self):
        m = self.L.last.get("LOCAL_POSITION_NED")
        return None if m is None else (m.x, m.y, m.z, m.vx, m.vy, m.vz)

    def wait_for(self, pred, timeout: float, what: str, hold: bool = False):
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if pred():
                return True
            if hold:
                self.hold(0.2)
            else:
                time.sleep(0.2)
        raise RuntimeError(f"timed out after {timeout:.0f} s waiting for {what}")

    # ---- take-off --------------------------------------------------------------------------
    def takeoff(self):
        L = self.L
        self.wait_for(lambda: L.hb is not None, 30, "a heartbeat")
        self.wait_for(lambda: self.local() is not None, 90, "LOCAL_POSITION_NED (estimator origin)")
        if self.kind == "px4":
            self.wait_for(lambda: L.hb[3] == 3, 60, "MAV_STATE_STANDBY (pre-flight checks)")
            p = self.local()
            self.hold_ned = (p[0], p[1], -self.alt)
            # stream setpoints before asking for OFFBOARD, then arm
            self.hold(1.0)
            deadline = time.monotonic() + 60
            while not L.armed():
                if time.monotonic() > deadline:
                    raise RuntimeError("PX4 never armed")
                r = L.command(MAV_CMD_ARM, 1)
                log(f"arm -> {r}")
                self.hold(1.0)
            r = L.command(MAV_CMD_DO_SET_MODE, 1, 6)
            log(f"OFFBOARD -> {r}")
            self.wait_for(lambda: ((L.hb[2] >> 16) & 0xFF) == 6, 10, "OFFBOARD", hold=True)
        else:
            v = L.param_get("GUID_OPTIONS")
            v = L.param_set("GUID_OPTIONS", float(int(v or 0) | 8))
            log(f"GUID_OPTIONS = {v}")
            r = L.command(MAV_CMD_DO_SET_MODE, 1, 4)
            log(f"GUIDED -> {r}")
            deadline = time.monotonic() + 120
            while not L.armed():
                if time.monotonic() > deadline:
                    raise RuntimeError("ArduCopter never armed")
                r = L.command(MAV_CMD_ARM, 1, wait=1.0, tries=1)
                if r != 0:
                    time.sleep(2.5)
            log("armed")
            r = L.command(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, self.alt)
            log(f"NAV_TAKEOFF -> {r}")
            p = self.local()
            self.hold_ned = (p[0], p[1], -self.alt)
            # no position targets until airborne: in GUIDED they replace the take-off, and on the
            # ground that means idle motors and the auto-disarm
            self.wait_for(lambda: self.local()[2] < -(self.alt - 0.7), 60, f"the take-off to {self.alt} m")
        self.wait_for(lambda: self.local() is not None and abs(self.local()[2] + self.alt) < 0.3,
                      60, f"the climb to {self.alt} m", hold=True)
        log(f"at {self.alt} m; settling")
        self.hold(6.0)

    # ---- experiments -----------------------------------------------------------------------
    def hover_thrust(self, seconds: float = 6.0) -> dict:
        t0 = time.monotonic()
        self.hold(seconds)
        rows = [r for r in self.L.rows["ATTITUDE_TARGET"] if r[0] >= t0]
        th = np.asarray([r[6] for r in rows], float)
        out = {"thrust_mean": round(float(th.mean()), 4), "thrust_std": round(float(th.std()), 4),
               "n": int(th.size), "method": "mean ATTITUDE_TARGET.thrust while the stack's own "
               "position controller holds (SET_POSITION_TARGET_LOCAL_NED)"}
        self.hover = float(th.mean())
        return out

    def rate_doublet(self, axis: int, amp: float, step_s: float, hz: float = 200.0):
        pace = Pacer(hz)
        h = self.hover
        z = [0.0, 0.0, 0.0]

        def send_for(vec, seconds):
            t_first = None
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                t = self.L.rates(vec[0], vec[1], vec[2], h)
                t_first = t if t_first is None else t_first
                pace.wait()
            return t_first

        # PX4 needs 0.15-0.45 s after the first rate setpoint before its attitude controller
        # stops (measured: ATTITUDE_TARGET keeps the position controller's output until then)
        send_for(z, self.pre_s)
        v = list(z)
        v[axis] = amp
        t1 = send_for(v, step_s)
        v[axis] = -amp
        t2 = send_for(v, step_s)
        t3 = send_for(z, 0.3)
        self.events.append(("rate", {"axis": axis, "amp": amp, "t_up": t1, "t_rev": t2, "t_zero": t3,
                                     "step_s": step_s}))
        self.hold(2.5)

    def thrust_step(self, level: float, seconds: float = 0.4, hz: float = 200.0):
        pace = Pacer(hz)
        t_end = time.monotonic() + self.pre_s
        while time.monotonic() < t_end:
            self.L.rates(0, 0, 0, self.hover)
            pace.wait()
        t_first = None
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            t = self.L.rates(0, 0, 0, level)
            t_first = t if t_first is None else t_first
            pace.wait()
        t_back = time.monotonic()
        self.events.append(("thrust", {"level": level, "t_up": t_first, "t_back": t_back}))
        self.hold(3.0)
        # climb back to the hold height if the sink or climb left us off it
        self.wait_for(lambda: abs(self.local()[2] - self.hold_ned[2]) < 0.4, 20, "back at the hold height",
                      hold=True)

    def land(self):
        L = self.L
        if self.kind == "px4":
            L.command(MAV_CMD_DO_SET_MODE, 1, 4, 6)      # AUTO.LAND
        else:
            L.command(MAV_CMD_DO_SET_MODE, 1, 9)         # LAND
        t0 = time.monotonic()
        while L.armed() and time.monotonic() - t0 < 60:
            time.sleep(0.5)
        log("landed" if not L.armed() else "still armed after 60 s; stopping anyway")


# ---- analysis of the recording -----------------------------------------------------------------
def stack_clock(link: Link, t_center: float, half: float = 3.0, bin_s: float = 0.2):
    """Map local receipt time to the stack clock near ``t_center``: (a, b) with
    stack = (local - a) / b, fitted through the lower envelope of (stack time, receipt time)
    of HIGHRES_IMU (the fastest message of each 0.2 s bin), i.e. as if the fastest messages
    had no latency.  A rate is fitted because the stacks' clocks are simulated: PX4 SIH's ran
    1 % slower than the wall clock on the loaded machine."""
    rows = np.asarray([(r[0], r[1] * 1e-6) for r in link.rows["HIGHRES_IMU"] if abs(r[0] - t_center) < half])
    if rows.shape[0] < 20:
        rows = np.asarray([(r[0], r[1] * 1e-3) for r in link.rows["ATTITUDE"] if abs(r[0] - t_center) < half])
    loc, st = rows[:, 0], rows[:, 1]
    bins = np.floor((st - st[0]) / bin_s).astype(int)
    xs, ys = [], []
    for k in np.unique(bins):
        m = bins == k
        i = int(np.argmin(loc[m] - st[m]))
        xs.append(st[m][i])
        ys.append(loc[m][i])
    xs, ys = np.asarray(xs), np.asarray(ys)
    if xs.size < 3:
        return float(np.min(loc - st)), 1.0
    b, a = np.polyfit(xs, ys, 1)
    return float(a), float(b)


def to_stack(t_local: float, ab) -> float:
    a, b = ab
    return (t_local - a) / b


def analyse_rates(link: Link, events) -> dict:
    imu = _arr(link.rows["HIGHRES_IMU"])
    att_t = _arr(link.rows["ATTITUDE_TARGET"]) if link.rows["ATTITUDE_TARGET"] else None
    out = {}
    for axis, name in enumerate(ident.AXES):
        per_amp = defaultdict(list)
        segs = defaultdict(list)
        echoes = []
        for kind, ev in events:
            if kind != "rate" or ev["axis"] != axis:
                continue
            ab = stack_clock(link, ev["t_up"])
            t_stack = imu[:, 1] * 1e-6
            y = imu[:, 5 + axis]
            t_step = to_stack(ev["t_up"], ab)
            win = ev["step_s"]
            seg = ident.normalised_segment(t_stack, y, t_step, ev["amp"], win)
            m = ident.step_metrics(seg[0], seg[1], win)
            per_amp[abs(ev["amp"])].append(m)
            segs[abs(ev["amp"])].append(seg)
            if att_t is not None:
                # the stack's echo of the new setpoint (ATTITUDE_TARGET body rate reaches half)
                ta = att_t[:, 1] * 1e-3
                ya = att_t[:, 3 + axis]
                k = np.nonzero((ta >= t_step - 0.05) & (ta <= t_step + 0.2) &
                               (np.abs(ya) >= 0.5 * abs(ev["amp"])) & (np.sign(ya) == np.sign(ev["amp"])))[0]
                if k.size:
                    echoes.append(float(ta[k[0]] - t_step))
        res = {}
        window = max([ev["step_s"] for kind, ev in events if kind == "rate" and ev["axis"] == axis] or [0.4])
        res["window_s"] = window
        for amp in sorted(per_amp):
            ms = per_amp[amp]
            g, ym = ident.mean_response(segs[amp], window)
            mm = ident.step_metrics(g, ym, window)
            res[f"{amp:g}"] = {
                "n": len(ms),
                **{k: ident.summarise([getattr(x, k) for x in ms])
                   for k in ("delay", "t10", "t50", "t90", "rise_time", "overshoot", "settling", "final")},
                "of_mean_response": mm.as_dict(),
                "mean_response": {"t_s": [round(float(x), 4) for x in g[::2]],
                                  "y": [round(float(x), 4) for x in ym[::2]]},
            }
        res["echo_delay_s"] = ident.summarise(echoes)
        out[name] = res
    return out


def analyse_thrust(link: Link, events, truth_w) -> dict:
    imu = _arr(link.rows["HIGHRES_IMU"])
    steps, raw = [], []
    for kind, ev in events:
        if kind != "thrust":
            continue
        ab = stack_clock(link, ev["t_up"])
        t = imu[:, 1] * 1e-6 - to_stack(ev["t_up"], ab)
        dur = (ev["t_back"] - ev["t_up"]) / ab[1]
        m = (t >= -0.2) & (t <= dur)
        tt, a = t[m], -imu[m, 4]
        # body-z velocity (down +): its value at the step (ground truth, else the estimate),
        # then integrated from the measured specific force (level: dw/dt = g - a), on the
        # stack clock like the acceleration itself
        w0 = 0.0
        if truth_w is not None:
            w0 = float(np.interp(ev["t_up"], truth_w[0], truth_w[1]))
        elif link.rows["LOCAL_POSITION_NED"]:
            lp = _arr(link.rows["LOCAL_POSITION_NED"])
            w0 = float(np.interp(ev["t_up"], lp[:, 0], lp[:, 7]))
        dtt = np.diff(tt, prepend=tt[0])
        w = w0 + np.cumsum(np.where(tt >= 0, (ident.GRAVITY - a) * dtt, 0.0))
        pre = a[tt < 0]
        a0 = float(np.mean(pre)) if pre.size else ident.GRAVITY
        steps.append({"level": ev["level"], "t": tt[tt >= 0], "a": a[tt >= 0], "w": w[tt >= 0]})
        raw.append((ev["level"], tt, a, a0))
    settle = 0.2
    fit = ident.fit_thrust_steps(steps, settle)
    levels = [s["level"] for s in steps]
    d = fit["drag_per_s"] if math.isfinite(fit["drag_per_s"]) else 0.0
    # thrust lag: normalised, drag-corrected rise (a - d w - a0) / (A - a0) of the steps far
    # from hover, fitted as a pure delay and a first-order lag over the first 0.15 s
    lag_segs = []
    for (lvl, tt, a, a0), s_, A in zip(raw, steps, fit["accel"]):
        if abs(A - a0) > 2.0:
            w_full = np.interp(tt, s_["t"], s_["w"]) if len(s_["t"]) else np.zeros_like(tt)
            lag_segs.append((tt, (a - d * np.where(tt >= 0, w_full, 0.0) - a0) / (A - a0)))
    g, ym = ident.mean_response(lag_segs, 0.35, dt=0.002)
    lag = ident.fit_first_order(g, ym, 0.15)
    by_level = defaultdict(list)
    for lvl, A in zip(levels, fit["accel"]):
        by_level[lvl].append(A)
    lv = sorted(by_level)
    means = [float(np.mean(by_level[x])) for x in lv]
    curve = ident.fit_thrust_curve(lv + [0.0], means + [0.0])
    return {"levels": lv, "accel_mps2": [round(x, 3) for x in means],
            "accel_spread_mps2": [round(float(np.ptp(by_level[x])), 3) for x in lv],
            "vertical_drag_per_s": round(fit["drag_per_s"], 4), "residual_mps2": round(fit["residual_mps2"], 3),
            "fit": curve, "lag": lag,
            "lag_mean_response": {"t_s": [round(float(x), 4) for x in g[::2]],
                                  "y": [round(float(x), 4) for x in ym[::2]]},
            "method": f"-zacc (HIGHRES_IMU) from {settle} s after the step to its end, minus the "
                      "fitted linear vertical drag times the true vertical velocity; (0, 0) added to the fit"}


def truth_series(kind: str, link: Link, origin):
    """(t_local, N, E, D, vN, vE, vD) of the simulator's ground truth, or None."""
    import pymap3d

    if kind == "px4" and link.rows["HIL_STATE_QUATERNION"]:
        a = _arr(link.rows["HIL_STATE_QUATERNION"])
        lat, lon, alt = a[:, 2] * 1e-7, a[:, 3] * 1e-7, a[:, 4] * 1e-3
        v = a[:, 5:8] * 1e-2
    elif link.rows["SIM_STATE"]:
        a = _arr(link.rows["SIM_STATE"])
        if np.any(a[:, 1] != 0):
            lat, lon = a[:, 1] * 1e-7, a[:, 2] * 1e-7
        else:
            lat, lon = a[:, 7], a[:, 8]
        alt = a[:, 3]
        v = a[:, 4:7]
    else:
        return None
    n, e, d = pymap3d.geodetic2ned(lat, lon, alt, *origin)
    return np.column_stack([a[:, 0], n, e, d, v])


def analyse_streams(kind: str, link: Link, t0: float, t1: float, r1_gauss) -> dict:
    out = {}
    imu = _arr([r for r in link.rows["HIGHRES_IMU"] if t0 <= r[0] <= t1])
    stack_t = imu[:, 1] * 1e-6
    out["highres_imu"] = {
        "requested_hz": 250,
        "stack_time": ident.sample_timing(stack_t),
        "arrival": ident.sample_timing(imu[:, 0]),
    }
    dts = np.diff(imu[:, 1])
    out["highres_imu"]["time_usec"] = {
        "backwards": int(np.sum(dts < 0)), "repeated": int(np.sum(dts == 0)),
        "resolution_us": int(np.gcd.reduce(np.abs(dts[dts != 0]).astype(np.int64))) if np.any(dts != 0) else None,
        "note": "microseconds since boot, the stack's clock",
    }
    fu = imu[:, 11].astype(int)
    mag = imu[:, 8:11]
    changed = np.any(np.diff(mag, axis=0) != 0, axis=1)
    fresh = (fu & (0b111 << 6)) != 0
    out["highres_imu"]["mag"] = {
        "fresh_fraction": round(float(np.mean(fresh)), 4),
        "fresh_rate_hz": round(float(np.sum(fresh) / (stack_t[-1] - stack_t[0])), 2),
        "changed_fraction": round(float(np.mean(changed)), 4),
        "changed_rate_hz": round(float(np.sum(changed) / (stack_t[-1] - stack_t[0])), 2),
        "changed_when_fresh": round(float(np.mean(changed[fresh[1:]])) if np.any(fresh[1:]) else 0.0, 4),
        "changed_when_not_fresh": round(float(np.mean(changed[~fresh[1:]])) if np.any(~fresh[1:]) else 0.0, 4),
        "norm_mean": round(float(np.mean(np.linalg.norm(mag, axis=1))), 4),
        "wmm_norm_gauss": round(float(np.linalg.norm(r1_gauss)), 4),
        "scale_vs_wmm": round(float(np.mean(np.linalg.norm(mag, axis=1)) / np.linalg.norm(r1_gauss)), 2),
        "fields_updated_values": sorted({int(x) for x in np.unique(fu)})[:12],
    }
    acc_fresh = (fu & 0b111) != 0
    gyro_fresh = (fu & (0b111 << 3)) != 0
    out["highres_imu"]["acc_fresh_fraction"] = round(float(np.mean(acc_fresh)), 4)
    out["highres_imu"]["gyro_fresh_fraction"] = round(float(np.mean(gyro_fresh)), 4)
    # sensor noise at a steady hover: sample-to-sample differences / sqrt(2)
    def noise(col):
        # high-passed (minus a 101-sample moving average) at the hold: the sensor noise
        x = imu[:, col] - np.convolve(imu[:, col], np.ones(101) / 101, mode="same")
        x = x[200:-200]
        return float(np.std(x)), float(np.corrcoef(x[:-1], x[1:])[0, 1]), float(np.std(np.diff(x)) / math.sqrt(2))

    g = [noise(5 + i) for i in range(3)]
    a = [noise(2 + i) for i in range(3)]
    out["highres_imu"]["noise"] = {
        "gyro_rad_s": [round(x[0], 5) for x in g], "gyro_lag1_corr": [round(x[1], 3) for x in g],
        "acc_mps2": [round(x[0], 4) for x in a], "acc_lag1_corr": [round(x[1], 3) for x in a],
        "gyro_diff_rad_s": [round(x[2], 5) for x in g], "acc_diff_mps2": [round(x[2], 4) for x in a],
        "note": "std per sample and lag-1 autocorrelation of the high-passed signal at the hold "
                "(X, Y, Z); *_diff: std of the sample-to-sample difference / sqrt 2",
    }
    lpn = _arr([r for r in link.rows["LOCAL_POSITION_NED"] if t0 <= r[0] <= t1])
    lchanged = np.any(np.diff(lpn[:, 2:8], axis=0) != 0, axis=1)
    lt = lpn[:, 1] * 1e-3
    uniq = lt[np.concatenate([[True], np.diff(lt) > 0])]
    out["local_position_ned"] = {
        "stack_time": ident.sample_timing(lt),
        "arrival": ident.sample_timing(lpn[:, 0]),
        "changed_fraction": round(float(np.mean(lchanged)), 4),
        "changed_rate_hz": round(float(np.sum(lchanged) / (lt[-1] - lt[0])), 2),
        "distinct_time_boot_ms_rate_hz": round(float(uniq.size / (lt[-1] - lt[0])), 2),
        # white noise of the estimate itself, per changed sample: std of the second difference
        # / sqrt 6 (a smooth motion cancels, white noise of std s gives s)
        "white_noise": {
            "position_m": [round(float(np.std(np.diff(lpn[:, 2 + i], 2)) / math.sqrt(6)), 5) for i in range(3)],
            "velocity_mps": [round(float(np.std(np.diff(lpn[:, 5 + i], 2)) / math.sqrt(6)), 5) for i in range(3)],
            "note": "N, E, D; second difference of LOCAL_POSITION_NED over the hold / sqrt 6",
        },
    }
    return out


def analyse_estimate(kind: str, link: Link, t0: float, t1: float, origin) -> dict:
    tr = truth_series(kind, link, origin)
    if tr is None:
        return {"truth": None, "note": "no ground-truth stream"}
    lpn = _arr([r for r in link.rows["LOCAL_POSITION_NED"] if t0 <= r[0] <= t1])
    # estimate change instants only (the stream repeats values between estimator updates)
    keep = np.concatenate([[True], np.any(np.diff(lpn[:, 2:8], axis=0) != 0, axis=1)])
    lpn = lpn[keep]
    tt = lpn[:, 0]
    truth = np.column_stack([np.interp(tt, tr[:, 0], tr[:, k]) for k in range(1, 7)])
    ep = lpn[:, 2:5] - truth[:, 0:3]
    ev = lpn[:, 5:8] - truth[:, 3:6]
    return {"truth": "HIL_STATE_QUATERNION" if kind == "px4" else "SIM_STATE",
            "origin": [round(x, 7) for x in origin],
            "position_error_m": ident.error_stats(tt, ep),
            "velocity_error_mps": ident.error_stats(tt, ev),
            "note": "LOCAL_POSITION_NED minus the simulator's true state (geodetic -> NED about the "
                    "EKF origin, interpolated at the estimate's receipt times), over the passive hold; "
                    "the mean includes the origin offset; truth position resolution ~1 cm (degE7)"}


def analyse(kind: str, link, events, result: dict, skip=()) -> dict:
    """Every analysis section of ``result`` from the recorded rows and the flight's events."""
    origin = tuple(result.get("origin") or (47.397742, 8.545594, 488.0))
    try:
        from vtol_offboard.magfield import r1_ned

        r1 = r1_ned(origin[0], origin[1], origin[2], datetime.date.fromisoformat(result["date"][:10]))
    except Exception:  # noqa: BLE001 - pygeomag missing: the Zurich field
        r1 = (0.2152, 0.0131, 0.4327)
    tr = truth_series(kind, link, origin)
    truth_w = None if tr is None else (tr[:, 0], tr[:, 6])
    if "rates" not in skip and any(k == "rate" for k, _ in events):
        result["rate_step"] = analyse_rates(link, events)
        result["rate_step"]["method"] = (
            "HIGHRES_IMU gyro on the stack clock; t = 0 at the first SET_ATTITUDE_TARGET of the step, "
            "its send time mapped onto the stack clock (lower envelope of receipt vs stack time, offset "
            "and rate, see stack_clock); metrics per repetition (mean/std/min/max over both signs) and "
            "of the mean normalised response; definitions in sitl_stub/ident.py")
        result["rate_step"]["step_s"] = {"roll_pitch": next((e["step_s"] for k, e in events if k == "rate" and e["axis"] == 0), None),
                                         "yaw": next((e["step_s"] for k, e in events if k == "rate" and e["axis"] == 2), None)}
        result["rate_step"]["pre_s"] = 1.0
    if "thrust" not in skip and any(k == "thrust" for k, _ in events):
        result["thrust_curve"] = analyse_thrust(link, events, truth_w)
    hold = [e for k, e in events if k == "hold"]
    if "hold" not in skip and hold:
        t0, t1 = hold[0]["t0"], hold[0]["t1"]
        result.update(analyse_streams(kind, link, t0, t1, r1))
        result["estimate"] = analyse_estimate(kind, link, t0, t1, origin)
        result["clock"] = clock_rate(link, t0, t1)
    return result


def clock_rate(link, t0: float, t1: float) -> dict:
    """How fast the stack's clock ran against the companion's (monotonic) over the hold."""
    imu = _arr([r for r in link.rows["HIGHRES_IMU"] if t0 <= r[0] <= t1])
    st = imu[:, 1] * 1e-6
    return {"stack_over_wall": round(float((st[-1] - st[0]) / (imu[-1, 0] - imu[0, 0])), 5),
            "note": "stack time advanced per second of the companion's monotonic clock (the stacks' "
                    "clocks are simulated and paced to the wall clock; under load they fall behind)"}


class Recorded:
    """A recording read back from ``--raw`` (what ``analyse`` needs of a Link)."""

    def __init__(self, path: str):
        z = np.load(path)
        self.rows = defaultdict(list, {k: [tuple(r) for r in z[k]] for k in z.files if k != "events"})
        self.events = [tuple(e) for e in json.loads(str(z["events"]))]


def key_numbers(run: dict) -> dict:
    """What a repeat keeps of a run: its step metrics (of the mean responses), thrust fit and
    stream timing summaries, with its date and machine load."""
    out = {"date": run.get("date"), "command": run.get("command"), "machine": run.get("machine"),
           "hover": run.get("hover", {}).get("thrust_mean")}
    rs = run.get("rate_step", {})
    out["rate_step"] = {ax: {amp: r["of_mean_response"] for amp, r in rs.get(ax, {}).items()
                             if isinstance(r, dict) and "of_mean_response" in r} for ax in ident.AXES}
    tc = run.get("thrust_curve", {})
    out["thrust_curve"] = {k: tc.get(k) for k in ("levels", "accel_mps2", "vertical_drag_per_s", "fit", "lag")}
    hi = run.get("highres_imu", {})
    out["highres_imu"] = {"stack_time": hi.get("stack_time"), "arrival": hi.get("arrival"),
                          "mag_fresh_fraction": hi.get("mag", {}).get("fresh_fraction")}
    out["local_position_ned"] = {"arrival": run.get("local_position_ned", {}).get("arrival")}
    est = run.get("estimate", {})
    out["estimate"] = {k: {ax: est.get(k, {}).get(ax, {}).get("std") for ax in ("north", "east", "down")}
                       for k in ("position_error_m", "velocity_error_mps")}
    return out


def git_describe() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True, timeout=5).stdout.strip()
    except Exception:  # noqa: BLE001
        return ""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m bench.identify_real", description=__doc__.split("\n\n")[0],
                                 epilog=__doc__.split("\n\n", 2)[2], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stack", choices=("px4", "arducopter"), help="which real stack to start and identify")
    ap.add_argument("--instance", type=int, default=None, help="stack instance (default: px4 1, arducopter 2)")
    ap.add_argument("--out", default=None, help="JSON to write (default sitl_stub/data/real_<stack>.json)")
    ap.add_argument("--alt", type=float, default=12.0, help="hover height for the experiments [m] (default 12)")
    ap.add_argument("--amps", default="0.5,1.0", help="body-rate step amplitudes [rad/s] (default 0.5,1.0)")
    ap.add_argument("--reps", type=int, default=4, help="repetitions of each step and sign (default 4)")
    ap.add_argument("--step-s", type=float, default=0.4,
                    help="duration of each half of a roll/pitch doublet [s] (default 0.4)")
    ap.add_argument("--yaw-step-s", type=float, default=1.0,
                    help="duration of each half of a yaw doublet [s] (default 1.0: yaw is torque-limited)")
    ap.add_argument("--levels", default="0.2,0.3,0.4,0.5,0.6,0.7,0.8",
                    help="thrust step levels (default 0.2..0.8); each is flown twice")
    ap.add_argument("--hold-s", type=float, default=180.0, help="passive hold for timing and estimate [s] (default 180)")
    ap.add_argument("--raw", default=None, metavar="FILE.npz",
                    help="also save every recorded row (numpy .npz, for a second look; not for the repository)")
    ap.add_argument("--reanalyse", default=None, metavar="FILE.npz",
                    help="no flight: analyse a --raw recording again and rewrite --out (keeping its "
                         "date, command, parameters and machine note)")
    ap.add_argument("--add-repeat", default=None, metavar="RUN.json",
                    help="no flight: attach the key numbers of another run of the same stack to --out "
                         "as a repeat (the run-to-run spread the presets' tolerances are based on)")
    ap.add_argument("--skip", default="", help="comma list of experiments to skip: rates,thrust,hold")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from bench.real_stacks import RealStack

    kind = args.stack
    inst = args.instance if args.instance is not None else (1 if kind == "px4" else 2)
    if inst in (0, 3, 4, 5, 6):
        log(f"warning: instance {inst} may be someone else's (use 1 or 2)")
    out_path = Path(args.out) if args.out else DEFAULT_OUT[kind]
    amps = [float(x) for x in args.amps.split(",") if x]
    levels = [float(x) for x in args.levels.split(",") if x]
    skip = set(x for x in args.skip.split(",") if x)
    if args.add_repeat:
        result = json.loads(out_path.read_text())
        other = json.loads(Path(args.add_repeat).read_text())
        result.setdefault("repeats", [])
        result["repeats"] = [r for r in result["repeats"] if r.get("date") != other.get("date")]
        result["repeats"].append(key_numbers(other))
        out_path.write_text(json.dumps(result, indent=1) + "\n")
        log(f"added the run of {other.get('date')} to {out_path} as a repeat")
        return 0
    if args.reanalyse:
        rec = Recorded(args.reanalyse)
        result = json.loads(out_path.read_text())
        log(f"re-analysing {args.reanalyse} into {out_path}")
        analyse(kind, rec, rec.events, result, skip)
        result["analysed_with"] = git_describe()
        out_path.write_text(json.dumps(result, indent=1) + "\n")
        log(f"wrote {out_path}")
        return 0
    load0 = os.getloadavg()
    date = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    log(f"starting {kind} instance {inst} (load average {load0[0]:.2f})")
    st = RealStack.start(kind, instance=inst)
    try:
        link = Link(st.url, st.sysid, bytewise=(kind == "px4"))
    except BaseException:
        st.stop()
        raise
    fl = Flight(kind, link, args.alt)
    interrupted = []
    signal.signal(signal.SIGINT, lambda *a: interrupted.append(1))
    result = {"stack": "px4-sih" if kind == "px4" else "arducopter", "source": SOURCE[kind],
              "date": date, "command": "python -m bench.identify_real " + " ".join(sys.argv[1:] if argv is None else argv),
              "repo_commit": git_describe(), "instance": inst}
    try:
        t_start = time.monotonic()
        link.wait = None
        fl.wait_for(lambda: link.hb is not None, 30, "a heartbeat")
        want = [(HIGHRES_IMU, 250), (ATTITUDE, 100), (ATTITUDE_TARGET, 100), (LOCAL_POSITION_NED, 50),
                (GLOBAL_POSITION_INT, 10), (EXTENDED_SYS_STATE, 5), (HOME_POSITION, 1)]
        want += [(HIL_STATE_QUATERNION, 250)] if kind == "px4" else [(SIM_STATE, 100), (SIMSTATE, 10)]
        acks = {}
        for mid, hz in want:
            acks[mid] = link.interval(mid, hz)
        log(f"stream requests: {acks}")
        result["stream_acks"] = {str(k): v for k, v in acks.items()}
        result["params_at_boot"] = {n: _r(link.param_get(n)) for n in PARAMS[kind]}
        log(f"parameters: {result['params_at_boot']}")
        fl.takeoff()
        log(f"took off after {time.monotonic() - t_start:.0f} s")
        result["hover"] = fl.hover_thrust()
        log(f"hover thrust {result['hover']['thrust_mean']:.4f} (std {result['hover']['thrust_std']:.4f})")
        if "rates" not in skip:
            total = 3 * len(amps) * 2 * args.reps
            k = 0
            log(f"{total} body-rate doublets, about {total * 5.5 / 60:.0f} min")
            for rep in range(args.reps):
                for axis in range(3):
                    for amp in amps:
                        for sign in (1.0, -1.0):
                            if interrupted:
                                raise KeyboardInterrupt
                            k += 1
                            log(f"rate step {k}/{total}: {ident.AXES[axis]} {sign * amp:+.2f} rad/s")
                            fl.rate_doublet(axis, sign * amp, args.yaw_step_s if axis == 2 else args.step_s)
        if "thrust" not in skip:
            seq = levels + levels[::-1]
            for i, lvl in enumerate(seq):
                if interrupted:
                    raise KeyboardInterrupt
                log(f"thrust step {i + 1}/{len(seq)}: {lvl:.2f}")
                fl.thrust_step(lvl)
        t_hold0 = time.monotonic()
        if "hold" not in skip:
            log(f"passive hold for {args.hold_s:.0f} s (timing, estimate)")
            step = 10.0
            left = args.hold_s
            while left > 0 and not interrupted:
                fl.hold(min(step, left))
                left -= step
                log(f"  hold: {args.hold_s - max(left, 0):.0f}/{args.hold_s:.0f} s")
        t_hold1 = time.monotonic()
        result["params_after_flight"] = {n: _r(link.param_get(n)) for n in PARAMS[kind][:2]}
        fl.land()
    except BaseException as e:  # noqa: BLE001 - whatever happened, land and stop the stack
        log(f"stopping: {e!r}")
        try:
            if link.armed():
                fl.land()
        except BaseException:  # noqa: BLE001
            pass
        if not isinstance(e, KeyboardInterrupt):
            log(st.log_tail(20))
        link.close()
        st.stop()
        if not isinstance(e, (KeyboardInterrupt, RuntimeError)):
            raise
        return 1
    link.recording = False
    load1 = os.getloadavg()
    link.close()
    st.stop()
    home = link.last.get("HOME_POSITION")
    orig_msg = link.last.get("GPS_GLOBAL_ORIGIN")
    if orig_msg is not None:
        origin = (orig_msg.latitude * 1e-7, orig_msg.longitude * 1e-7, orig_msg.altitude * 1e-3)
    elif home is not None:
        origin = (home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3)
    else:
        origin = (47.397742, 8.545594, 488.0)
    result["origin"] = [round(x, 7) for x in origin]
    fl.events.append(("hold", {"t0": t_hold0, "t1": t_hold1}))
    if args.raw:
        np.savez_compressed(args.raw, events=np.array(json.dumps(fl.events)),
                            **{k: np.asarray(v, float) for k, v in link.rows.items() if v})
        log(f"raw rows saved to {args.raw}")
    log("analysing")
    analyse(kind, link, fl.events, result, skip)
    result["machine"] = {"cpus": os.cpu_count(), "loadavg_start": [round(x, 2) for x in load0],
                         "loadavg_end": [round(x, 2) for x in load1],
                         "note": "shared 2-core machine: other engineers' jobs run at the same time; "
                                 "the stacks run in real time, so load shows up as timing jitter"}
    result["duration_s"] = round(time.monotonic() - t_start, 1)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(result, indent=1) + "\n")
    log(f"wrote {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
