"""Lockstep speed of sitl_stub with a trivial pymavlink client: steps/s and real-time factor.

The client is the cheapest honest closed loop: it reads each HIGHRES_IMU datagram from the
companion link, decodes it with pymavlink and answers with one SET_ATTITUDE_TARGET (body rates
+ thrust, hover), which advances the simulation one IMU period (4 ms at 250 Hz). Both processes
share the machine, so the figure is the whole round trip: stub tick (4 plant steps, sensors,
streams), UDP both ways, pymavlink decode/encode on both sides.

Goal: >= 25x real time (issue 3).
"""
from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GOAL_RTF = 25.0


def _run_once(seconds_wall: float, imu_rate: int = 250, extra=()) -> dict:
    from pymavlink.dialects.v20 import common as mavlink

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    port = sock.getsockname()[1]
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # absorbs the GCS link
    gcs.bind(("127.0.0.1", 0))
    argv = [sys.executable, "-m", "sitl_stub", "--lockstep", "--imu-rate", str(imu_rate),
            "--companion-port", "0", "--gcs-port", "0", "--companion-remote", f"127.0.0.1:{port}",
            "--gcs-remote", f"127.0.0.1:{gcs.getsockname()[1]}", *extra]
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        comp_port = int(line.split("companion=")[1].split("->")[0].rsplit(":", 1)[1])
        addr = ("127.0.0.1", comp_port)
        rx = mavlink.MAVLink(None)
        tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        sat_msg = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.5)
        sat = lambda: sat_msg.pack(tx)  # one hover setpoint, packed by pymavlink for each answer
        sock.settimeout(2.0)
        if imu_rate != 250:  # HIGHRES_IMU defaults to 250 Hz; ask for every IMU sample
            sock.sendto(mavlink.MAVLink_command_long_message(1, 1, 511, 0, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
                                                             1e6 / imu_rate, 0, 0, 0, 0, 0).pack(tx), addr)
        sock.sendto(sat(), addr)  # speak first: lockstep engages
        t_first = t_last = None
        n = 0
        w0 = time.perf_counter()
        while time.perf_counter() - w0 < seconds_wall:
            data = sock.recv(65536)
            for m in rx.parse_buffer(data) or ():
                if m.get_msgId() == mavlink.MAVLINK_MSG_ID_HIGHRES_IMU:
                    if t_first is None:
                        t_first, w_first = m.time_usec, time.perf_counter()
                    t_last = m.time_usec
                    n += 1
                    sock.sendto(sat(), addr)
        wall = time.perf_counter() - w_first
        sim = (t_last - t_first) * 1e-6
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
        sock.close()
        gcs.close()
    stats = err.strip().splitlines()[-1] if err.strip() else ""
    timeouts = int(stats.split("lockstep_timeouts=")[1].split()[0]) if "lockstep_timeouts=" in stats else -1
    return {"steps": n, "wall": wall, "sim": sim, "steps_per_s": n / wall, "rtf": sim / wall,
            "timeouts": timeouts, "imu_rate": imu_rate}


def run(quick: bool = False) -> str:
    secs = 2.0 if quick else 6.0
    rows = [_run_once(secs, 250)]
    if not quick:
        rows.append(_run_once(secs, 1000))
    out = ["## SITL lockstep (sitl_stub)", "",
           "A trivial pymavlink client answers every HIGHRES_IMU with one SET_ATTITUDE_TARGET; the stub "
           "advances one IMU period per setpoint (`--lockstep`). Real-time factor = simulated time / wall time.",
           "", "| IMU rate | steps/s | real-time factor | goal | lockstep timeouts |", "|---|---|---|---|---|"]
    for r in rows:
        goal = f">= {GOAL_RTF:g}x" if r["imu_rate"] == 250 else "-"
        ok = "" if r["imu_rate"] != 250 else (" (met)" if r["rtf"] >= GOAL_RTF else " (NOT met)")
        out.append(f"| {r['imu_rate']} Hz | {r['steps_per_s']:.0f} | {r['rtf']:.1f}x{ok} | {goal} | {r['timeouts']} |")
    out += ["", f"Command: `python -m bench sitl{' --quick' if quick else ''}` "
            f"({secs:g} s of wall time per row; both processes on the same machine).", ""]
    return "\n".join(out)


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
