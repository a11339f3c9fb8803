"""`vtol-offboard`: the command line.  Each subcommand is a module in ``vtol_offboard.commands``.

    vtol-offboard run --connect URL --target N,E,D [--hold S] [--land]   fly
    vtol-offboard demo                                  SITL + a short mission, end to end
    vtol-offboard config check FILE                     validate a configuration
    vtol-offboard gains check [--kp ...]                certify gains by simulation
    vtol-offboard review LOG.mcap [--plot DIR]          the verdict on a flight
    vtol-offboard replay LOG.mcap [--config FILE]       re-run the law on a recorded flight
"""
from __future__ import annotations

import argparse
import importlib
import sys

# (subcommand, module in vtol_offboard.commands)
COMMANDS = [
    ("run", "run"),
    ("demo", "demo"),
    ("config", "config"),
    ("gains", "gains"),
    ("review", "review"),
    ("replay", "replay"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vtol-offboard",
        description=(
            "Companion-computer position controller for multirotors over MAVLink, with the "
            "observer-free law of Roberts & Tayebi: the accelerometer and magnetometer enter "
            "the law directly, no attitude is ever estimated."
        ),
        epilog="Start with `vtol-offboard demo` (needs nothing else running). "
               "`vtol-offboard <command> --help` explains each command.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="<command>")
    for name, module_name in COMMANDS:
        try:
            module = importlib.import_module(f"vtol_offboard.commands.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"vtol_offboard.commands.{module_name}":
                raise
            continue  # a command not built yet is simply absent from the list
        p = sub.add_parser(name, help=module.HELP, description=getattr(module, "DESCRIPTION", module.HELP),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_main=module.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_main", None):
        parser.print_help()
        return 2
    try:
        return int(args._main(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
