"""Start `python -m sitl_stub` for a test on free ports and tear it down; a lockstep client.

Use from any test::

    from sitl_fixtures import start_stub, sitl  # noqa: F401  (tests/ is on sys.path under pytest)

    def test_something(sitl):
        stub = sitl("--lockstep", "--autopilot", "ardupilot")   # extra CLI args
        comp = stub.companion()      # pymavlink connection: we are the companion (14540 role)
        gcs = stub.gcs()             # pymavlink connection: we are the GCS (14550 role)
        ...                          # stub is stopped at teardown

or as a context manager outside pytest: ``with start_stub("--speed", "5") as stub: ...``.

Ports: the test side binds its sockets first (on port 0, so the OS picks free ones) and the stub
is started with ``--companion-remote``/``--gcs-remote`` pointing at them and
``--companion-port 0 --gcs-port 0``; the stub's own ports are read from its "sitl_stub ready"
line (``stub.companion_port``, ``stub.gcs_port``). No port is guessed, nothing races.
For a client that must listen on a port of its own choosing (MAVSDK's udpin://0.0.0.0:PORT),
use ``free_udp_port()`` and pass ``gcs_remote_port=PORT``.
"""
from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl_stub.ports import free_udp_port  # noqa: F401  (re-exported for the tests)

READY_RE = re.compile(r"sitl_stub ready .*companion=[\d.]+:(\d+)->.* gcs=[\d.]+:(\d+)->")




def _udpin(port: int = 0):
    """A pymavlink udpin connection on 127.0.0.1:port (0: a free port), MAVLink 2, as sysid 255."""
    os.environ.setdefault("MAVLINK20", "1")
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                      dialect="common")
    # 250 Hz IMU at --speed N fills the default 208 KiB buffer in well under a second.
    for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
        if opt is None:
            continue
        try:
            conn.port.setsockopt(socket.SOL_SOCKET, opt, 8 << 20)
            break
        except OSError:
            continue
    return conn


def drain(conn) -> int:
    """Discard everything already queued on the connection (so a reply is not behind a backlog)."""
    n = 0
    while conn.recv_match(blocking=False) is not None:
        n += 1
    return n


@dataclass
class StubProcess:
    proc: subprocess.Popen
    companion_port: int             # stub's bound companion port (14580 role)
    gcs_port: int                   # stub's bound GCS port (18570 role)
    companion_remote_port: int      # where the stub's companion link sends (14540 role)
    gcs_remote_port: int            # where the stub's GCS link sends (14550 role)
    args: List[str]
    _conns: Dict[str, object] = field(default_factory=dict)
    stderr_text: str = ""

    def companion(self):
        """pymavlink connection receiving the companion link (created with the stub)."""
        return self._conns["companion"]

    def gcs(self):
        """pymavlink connection receiving the GCS link (None if an external client owns the port)."""
        return self._conns.get("gcs")

    def stop(self, timeout: float = 5.0) -> str:
        """SIGTERM, wait, return the stub's stderr (its statistics line is the last line)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        if self.proc.stderr is not None and not self.stderr_text:
            self.stderr_text = self.proc.stderr.read() or ""
        for c in self._conns.values():
            try:
                c.close()
            except Exception:
                pass
        self._conns.clear()
        return self.stderr_text

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def start_stub(*args: str, gcs_remote_port: Optional[int] = None, ready_timeout: float = 15.0) -> StubProcess:
    """Start `python -m sitl_stub ARGS` on free ports; returns once its sockets are bound.

    The companion side always gets a pymavlink connection; the GCS side too unless
    `gcs_remote_port` is given (then a client of yours, e.g. MAVSDK, listens there).
    """
    conns = {"companion": _udpin(0)}
    comp_remote = conns["companion"].port.getsockname()[1]
    if gcs_remote_port is None:
        conns["gcs"] = _udpin(0)
        gcs_remote = conns["gcs"].port.getsockname()[1]
    else:
        gcs_remote = gcs_remote_port
    argv = [sys.executable, "-m", "sitl_stub", "--companion-port", "0", "--gcs-port", "0",
            "--companion-remote", f"127.0.0.1:{comp_remote}", "--gcs-remote", f"127.0.0.1:{gcs_remote}", *args]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    deadline = time.monotonic() + ready_timeout
    line = ""
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
        m = READY_RE.search(line)
        if m:
            return StubProcess(proc, int(m.group(1)), int(m.group(2)), comp_remote, gcs_remote, list(args), conns)
    proc.kill()
    err = proc.stderr.read() if proc.stderr else ""
    raise RuntimeError(f"sitl_stub did not start: {line!r} {err}")


@pytest.fixture
def sitl():
    """Factory fixture: `sitl(*cli_args, gcs_remote_port=None) -> StubProcess`; all stopped at teardown."""
    started: List[StubProcess] = []

    def factory(*args: str, **kw) -> StubProcess:
        s = start_stub(*args, **kw)
        started.append(s)
        return s

    yield factory
    for s in started:
        s.stop()


# ----- helpers for tests talking pymavlink -------------------------------------------------

def wait_msg(conn, mtype, timeout: float = 5.0, cond=None):
    """The first message of type `mtype` (str or list) satisfying `cond`, else None."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type=mtype, blocking=True, timeout=max(0.01, deadline - time.monotonic()))
        if m is not None and (cond is None or cond(m)):
            return m
    return None


def command(conn, cmd: int, *params: float, timeout: float = 3.0, target=(1, 1)):
    """Send COMMAND_LONG, return the COMMAND_ACK result (None on timeout)."""
    p = list(params) + [0.0] * (7 - len(params))
    drain(conn)
    conn.mav.command_long_send(target[0], target[1], cmd, 0, *p)
    ack = wait_msg(conn, "COMMAND_ACK", timeout, cond=lambda m: m.command == cmd)
    return None if ack is None else ack.result


def set_interval(conn, msg_id: int, hz: float) -> Optional[int]:
    return command(conn, 511, msg_id, (1e6 / hz) if hz > 0 else -1)


def send_rates(conn, rates=(0.0, 0.0, 0.0), thrust: float = 0.5, type_mask: int = 128, time_boot_ms: int = 0):
    conn.mav.set_attitude_target_send(time_boot_ms, 1, 1, type_mask, [1.0, 0.0, 0.0, 0.0],
                                      rates[0], rates[1], rates[2], thrust)


def sim_time(conn, timeout: float = 2.0) -> float:
    """Current simulation time [s] from the next timestamped stream message."""
    m = wait_msg(conn, ["ATTITUDE_QUATERNION", "HIGHRES_IMU", "LOCAL_POSITION_NED", "SYS_STATUS"], timeout,
                 cond=lambda m: hasattr(m, "time_boot_ms") or hasattr(m, "time_usec"))
    if m is None:
        raise TimeoutError("no timestamped message from the stub")
    return m.time_usec * 1e-6 if hasattr(m, "time_usec") else m.time_boot_ms * 1e-3


def stream_setpoints(conn, sim_seconds: float, rates=(0.0, 0.0, 0.0), thrust: float = 0.5, type_mask: int = 128,
                     wall_timeout: float = 30.0) -> float:
    """Send SET_ATTITUDE_TARGET for `sim_seconds` of *simulation* time (robust to a busy machine):
    one per ATTITUDE_QUATERNION received (50 Hz sim on the companion link). Returns the end time."""
    t0 = None
    t = 0.0
    deadline = time.monotonic() + wall_timeout
    while time.monotonic() < deadline:
        send_rates(conn, rates, thrust, type_mask)
        m = conn.recv_match(type="ATTITUDE_QUATERNION", blocking=True, timeout=0.05)
        if m is None:
            continue
        t = m.time_boot_ms * 1e-3
        if t0 is None:
            t0 = t
        if t - t0 >= sim_seconds:
            break
    return t


def wait_sim(conn, sim_seconds: float, wall_timeout: float = 30.0) -> float:
    """Let `sim_seconds` of simulation time pass (reading the companion stream)."""
    t0 = sim_time(conn)
    deadline = time.monotonic() + wall_timeout
    t = t0
    while t - t0 < sim_seconds and time.monotonic() < deadline:
        t = sim_time(conn)
    return t


class LockstepClient:
    """A fast pymavlink-free-running companion for lockstep: one setpoint per HIGHRES_IMU.

    `policy(t, msgs) -> (rates, thrust, [commands])` is called once per HIGHRES_IMU with the
    simulation time and the messages received since the previous one; commands are
    (cmd_id, params...) tuples sent as COMMAND_LONG before the setpoint.
    """

    def __init__(self, stub: StubProcess):
        self.conn = stub.companion()
        self.sock = self.conn.port
        self.sock.setblocking(True)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.out = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.addr = ("127.0.0.1", stub.companion_port)
        self.log: List = []

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.out), self.addr)

    def run(self, policy, until_t: float, keep=("LOCAL_POSITION_NED", "HEARTBEAT", "COMMAND_ACK",
                                                 "STATUSTEXT", "HIL_STATE_QUATERNION", "EXTENDED_SYS_STATE"),
            wall_timeout: float = 60.0):
        """Fly until simulation time `until_t`; returns the kept messages in order."""
        self.sock.settimeout(1.0)
        # Speak first so that lockstep engages even before the first IMU sample arrives.
        self.send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.0))
        pending: List = []
        deadline = time.monotonic() + wall_timeout
        t = 0.0
        while t < until_t and time.monotonic() < deadline:
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                self.send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.0))
                continue
            for m in self.mav.parse_buffer(data) or ():
                typ = m.get_type()
                if typ == "HIGHRES_IMU":
                    t = m.time_usec * 1e-6
                    rates, thrust, cmds = policy(t, pending)
                    pending = []
                    for c in cmds:
                        p = list(c[1:]) + [0.0] * (7 - len(c[1:]))
                        self.send(mavlink.MAVLink_command_long_message(1, 1, c[0], 0, *p))
                    self.send(mavlink.MAVLink_set_attitude_target_message(
                        int(t * 1000), 1, 1, 128, [1, 0, 0, 0], rates[0], rates[1], rates[2], thrust))
                else:
                    pending.append(m)
                    if typ in keep:
                        self.log.append(m)
        return self.log
