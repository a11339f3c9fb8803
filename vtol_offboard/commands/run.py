"""`vtol-offboard run`: fly the vehicle to a target (or a mission) and back, over MAVLink."""
from __future__ import annotations

HELP = "fly to a target with the observer-free law (the companion daemon)"
DESCRIPTION = """Fly the vehicle with the observer-free controller through MAVLink.

  vtol-offboard run --connect udpin:127.0.0.1:14540 --target 10,5,-8 --hold 5 --land
  vtol-offboard run --connect udpin:127.0.0.1:14540 --target 10,5,-8 --yaw 90 --hold 5 --land

URL as pymavlink takes it: udpin:127.0.0.1:14540 (PX4 SITL / onboard link), udpout:HOST:PORT,
tcp:HOST:PORT, /dev/ttyACM0,921600.  With --land: exit 0 after landing and disarming, non-zero
on any failsafe or error.  --position-source gps flies on the raw GPS and barometer with no
autopilot estimate (an autopilot with no position: PX4 EKF2_GPS_CTRL = 0, ArduCopter
GUIDED_NOGPS).  Without --land: hold at the target until Ctrl-C / SIGTERM, then hand
the vehicle to the autopilot's hold mode.  --dry-run connects, streams and records, never arms.
--mission autopilot downloads the mission stored on the autopilot (QGroundControl's plan) and
flies it, reporting MISSION_CURRENT / MISSION_ITEM_REACHED back to the GCS.
Exit codes: 0 ok, 1 stopped before landing with --land, 2 failsafe, 3 link lost, 4 sequence
error (refused/timeout; a mission item that cannot be flown, a mission download that timed out), 5 no autopilot, 6 vehicle already armed, 7 take-off failed (no
lift-off within [takeoff] max_thrust / timeout_s: disarmed), 8 landed, but a waypoint's hold was
given up after reference.waypoint_timeout_s (the summary's warnings say which), 64 bad
arguments/config, 70 internal error."""


def add_arguments(p):
    p.add_argument("--connect", required=True, metavar="URL", help="pymavlink URL of the autopilot link")
    p.add_argument("--target", metavar="N,E,D", help="target in local NED metres (D negative = up)")
    p.add_argument("--mission", metavar="FILE|autopilot",
                   help="TOML mission ([[waypoint]] n, e, d|alt, hold), or 'autopilot': download the mission "
                        "stored on the autopilot (planned and uploaded in QGroundControl) with the mission "
                        "protocol before arming; items it cannot fly are refused, exit 4, nothing armed "
                        "(README 'Missions planned in the ground station')")
    p.add_argument("--hold", type=float, default=0.0, metavar="SECONDS", help="hold time at the target")
    p.add_argument("--speed", type=float, default=None, metavar="M/S",
                   help="cruise speed to --target (horizontal; default reference.max_speed, 3 m/s); "
                        "mission files give a speed per waypoint. The trajectory is jerk-limited "
                        "(reference.max_accel, max_jerk) and fed forward to the law; if the law cannot "
                        "fly it within its bounds the planner slows down and says so")
    p.add_argument("--yaw", default=None, metavar="DEG|travel",
                   help="heading at --target, NED degrees: 0 = north, 90 = east, 180 = south, -90 or "
                        "270 = west (within [-360, 360]); the nose turns the short way on the leg, at "
                        "most reference.yaw_rate_max_deg_s (45 deg/s) with its turn's acceleration "
                        "limited (reference.yaw_accel_max_deg_s2), and holds it through the hold and "
                        "the landing. 'travel': face the direction of travel (turn first, then fly "
                        "the leg nose first; below reference.yaw_travel_min_speed, 1 m/s, the heading "
                        "holds). Default: the nose stays north. Mission files: 'yaw' per waypoint")
    p.add_argument("--land", action="store_true", help="land and disarm after the mission, then exit")
    p.add_argument("--config", metavar="FILE", help="TOML configuration (see examples/vtol-offboard.toml)")
    p.add_argument("--position-source", choices=("local", "global", "gps"), default=None,
                   help="where p and v come from (overrides [position] source): local = "
                        "LOCAL_POSITION_NED, global = GLOBAL_POSITION_INT (both the autopilot's "
                        "estimate), gps = GPS_RAW_INT and the barometer with no autopilot estimate "
                        "at all (ArduPilot then flies GUIDED_NOGPS; failsafes land; README 'Flying "
                        "without the autopilot's estimator')")
    p.add_argument("--log-dir", default="logs", metavar="DIR", help="where the MCAP/tlog go (default logs/)")
    p.add_argument("--dry-run", action="store_true", help="connect, stream and log; never arm")
    p.add_argument("--lockstep", action="store_true",
                   help="the autopilot is a lockstep simulator: watchdogs use its clock only")
    p.add_argument("--no-record", action="store_true",
                   help="record nothing (no MCAP/tlog; e.g. to compare the latency with recording on)")
    p.add_argument("--no-log", action="store_true", help=argparse_suppress())  # old name of --no-record
    p.add_argument("--summary-json", metavar="FILE",
                   help="also write the end-of-flight summary (phase, reason, errors, failsafe and its "
                        "vehicle time, counters, log path) as JSON to FILE")


def argparse_suppress():
    import argparse
    return argparse.SUPPRESS


def build(args):
    """(cfg, waypoints) from the arguments; ValueError with a clear message otherwise."""
    from .. import config as config_mod
    from ..reference import Waypoint, load_mission, parse_target, yaw_fields

    cfg = config_mod.load(args.config)
    if args.lockstep:
        cfg = cfg.with_(link={"lockstep": True})
    if getattr(args, "position_source", None):
        cfg = cfg.with_(position={"source": args.position_source})
    if args.hold is not None and (args.hold < 0 or args.hold != args.hold):
        raise ValueError(f"--hold must be >= 0 seconds, got {args.hold}")
    waypoints = []
    if args.mission == "autopilot":
        if args.target:
            raise ValueError("--mission autopilot flies the autopilot's mission: --target cannot be added to it")
    elif args.mission:
        waypoints = load_mission(args.mission)
    from ..reference import MAX_CRUISE_SPEED
    if args.speed is not None and not (0 < args.speed <= MAX_CRUISE_SPEED):
        raise ValueError(f"--speed must be a speed in (0, {MAX_CRUISE_SPEED:g}] m/s, got {args.speed}")
    yaw = getattr(args, "yaw", None)
    if args.target:
        waypoints.append(Waypoint(*parse_target(args.target), args.hold, args.speed, **yaw_fields(yaw, "--yaw")))
    elif args.speed is not None:
        raise ValueError("--speed goes with --target (a mission file gives a speed per waypoint)")
    elif yaw is not None:
        raise ValueError("--yaw goes with --target (a mission file gives a yaw per waypoint)")
    if not waypoints and not args.dry_run and args.mission != "autopilot":
        raise ValueError("give --target N,E,D or --mission FILE (or --dry-run)")
    return cfg, waypoints


def print_summary(summary, out=None):
    import sys
    out = out or sys.stdout
    fe = summary.get("final_error_m")
    st = summary.get("settle_times_s") or []
    print(f"summary: {summary.get('phase')} {('(' + summary['reason'] + ')') if summary.get('reason') else ''}",
          file=out)
    dur = summary.get("duration_s")
    # settling and final error as `vtol-offboard review` computes them (vtol_offboard/settling.py)
    print(f"  flight time on the vehicle clock: {'n/a' if dur is None else f'{dur:.1f} s'}", file=out)
    print(f"  final error at the end of the last hold: {'n/a' if fe is None else f'{fe:.3f} m'}", file=out)
    print(f"  settling time per waypoint: "
          f"{', '.join('not settled' if x is None else f'{x:.2f} s' for x in st) or 'n/a'}", file=out)
    print(f"  controller steps: {summary.get('steps')}, thrust saturations: "
          f"{summary.get('thrust_saturations')}, recorder drops: {summary.get('recorder_dropped')}", file=out)
    print(f"  log: {summary.get('log') or '(none)'}", file=out)


def main(args) -> int:
    import sys

    from ..config import ConfigError
    from ..service import run_daemon

    try:
        cfg, waypoints = build(args)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"vtol-offboard run: {exc}", file=sys.stderr)
        return 64
    no_record = args.no_record or args.no_log
    code, summary = run_daemon(cfg, args.connect, waypoints, land=args.land, dry_run=args.dry_run,
                               log_dir=None if no_record else args.log_dir,
                               mission_source="autopilot" if args.mission == "autopilot" else None)
    print_summary(summary)
    if args.summary_json:
        import json
        with open(args.summary_json, "w") as f:
            json.dump(summary, f, indent=1, default=repr)
    if code != 0:
        print(f"vtol-offboard run: FAILED (exit {code}): {summary.get('reason') or summary.get('phase')}",
              file=sys.stderr)
    return code
