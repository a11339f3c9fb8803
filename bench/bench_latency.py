"""Sense to act: HIGHRES_IMU datagram out of the vehicle -> the SET_ATTITUDE_TARGET answering it.

Three responders in one harness and one run: the floor (bare pymavlink, no law, no logging),
MAVSDK (PyPI `mavsdk`, native binding), and the vtol-offboard daemon with recording on and off.
Each is its own process on loopback UDP; the vehicle side is ``bench.latency_harness``.
Goals: daemon within 1.3x of the floor at p50 and 1.5x at p99 with recording on, nothing
unanswered; MAVSDK's p99 at least 3x the daemon's.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from sitl_stub.ports import free_udp_port
from bench.latency_harness import FakeVehicle, decode_time_boot_ms, decode_yaw_rate_ms

ROOT = Path(__file__).resolve().parent.parent




def SPOKE(vehicle, msg) -> bool:
    return msg.get_type() in ("SET_ATTITUDE_TARGET", "HEARTBEAT")


def FLYING(vehicle, msg) -> bool:
    """The daemon has armed the fake vehicle, switched it to OFFBOARD and is commanding."""
    return vehicle.offboard and msg.get_type() == "SET_ATTITUDE_TARGET"


def responder_commands(port: int, tmp: Path) -> dict:
    py = sys.executable
    cmds = {
        "floor (pymavlink, no law)": ([py, "-m", "bench.responders", "floor", "--connect", f"udpin:127.0.0.1:{port}"],
                                      decode_time_boot_ms, SPOKE),
        "MAVSDK": ([py, "-m", "bench.responders", "mavsdk", "--connect", f"udpin://127.0.0.1:{port}"],
                   decode_yaw_rate_ms, SPOKE),
    }
    daemon = _daemon_command(port, tmp)
    if daemon:
        cmds["vtol-offboard, recording on"] = (daemon(True), decode_time_boot_ms, FLYING)
        cmds["vtol-offboard, recording off"] = (daemon(False), decode_time_boot_ms, FLYING)
    return cmds


def _daemon_command(port: int, tmp: Path):
    """The daemon flying a fixed target: the fake vehicle reports armed in OFFBOARD and acks all."""
    try:
        import vtol_offboard.commands.run  # noqa: F401  (the daemon is installed)
    except ImportError:
        return None

    def argv(recording: bool):
        cmd = [sys.executable, "-m", "vtol_offboard.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
               "--target", "0,0,-5", "--log-dir", str(tmp)]
        return cmd + ([] if recording else ["--no-record"])

    return argv


# more unanswered than this share is a responder that stopped (the daemon's take-off failing
# against a fake that never lifted off left 83 % unanswered, and the table still printed): the
# row says "failed" with the responder's last output instead of latencies
MAX_UNANSWERED_SHARE = 0.05


def measure_one(argv, decode, ready, rate_hz: float, duration_s: float, port: int):
    import tempfile

    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with tempfile.TemporaryFile("w+") as console:
        proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=console, stderr=subprocess.STDOUT)
        vehicle = FakeVehicle(("127.0.0.1", port))
        try:
            ok = vehicle.warm_up(60.0, until=ready)
            if ok:
                vehicle.warm_up(2.0)  # let it settle (MAVSDK plugin start-up, stream requests)
                r = vehicle.measure(rate_hz, duration_s, decode)
        finally:
            vehicle.close()
            proc.terminate()
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
        console.seek(0)
        tail = " / ".join(console.read().strip().splitlines()[-3:])[-600:]
    if not ok:
        raise RuntimeError(f"responder {argv[2:4]} never spoke: {tail}")
    if r.unanswered > MAX_UNANSWERED_SHARE * r.sent:
        raise RuntimeError(f"{r.unanswered} of {r.sent} samples unanswered: the responder stopped; its last output: {tail}")
    return r


def run(quick: bool = False) -> str:
    import tempfile

    duration = 3.0 if quick else 60.0
    rows, results = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for rate in (250.0, 1000.0):
            port = free_udp_port()
            for name, (argv, decode, ready) in responder_commands(port, Path(tmp)).items():
                port = free_udp_port()
                argv = [a if "127.0.0.1:" not in a and "0.0.0.0:" not in a else a.rsplit(":", 1)[0] + f":{port}"
                        for a in argv]
                print(f"[bench] latency {name} @ {rate:.0f} Hz for {duration:.0f} s", file=sys.stderr, flush=True)
                try:
                    r = measure_one(argv, decode, ready, rate, duration, port)
                except Exception as exc:  # reported in the table, not hidden
                    rows.append(f"| {name} | {rate:.0f} | failed: {exc} | | | | |")
                    continue
                results[(name, rate)] = r
                rows.append(f"| {name} | {rate:.0f} | {r.p50:.0f} | {r.p99:.0f} | {r.max:.0f} | "
                            f"{r.unanswered} of {r.sent} | {r.p50 / results[('floor (pymavlink, no law)', rate)].p50:.2f}x / "
                            f"{r.p99 / results[('floor (pymavlink, no law)', rate)].p99:.2f}x |"
                            if ("floor (pymavlink, no law)", rate) in results else
                            f"| {name} | {rate:.0f} | {r.p50:.0f} | {r.p99:.0f} | {r.max:.0f} | {r.unanswered} of {r.sent} | – |")
    verdicts = []
    for rate in (250.0, 1000.0):
        floor = results.get(("floor (pymavlink, no law)", rate))
        d = results.get(("vtol-offboard, recording on", rate))
        mv = results.get(("MAVSDK", rate))
        if floor and d:
            ok50, ok99 = d.p50 <= 1.3 * floor.p50, d.p99 <= 1.5 * floor.p99
            verdicts.append(f"- {rate:.0f} Hz: daemon/floor p50 {d.p50 / floor.p50:.2f}x (goal <= 1.3x: "
                            f"{'met' if ok50 else 'MISSED'}), p99 {d.p99 / floor.p99:.2f}x (goal <= 1.5x: "
                            f"{'met' if ok99 else 'MISSED'}), unanswered {d.unanswered} (goal 0: "
                            f"{'met' if d.unanswered == 0 else 'MISSED'})")
        else:
            verdicts.append(f"- {rate:.0f} Hz: the daemon was not measured in this run")
        if mv and d:
            verdicts.append(f"- {rate:.0f} Hz: MAVSDK p99 / daemon p99 = {mv.p99 / d.p99:.1f}x (goal >= 3x: "
                            f"{'met' if mv.p99 >= 3 * d.p99 else 'MISSED'})")
    return f"""## Sense to act (HIGHRES_IMU out -> SET_ATTITUDE_TARGET back)

Loopback UDP, each responder its own process, {duration:.0f} s per row, latencies in µs measured
on the vehicle side (woken by select on arrival). Command: `python -m bench latency`.

| responder | IMU Hz | p50 µs | p99 µs | max µs | unanswered | vs floor p50 / p99 |
|---|---|---|---|---|---|---|
{chr(10).join(rows)}

{chr(10).join(verdicts)}
"""
