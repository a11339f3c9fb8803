"""The real stacks' own position controllers as the anchor for the daemon (issue 11, item 3).

    python -m bench real            # PX4 SIH and ArduCopter SITL, the step, the gps row and the 40 m leg, ~20 min
    python -m bench.bench_real --kinds px4 --json out.json
    python -m bench.bench_real --kinds arducopter --flights native gps --instance 2   # a subset, on instance 2

For each stack that is installed (``bench/real_stacks.py``), in one run and each on a fresh
instance 0 (the daemon's default configuration targets system 1 at 14540 / 5760):
1. **native**: the stack's own position controller flies the mission: take off to 5 m, fly to
   the goal (10, 5, -8), hold, land.  PX4: SET_POSITION_TARGET_LOCAL_NED (position only,
   type_mask 0x0FF8) streamed at 20 Hz, OFFBOARD by MAV_CMD_DO_SET_MODE(1, 6), arm; landing by
   AUTO.LAND.  ArduCopter: GUIDED (DO_SET_MODE(1, 4)), arm (retried while its estimator
   settles), MAV_CMD_NAV_TAKEOFF to 5 m, then the same position target at 20 Hz; LAND.
2. **daemon**: ``vtol-offboard run --connect URL --target 10,5,-8 --hold 20 --land`` with the
   default configuration, as a subprocess; its MCAP is read with ``vtol_offboard/review``.
   ``--hold 20`` (not 5) so that, once it has arrived, it is still holding through the same
   window as the native flight; it is stopped (SIGTERM: it hands over to the autopilot's hold)
   if it has not exited by the deadline.
2b. **daemon gps** (issue 18 item 5): the same daemon mission with ``[position] source = "gps"``,
   the autopilot's own horizontal position switched off first over MAVLink and read back (PX4
   EKF2_GPS_CTRL = 0, an INT32 sent as its bytes; ArduCopter EK3_SRC1_POSXY = EK3_SRC1_VELXY = 0),
   its estimate columns on the daemon's own position (``/controller/state``).
3. **the leg** (issue 13), both again: the 40 m leg to (40, 0, -8) at 5 m/s.  Native: a setpoint
   moving at 5 m/s with the velocity as feedforward; daemon: ``--target 40,0,-8 --speed 5 --hold 5
   --land``.  Arrival within 0.5 m, mean speed, overshoot, tilt (``real_metrics.leg_metrics``).

Every flight is also judged on the simulator's **ground truth** (HIL_STATE_QUATERNION on PX4 SIH,
SIM_STATE on ArduCopter SITL, 50 Hz; native: asked on the bench's link; daemon: ``[streams]
truth_hz = 50`` in its configuration, read from its log): the truth's displacement from the
take-off spot against the target, arrival within 1 m, p50/p95 5-20 s after it
(``real_metrics.truth_metrics``).  ``--instance N`` flies instance N (PX4: system N + 1, ports
14540 + N; ArduCopter: tcp 5760 + 10 N); progress lines go to stderr.

All metrics (``bench/real_metrics.py``) are on the stack's clock (time_boot_ms / time_usec) over
the same window for everyone: 15 s to 30 s after the goal was commanded.  The native
controllers' body rates are the rate setpoint they echo in ATTITUDE_TARGET; the measured body
rate (ATTITUDE rollspeed, pitchspeed, yawspeed) is given for both.  The native results are also
written to ``bench/real_anchor.json``: the acceptance flights (``tests/test_real_sitl.py``) hold
the daemon's hold error to 1.1x of them.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import real_metrics as RM
from bench.real_stacks import RealStack, unavailable_reason

ROOT = Path(__file__).resolve().parent.parent
ANCHOR = ROOT / "bench" / "real_anchor.json"
GOAL = (10.0, 5.0, -8.0)
TAKEOFF_ALT = 5.0
KINDS = ("px4", "arducopter")
MASK_POSITION_ONLY = 0x0FF8     # ignore velocity, acceleration, yaw, yaw rate (bits 3..11)
MASK_POSITION_VELOCITY = 0x0FC0  # ignore acceleration, force, yaw, yaw rate (bits 6..11)
MASK_YAW_IGNORED = 0x0400        # bit 10: cleared when a native flight is given a yaw
LEG_GOAL = (40.0, 0.0, -8.0)     # issue 13: the 40 m leg at 5 m/s
LEG_SPEED = 5.0
DAEMON_DEADLINE_S = {"px4": 150.0, "arducopter": 210.0}   # wall, from the daemon's start
STREAMS = ((32, 50.0), (30, 50.0), (83, 50.0), (245, 5.0))   # LOCAL_POSITION_NED, ATTITUDE,
                                                              # ATTITUDE_TARGET, EXTENDED_SYS_STATE
TRUTH_MSG = {"px4": 115, "arducopter": 108}    # HIL_STATE_QUATERNION (PX4 SIH), SIM_STATE (ArduPilot SITL)
TRUTH_HZ = 50.0
# issue 18 item 5: the daemon flying on the raw GPS, with the autopilot's horizontal estimate off
GPS_PARAMS = {"px4": (("EKF2_GPS_CTRL", 0, "INT32"),),
              "arducopter": (("EK3_SRC1_POSXY", 0, "REAL32"), ("EK3_SRC1_VELXY", 0, "REAL32"))}
GPS_LABEL = {"px4": "daemon gps, PX4 EKF2_GPS_CTRL=0", "arducopter": "daemon gps, ArduCopter EK3_SRC1_POSXY=0/VELXY=0"}
GPS_CONFIG = {"position": {"source": '"gps"'}}


def _progress(text: str) -> None:
    print(f"[bench real] {text}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------ native flight (shell)
class _Recorder:
    """Reads the stack's messages into arrays on its own clock; remembers the newest stamp."""

    def __init__(self, conn, sysid):
        self.conn, self.sysid = conn, sysid
        self.t_vehicle = None
        self.pos, self.att, self.tgt = [], [], []
        self.armed = None
        self.mode = None
        self.landed_state = None
        self.texts = []
        self.truth = []              # (vehicle s at arrival, lat 1e-7, lon 1e-7, alt raw)
        self.truth_yaw = []          # (vehicle s at arrival, true yaw rad)
        self.yaw = []                # (vehicle s, ATTITUDE yaw rad): the autopilot's estimate
        self.params = {}             # name -> value read back (PARAM_VALUE, decoded by type)

    def pump(self, timeout=0.02):
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        while m is not None:
            self._one(m)
            m = self.conn.recv_match(blocking=False)

    def _one(self, m):
        if m.get_srcSystem() != self.sysid:
            return
        typ = m.get_type()
        if typ == "LOCAL_POSITION_NED":
            t = m.time_boot_ms * 1e-3
            self.t_vehicle = t if self.t_vehicle is None else max(self.t_vehicle, t)
            self.pos.append((t, m.x, m.y, m.z))
        elif typ == "ATTITUDE":
            t = m.time_boot_ms * 1e-3
            self.t_vehicle = t if self.t_vehicle is None else max(self.t_vehicle, t)
            self.att.append((t, m.roll, m.pitch, m.rollspeed, m.pitchspeed, m.yawspeed))
            self.yaw.append((t, m.yaw))
        elif typ == "ATTITUDE_TARGET":
            self.tgt.append((m.time_boot_ms * 1e-3, m.body_roll_rate, m.body_pitch_rate,
                             m.body_yaw_rate, m.thrust))
        elif typ == "HEARTBEAT" and m.get_srcComponent() == 1:
            self.armed = bool(m.base_mode & 128)
            self.mode = m.custom_mode
        elif typ == "EXTENDED_SYS_STATE":
            self.landed_state = m.landed_state
        elif typ == "STATUSTEXT":
            self.texts.append(m.text)
        elif typ == "HIL_STATE_QUATERNION" and self.t_vehicle is not None:   # time_usec reads 0: stamp on arrival
            self.truth.append((self.t_vehicle, m.lat, m.lon, m.alt))
            self.truth_yaw.append((self.t_vehicle, float(RM.quat_yaw(m.attitude_quaternion)[0])))
        elif typ == "SIM_STATE" and self.t_vehicle is not None:              # no clock: stamp on arrival
            self.truth.append((self.t_vehicle, getattr(m, "lat_int", 0) or int(round(m.lat * 1e7)),
                               getattr(m, "lon_int", 0) or int(round(m.lon * 1e7)), m.alt))
            self.truth_yaw.append((self.t_vehicle, m.yaw))
        elif typ == "PARAM_VALUE":
            self.params[m.param_id] = decode_param(m)

    def truth_ned(self, kind: str):
        """(t vehicle s, NED from the take-off spot) of the truth received (module RM docstring)."""
        if not self.truth:
            return np.zeros(0), np.zeros((0, 3))
        a = np.array(self.truth, dtype=float)
        lat, lon, alt = RM.truth_from_fields(kind, a[:, 1], a[:, 2], a[:, 3])
        return a[:, 0], RM.geodetic_to_ned(lat, lon, alt)

    @property
    def p(self):
        return np.array(self.pos[-1][1:]) if self.pos else None

    def arrays(self, t_goal, goal=GOAL) -> RM.FlightArrays:
        fa = RM.FlightArrays(goal=tuple(goal), t_goal=t_goal)
        if self.pos:
            a = np.array(self.pos)
            fa.t_pos, fa.pos = a[:, 0], a[:, 1:4]
        if self.att:
            a = np.array(self.att)
            fa.t_att, fa.roll, fa.pitch = a[:, 0], a[:, 1], a[:, 2]
        if self.tgt:
            a = np.array(self.tgt)
            fa.t_rate, fa.rate, fa.t_thrust, fa.thrust = a[:, 0], a[:, 1:4], a[:, 0], a[:, 4]
            fa.rate_source = "ATTITUDE_TARGET echo"
        return fa

    def measured_rates(self):
        a = np.array(self.att) if self.att else np.zeros((0, 6))
        return a[:, 0], a[:, 3:6]


def _until(rec, cond, deadline_s, what, tick=None):
    """Pump messages (calling ``tick`` between reads) until ``cond()`` or the wall deadline."""
    end = time.monotonic() + deadline_s
    while not cond():
        if time.monotonic() > end:
            raise TimeoutError(f"{what} not within {deadline_s:.0f} s")
        rec.pump()
        if tick:
            tick()


PARAM_TYPES = {"INT32": 6, "REAL32": 9}


def encode_param(value, ptype: str) -> float:
    """PARAM_SET's float: an INT32's bytes as the float (PX4), a REAL32 as itself."""
    import struct
    if ptype == "INT32":
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param(m):
    """PARAM_VALUE's value by its type: PX4 sends an INT32 bit-for-bit in the float."""
    import struct
    if m.param_type == 6:
        return struct.unpack("<i", struct.pack("<f", m.param_value))[0]
    return m.param_value


def set_params(conn, rec, sysid: int, params, tick=None, timeout_s: float = 10.0) -> dict:
    """PARAM_SET each (name, value, type) and read it back (PARAM_REQUEST_READ) until it reads
    the value asked; {name: value read}; TimeoutError naming the parameter otherwise."""
    got = {}
    for name, value, ptype in params:
        rec.params.pop(name, None)
        last = -1e9

        def tick_set():
            nonlocal last
            if tick:
                tick()
            if time.monotonic() - last > 1.0:
                conn.mav.param_set_send(sysid, 1, name.encode(), encode_param(value, ptype), PARAM_TYPES[ptype])
                conn.mav.param_request_read_send(sysid, 1, name.encode(), -1)
                last = time.monotonic()
        _until(rec, lambda: name in rec.params and abs(float(rec.params[name]) - float(value)) < 1e-6,
               timeout_s, f"parameter {name} = {value}", tick_set)
        got[name] = rec.params[name]
        _progress(f"parameter {name} = {got[name]} (read back)")
    return got


def set_params_on_fresh_link(st, params) -> dict:
    """Open a link to the stack, set ``params``, close it (before the daemon takes the port)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(st.url, source_system=255, source_component=190, dialect="common")
    try:
        rec = _Recorder(conn, st.sysid)
        if conn.wait_heartbeat(timeout=30) is None:
            raise RuntimeError(f"no heartbeat from {st.url}")
        hb = {"t": 0.0}

        def tick():
            if time.monotonic() - hb["t"] >= 1.0:
                conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                hb["t"] = time.monotonic()
        return set_params(conn, rec, st.sysid, params, tick)
    finally:
        conn.close()


def fly_native(kind: str, instance: int = 0, goal=GOAL, speed: float | None = None, params=(),
               label: str | None = None, prepare=None, yaw_deg: float | None = None) -> dict:
    """Fly the mission with the stack's own position controller; metrics and what happened.

    ``yaw_deg`` (NED degrees) is sent as the setpoint's yaw (type_mask bit 10 cleared), the
    native counterpart of the daemon's ``--yaw``; None leaves the yaw to the stack (held).

    ``speed`` None: the goal is one position setpoint (a step).  Otherwise the leg: a setpoint
    moving from where the vehicle is to ``goal`` at ``speed`` (m/s) with that velocity as
    feedforward (type_mask position + velocity), the way a companion hands a native controller
    a 5 m/s leg; then the goal itself."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    _progress(f"{kind} native: starting instance {instance}")
    st = RealStack.start(kind, instance=instance)
    info = {"controller": label or f"{kind} native", "events": []}
    try:
        if prepare is not None:        # on its own link, closed before the flight's
            info["prepare"] = prepare(st)
        conn = mavutil.mavlink_connection(st.url, source_system=255, source_component=190, dialect="common")
        rec = _Recorder(conn, st.sysid)
        hb = conn.wait_heartbeat(timeout=30)
        if hb is None:
            raise RuntimeError(f"no heartbeat from {st.url}")
        sysid, comp = st.sysid, 1
        last = {"hb": 0.0, "sp": 0.0, "req": 0.0}
        sp = {"p": None, "leg": None}

        def cmd(command, *params):
            p = list(params) + [0.0] * (7 - len(params))
            conn.mav.command_long_send(sysid, comp, command, 0, *p)

        def tick():
            now = time.monotonic()
            if now - last["hb"] >= 1.0:
                conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                last["hb"] = now
            if sp["p"] is not None and now - last["sp"] >= 0.05:
                x, y, z = sp["p"]
                mask, v = MASK_POSITION_ONLY, (0.0, 0.0, 0.0)
                if sp["leg"] is not None:      # the moving setpoint, on the vehicle clock
                    a, t0, length = sp["leg"]
                    d = (np.asarray(goal) - a) / length
                    s = min(speed * max(rec.t_vehicle - t0, 0.0), length)
                    x, y, z = a + s * d
                    v = tuple(speed * d) if s < length else (0.0, 0.0, 0.0)
                    mask = MASK_POSITION_VELOCITY
                yaw = 0.0
                if yaw_deg is not None:
                    mask &= ~MASK_YAW_IGNORED
                    yaw = math.radians(yaw_deg)
                conn.mav.set_position_target_local_ned_send(int((rec.t_vehicle or 0) * 1e3) & 0xFFFFFFFF,
                                                            sysid, comp, 1, mask,
                                                            x, y, z, *v, 0, 0, 0, yaw, 0)
                last["sp"] = now

        def request_streams():
            for mid, hz in STREAMS + ((TRUTH_MSG[kind], TRUTH_HZ),):
                cmd(511, mid, 1e6 / hz)

        def wait_estimate():
            tick()
            if time.monotonic() - last["req"] > 2.0:   # until acknowledged streams flow
                request_streams()
                last["req"] = time.monotonic()
        # ArduCopter starts LOCAL_POSITION_NED once its EKF has an origin (~20 s)
        _until(rec, lambda: len(rec.pos) > 0 and len(rec.att) > 0, 90, "a position estimate", wait_estimate)
        if params:
            info["params"] = set_params(conn, rec, sysid, params, wait_estimate)
        _until(rec, lambda: len(rec.truth) > 0, 10, "the simulator's truth", wait_estimate)
        p0 = rec.p
        takeoff = (float(p0[0]), float(p0[1]), -TAKEOFF_ALT)
        _progress(f"{kind} native: estimate at ({p0[0]:.2f}, {p0[1]:.2f}, {p0[2]:.2f}); arming")
        retry = {"t": -1e9}
        if kind == "px4":
            sp["p"] = takeoff

            def arm_px4():
                tick()
                if time.monotonic() - retry["t"] > 1.0:
                    cmd(176, 1, 6)           # OFFBOARD
                    cmd(400, 1)              # arm
                    retry["t"] = time.monotonic()
            _until(rec, lambda: rec.armed and rec.mode == (6 << 16), 30, "PX4 OFFBOARD and armed", arm_px4)
        else:
            def arm_ardu():
                tick()
                if time.monotonic() - retry["t"] > 2.5:
                    cmd(176, 1, 4)           # GUIDED
                    cmd(400, 1)              # arm (refused until the EKF uses GPS, ~40 s)
                    retry["t"] = time.monotonic()
            _until(rec, lambda: rec.armed and rec.mode == 4, 120, "ArduCopter GUIDED and armed", arm_ardu)
            retry["t"] = -1e9

            def takeoff_cmd():
                tick()
                if time.monotonic() - retry["t"] > 2.0 and (rec.p is None or -rec.p[2] < 0.5):
                    cmd(22, 0, 0, 0, 0, 0, 0, TAKEOFF_ALT)   # MAV_CMD_NAV_TAKEOFF
                    retry["t"] = time.monotonic()
            _until(rec, lambda: rec.p is not None and -rec.p[2] > 1.0, 30, "ArduCopter take-off", takeoff_cmd)
        t_arm = rec.t_vehicle
        info["events"].append(("armed", t_arm))
        _progress(f"{kind} native: armed at {t_arm:.1f} s (vehicle clock); taking off to {TAKEOFF_ALT:.0f} m")
        # take-off done: within 0.25 m of 5 m for 1 s (or 30 s, then on anyway)
        inside = {"since": None}

        def took_off():
            if rec.p is None:
                return False
            if abs(-rec.p[2] - TAKEOFF_ALT) <= 0.25:
                inside["since"] = inside["since"] if inside["since"] is not None else rec.t_vehicle
                return rec.t_vehicle - inside["since"] >= 1.0
            inside["since"] = None
            return False
        try:
            _until(rec, took_off, 30, "take-off to 5 m", tick)
        except TimeoutError as exc:
            info["events"].append(("takeoff_timeout", rec.t_vehicle))
            _progress(f"{kind} native: {exc}; going on")
        start = rec.p.copy()
        t_goal = rec.t_vehicle
        hold_until = t_goal + RM.BENCH_WINDOW_S[1]
        if speed is not None:
            length = float(np.linalg.norm(np.asarray(goal) - start))
            sp["leg"] = (start, t_goal, length)
            hold_until = t_goal + length / speed + 15.0
        sp["p"] = tuple(goal)
        last["sp"] = 0.0
        tick()
        info["events"].append(("goal", t_goal))
        info["start"] = [float(x) for x in start]
        _progress(f"{kind} native: goal {tuple(goal)} commanded at {t_goal:.1f} s"
                  + (f" (a leg at {speed:g} m/s)" if speed else "") + f"; holding until +{hold_until - t_goal:.0f} s")
        _until(rec, lambda: rec.t_vehicle >= hold_until + 0.5, 60 + (hold_until - t_goal), "the hold window", tick)
        _progress(f"{kind} native: landing")
        retry["t"] = -1e9
        land_mode = (4 << 16) | (6 << 24) if kind == "px4" else 9

        def land():
            tick()
            if rec.mode == land_mode:
                sp["p"] = None          # keep the setpoints until the autopilot has the vehicle
            elif time.monotonic() - retry["t"] > 1.0:
                cmd(176, 1, 4, 6) if kind == "px4" else cmd(176, 1, 9)
                retry["t"] = time.monotonic()
        _until(rec, lambda: rec.armed is False, 90, "landing and disarm", land)
        info["events"].append(("disarmed", rec.t_vehicle))
        info["landed_state"] = rec.landed_state
        info["disarmed"] = True
        fa = rec.arrays(t_goal, goal)
        info["metrics"] = RM.bench_metrics(fa)
        if speed is not None:
            info["leg"] = RM.leg_metrics(fa, start)
        tt, tned = rec.truth_ned(kind)
        info["truth"] = RM.truth_metrics(tt, tned, goal, t_goal)
        if speed is not None:
            info["truth_leg"] = RM.truth_leg_metrics(tt, tned, goal, t_goal)
        info["yaw"] = _yaw_window(info["truth"], t_goal, *_cols(rec.truth_yaw), *_cols(rec.yaw))
        tr, wr = rec.measured_rates()
        w = RM.window(tr, t_goal + RM.BENCH_WINDOW_S[0], t_goal + RM.BENCH_WINDOW_S[1])
        info["metrics"]["measured_rate_std_rad_s"] = RM.vector_std(wr[w])
        info["rate_source"] = fa.rate_source
        info["flight_s"] = rec.t_vehicle - t_arm
        conn.close()
    finally:
        st.stop()
    _progress(f"{kind} native: done ({_line(info['metrics'])}; {_tline(info.get('truth', {}))})")
    return info


# ------------------------------------------------------------------ daemon flight (shell)
def config_toml(sysid: int, sections: dict | None = None) -> str:
    """The daemon's TOML: ``[streams] truth_hz`` always (the truth is recorded in its log), the
    link's system ids for an instance other than 0, and ``sections`` ({section: {key: TOML value}})."""
    cfg = {"streams": {"truth_hz": f"{TRUTH_HZ:g}"}}
    if sysid != 1:               # another instance: the default configuration targets system 1
        cfg["link"] = {"system_id": str(sysid), "target_system": str(sysid)}
    for sec, kv in (sections or {}).items():
        cfg.setdefault(sec, {}).update(kv)
    return "".join(f"[{sec}]\n" + "".join(f"{k} = {v}\n" for k, v in kv.items()) + "\n" for sec, kv in cfg.items())


def fly_daemon(kind: str, instance: int = 0, hold_s: float = 20.0, keep_logs: bool = False,
               goal=GOAL, speed: float | None = None, params=(), config: dict | None = None,
               estimate: str = "autopilot", label: str = "vtol-offboard (default config)",
               prepare=None, yaw_deg: float | None = None) -> dict:
    """``vtol-offboard run`` on a fresh stack; metrics from its log (the log is deleted afterwards
    unless ``keep_logs``; then its path is in ``info["log"]``).  ``speed``: ``--speed`` for the leg
    (issue 13), leg metrics from the mission's first sample.  ``params``: (name, value, type) set
    over MAVLink (and read back) after the stack is up, before the daemon starts.  ``config``:
    extra TOML sections (``config_toml``); ``[streams] truth_hz = 50`` is always given, so every
    flight is judged on the simulator's truth as well.  ``estimate``: the position the estimate
    columns use ("autopilot": LOCAL_POSITION_NED; "daemon": the daemon's own, /controller/state).
    ``yaw_deg``: ``--yaw`` (NED degrees); None flies without one (the nose north)."""
    from vtol_offboard.review.logfile import FlightLog

    _progress(f"{kind} {label}: starting instance {instance}")
    st = RealStack.start(kind, instance=instance)
    info = {"controller": label, "events": [], "estimate": estimate}
    work = Path(tempfile.mkdtemp(prefix=f"bench-real-{kind}-"))
    try:
        if params:
            info["params"] = set_params_on_fresh_link(st, params)
        if prepare is not None:
            info["prepare"] = prepare(st)
        summary = work / "summary.json"
        cfg = work / "bench.toml"
        cfg.write_text(config_toml(st.sysid, config))
        info["config"] = cfg.read_text()
        argv = [sys.executable, "-m", "vtol_offboard.cli", "run", "--connect", st.url,
                "--target", ",".join(f"{x:g}" for x in goal), "--hold", f"{hold_s:g}", "--land",
                "--log-dir", str(work), "--summary-json", str(summary), "--config", str(cfg)]
        if speed is not None:
            argv += ["--speed", f"{speed:g}"]
        if yaw_deg is not None:
            argv += ["--yaw", f"{yaw_deg:g}"]
        info["command"] = "vtol-offboard " + " ".join(argv[3:])
        code, out = run_daemon_process(argv, DAEMON_DEADLINE_S[kind], tag=f"{kind} daemon")
        info["exit_code"], info["console_tail"] = code, out[-15:]
        summ = json.loads(summary.read_text()) if summary.exists() else {}
        info["summary"] = {k: summ.get(k) for k in ("phase", "reason", "exit_code", "failsafe", "final_error_m")}
        logs = sorted(work.glob("*.mcap"))
        if not logs:
            raise RuntimeError(f"the daemon wrote no log; console:\n" + "\n".join(out[-30:]))
        log = FlightLog.open(str(logs[-1]))
        fa, spans = RM.daemon_arrays(log, goal, estimate=estimate)
        info["spans"] = spans
        if speed is not None and fa.t_goal is not None and len(fa.t_pos):
            i0 = min(int(np.searchsorted(fa.t_pos, fa.t_goal)), len(fa.t_pos) - 1)
            info["start"] = [float(x) for x in fa.pos[i0]]
            info["leg"] = RM.leg_metrics(fa, fa.pos[i0])
        info["final"] = RM.final_state(log)
        info["metrics"] = RM.bench_metrics(fa)
        tt, tned = RM.daemon_truth(log, kind)
        info["truth"] = RM.truth_metrics(tt, tned, goal, fa.t_goal)
        if speed is not None:
            info["truth_leg"] = RM.truth_leg_metrics(tt, tned, goal, fa.t_goal)
        info["yaw"] = _yaw_window(info["truth"], fa.t_goal, *RM.daemon_yaw(log, kind))
        if log.has("/mavlink/in/ATTITUDE"):
            t = log.field("/mavlink/in/ATTITUDE", "time_boot_ms", 0) * 1e-3
            wr = np.column_stack([log.field("/mavlink/in/ATTITUDE", k, 0) for k in ("rollspeed", "pitchspeed", "yawspeed")])
            if fa.t_goal is not None:
                w = RM.window(t, fa.t_goal + RM.BENCH_WINDOW_S[0], fa.t_goal + RM.BENCH_WINDOW_S[1])
                info["metrics"]["measured_rate_std_rad_s"] = RM.vector_std(wr[w])
        if spans.get("hold"):
            info["metrics_own_hold"] = RM.hold_metrics(fa, *spans["hold"])
        info["rate_source"] = fa.rate_source
        info["log"] = str(logs[-1]) if keep_logs else None
    finally:
        st.stop()
        if not keep_logs:
            shutil.rmtree(work, ignore_errors=True)
    _progress(f"{kind} {label}: exit {info.get('exit_code')}, {info.get('summary', {}).get('phase')} "
              f"({_line(info.get('metrics', {}))}; {_tline(info.get('truth', {}))})")
    return info


def run_daemon_process(argv, deadline_s: float, tag: str = "daemon") -> tuple[int, list[str]]:
    """Run the daemon, echo its phase lines as progress, SIGTERM it at the wall deadline (then
    SIGKILL after 20 s); (exit code, console lines)."""
    import threading

    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines: list[str] = []

    def pump():
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))
            if "phase" in line or "FAILSAFE" in line or "end:" in line:
                _progress(f"{tag}: {line.strip()}")

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    try:
        proc.wait(deadline_s)
    except subprocess.TimeoutExpired:
        _progress(f"{tag}: still running after {deadline_s:.0f} s: SIGTERM")
        lines.append(f"[bench] SIGTERM after {deadline_s:.0f} s")
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    th.join(5)
    return proc.returncode, lines


# ------------------------------------------------------------------ report (pure)
def _f(x, fmt="{:.2f}"):
    return "-" if x is None else fmt.format(x)


def _line(m: dict) -> str:
    return (f"hold p50 {_f(m.get('hold_error_p50_m'), '{:.3f}')} m, p95 {_f(m.get('hold_error_p95_m'), '{:.3f}')} m, "
            f"settle {_f(m.get('settling_time_s'), '{:.1f}')} s, tilt p95 {_f(m.get('tilt_p95_deg'), '{:.1f}')} deg, "
            f"rate std {_f(m.get('rate_std_rad_s'), '{:.3f}')} rad/s")


def _cols(rows):
    a = np.array(rows, dtype=float).reshape(-1, 2)
    return a[:, 0], a[:, 1]


def _yaw_window(truth: dict, t_goal, tt, yt, te, ye) -> dict:
    """Yaw metrics over the truth's hold window (5-20 s after its arrival), else the bench window."""
    if t_goal is None:
        return RM.yaw_metrics(tt, yt, te, ye, np.inf, -np.inf)
    if truth.get("truth_arrival_s") is not None:
        t0 = t_goal + truth["truth_arrival_s"]
        return RM.yaw_metrics(tt, yt, te, ye, t0 + RM.TRUTH_WINDOW_S[0], t0 + RM.TRUTH_WINDOW_S[1])
    return RM.yaw_metrics(tt, yt, te, ye, t_goal + RM.BENCH_WINDOW_S[0], t_goal + RM.BENCH_WINDOW_S[1])


def _tline(m: dict) -> str:
    return (f"truth: arrival {_f(m.get('truth_arrival_s'), '{:.1f}')} s, horizontal p50 "
            f"{_f(m.get('truth_h_p50_m'), '{:.3f}')} m, p95 {_f(m.get('truth_h_p95_m'), '{:.3f}')} m")


def _range(r):
    return "-" if not r else f"{r[0]:.2f}–{r[1]:.2f}"


ROWS = (("settling time into 0.25 m [s]", "settling_time_s", "{:.1f}"),
        ("hold error p50 [m]", "hold_error_p50_m", "{:.3f}"),
        ("hold error p95 [m]", "hold_error_p95_m", "{:.3f}"),
        ("tilt p95 [deg]", "tilt_p95_deg", "{:.1f}"),
        ("body-rate std, commanded [rad/s]", "rate_std_rad_s", "{:.3f}"),
        ("body-rate std, measured (ATTITUDE) [rad/s]", "measured_rate_std_rad_s", "{:.3f}"))
TRUTH_ROWS = ((f"truth: within {RM.TRUTH_ARRIVE_M:g} m of (N, E) after [s]", "truth_arrival_s", "{:.1f}"),
              ("truth: horizontal error p50, 5–20 s after arrival [m]", "truth_h_p50_m", "{:.3f}"),
              ("truth: horizontal error p95, 5–20 s after arrival [m]", "truth_h_p95_m", "{:.3f}"),
              ("truth: vertical error p50, 5–20 s after arrival [m]", "truth_v_p50_m", "{:.3f}"),
              ("truth: horizontal error p50, 15–30 s after the goal [m]", "truth_bench_h_p50_m", "{:.3f}"),
              ("truth: closest horizontal approach [m]", "truth_closest_m", "{:.3f}"))
# the flights of one stack, in the table's column order: (key in results, column title)
COLUMNS = (("native", "native"), ("daemon", "daemon"), ("gps", "daemon gps"))

TRUTH_TEXT = ("**Truth** (issue 18): the simulator's ground truth (PX4 SIH HIL_STATE_QUATERNION, "
              "ArduCopter SITL SIM_STATE, 50 Hz, stamped on arrival) as the displacement from the take-off "
              "spot (its first sample, on the ground; pymap3d NED), against the target's (N, E): it needs no "
              "estimate and no shared origin. Arrival: the first truth sample within "
              f"{RM.TRUTH_ARRIVE_M:g} m horizontally of the target (1 m, not 0.5: a controller holding its "
              "estimate on the goal holds the truth off it by the estimate's origin error, up to about 1 m "
              "on PX4 SIH); the truth's hold is judged 5–20 s after that arrival. The estimate rows above the "
              "truth rows are what each controller flew on: LOCAL_POSITION_NED, except the gps rows (the "
              "daemon's own position from GPS_RAW_INT, its /controller/state).")


def _flight_notes(kind: str, key: str, r: dict) -> list[str]:
    out = []
    name = dict(COLUMNS).get(key, key)
    if "error" in r:
        out.append(f"- {name} flight failed: {r['error']}")
    if r.get("params"):
        out.append(f"- {name}: parameters set over MAVLink before the flight and read back: "
                   + ", ".join(f"{k} = {v:g}" for k, v in r["params"].items()))
    if "exit_code" in r:
        sm = r.get("summary", {})
        fin = r.get("final", {})
        own = r.get("metrics_own_hold")
        out.append(f"- {name}: exit {r['exit_code']}, ended in phase `{sm.get('phase')}`"
                   + (f" ({sm.get('reason')})" if sm.get("reason") else "")
                   + f"; at the end armed={fin.get('armed')}, landed_state={fin.get('landed_state')}"
                   + ("; its own hold phase: " + _line(own) if own else ""))
        if r["exit_code"] != 0 and r.get("console_tail"):
            out.append(f"  console tail: `" + " / ".join(x.strip() for x in r["console_tail"][-4:]) + "`")
    if "landed_state" in r:
        out.append(f"- {name}: landed and disarmed (landed_state {r['landed_state']}); "
                   f"armed flight {r.get('flight_s', 0):.0f} s")
    return out


def stack_table(kind: str, r: dict, columns=COLUMNS, ratio_of="daemon") -> list[str]:
    """One stack's table: estimate rows, then truth rows; a ratio column daemon / native."""
    cols = [(k, t) for k, t in columns if k in r] or [("native", "native"), ("daemon", "daemon")]
    title = {k: (GPS_LABEL.get(kind, t) if k == "gps" else t) for k, t in cols}
    head = "| metric | " + " | ".join(
        title[k] + (f" | {k} / native" if k != "native" and k != ratio_of and "native" in r else "")
        + (" | daemon / native" if k == ratio_of else "") for k, _ in cols) + " |"
    ncols = head.count("|") - 1
    out = [head, "|" + "---|" * ncols]

    def row(label, get, fmt):
        cells = []
        for k, _ in cols:
            v = get(r.get(k, {}))
            cells.append(_f(v, fmt))
            if k != "native" and "native" in r or k == ratio_of:
                cells.append(_f(RM.ratio(v, get(r.get("native", {}))), "{:.2f}x"))
        return f"| {label} | " + " | ".join(cells) + " |"
    for label, key, fmt in ROWS:
        out.append(row(label, lambda x, key=key: x.get("metrics", {}).get(key), fmt))
    out.append(f"| thrust range in the window | " + " | ".join(
        _range(r.get(k, {}).get("metrics", {}).get("thrust_range")) + (" | " if (k != "native" and "native" in r or k == ratio_of) else "")
        for k, _ in cols) + " |")
    out.append(f"| window observed [s] | " + " | ".join(
        _f(r.get(k, {}).get("metrics", {}).get("observed_s"), "{:.1f}") + (" | " if (k != "native" and "native" in r or k == ratio_of) else "")
        for k, _ in cols) + " |")
    for label, key, fmt in TRUTH_ROWS:
        out.append(row(label, lambda x, key=key: x.get("truth", {}).get(key), fmt))
    return out


def markdown(results: dict, skipped: dict, command: str, instance: int = 0) -> str:
    out = ["## Real flight stacks: their own position controllers vs the daemon", "",
           f"Made by `{command}` (one run; each flight on a fresh instance {instance} of the stack). "
           f"Mission: take off to 5 m, fly to {GOAL}, hold, land. Native: PX4 OFFBOARD with "
           "SET_POSITION_TARGET_LOCAL_NED (position only) at 20 Hz; ArduCopter GUIDED, "
           "MAV_CMD_NAV_TAKEOFF, then the same target. Daemon: `vtol-offboard run --connect URL "
           "--target 10,5,-8 --hold 20 --land`, default configuration but `[streams] truth_hz = 50` (hold 20 s so that an arrived "
           "daemon is still holding through the window); daemon gps: the same with `[position] source = \"gps\"`, "
           "the autopilot's horizontal position switched off first (PX4 EKF2_GPS_CTRL = 0; ArduCopter "
           "EK3_SRC1_POSXY = 0 and EK3_SRC1_VELXY = 0, set over MAVLink and read back). All on the stack's clock "
           "(time_boot_ms), window **15–30 s after the goal was commanded** for everyone; "
           "settling: into 0.25 m of the goal and staying until the window's end; hold error: "
           "|estimate - goal|; body-rate std: sqrt of the summed per-axis variances "
           "(native: the rate setpoint echoed in ATTITUDE_TARGET; daemon: its SET_ATTITUDE_TARGET); "
           "thrust: the normalised command in the window.", "", TRUTH_TEXT, ""]
    for kind, why in skipped.items():
        out.append(f"- {kind}: not run ({why})")
    if skipped:
        out.append("")
    for kind, r in results.items():
        if not any(k in r for k, _ in COLUMNS):
            continue
        out += [f"### {kind}", ""] + stack_table(kind, r) + [""]
        for k, _ in COLUMNS:
            if k in r:
                out += _flight_notes(kind, k, r[k])
        out.append("")
    legs = leg_markdown(results)
    if legs:
        out += [legs, ""]
    return "\n".join(out).rstrip() + "\n"


LEG_ROWS = (("within 0.5 m of the goal after [s]", "arrival_s", "{:.1f}"),
            ("mean speed over the leg [m/s]", "mean_speed_m_s", "{:.2f}"),
            ("overshoot past the goal [m]", "overshoot_m", "{:.2f}"),
            ("tilt p95 / max on the leg [deg]", ("tilt_p95_deg", "tilt_max_deg"), "{:.1f}"),
            ("body-rate std on the leg, commanded [rad/s]", "rate_std_rad_s", "{:.3f}"),
            (f"truth: within {RM.TRUTH_ARRIVE_M:g} m horizontally after [s]", ("truth_leg", "truth_arrival_s"), "{:.1f}"),
            ("truth: overshoot past the goal, horizontal [m]", ("truth_leg", "truth_overshoot_m"), "{:.2f}"))


def leg_markdown(results: dict) -> str:
    """The 40 m leg at 5 m/s (issue 13) for every stack that flew it; '' if none did."""
    kinds = [k for k, r in results.items() if "native_leg" in r or "daemon_leg" in r]
    if not kinds:
        return ""
    out = [f"### The {LEG_GOAL[0]:.0f} m leg at {LEG_SPEED:g} m/s", "",
           f"From the take-off point (5 m up) to {LEG_GOAL}. Native: a setpoint moving at {LEG_SPEED:g} m/s "
           "with that velocity as feedforward (SET_POSITION_TARGET_LOCAL_NED position + velocity, 20 Hz), "
           f"then the goal. Daemon: `vtol-offboard run --connect URL --target "
           f"{','.join(f'{x:g}' for x in LEG_GOAL)} --hold 5 --land --speed {LEG_SPEED:g}`. "
           "Arrival: the first estimate within 0.5 m of the goal, from the leg's start; overshoot: "
           "the largest excursion past the goal along the leg, up to 5 s after arrival; the truth rows "
           f"the same on the truth's displacement from the take-off spot, horizontally, within {RM.TRUTH_ARRIVE_M:g} m.", ""]
    head = "| metric | " + " | ".join(f"{k} native | {k} daemon" for k in kinds) + " |"
    out += [head, "|---|" + "---|---|" * len(kinds)]

    def cell(r, key, fmt):
        if isinstance(key, tuple) and key[0] == "truth_leg":
            return _f(r.get("truth_leg", {}).get(key[1]), fmt)
        m = r.get("leg", {})
        if isinstance(key, tuple):
            return " / ".join(_f(m.get(k), fmt) for k in key)
        return _f(m.get(key), fmt)
    for label, key, fmt in LEG_ROWS:
        cells = []
        for k in kinds:
            for who in ("native_leg", "daemon_leg"):
                cells.append(cell(results[k].get(who, {}), key, fmt))
        out.append(f"| {label} | " + " | ".join(cells) + " |")
    out.append("")
    for k in kinds:
        for who in ("native_leg", "daemon_leg"):
            r = results[k].get(who, {})
            if "error" in r:
                out.append(f"- {k} {who.replace('_', ' ')}: failed: {r['error']}")
            elif "exit_code" in r:
                out.append(f"- {k} daemon leg: exit {r['exit_code']}, ended in phase "
                           f"`{r.get('summary', {}).get('phase')}`")
    return "\n".join(out).rstrip() + "\n"


def write_anchor(results: dict, command: str, path: Path = ANCHOR) -> None:
    """The native results, for the acceptance flights' 1.1x rule (merged with what is there)."""
    data = json.loads(path.read_text()) if path.exists() else {}
    for kind, r in results.items():
        nat = r.get("native", {})
        if "metrics" in nat and nat["metrics"].get("hold_error_p50_m") is not None:
            data[kind] = {"command": command, "date": _dt.date.today().isoformat(),
                          "window": "15-30 s after the goal, vehicle clock", **nat["metrics"]}
    path.write_text(json.dumps(data, indent=2) + "\n")


FLIGHTS = ("native", "daemon", "gps", "native_leg", "daemon_leg")


def flight_fn(who: str, keep_logs: bool = False):
    """The function flying ``who`` (one of FLIGHTS) as ``fn(kind, instance) -> info``."""
    return {
        "native": lambda k, i: fly_native(k, i),
        "daemon": lambda k, i: fly_daemon(k, i, keep_logs=keep_logs),
        "gps": lambda k, i: fly_daemon(k, i, keep_logs=keep_logs, params=GPS_PARAMS[k], config=GPS_CONFIG,
                                       estimate="daemon", label=GPS_LABEL[k]),
        "native_leg": lambda k, i: fly_native(k, i, goal=LEG_GOAL, speed=LEG_SPEED),
        "daemon_leg": lambda k, i: fly_daemon(k, i, hold_s=5.0, keep_logs=keep_logs, goal=LEG_GOAL, speed=LEG_SPEED),
    }[who]


def measure(kinds=KINDS, instance: int = 0, keep_logs: bool = False, legs: bool = True,
            flights=None) -> tuple[dict, dict]:
    results, skipped = {}, {}
    if flights is None:
        flights = [f for f in FLIGHTS if legs or not f.endswith("_leg")]
    for kind in kinds:
        why = unavailable_reason(kind)
        if why:
            skipped[kind] = why
            continue
        results[kind] = {}
        for who in flights:
            try:
                results[kind][who] = flight_fn(who, keep_logs)(kind, instance)
            except Exception as exc:  # noqa: BLE001 - a failed flight is a result, reported
                _progress(f"{kind} {who}: FAILED: {exc}")
                results[kind][who] = {"error": f"{type(exc).__name__}: {exc}"}
    return results, skipped


def run(quick: bool = False) -> str:
    kinds = ("px4",) if quick else KINDS
    command = "python -m bench real" + (" --quick" if quick else "")
    results, skipped = measure(kinds, legs=not quick)
    if not quick:
        write_anchor(results, command)
    return markdown(results, skipped, command)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.bench_real", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    p.add_argument("--flights", nargs="+", choices=FLIGHTS, default=None,
                   help="which flights (default all: " + ", ".join(FLIGHTS) + ")")
    p.add_argument("--instance", type=int, default=0,
                   help="stack instance (PX4: ports 14540+N, system N+1; ArduCopter: tcp 5760+10N)")
    p.add_argument("--json", metavar="FILE", help="also write every result as JSON")
    p.add_argument("--anchor", action="store_true", help=f"update {ANCHOR.name} with the native results")
    p.add_argument("--keep-logs", action="store_true", help="keep the daemon's flight logs (paths in the JSON)")
    p.add_argument("--no-legs", action="store_true",
                   help=f"skip the {LEG_GOAL[0]:.0f} m leg at {LEG_SPEED:g} m/s (halves the run)")
    a = p.parse_args(argv)
    command = ("python -m bench.bench_real --kinds " + " ".join(a.kinds)
               + (" --flights " + " ".join(a.flights) if a.flights else "")
               + (f" --instance {a.instance}" if a.instance else "") + (" --no-legs" if a.no_legs else ""))
    results, skipped = measure(a.kinds, instance=a.instance, keep_logs=a.keep_logs, legs=not a.no_legs,
                               flights=a.flights)
    if a.anchor:
        write_anchor(results, command)
    if a.json:
        Path(a.json).write_text(json.dumps({"results": results, "skipped": skipped}, indent=2, default=str))
    print(markdown(results, skipped, command, a.instance))
    return 0 if results else 2


if __name__ == "__main__":
    sys.exit(main())
