"""Closed-loop lockstep real-time factor: the daemon flying sitl_stub, both processes here.

Runs `vtol-offboard demo` (sitl_stub --lockstep + the daemon over UDP: take-off, three
waypoints, hold, landing, recording on) and divides the simulated time under control
(controller steps / 250 Hz IMU) by the wall time of the flight.  Goal: at least 25x.
"""
from __future__ import annotations

import re
import statistics
import subprocess
import sys
import tempfile

GOAL = 25.0
IMU_HZ = 250.0


def one_flight(log_dir: str) -> tuple[float, float]:
    out = subprocess.run([sys.executable, "-m", "vtol_offboard.cli", "demo", "--log-dir", log_dir],
                         capture_output=True, text=True, timeout=300).stdout
    m_ok = re.search(r"demo: OK in ([0-9.]+) s wall", out)
    m_steps = re.search(r"controller steps: (\d+)", out)
    if not (m_ok and m_steps):
        raise RuntimeError(f"demo did not complete: {out[-800:]}")
    return int(m_steps.group(1)) / IMU_HZ, float(m_ok.group(1))


def run(quick: bool = False) -> str:
    n = 1 if quick else 5
    rows, factors = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(n):
            sim_s, wall_s = one_flight(tmp)
            factors.append(sim_s / wall_s)
            rows.append(f"| {i + 1} | {sim_s:.1f} | {wall_s:.1f} | {sim_s / wall_s:.1f}x |")
    med = statistics.median(factors)
    verdict = "met" if med >= GOAL else "MISSED"
    return f"""## Closed loop in lockstep: the daemon flying sitl_stub

`vtol-offboard demo` (sitl_stub `--lockstep`, daemon over loopback UDP, recording on), {n} flights.
Command: `python -m bench lockstep`.

| flight | simulated s under control | wall s | real-time factor |
|---|---|---|---|
{chr(10).join(rows)}

Median real-time factor **{med:.1f}x**, goal >= {GOAL:.0f}x: **{verdict}**.
{"" if med >= GOAL else "Why: every IMU period is a round trip through two Python processes on two cores (stub tick + sensor sampling + packing, daemon parse + law + recording + packing), about 0.3-0.4 ms each way; the trivial-client figure in the SITL section shows the stub alone reaches the goal."}
"""
