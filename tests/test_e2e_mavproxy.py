"""A real ground-station client (MAVProxy, a dev dependency) plans the flight: it uploads a QGC
WPL 110 file with ``wp load`` (typed on its console, stdin, once it shows "online system 1": a
``--cmd`` runs before the vehicle is known) on the stub's GCS port, then the daemon flies it with
``--mission autopilot`` while MAVProxy watches: the vehicle and its mode (its console: "online
system 1", "Mode OFFBOARD"), the progress (its console prints "waypoint N" for each MISSION_CURRENT
change: the daemon's, alternating with the autopilot's own item 0), and the daemon's STATUSTEXT
and MISSION_ITEM_REACHED as MAVProxy received them (its own tlog: its console prints only the
autopilot component's texts).  Lockstep stub: the stub's clock holds at 0 until the daemon speaks,
so the upload happens before any simulated time passes.

MAVProxy owns the stub's GCS link (the stub answers whoever spoke last); it forwards everything
to the harness's socket (``--out``), so the ground truth is still seen there."""
from __future__ import annotations

import math
import os
import re
import shutil
import socket
import subprocess
import threading
import time

import pytest

from bench.mission_flight import four_waypoint_wpl, nav_targets
from e2e_harness import E2EFlight, terminate

MAVPROXY = shutil.which("mavproxy.py")
pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150),
              pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed (pip install -e '.[dev]')")]


class MavproxyFlight(E2EFlight):
    """The stub first, MAVProxy as its GCS uploading ``plan``, then the daemon."""

    def __init__(self, plan: str, **kw):
        super().__init__(target=None, mission="autopilot", **kw)
        self.plan = plan
        self.mavproxy = None
        self.mavproxy_lines: list = []
        self.tlog = os.path.join(self.workdir, "mavproxy.tlog")

    def start(self, ready_timeout: float = 20.0):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        self.daemon_port = s.getsockname()[1]     # where the stub sends the companion link
        s.close()
        self._open_gcs_socket()
        self._start_sitl(companion_port=0, gcs_port=0, ready_timeout=ready_timeout)
        harness = self._gcs_sock.getsockname()[1]
        self.mavproxy = subprocess.Popen(
            [MAVPROXY, f"--master=udpout:127.0.0.1:{self.sitl_gcs_port}", f"--out=udpout:127.0.0.1:{harness}",
             "--logfile", self.tlog, "--state-basedir", self.workdir,
             "--default-modules", "log,wp,mode,cmdlong,misc"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=self.workdir)
        self._spawn(self._read_mavproxy)
        # the operator's command once MAVProxy knows the vehicle (a --cmd runs before it does)
        if self.wait_mavproxy(r"online system 1", 30):
            self.mavproxy.stdin.write(f"wp load {self.plan}\n")
            self.mavproxy.stdin.flush()
        if not self.wait_mavproxy(r"Sent all \d+ waypoints", 30):
            self.close()
            raise RuntimeError("MAVProxy did not upload the plan: " + "\n".join(self.mavproxy_lines[-20:]))
        self._start_daemon(f"udpin:127.0.0.1:{self.daemon_port}", ready_timeout)
        return self

    def _read_mavproxy(self):
        for raw in self.mavproxy.stdout:
            with self._lock:
                self.mavproxy_lines.append(raw.rstrip("\n"))
                self._lock.notify_all()

    def wait_mavproxy(self, pattern: str, timeout: float) -> bool:
        rx = re.compile(pattern)
        with self._lock:
            return self._lock.wait_for(lambda: any(rx.search(x) for x in self.mavproxy_lines), timeout)

    def close(self):
        terminate(self.mavproxy, 10)
        super().close()


def _tlog(path):
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(path, dialect="common")
    out = []
    while True:
        m = conn.recv_match()
        if m is None:
            return out
        out.append(m)


def test_mavproxy_uploads_the_plan_and_follows_the_daemons_flight(tmp_path):
    text = four_waypoint_wpl()
    plan = tmp_path / "plan.waypoints"
    plan.write_text(text)
    targets = nav_targets(text)
    t0 = time.monotonic()
    with MavproxyFlight(str(plan), land=True, log_dir=tmp_path, workdir=tmp_path) as f:
        code = f.wait(100)
        assert code == 0, f.report() + "\n--- mavproxy\n" + "\n".join(f.mavproxy_lines[-30:])
        # the daemon downloaded what MAVProxy uploaded, and said so on the GCS link
        assert f.console_lines(r"mission from the autopilot: 7 item\(s\) -> 5 waypoint\(s\), then land \(item 6\)"), \
            f.report()
        time.sleep(0.5)     # (wall) MAVProxy's last forwarded datagrams
        lines = list(f.mavproxy_lines)
    wall = time.monotonic() - t0
    joined = "\n".join(lines)
    # MAVProxy saw the vehicle, its mode, and the progress of the plan it uploaded
    assert re.search(r"online system 1", joined), joined[-3000:]
    assert re.search(r"OFFBOARD", joined), joined[-3000:]
    for seq in sorted(targets):
        assert re.search(rf"waypoint {seq}\b", joined), (seq, joined[-3000:])     # MISSION_CURRENT changes
    msgs = _tlog(f.tlog)
    reached = [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED" and m.get_srcComponent() == 191]
    assert reached == sorted(targets), reached
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == 191]
    assert any(t.startswith("mission from the autopilot") for t in texts), texts[:20]
    modes = {m.custom_mode for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1}
    assert (6 << 16) in modes, modes          # PX4 OFFBOARD seen by MAVProxy
    # the flight itself, on the truth MAVProxy forwarded: every waypoint within its radius when reached
    t_reached = [(t, m.seq) for t, m in f.gcs_messages if m.get_type() == "MISSION_ITEM_REACHED"]
    assert [s for _, s in t_reached] == sorted(targets)
    for t, seq in t_reached[:-1]:
        n, e, up, radius = targets[seq]
        s = f.truth_at(t)
        assert math.dist(s.p, (n, e, -up)) <= radius, (seq, s)
    assert wall < 90, wall
