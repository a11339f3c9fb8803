"""End-to-end harness: sitl_stub in lockstep + `vtol-offboard run` as a subprocess + a GCS.

One object, ``E2EFlight``, starts the real processes over UDP and watches them; tests (the
daemon's, the hostile-input ones) assert on what it saw::

    from e2e_harness import E2EFlight   # tests/ is on sys.path under pytest

    with E2EFlight(target="10,5,-8", hold=5, land=True, log_dir=tmp_path,
                   sitl_args=["--fault", "imu_drop@20:0.1"]) as f:
        code = f.wait(timeout=60)            # the daemon's exit code
        f.truth                              # [Truth(t, p, v, q)] simulator ground truth, NED
        f.statustexts                        # [Text(t, severity, text, src_system, src_component)] on the GCS link
        f.console                            # the daemon's stdout lines (without the prefix)
        f.summary                            # the daemon's --summary-json (dict)
        f.log_path                           # the daemon's MCAP (vtol_offboard.review.FlightLog.open)

Processes and ports (nothing guessed, nothing races):
  1. the daemon starts first on ``udpin:127.0.0.1:0`` and prints the port it bound;
  2. this process binds the GCS socket on port 0;
  3. sitl_stub starts with ``--companion-remote`` = the daemon's port, ``--gcs-remote`` = ours,
     ``--companion-port 0 --gcs-port 0`` (read back from its ready line), ``--lockstep``.
The daemon gets ``--lockstep`` (watchdogs on the simulated clock), ``--summary-json`` and a TOML
config written from ``config`` (a dict of sections) that also sets ``streams.truth_hz`` so the
log holds the ground truth (HIL_STATE_QUATERNION) too.

Ground truth: the GCS link is asked for HIL_STATE_QUATERNION at ``truth_hz`` (the plant's true
state; lat/lon/alt converted to NED about the stub's home).  ``t`` everywhere is simulation time
(s); a message without a timestamp (STATUSTEXT, HEARTBEAT) gets the newest simulation time seen
on the GCS link when it arrived, so it is late by at most one truth period plus scheduling.

A reader thread owns the GCS socket; ``gcs_send(msg)`` may be called from the test at any time.
``restart_sitl()`` stops the stub and starts a new one on the same ports (an autopilot reboot).
"""
from __future__ import annotations

import json
import math
import os
import re
import socket
import subprocess
import sys
import threading
import time
from collections import namedtuple
from typing import Callable, List, Optional, Sequence

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SITL_READY_RE = re.compile(r"sitl_stub ready .*companion=([\d.]+):(\d+)->.* gcs=([\d.]+):(\d+)->")
DAEMON_PORT_RE = re.compile(r"\(bound ([\d.]+):(\d+)\)")
PREFIX = "[vtol-offboard] "
HOME = (47.397742, 8.545594, 488.0)   # sitl_stub's default home (PX4 SITL's)

Truth = namedtuple("Truth", "t p v q")
Text = namedtuple("Text", "t severity text src_system src_component")
Beat = namedtuple("Beat", "t src_system src_component base_mode custom_mode")
Line = namedtuple("Line", "wall text")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def write_config(path: str, sections: dict) -> str:
    """A daemon TOML config from {section: {key: value}}."""
    with open(path, "w") as f:
        for name, table in sections.items():
            f.write(f"[{name}]\n")
            for k, v in table.items():
                f.write(f"{k} = {_toml_value(v)}\n")
            f.write("\n")
    return path


def terminate(proc, timeout: float = 5.0) -> None:
    """SIGTERM a child still running, SIGKILL after ``timeout`` s."""
    if proc is not None and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)


def geodetic_to_ned(lat, lon, alt, home=HOME):
    import pymap3d
    return pymap3d.geodetic2ned(lat, lon, alt, home[0], home[1], home[2])


# The stub's lockstep waits this long (wall s) for the daemon's setpoint before it free-runs.  Its
# own default (0.2 s) suits an interactive session; on a loaded CI machine a daemon descheduled
# for 0.2 s let the simulation run on under the last command, and a lockstep flight stopped being
# the same flight (the flake hunt of issue 10 saw a hold's true error reach 0.229 m that way).
# A daemon that stops sending on purpose (a failsafe) is still free-run, 2 s later.
LOCKSTEP_TIMEOUT_S = 2.0


class E2EFlight:
    """sitl_stub (lockstep) + the daemon subprocess + a GCS that sees the ground truth.

    Parameters: ``target`` "N,E,D" (or None with ``mission`` a TOML path), ``hold`` s, ``land``,
    ``log_dir`` (the daemon's --log-dir; None: --no-record), ``config`` {section: {key: value}}
    merged over the harness defaults, ``sitl_args`` extra sitl_stub arguments (faults...),
    ``daemon_args`` extra `vtol-offboard run` arguments, ``lockstep`` (both sides), ``truth_hz``
    (GCS-link ground truth rate), ``autopilot`` ("px4" | "ardupilot"), ``seed``.
    """

    def __init__(self, *, target: Optional[str] = "10,5,-8", hold: float = 0.0, land: bool = True,
                 mission: Optional[str] = None, log_dir=None, config: Optional[dict] = None,
                 sitl_args: Sequence[str] = (), daemon_args: Sequence[str] = (), lockstep: bool = True,
                 truth_hz: float = 50.0, autopilot: str = "px4", seed: int = 0, workdir=None):
        self.target, self.hold, self.land, self.mission = target, hold, land, mission
        self.log_dir = None if log_dir is None else os.fspath(log_dir)
        self.workdir = os.fspath(workdir or log_dir or ".")
        self.sitl_args = list(sitl_args)
        self.daemon_args = list(daemon_args)
        self.lockstep = lockstep
        self.truth_hz = truth_hz
        self.autopilot = autopilot
        self.seed = seed
        cfg = {"link": {"connect_timeout_s": 30.0}, "streams": {"truth_hz": 25.0}}
        for sec, table in (config or {}).items():
            cfg.setdefault(sec, {}).update(table)
        self.config = cfg
        self.truth: List[Truth] = []
        self.statustexts: List[Text] = []
        self.heartbeats: List[Beat] = []
        self.gcs_messages: List = []          # (t, msg) of every other type kept (COMMAND_ACK...)
        self.console: List[str] = []
        self.console_wall: List[Line] = []
        self.stderr = ""
        self.sim_t = 0.0                      # newest simulation time seen on the GCS link
        self.summary: dict = {}
        self.exit_code: Optional[int] = None
        self.daemon: Optional[subprocess.Popen] = None
        self.sitl: Optional[subprocess.Popen] = None
        self.sitl_stderr = ""
        self._lock = threading.Condition()
        self._stop = threading.Event()
        self._threads: List[threading.Thread] = []
        self._gcs_sock = None
        self._gcs_peer = None
        self._out = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.daemon_port = None
        self.sitl_companion_port = None
        self.sitl_gcs_port = None

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> "E2EFlight":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self, ready_timeout: float = 20.0) -> "E2EFlight":
        self._start_daemon("udpin:127.0.0.1:0", ready_timeout)
        self._open_gcs_socket()
        self._start_sitl(companion_port=0, gcs_port=0, ready_timeout=ready_timeout)
        return self

    def _start_daemon(self, connect: str, ready_timeout: float) -> None:
        """The daemon on ``connect``; returns once it has said which port it bound."""
        os.makedirs(self.workdir, exist_ok=True)
        self.config_path = write_config(os.path.join(self.workdir, "e2e-config.toml"), self.config)
        self.summary_path = os.path.join(self.workdir, "e2e-summary.json")
        argv = [sys.executable, "-m", "vtol_offboard.cli", "run", "--connect", connect,
                "--config", self.config_path, "--summary-json", self.summary_path]
        if self.target:
            argv += ["--target", self.target, "--hold", str(self.hold)]
        if self.mission:
            argv += ["--mission", self.mission]
        if self.land:
            argv.append("--land")
        if self.lockstep:
            argv.append("--lockstep")
        argv += ["--log-dir", self.log_dir] if self.log_dir else ["--no-record"]
        argv += self.daemon_args
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.daemon = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                       cwd=REPO, env=env)
        self._spawn(self._read_console)
        self._spawn(self._read_daemon_stderr)
        self._daemon_threads = self._threads[-2:]
        with self._lock:
            ok = self._lock.wait_for(lambda: self.daemon_port is not None or self.daemon.poll() is not None,
                                     ready_timeout)
        if not ok or self.daemon_port is None:
            self.close()
            raise RuntimeError(f"daemon did not start: {self.console[-5:]} {self.stderr[-2000:]}")

    def _open_gcs_socket(self) -> None:
        self._gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._gcs_sock.bind(("127.0.0.1", 0))
        self._gcs_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self._gcs_sock.settimeout(0.2)
        self._spawn(self._read_gcs)

    def _spawn(self, fn) -> None:
        t = threading.Thread(target=fn, daemon=True)
        t.start()
        self._threads.append(t)

    def _start_sitl(self, companion_port: int, gcs_port: int, ready_timeout: float) -> None:
        gcs_remote = self._gcs_sock.getsockname()[1]
        argv = [sys.executable, "-m", "sitl_stub", "--autopilot", self.autopilot, "--seed", str(self.seed),
                "--companion-port", str(companion_port), "--gcs-port", str(gcs_port),
                "--companion-remote", f"127.0.0.1:{self.daemon_port}",
                "--gcs-remote", f"127.0.0.1:{gcs_remote}", "--duration", "900"]
        if self.lockstep:
            argv.append("--lockstep")
            if "--lockstep-timeout" not in self.sitl_args:
                argv += ["--lockstep-timeout", f"{LOCKSTEP_TIMEOUT_S:g}"]
        argv += self.sitl_args
        self.sitl = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        deadline = time.monotonic() + ready_timeout
        while time.monotonic() < deadline:
            line = self.sitl.stdout.readline()
            if not line and self.sitl.poll() is not None:
                break
            m = SITL_READY_RE.search(line)
            if m:
                self.sitl_companion_port = int(m.group(2))
                self.sitl_gcs_port = int(m.group(4))
                self._gcs_peer = ("127.0.0.1", self.sitl_gcs_port)
                # speak first on the GCS link (the stub answers whoever talks to it) and ask for truth
                self.gcs_send(self._out.heartbeat_encode(6, 8, 0, 0, 4))
                self.gcs_command(511, 115, 1e6 / self.truth_hz)
                return
        err = self.sitl.stderr.read() if self.sitl.poll() is not None else ""
        self.close()
        raise RuntimeError(f"sitl_stub did not start: {err[-2000:]}")

    def stop_sitl(self, timeout: float = 5.0) -> None:
        terminate(self.sitl, timeout)
        if self.sitl is not None and self.sitl.stderr is not None:
            try:
                self.sitl_stderr += self.sitl.stderr.read() or ""
            except ValueError:
                pass

    @property
    def lockstep_timeouts(self) -> Optional[int]:
        """How often the stub gave up waiting and free-ran (from its exit line; None before)."""
        m = re.findall(r"lockstep_timeouts=(\d+)", self.sitl_stderr)
        return sum(int(x) for x in m) if m else None

    def restart_sitl(self, extra_args: Sequence[str] = (), ready_timeout: float = 20.0) -> None:
        """Stop the stub and boot a fresh one on the same ports (the daemon sees the same
        address, a vehicle clock starting again from 0, and a disarmed vehicle)."""
        cport, gport = self.sitl_companion_port, self.sitl_gcs_port
        self.stop_sitl()
        self.sitl_args = [a for a in self.sitl_args] + list(extra_args)
        self._start_sitl(companion_port=cport, gcs_port=gport, ready_timeout=ready_timeout)

    def wait(self, timeout: float = 60.0) -> int:
        """Wait for the daemon to exit; its exit code (SIGTERM, then SIGKILL on timeout: -1)."""
        try:
            self.exit_code = self.daemon.wait(timeout)
        except subprocess.TimeoutExpired:
            self.daemon.terminate()
            try:
                self.daemon.wait(5)
            except subprocess.TimeoutExpired:
                self.daemon.kill()
                self.daemon.wait(5)
            self.exit_code = -1
        for t in self._daemon_threads:
            t.join(5)
        if os.path.exists(self.summary_path):
            with open(self.summary_path) as f:
                self.summary = json.load(f)
        return self.exit_code

    def close(self) -> None:
        terminate(self.daemon)
        self.stop_sitl()
        self._stop.set()
        for t in self._threads:
            t.join(2)
        if self._gcs_sock is not None:
            self._gcs_sock.close()
            self._gcs_sock = None

    # ------------------------------------------------------------------ readers
    def _read_console(self) -> None:
        for raw in self.daemon.stdout:
            line = raw.rstrip("\n")
            text = line[len(PREFIX):] if line.startswith(PREFIX) else line
            with self._lock:
                self.console.append(text)
                self.console_wall.append(Line(time.monotonic(), text))
                if self.daemon_port is None:
                    m = DAEMON_PORT_RE.search(text)
                    if m:
                        self.daemon_port = int(m.group(2))
                self._lock.notify_all()
        with self._lock:
            self._lock.notify_all()   # EOF: the daemon has exited

    def _read_daemon_stderr(self) -> None:
        self.stderr = self.daemon.stderr.read()

    def _read_gcs(self) -> None:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        while not self._stop.is_set():
            sock = self._gcs_sock
            if sock is None:
                return
            try:
                data, _ = sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            try:
                msgs = parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a broken datagram is not the test's business
                continue
            with self._lock:
                for m in msgs:
                    self._on_gcs(m)
                self._lock.notify_all()

    def _on_gcs(self, m) -> None:
        typ = m.get_type()
        if typ == "HIL_STATE_QUATERNION":
            t = m.time_usec * 1e-6
            if t < self.sim_t - 1.0:       # a rebooted stub: a new clock
                self.truth.append(Truth(math.nan, (math.nan,) * 3, (math.nan,) * 3, (math.nan,) * 4))
            self.sim_t = t
            p = geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
            self.truth.append(Truth(t, tuple(float(x) for x in p), (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01),
                                    tuple(m.attitude_quaternion)))
        elif typ == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else m.text.decode("ascii", "replace")
            self.statustexts.append(Text(self.sim_t, m.severity, text.rstrip("\x00"),
                                         m.get_srcSystem(), m.get_srcComponent()))
        elif typ == "HEARTBEAT":
            self.heartbeats.append(Beat(self.sim_t, m.get_srcSystem(), m.get_srcComponent(),
                                        m.base_mode, m.custom_mode))
        elif typ != "BAD_DATA":
            self.gcs_messages.append((self.sim_t, m))

    # ------------------------------------------------------------------ GCS side
    def gcs_send(self, msg) -> None:
        """Send a pymavlink message as the GCS (system 255, component 190) to the stub."""
        self._gcs_sock.sendto(msg.pack(self._out), self._gcs_peer)

    def gcs_command(self, command: int, *params: float, target=(1, 1)) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.gcs_send(self._out.command_long_encode(target[0], target[1], int(command), 0, *p[:7]))

    def gcs_set_mode_px4(self, main: int, sub: int = 0) -> None:
        """MAV_CMD_DO_SET_MODE from the GCS (a pilot switching mode: 3 POSCTL, 4/3 AUTO.LOITER)."""
        self.gcs_command(176, 1, main, sub)

    def gcs_position_target(self, n: float, e: float, d: float, target=(1, 191)) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (position fields only) to the companion."""
        mask = 0b0000_1101_1111_1000   # ignore velocity, acceleration, yaw, yaw rate
        self.gcs_send(self._out.set_position_target_local_ned_encode(
            int(self.sim_t * 1000), target[0], target[1], 1, mask, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0))

    # ------------------------------------------------------------------ waiting / queries
    def wait_until(self, pred: Callable[[], bool], timeout: float = 30.0, *, stop_on_exit: bool = True) -> bool:
        """Block (woken by the readers, no polling sleep) until pred() holds, or the daemon has
        exited (unless ``stop_on_exit`` is False: then only pred or the timeout end the wait)."""
        with self._lock:
            self._lock.wait_for(lambda: pred() or (stop_on_exit and self.daemon.poll() is not None), timeout)
            return bool(pred())

    def wait_console(self, pattern: str, timeout: float = 30.0) -> Optional[str]:
        """The first console line matching the regex ``pattern`` (None on timeout / daemon exit)."""
        rx = re.compile(pattern)
        found = []

        def pred():
            for line in self.console:
                if rx.search(line):
                    found.append(line)
                    return True
            return False
        return found[0] if self.wait_until(pred, timeout) else None

    def wait_sim_time(self, t: float, timeout: float = 30.0) -> bool:
        return self.wait_until(lambda: self.sim_t >= t, timeout)

    def next_vehicle_heartbeat(self, timeout: float = 5.0) -> Optional[Beat]:
        """The autopilot's next HEARTBEAT on the GCS link (1 Hz there), also after the daemon
        has exited (the stub free-runs then); None on timeout."""
        n = len(self.heartbeats)

        def new():
            return [b for b in self.heartbeats[n:] if b.src_component == 1]
        return new()[0] if self.wait_until(lambda: bool(new()), timeout, stop_on_exit=False) else None

    def truth_between(self, t0: float, t1: float) -> List[Truth]:
        return [s for s in self.truth if t0 <= s.t <= t1]

    def truth_at(self, t: float) -> Optional[Truth]:
        best = None
        for s in self.truth:
            if s.t <= t:
                best = s
            else:
                break
        return best

    def texts(self, pattern: str, src_component: Optional[int] = 191) -> List[Text]:
        """STATUSTEXTs seen on the GCS link matching the regex (by default only the daemon's)."""
        rx = re.compile(pattern)
        return [s for s in self.statustexts if rx.search(s.text)
                and (src_component is None or s.src_component == src_component)]

    def console_lines(self, pattern: str) -> List[str]:
        rx = re.compile(pattern)
        return [line for line in self.console if rx.search(line)]

    @property
    def log_path(self) -> Optional[str]:
        return self.summary.get("log")

    def open_log(self):
        from vtol_offboard.review import FlightLog
        return FlightLog.open(self.log_path)

    def report(self) -> str:
        """Everything a failing assertion needs: exit code, console tail, stderr tail."""
        return (f"exit={self.exit_code} summary={self.summary}\n--- console (last 40)\n"
                + "\n".join(self.console[-40:]) + f"\n--- daemon stderr\n{self.stderr[-3000:]}"
                + f"\n--- sitl stderr\n{self.sitl_stderr[-1500:]}")


def phase_times(log) -> dict:
    """{phase name: first log time (s from the log's start)} from the daemon's /log events."""
    out = {}
    if not log.has("/log"):
        return out
    for t, m in zip(log.t("/log"), log.messages["/log"]):
        text = m.get("message", "")
        if text.startswith("phase: "):
            out.setdefault(text[7:].split(" ")[0], float(t))
    return out


def log_events(log, pattern: str) -> List[str]:
    """The daemon's /log event texts matching the regex."""
    rx = re.compile(pattern)
    return [m.get("message", "") for m in log.messages.get("/log", []) if rx.search(m.get("message", ""))]
