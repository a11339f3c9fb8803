"""`vtol-offboard config check FILE`: validate a configuration file."""
from __future__ import annotations

HELP = "validate a configuration file (config check FILE)"


def add_arguments(p):
    sub = p.add_subparsers(dest="config_command", metavar="<action>")
    c = sub.add_parser("check", help="validate FILE; the errors name the key and the rule")
    c.add_argument("file", metavar="FILE")


def main(args) -> int:
    import sys

    from ..config import ConfigError, load

    if getattr(args, "config_command", None) != "check":
        print("usage: vtol-offboard config check FILE", file=sys.stderr)
        return 2
    try:
        cfg = load(args.file)
    except ConfigError as exc:
        print(f"INVALID {exc}", file=sys.stderr)
        return 1
    r1 = cfg.magfield.vector or ("WMM at the configured home" if cfg.magfield.home_lat_deg is not None
                                 else "WMM at the autopilot's home")
    print(f"OK {args.file}: gains kp={cfg.gains.kp} kv={cfg.gains.kv} k1={cfg.gains.k1} "
          f"gamma1={cfg.gains.gamma1} gamma2={cfg.gains.gamma2}; hover thrust {cfg.thrust.hover_thrust} "
          f"({cfg.thrust.model}); streams IMU {cfg.streams.imu_hz:g} Hz, position {cfg.streams.position_hz:g} Hz "
          f"({cfg.position.source}); r1 {r1}; signing {'on' if cfg.signing.key_file else 'off'}")
    return 0
