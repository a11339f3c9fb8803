"""`vtol-offboard demo`: start sitl_stub in lockstep, fly take-off, a short mission, hold and
landing, write the log and print a summary.  Needs nothing else running."""
from __future__ import annotations

HELP = "start sitl_stub (lockstep) and fly a short mission end to end"


def add_arguments(p):
    p.add_argument("--log-dir", default="logs", metavar="DIR", help="where the flight log goes (default logs/)")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4", help="SITL personality")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", metavar="FILE", help="TOML configuration for the daemon")




def start_sitl(port: int, *, autopilot="px4", seed=0, extra=()):
    import subprocess
    import sys
    cmd = [sys.executable, "-m", "sitl_stub", "--lockstep", "--autopilot", autopilot, "--seed", str(seed),
           "--companion-port", "0", "--gcs-port", "0", "--companion-remote", f"127.0.0.1:{port}",
           "--duration", "600", *extra]
    if autopilot == "ardupilot":
        cmd += ["--ekf-delay", "2", "--arm-delay", "4"]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


DEMO_MISSION = [(0.0, 0.0, -5.0, 1.0), (10.0, 5.0, -8.0, 5.0), (0.0, 0.0, -5.0, 2.0)]


async def _fly_watching(d, sitl) -> int:
    """Run the daemon; if the SITL process dies, say so once and stop (not wait for ever)."""
    import asyncio

    async def watch():
        while sitl.poll() is None:
            await asyncio.sleep(0.2)
        d.console.put(f"sitl_stub exited (code {sitl.returncode}): stopping the demo")
        d.exit_code = 3
        d._stop.set()

    task = asyncio.create_task(watch())
    try:
        return await d.run()
    finally:
        task.cancel()


def main(args) -> int:
    import sys
    import time

    from .. import config as config_mod
    from ..reference import Waypoint
    import asyncio

    from sitl_stub.ports import free_udp_port

    from ..service import Daemon
    from .run import print_summary

    cfg = config_mod.load(args.config).with_(link={"lockstep": True, "connect_timeout_s": 20.0})
    port = free_udp_port()
    print(f"demo: starting sitl_stub ({args.autopilot}, lockstep) -> daemon on udpin:127.0.0.1:{port}", flush=True)
    sitl = start_sitl(port, autopilot=args.autopilot, seed=args.seed)
    t0 = time.monotonic()
    try:
        d = Daemon(cfg, f"udpin:127.0.0.1:{port}", [Waypoint(*w) for w in DEMO_MISSION],
                   land=True, log_dir=args.log_dir, status_period_s=2.0)
        code = asyncio.run(_fly_watching(d, sitl))
        summary = d.summary
    finally:
        sitl.terminate()
        try:
            sitl.wait(5)
        except Exception:  # noqa: BLE001
            sitl.kill()
    print_summary(summary)
    print(f"demo: {'OK' if code == 0 else 'FAILED'} in {time.monotonic() - t0:.1f} s wall", flush=True)
    if code != 0:
        print(f"demo: exit {code}: {summary.get('reason')}", file=sys.stderr)
    return code
