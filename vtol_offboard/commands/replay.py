"""`vtol-offboard replay`: re-run the law on a recorded flight, compare the commands."""
from __future__ import annotations

HELP = "re-run the observer-free law on a recorded flight and show how the commands differ"

DESCRIPTION = """\
Feed the recorded HIGHRES_IMU samples (b1 = magnetometer, b2 = accelerometer) and
LOCAL_POSITION_NED (p, v), with the recorded reference p_ref and dt of each step, to a fresh
ObserverFreeController, and compare its thrust u_t and body rates with the recorded ones.
With the gains of the flight the two agree (a check of the recording); with other gains it is
an open-loop "what would the law have commanded" (the vehicle's response is not replayed).

Gains, first found: --config FILE (the daemon's TOML), the --kp/--kv/--k1/--gamma1/--gamma2
flags (each overrides one), the gains recorded in the log, the defaults.

examples:
  vtol-offboard replay logs/samples/synthetic-flight.mcap
  vtol-offboard replay LOG.mcap --k1 10 --gamma1 2
  vtol-offboard replay LOG.mcap --config other.toml --plot out/ --json
"""


def add_arguments(parser) -> None:
    parser.add_argument("log", metavar="LOG.mcap", help="the recorded flight")
    parser.add_argument("--config", metavar="FILE", help="take gains (and r1) from this configuration")
    for name in ("kp", "kv", "k1", "gamma1", "gamma2"):
        parser.add_argument(f"--{name}", type=float, metavar="X", help=f"gain {name}")
    parser.add_argument("--r1", metavar="N,E,D", help="Earth magnetic field in NED, any unit")
    parser.add_argument("--plot", metavar="DIR", help="write replay.png (recorded vs replayed) into DIR")
    parser.add_argument("--json", action="store_true", help="print the comparison as JSON")


def _load_config(path: str):
    try:
        from .. import config as config_mod
    except ImportError:
        raise SystemExit("vtol-offboard replay: vtol_offboard.config is not available; "
                         "give the gains as flags (--kp ... --gamma2)")
    load = getattr(config_mod, "load", None) or getattr(config_mod, "load_config", None)
    if load is None:
        raise SystemExit("vtol-offboard replay: vtol_offboard.config has no load(); use the gain flags")
    return load(path)


def main(args) -> int:
    import dataclasses
    import json
    import os
    import sys

    from ..gains import Gains
    from ..review.logfile import FlightLog, LogError
    from ..review.replay import plot_replay, recorded_gains, replay

    try:
        log = FlightLog.open(args.log)
    except LogError as exc:
        print(f"vtol-offboard replay: {exc}", file=sys.stderr)
        return 2
    gains = recorded_gains(log) or Gains()
    r1 = None
    if args.config:
        try:
            cfg = _load_config(args.config)
        except Exception as exc:  # noqa: BLE001 - ConfigError and friends: say it and stop
            print(f"vtol-offboard replay: {exc}", file=sys.stderr)
            return 2
        gains = getattr(cfg, "gains", gains)
        vec = getattr(getattr(cfg, "magfield", None), "vector", None)
        if vec is not None:
            r1 = tuple(vec)
    overrides = {k: getattr(args, k) for k in ("kp", "kv", "k1", "gamma1", "gamma2") if getattr(args, k) is not None}
    if overrides:
        gains = dataclasses.replace(gains, **overrides)
    if args.r1:
        try:
            r1 = tuple(float(c) for c in args.r1.split(","))
            assert len(r1) == 3
        except (ValueError, AssertionError):
            print("vtol-offboard replay: --r1 takes three numbers N,E,D", file=sys.stderr)
            return 2
    try:
        gains.validate()
        result = replay(log, gains, r1)
    except (LogError, ValueError) as exc:
        print(f"vtol-offboard replay: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result.summary(), indent=2))
    else:
        print(result.describe())
    if args.plot:
        os.makedirs(args.plot, exist_ok=True)
        print(f"wrote {plot_replay(result, os.path.join(args.plot, 'replay.png'))}", file=sys.stderr)
    return 0
