"""Where the daemon's time goes per IMU sample: `vtol-offboard demo` under cProfile (issue 21 item 1).

    python -m bench.profile_daemon [--top 25] [--sort tottime|cumulative] [--output demo.prof]

The demo flies sitl_stub in lockstep (take-off, three waypoints, a hold, a landing, recording
on) with the daemon in this process, so the profile is the daemon's: parsing, dispatch, the
law, packing, the recorder calls.  The table lists the functions with the most time, and the
per-sample cost of each, in µs per controller step.  Keep the .prof (``--output``) for
snakeviz or ``python -m pstats``.  The stub runs in its own process and is not in the profile
(`python -m bench sitl` measures it alone).
"""
from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import re
import sys
import tempfile


def per_step_table(stats: pstats.Stats, steps: int, top: int, sort: str) -> str:
    """The ``top`` functions by ``sort`` as a Markdown table, µs per controller step."""
    stats.sort_stats(sort)
    rows = []
    for func in stats.fcn_list[:top]:
        cc, nc, tt, ct, _ = stats.stats[func]
        where = f"{func[0].rsplit('/', 1)[-1]}:{func[1]} {func[2]}"
        rows.append(f"| {where} | {nc} | {tt * 1e6 / max(steps, 1):.1f} | {ct * 1e6 / max(steps, 1):.1f} |")
    return ("| function | calls | own µs/step | cumulative µs/step |\n|---|---|---|---|\n" + "\n".join(rows))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.profile_daemon", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--top", type=int, default=25, help="how many functions to list (default 25)")
    ap.add_argument("--sort", choices=("tottime", "cumulative"), default="tottime",
                    help="own time (default) or time including callees")
    ap.add_argument("--output", help="also write the raw profile here (pstats format)")
    args = ap.parse_args(argv)
    from vtol_offboard.cli import main as cli_main

    out = io.StringIO()
    prof = cProfile.Profile()
    with tempfile.TemporaryDirectory() as tmp:
        saved = sys.stdout
        sys.stdout = out            # the demo's console: read back for the step count
        try:
            prof.enable()
            code = cli_main(["demo", "--log-dir", tmp])
            prof.disable()
        finally:
            sys.stdout = saved
    text = out.getvalue()
    m = re.search(r"controller steps: (\d+)", text)
    if code != 0 or not m:
        print(f"the demo did not complete (exit {code}):\n{text[-1500:]}", file=sys.stderr)
        return 1
    steps = int(m.group(1))
    if args.output:
        prof.dump_stats(args.output)
    print(f"`vtol-offboard demo` under cProfile: {steps} controller steps "
          f"(profiling slows every call; read the shares, not the absolute µs)\n")
    print(per_step_table(pstats.Stats(prof), steps, args.top, args.sort))
    return 0


if __name__ == "__main__":
    sys.exit(main())
