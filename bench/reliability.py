"""Reliability runs behind RELIABILITY.md: hostile datagrams, SIGKILL / SIGTERM, memory over a long flight.

    python -m bench.reliability fuzz --count 100000 --seed 1     # 100,000 hostile datagrams in flight
    python -m bench.reliability fuzz --count 20000 --as-autopilot # garbage from the autopilot's address
    python -m bench.reliability kill --seed 1                    # SIGKILL mid-flight, recover, compare
    python -m bench.reliability term                             # SIGTERM: clean log, autopilot hold
    python -m bench.reliability memory --minutes 30              # RSS and log size over a long flight
    python -m bench.reliability signing                          # signed link, injected forgeries
    python -m bench.reliability all --json figures.json          # every run above, Markdown on stdout

Each run starts ``python -m sitl_stub --lockstep`` and the daemon (``vtol-offboard run ...
--lockstep`` as a subprocess, or in this process with ``daemon="inproc"``) and puts a
``Proxy`` between them, on loopback only:

    sitl_stub companion link  <->  Proxy.a  |  Proxy.b  <->  daemon (udpin:127.0.0.1:PORT)
                                               Proxy.c  -->  daemon (a stranger: the injector)

The proxy is the ground truth: it forwards every datagram both ways, parses every message the
daemon sends (non-finite fields, targets, signatures), follows the SITL's HEARTBEAT (armed,
mode), EXTENDED_SYS_STATE and LOCAL_POSITION_NED, and injects ``sitl_stub.injector`` datagrams
paced by the simulated clock (``per_imu`` of them per HIGHRES_IMU forwarded): from its stranger
socket ``c`` (what any program on the network can do) or, with ``inject_as_autopilot``, from
``b``, the address the daemon is bound to (garbage from the autopilot itself).  Nothing sleeps
to wait for an event: runs wait on threading events set by the proxy or on process exit.

The tests (tests/test_hostile*.py, test_signing*.py, test_nothing_lost*.py) use the same rig
with short flights; this module's CLI runs the long versions and prints the figures.
"""
from __future__ import annotations

import argparse
import collections
import json
import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl_stub import injector  # noqa: E402
from sitl_stub.ports import free_udp_port  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
READY_RE = re.compile(r"sitl_stub ready .*companion=[\d.]+:(\d+)->")
R1_GAUSS = (0.2153, 0.0138, 0.4334)   # sitl_stub's field at its default home (WMM), as the demo finds
UNTARGETED_OK = {"HEARTBEAT", "STATUSTEXT"}   # broadcast by design
AUTOPILOT = (1, 1)
PX4_AUTO, PX4_LOITER, PX4_LAND, PX4_OFFBOARD = 4, 3, 6, 6




def _udp(bufsize=8 << 20) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        if opt is None:
            continue
        try:
            s.setsockopt(socket.SOL_SOCKET, opt, bufsize)
            break
        except OSError:
            continue
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def nonfinite_field(msg) -> str:
    """Name of the first non-finite float field of a pymavlink message ('' if none)."""
    for name in msg.get_fieldnames():
        v = getattr(msg, name, None)
        vals = v if isinstance(v, (list, tuple)) else (v,)
        for x in vals:
            if isinstance(x, float) and not math.isfinite(x):
                return name
    return ""


def px4_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


@dataclass
class Truth:
    """What the proxy saw, on the wire."""
    sitl_datagrams: int = 0             # SITL -> daemon, forwarded
    sitl_after_bind: int = 0            # ... once the daemon was bound (what it records)
    progress: list = field(default_factory=list)    # (wall monotonic, sitl_after_bind, daemon_messages) per IMU
    sitl_types: collections.Counter = field(default_factory=collections.Counter)
    daemon_messages: int = 0            # daemon -> SITL, parsed
    daemon_types: collections.Counter = field(default_factory=collections.Counter)
    daemon_unparsed: int = 0            # bytes from the daemon that did not parse (or bad signature)
    daemon_unsigned: int = 0            # daemon messages without a signature (signing runs)
    nonfinite: list = field(default_factory=list)      # (type, field) sent by the daemon
    wrong_target: list = field(default_factory=list)   # (type, ts, tc) not for the autopilot
    out_of_range: list = field(default_factory=list)   # SET_ATTITUDE_TARGET outside 0..1 / rate limit
    stranger_received: int = 0          # datagrams the daemon sent to the stranger socket
    injected: collections.Counter = field(default_factory=collections.Counter)
    injected_empty: int = 0             # generated but empty (a field pymavlink cannot pack): not sent
    sim_t: float = 0.0                  # latest HIGHRES_IMU time [s]
    armed_ever: bool = False
    armed: bool = False
    mode: tuple = (0, 0)                # PX4 (main, sub) from the SITL heartbeat
    modes_seen: list = field(default_factory=list)   # (sim_t, main, sub, armed) on change
    landed_state: int = 0
    min_z: float = 0.0
    last_z: float = 0.0
    max_x: float = 0.0
    setpoints: int = 0

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        for k in ("sitl_types", "daemon_types", "injected"):
            d[k] = dict(d[k])
        d["nonfinite"] = d["nonfinite"][:20]
        d["wrong_target"] = d["wrong_target"][:20]
        d["out_of_range"] = d["out_of_range"][:20]
        return d


class Proxy(threading.Thread):
    """Forwarder + sniffer + injector between sitl_stub's companion link and the daemon."""

    def __init__(self, daemon_port: int, *, inject_count=0, inject_seed=1, per_imu=1.0, kinds=injector.KINDS,
                 inject_as_autopilot=False, inject_from_t=0.0, key: bytes | None = None,
                 max_body_rate=6.0, signed_injection=None):
        super().__init__(daemon=True, name="reliability-proxy")
        self.a, self.b, self.c = _udp(), _udp(), _udp()
        self.daemon_addr = ("127.0.0.1", daemon_port)
        self.sitl_addr = None
        self.truth = Truth()
        self.inject_count = int(inject_count)
        self.per_imu = float(per_imu)
        self._credit = 0.0
        self.inject_from_t = inject_from_t
        self.inject_as_autopilot = inject_as_autopilot
        self.max_body_rate = max_body_rate
        self._gen = injector.datagrams(inject_seed, kinds=tuple(kinds), as_autopilot=inject_as_autopilot) \
            if inject_count else None
        self.signed_injection = sorted(signed_injection or (), key=lambda x: x[0])  # [(sim_t, kind, bytes)] from b
        self.running = True
        self.bound = threading.Event()       # the daemon spoke to the SITL (it is bound)
        self.injection_done = threading.Event()
        self._timers: list = []              # (sim_t, threading.Event)
        self._lock = threading.Lock()
        self.parser = mavlink.MAVLink(None, srcSystem=255, srcComponent=0)
        self.parser.robust_parsing = True
        if key is not None:
            self.parser.signing.secret_key = key
            self.parser.signing.sign_outgoing = False
            self.parser.signing.allow_unsigned_callback = lambda mav, msgid: True
        self.key = key
        self.sitl_parser = mavlink.MAVLink(None, srcSystem=255, srcComponent=0)
        self.sitl_parser.robust_parsing = True
        if key is not None:   # the SITL signs too: we only read it
            self.sitl_parser.signing.secret_key = key
            self.sitl_parser.signing.allow_unsigned_callback = lambda mav, msgid: True
        self.error = None
        self.track_progress = False

    @property
    def port_for_sitl(self) -> int:
        return self.a.getsockname()[1]

    def at(self, sim_t: float) -> threading.Event:
        """An event set once the simulation time (HIGHRES_IMU) reaches sim_t."""
        ev = threading.Event()
        with self._lock:
            if self.truth.sim_t >= sim_t:
                ev.set()
            else:
                self._timers.append((sim_t, ev))
        return ev

    def close(self):
        self.running = False
        if self.is_alive():
            self.join(5)
        for s in (self.a, self.b, self.c):
            s.close()

    # ---------------------------------------------------------------- loop
    def run(self):
        try:
            self._loop()
        except Exception as exc:  # noqa: BLE001 - reported by the rig
            self.error = repr(exc)
            raise

    def _loop(self):
        socks = [self.a, self.b, self.c]
        while self.running:
            r, _, _ = select.select(socks, [], [], 0.1)
            for s in r:
                for _ in range(256):
                    try:
                        data, addr = s.recvfrom(65536)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    if s is self.a:
                        self.sitl_addr = addr
                        self._from_sitl(data)
                    elif s is self.b:
                        self._from_daemon(data)
                    else:
                        self.truth.stranger_received += 1

    def _from_sitl(self, data: bytes):
        t = self.truth
        try:
            self.b.sendto(data, self.daemon_addr)
        except OSError:
            pass   # the daemon is not listening (killed): the SITL's datagram is lost like on a real link
        t.sitl_datagrams += 1
        if self.bound.is_set():
            t.sitl_after_bind += 1
        if len(data) < 12 or data[0] != 0xFD:
            return
        msgid = data[7] | (data[8] << 8) | (data[9] << 16)
        t.sitl_types[msgid] += 1
        if msgid == 105:        # HIGHRES_IMU: time_usec is the first payload field
            payload = data[10:10 + data[1]] + bytes(8)
            t.sim_t = int.from_bytes(payload[:8], "little") * 1e-6
            if self.track_progress:
                t.progress.append((time.monotonic(), t.sitl_after_bind, t.daemon_messages))
            self._on_tick()
        elif msgid in (0, 245, 32):
            try:
                msgs = self.sitl_parser.parse_buffer(data) or ()
            except Exception:  # noqa: BLE001
                return
            for m in msgs:
                typ = m.get_type()
                if typ == "HEARTBEAT" and m.get_srcComponent() == 1:
                    armed = bool(m.base_mode & 128)
                    mode = px4_mode(m.custom_mode)
                    if (armed, mode) != (t.armed, t.mode):
                        t.modes_seen.append((round(t.sim_t, 3), mode[0], mode[1], armed))
                    t.armed, t.mode = armed, mode
                    t.armed_ever |= armed
                elif typ == "EXTENDED_SYS_STATE":
                    t.landed_state = m.landed_state
                elif typ == "LOCAL_POSITION_NED":
                    t.last_z = m.z
                    t.max_x = max(t.max_x, m.x)
                    t.min_z = min(t.min_z, m.z)

    def _on_tick(self):
        t = self.truth
        if self._timers:
            with self._lock:
                due = [ev for st, ev in self._timers if t.sim_t >= st]
                self._timers = [(st, ev) for st, ev in self._timers if t.sim_t < st]
            for ev in due:
                ev.set()
        while self.signed_injection and t.sim_t >= self.signed_injection[0][0]:
            # as the autopilot forwards a GCS's messages (PX4 mavlink -f): from the bound address
            _, kind, dg = self.signed_injection.pop(0)
            self.b.sendto(dg, self.daemon_addr)
            t.injected[kind] += 1
        if self._gen is None or not self.bound.is_set() or t.sim_t < self.inject_from_t:
            return
        self._credit += self.per_imu
        sock = self.b if self.inject_as_autopilot else self.c
        n = sum(t.injected.values())
        while self._credit >= 1.0 and n < self.inject_count:
            self._credit -= 1.0
            kind, dg = next(self._gen)
            n += 1
            t.injected[kind] += 1
            if not dg:
                t.injected_empty += 1
            else:
                try:
                    sock.sendto(dg, self.daemon_addr)
                except OSError:
                    pass
        if n >= self.inject_count:
            self.injection_done.set()

    def _from_daemon(self, data: bytes):
        t = self.truth
        self.bound.set()
        if self.sitl_addr is not None:
            self.a.sendto(data, self.sitl_addr)
        try:
            msgs = self.parser.parse_buffer(data) or ()
        except Exception:  # noqa: BLE001
            t.daemon_unparsed += 1
            return
        for m in msgs:
            typ = m.get_type()
            if typ == "BAD_DATA":
                t.daemon_unparsed += 1
                continue
            t.daemon_messages += 1
            t.daemon_types[typ] += 1
            if self.key is not None and not (m.get_header().incompat_flags & 1):
                t.daemon_unsigned += 1
            bad = nonfinite_field(m)
            if bad:
                t.nonfinite.append((typ, bad))
            if hasattr(m, "target_system"):
                tc = getattr(m, "target_component", AUTOPILOT[1])
                if m.target_system != AUTOPILOT[0] or tc not in (AUTOPILOT[1],):
                    t.wrong_target.append((typ, m.target_system, tc))
            elif typ not in UNTARGETED_OK:
                t.wrong_target.append((typ, None, None))
            if typ == "SET_ATTITUDE_TARGET":
                t.setpoints += 1
                lim = self.max_body_rate + 1e-6
                if not (0.0 <= m.thrust <= 1.0) or max(abs(m.body_roll_rate), abs(m.body_pitch_rate),
                                                       abs(m.body_yaw_rate)) > lim:
                    t.out_of_range.append((m.thrust, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate))


def write_config(path: str, *, key_file: str | None = None, extra: str = "", lockstep=True) -> str:
    r1 = ", ".join(f"{x}" for x in R1_GAUSS)
    text = (f"[link]\nlockstep = {'true' if lockstep else 'false'}\nconnect_timeout_s = 20.0\n\n"
            f"[magfield]\nvector = [{r1}]\n\n")
    if key_file:
        text += f'[signing]\nkey_file = "{key_file}"\nallow_unsigned = false\n\n'
    text += extra
    with open(path, "w") as f:
        f.write(text)
    return path


class Rig:
    """sitl_stub (lockstep subprocess) + Proxy + the daemon; see the module docstring.

    ``daemon_args``: what follows ``vtol-offboard run --connect URL`` (target, hold, land ...).
    ``daemon="subprocess"`` (default) runs the CLI; ``"inproc"`` runs ``service.Daemon`` in a
    thread of this process (``rig.daemon`` is then the object, for its counters)."""

    def __init__(self, workdir: str, daemon_args=("--target", "0,0,-3", "--hold", "2", "--land"), *,
                 sitl_args=(), seed=0, key: bytes | None = None, daemon="subprocess",
                 config_extra: str = "", record=True, lockstep=True, **proxy_kw):
        self.workdir = workdir
        os.makedirs(workdir, exist_ok=True)
        self.log_dir = os.path.join(workdir, "logs")
        self.daemon_port = free_udp_port()
        self.key = key
        self.key_file = None
        if key is not None:
            self.key_file = os.path.join(workdir, "signing.key")
            with open(self.key_file, "w") as f:
                f.write(key.hex())
        self.lockstep = lockstep
        self.config = write_config(os.path.join(workdir, "daemon.toml"), key_file=self.key_file,
                                   extra=config_extra, lockstep=lockstep)
        self.proxy = Proxy(self.daemon_port, key=key, **proxy_kw)
        self.gcs_sink = _udp(1 << 16)
        self.seed = seed
        self.sitl_args = list(sitl_args)
        self.daemon_args = list(daemon_args)
        self.daemon_kind = daemon
        self.record = record
        self.summary_path = os.path.join(workdir, "summary.json")
        self.sitl = self.proc = self.daemon = None
        self._thread = None
        self.returncode = None
        self.sitl_stats = ""

    # ---------------------------------------------------------------- start / stop
    def start(self):
        self.proxy.start()
        self._start_daemon()
        cmd = [sys.executable, "-m", "sitl_stub", *(["--lockstep"] if self.lockstep else []), "--seed", str(self.seed),
               "--companion-port", "0", "--gcs-port", "0",
               "--companion-remote", f"127.0.0.1:{self.proxy.port_for_sitl}",
               "--gcs-remote", f"127.0.0.1:{self.gcs_sink.getsockname()[1]}", *self.sitl_args]
        if self.key_file:
            cmd += ["--signing-key", self.key_file]
        self.sitl_err = open(os.path.join(self.workdir, "sitl.err"), "w+")
        self.sitl = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self.sitl_err, text=True, cwd=ROOT)
        line = self.sitl.stdout.readline()
        if not READY_RE.search(line or ""):
            self.stop()
            raise RuntimeError(f"sitl_stub did not start: {line!r} {self._read(self.sitl_err)}")
        return self

    def _start_daemon(self):
        url = f"udpin:127.0.0.1:{self.daemon_port}"
        if self.daemon_kind == "inproc":
            self._start_inproc(url)
            return
        cmd = [sys.executable, "-m", "vtol_offboard.cli", "run", "--connect", url,
               *(["--lockstep"] if self.lockstep else []), "--config", self.config, "--summary-json", self.summary_path, *self.daemon_args]
        cmd += ["--log-dir", self.log_dir] if self.record else ["--no-record"]
        self.out = open(os.path.join(self.workdir, "daemon.out"), "w+")
        self.err = open(os.path.join(self.workdir, "daemon.err"), "w+")
        self.proc = subprocess.Popen(cmd, stdout=self.out, stderr=self.err, cwd=ROOT)

    def _start_inproc(self, url):
        import asyncio
        import io

        from vtol_offboard.commands import run as run_cmd
        from vtol_offboard.service import Console, Daemon

        args = argparse.Namespace(config=self.config, lockstep=True, hold=None, mission=None,
                                  target=None, dry_run=False)
        it = iter(self.daemon_args)
        land = False
        for a in it:
            if a == "--target":
                args.target = next(it)
            elif a == "--hold":
                args.hold = float(next(it))
            elif a == "--land":
                land = True
        cfg, waypoints = run_cmd.build(args)
        self.console_text = io.StringIO()
        self.daemon = Daemon(cfg, url, waypoints, land=land, log_dir=self.log_dir if self.record else None,
                             console=Console(stream=self.console_text))

        def main():
            try:
                self.returncode = asyncio.run(self.daemon.run())
            except BaseException as exc:  # noqa: BLE001 - a crash is a result here
                self.returncode = f"crash: {exc!r}"
                raise

        self._thread = threading.Thread(target=main, daemon=True, name="daemon")
        self._thread.start()
        # the daemon's socket must exist before the SITL talks (it binds in run())
        deadline = time.monotonic() + 10
        while self.daemon.link is None and time.monotonic() < deadline:
            time.sleep(0.005)   # start-up only: no event to wait on inside Daemon.run

    @property
    def pid(self):
        return self.proc.pid if self.proc else os.getpid()

    def wait(self, timeout: float):
        """The daemon's exit code (None on timeout)."""
        if self.proc is not None:
            try:
                self.returncode = self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                return None
        elif self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                return None
        return self.returncode

    def signal(self, sig):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)

    def stop(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        if self.daemon is not None and self._thread is not None and self._thread.is_alive():
            try:
                self.daemon._stop.set()  # noqa: SLF001 - ends the in-process daemon's loop
            except Exception:  # noqa: BLE001
                pass
            self._thread.join(10)
        if self.sitl is not None and self.sitl.poll() is None:
            self.sitl.terminate()
            try:
                self.sitl.wait(10)
            except subprocess.TimeoutExpired:
                self.sitl.kill()
                self.sitl.wait(10)
        if self.sitl is not None:
            self.sitl_stats = self._read(self.sitl_err)
        self.proxy.close()
        self.gcs_sink.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # ---------------------------------------------------------------- results
    @staticmethod
    def _read(f) -> str:
        try:
            f.flush()
            f.seek(0)
            return f.read()
        except Exception:  # noqa: BLE001
            return ""

    def output(self) -> str:
        if self.proc is not None:
            return self._read(self.out) + self._read(self.err)
        return getattr(self, "console_text", None).getvalue() if self.daemon else ""

    def summary(self) -> dict:
        if self.daemon is not None:
            return self.daemon.summary
        try:
            with open(self.summary_path) as f:
                return json.load(f)
        except (OSError, ValueError):
            return {}

    def logs(self, ext=".mcap") -> list:
        if not os.path.isdir(self.log_dir):
            return []
        return sorted(os.path.join(self.log_dir, n) for n in os.listdir(self.log_dir) if n.endswith(ext))


def rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


# ====================================================================== the runs
def run_fuzz(count=100_000, seed=1, per_imu=1.0, as_autopilot=False, workdir=None, timeout=None,
             daemon="subprocess", kinds=injector.KINDS, record=True, from_t=0.0) -> dict:
    """A flight that holds until ``count`` datagrams went in, then lands; the figures."""
    workdir = workdir or tempfile.mkdtemp(prefix="rel-fuzz-")
    hold = max(5.0, count / (250.0 * per_imu) + 5.0)   # the injection ends inside the hold
    timeout = timeout or 120 + hold / 2
    t0 = time.monotonic()
    with Rig(workdir, ("--target", "0,0,-3", "--hold", f"{hold:.0f}", "--land"), seed=seed, daemon=daemon,
             record=record, inject_count=count, inject_seed=seed, per_imu=per_imu, kinds=kinds,
             inject_as_autopilot=as_autopilot, inject_from_t=from_t) as rig:
        code = rig.wait(timeout)
        rig.stop()
        t = rig.proxy.truth
        res = {
            "command": f"python -m bench.reliability fuzz --count {count} --seed {seed}"
                       + (f" --per-imu {per_imu:g}" if per_imu != 1.0 else "")
                       + (f" --as-autopilot --from-t {from_t:g}" if as_autopilot else ""),
            "exit_code": code, "wall_s": round(time.monotonic() - t0, 1), "sim_s": round(t.sim_t, 1),
            "injected": dict(t.injected), "injected_total": sum(t.injected.values()),
            "injected_sent": sum(t.injected.values()) - t.injected_empty,
            "crashes": 0 if isinstance(code, int) and code >= 0 else 1,
            "nonfinite_sent": len(t.nonfinite), "wrong_target_sent": len(t.wrong_target),
            "out_of_range_setpoints": len(t.out_of_range), "stranger_received": t.stranger_received,
            "daemon_messages": t.daemon_messages, "setpoints": t.setpoints,
            "armed_ever": t.armed_ever, "armed_at_end": t.armed, "landed_state": t.landed_state,
            "min_z": round(t.min_z, 2), "modes_seen": t.modes_seen[-6:],
            "summary": {k: rig.summary().get(k) for k in ("phase", "reason", "link", "counters", "failsafe",
                                                            "final_error_m")},
            "output_tail": rig.output()[-3000:], "truth": t,
        }
    return res


def run_kill(seed=1, kill_at=40.0, workdir=None, daemon_args=None, lockstep=True, margin_s=1.0) -> dict:
    """SIGKILL the daemon at simulated time ``kill_at``, recover its MCAP with ``vtol-offboard
    review --recover``, compare with what crossed the wire once the daemon was bound (the SITL's
    messages to it and its messages to the SITL; one message per datagram).  ``fraction`` is
    over everything up to the kill; ``fraction_before_margin`` over what crossed the wire up to
    ``margin_s`` wall seconds before it (the recorder closes a chunk every 0.5 s: that part must
    all be there).  ``lockstep=False``: the SITL runs in real time, the flight as in the field."""
    from vtol_offboard.recording.recover import recover
    workdir = workdir or tempfile.mkdtemp(prefix="rel-kill-")
    args = daemon_args or ("--target", "0,0,-3", "--hold", "100000", "--land")
    t0 = time.monotonic()
    with Rig(workdir, args, seed=seed, lockstep=lockstep) as rig:
        rig.proxy.track_progress = True
        ev = rig.proxy.at(kill_at)
        if not ev.wait(max(300.0, 2 * kill_at)):
            raise RuntimeError(f"the flight did not reach t={kill_at} s: {rig.output()[-2000:]}")
        os.kill(rig.pid, signal.SIGKILL)
        kill_wall = time.monotonic()
        rig.wait(10)
        t = rig.proxy.truth
        sent_by_sitl = t.sitl_after_bind
        sent_by_daemon = t.daemon_messages
        before = [p for p in t.progress if p[0] <= kill_wall - margin_s]
        early = (before[-1][1] + before[-1][2]) if before else 0
        rig.stop()
        mcap = rig.logs(".mcap")[0]
        tlog = rig.logs(".tlog")[0]
        out = mcap[:-5] + ".recovered.mcap"
        rec = subprocess.run([sys.executable, "-m", "vtol_offboard.cli", "review", "--recover", mcap, "-o", out],
                             capture_output=True, text=True, cwd=ROOT)
        counts = count_mavlink(out)
        tlog_n = count_tlog(tlog)
        rep = recover(mcap, out + ".check.mcap")
    n_in, n_out = counts["in"], counts["out"]
    total = sent_by_sitl + sent_by_daemon
    return {
        "command": f"python -m bench.reliability kill --seed {seed} --at {kill_at:g}"
                   + ("" if lockstep else " --realtime"),
        "kill_at_sim_s": kill_at, "wall_s": round(time.monotonic() - t0, 1), "lockstep": lockstep,
        "recover_exit": rec.returncode, "recover_text": rec.stdout.strip()[-500:],
        "sitl_sent": sent_by_sitl, "daemon_sent": sent_by_daemon, "wire_total": total,
        "recovered_in": n_in, "recovered_out": n_out, "recovered_mavlink": n_in + n_out,
        "lost": total - (n_in + n_out),
        "recovered_messages_all": rep.messages, "tlog_packets": tlog_n,
        "fraction": (n_in + n_out) / max(1, total),
        "fraction_in": n_in / max(1, sent_by_sitl), "fraction_out": n_out / max(1, sent_by_daemon),
        "wire_before_margin": early, "fraction_before_margin": min(1.0, (n_in + n_out) / max(1, early)),
        "mcap_bytes": os.path.getsize(mcap),
    }


def count_mavlink(path) -> dict:
    """Messages on /mavlink/in/* and /mavlink/out/* (JSON channels, one per message) of an MCAP."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        reader = make_reader(f)
        summ = reader.get_summary()
        out = {"in": 0, "out": 0}
        if summ is None or summ.statistics is None:
            for _, ch, _ in reader.iter_messages():
                d = _direction(ch.topic)
                if d:
                    out[d] += 1
            return out
        for cid, n in summ.statistics.channel_message_counts.items():
            d = _direction(summ.channels[cid].topic)
            if d:
                out[d] += n
    return out


def _direction(topic: str):
    if topic.startswith("/mavlink/in/"):
        return "in"
    if topic.startswith("/mavlink/out/"):
        return "out"
    return None


def count_tlog(path) -> int:
    from vtol_offboard.recording.tlog import iter_tlog
    return sum(1 for _ in iter_tlog(path))


def run_term(seed=1, term_at=20.0, workdir=None) -> dict:
    """SIGTERM during the hold: the log closes complete and the SITL ends in AUTO.LOITER."""
    workdir = workdir or tempfile.mkdtemp(prefix="rel-term-")
    with Rig(workdir, ("--target", "0,0,-3", "--hold", "100000"), seed=seed) as rig:
        if not rig.proxy.at(term_at).wait(120):
            raise RuntimeError(f"the flight did not reach t={term_at} s: {rig.output()[-2000:]}")
        t_sig = rig.proxy.truth.sim_t
        rig.signal(signal.SIGTERM)
        code = rig.wait(30)
        # the SITL free-runs after the daemon is gone: its heartbeat says which mode it kept
        hold = rig.proxy.at(rig.proxy.truth.sim_t + 1.5)
        hold.wait(10)
        t = rig.proxy.truth
        rig.stop()
        mcap = rig.logs(".mcap")[0]
        from vtol_offboard.recording.recover import is_complete
        review = subprocess.run([sys.executable, "-m", "vtol_offboard.cli", "review", mcap],
                                capture_output=True, text=True, cwd=ROOT)
        loiter_t = next((st for st, main, sub, armed in t.modes_seen
                         if st >= t_sig - 0.01 and (main, sub) == (PX4_AUTO, PX4_LOITER)), None)
        return {"command": f"python -m bench.reliability term --at {term_at:g}", "exit_code": code,
                "sigterm_sim_s": round(t_sig, 3), "mode_at_end": t.mode, "armed_at_end": t.armed,
                "loiter_after_s": None if loiter_t is None else round(loiter_t - t_sig, 3),
                "log_complete": is_complete(mcap), "review_exit": review.returncode,
                "review_head": review.stdout[:1500], "modes_seen": t.modes_seen, "output": rig.output()[-2000:]}


def run_memory(minutes=30.0, seed=1, sample_every_s=30.0, workdir=None, warmup_s=60.0) -> dict:
    """Hold for ``minutes`` of simulated flight; sample the daemon's RSS and log size."""
    workdir = workdir or tempfile.mkdtemp(prefix="rel-mem-")
    total = minutes * 60.0
    samples = []
    t0 = time.monotonic()
    # a hold restarts whenever the estimate leaves its tolerance: over minutes the 0.2 m default
    # is left now and then, and a hold that starts again would outlast the run; this is a
    # memory run, so the tolerance is 0.5 m
    with Rig(workdir, ("--target", "0,0,-3", "--hold", f"{total:.0f}", "--land"), seed=seed,
             config_extra="[reference]\narrive_radius_m = 0.5\n") as rig:
        st = 0.0
        while st <= total:
            st += sample_every_s
            if not rig.proxy.at(st).wait(300):
                break
            if rig.proc.poll() is not None:
                break
            size = sum(os.path.getsize(p) for p in rig.logs(".mcap") + rig.logs(".tlog"))
            samples.append((round(rig.proxy.truth.sim_t, 1), rss_kib(rig.pid), size,
                            round(time.monotonic() - t0, 1)))
        code = rig.wait(120 + total / 20)
        t = rig.proxy.truth
        rig.stop()
        mcap_b = sum(os.path.getsize(p) for p in rig.logs(".mcap"))
        tlog_b = sum(os.path.getsize(p) for p in rig.logs(".tlog"))
        sim_end = t.sim_t
    after = [s for s in samples if s[0] >= warmup_s]
    rss0, rss1 = (after[0][1], after[-1][1]) if len(after) >= 2 else (None, None)
    hours = max(sim_end, 1e-9) / 3600.0
    slope = None
    if len(after) >= 3:   # least squares KiB per simulated minute
        xs = [s[0] / 60 for s in after]
        ys = [s[1] for s in after]
        mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
        slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / max(1e-9, sum((x - mx) ** 2 for x in xs))
    return {"command": f"python -m bench.reliability memory --minutes {minutes:g}", "exit_code": code,
            "sim_s": round(sim_end, 1), "wall_s": round(time.monotonic() - t0, 1), "samples": samples,
            "rss_first_kib": rss0, "rss_last_kib": rss1,
            "rss_growth_kib": None if rss0 is None else rss1 - rss0, "rss_slope_kib_per_min": slope,
            "rss_max_kib": max((s[1] for s in samples), default=None),
            "mcap_bytes": mcap_b, "tlog_bytes": tlog_b,
            "mcap_mib_per_hour": mcap_b / hours / 2 ** 20, "tlog_mib_per_hour": tlog_b / hours / 2 ** 20}


def run_signing(seed=1, workdir=None, forgeries=200) -> dict:
    """Signed link (daemon and SITL share a key); the proxy injects correctly signed, wrongly
    signed and unsigned GCS setpoints during the hold, and a spoofed heartbeat before binding."""
    workdir = workdir or tempfile.mkdtemp(prefix="rel-sign-")
    key = bytes(range(32))
    wrong = bytes(reversed(range(32)))
    sched = []
    ts0 = injector.signing_timestamp()
    for i in range(forgeries):
        for kind, dg in injector.signed_setpoints(key, wrong, seed=seed + i, timestamp=ts0 + i):
            if kind != "signed":
                sched.append((12.0 + i * 0.02, kind, dg))
    with Rig(workdir, ("--target", "0,0,-3", "--hold", "10", "--land"), seed=seed, key=key,
             signed_injection=sched) as rig:
        code = rig.wait(60)
        t = rig.proxy.truth
        rig.stop()
        s = rig.summary()
    return {"command": "python -m bench.reliability signing", "exit_code": code, "injected": dict(t.injected),
            "link": s.get("link"), "counters": s.get("counters"), "daemon_unsigned": t.daemon_unsigned,
            "daemon_messages": t.daemon_messages, "armed_ever": t.armed_ever, "landed_state": t.landed_state}


# ====================================================================== CLI
def _markdown(name, res) -> str:
    skip = {"truth", "output_tail", "output", "review_head", "samples", "recover_text"}
    lines = [f"### {name}", "", f"`{res.get('command')}`", ""]
    for k, v in res.items():
        if k in skip or k == "command":
            continue
        lines.append(f"- {k}: {v}")
    if "samples" in res:
        lines += ["", "| sim s | RSS KiB | log bytes | wall s |", "|---|---|---|---|"]
        lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in res["samples"]]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.reliability", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="run", required=True)
    f = sub.add_parser("fuzz", help="hostile datagrams during a flight")
    f.add_argument("--count", type=int, default=100_000)
    f.add_argument("--seed", type=int, default=1)
    f.add_argument("--per-imu", type=float, default=1.0, help="datagrams injected per HIGHRES_IMU (default 1)")
    f.add_argument("--as-autopilot", action="store_true", help="inject from the autopilot's (bound) address")
    f.add_argument("--from-t", type=float, default=None,
                   help="start injecting at this simulated time (default 0; 12 with --as-autopilot: in flight)")
    k = sub.add_parser("kill", help="SIGKILL mid-flight, recover, compare with the wire")
    k.add_argument("--seed", type=int, default=1)
    k.add_argument("--at", type=float, default=300.0, help="simulated seconds before the kill (default 300)")
    k.add_argument("--realtime", action="store_true", help="SITL in real time (not lockstep), the daemon too")
    t = sub.add_parser("term", help="SIGTERM during the hold")
    t.add_argument("--at", type=float, default=20.0)
    m = sub.add_parser("memory", help="RSS and log size over a long hold")
    m.add_argument("--minutes", type=float, default=30.0)
    m.add_argument("--every", type=float, default=60.0, help="sample period, simulated s (default 60)")
    sub.add_parser("signing", help="signed link with injected forgeries")
    a = sub.add_parser("all", help="every run with its default")
    for q in (f, k, t, m, a):
        q.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    sub.choices["signing"].add_argument("--json", metavar="FILE")
    args = p.parse_args(argv)
    results = {}
    if args.run in ("fuzz", "all"):
        ap = getattr(args, "as_autopilot", False)
        from_t = getattr(args, "from_t", None)
        results["fuzz"] = run_fuzz(getattr(args, "count", 100_000), getattr(args, "seed", 1),
                                   getattr(args, "per_imu", 1.0), ap,
                                   from_t=(12.0 if ap else 0.0) if from_t is None else from_t)
        results["fuzz"].pop("truth", None)
    if args.run in ("kill", "all"):
        results["kill"] = run_kill(getattr(args, "seed", 1), getattr(args, "at", 300.0) if args.run == "kill" else 300.0,
                                   lockstep=not getattr(args, "realtime", False))
    if args.run in ("term", "all"):
        results["term"] = run_term(term_at=getattr(args, "at", 20.0) if args.run == "term" else 20.0)
    if args.run in ("memory", "all"):
        results["memory"] = run_memory(getattr(args, "minutes", 30.0), sample_every_s=getattr(args, "every", 60.0))
    if args.run in ("signing", "all"):
        results["signing"] = run_signing()
    for name, res in results.items():
        print(_markdown(name, res))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1, default=repr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
