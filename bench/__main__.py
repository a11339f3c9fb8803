"""`python -m bench [topic ...] [--quick]`: run the benchmarks and regenerate BENCHMARKS.md.

Each ``bench/bench_<topic>.py`` returns a Markdown section from ``run(quick)``; this runner
adds the machine, the date, the versions and the command, and writes them all in one file so
that every comparison in it was measured in the same run.  With topics named, only those run
and the report goes to standard output (BENCHMARKS.md is written only by a full run, or with
``--write``).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import importlib
import os
import platform
import sys
import time
import traceback
from importlib import metadata
from pathlib import Path

ORDER = ["controller", "physics", "sitl", "lockstep", "recording", "latency", "control", "real"]
ROOT = Path(__file__).resolve().parent.parent


def available() -> list[str]:
    found = {p.stem[len("bench_"):] for p in Path(__file__).parent.glob("bench_*.py")}
    return [t for t in ORDER if t in found] + sorted(found - set(ORDER))


def machine_section() -> str:
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = []
    for dist in ("numpy", "pymavlink", "mcap", "mavsdk", "dask"):
        try:
            versions.append(f"{dist} {metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            pass
    return (
        f"- Machine: {cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}\n"
        f"- Date: {_dt.datetime.now().astimezone().isoformat(timespec='seconds')}\n"
        f"- Python {platform.python_version()}; {', '.join(versions)}\n"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("topics", nargs="*", help=f"subset to run (available: {', '.join(available())})")
    parser.add_argument("--quick", action="store_true", help="short runs (a smoke test, figures not for the record)")
    parser.add_argument("--write", action="store_true", help="write BENCHMARKS.md even for a subset")
    parser.add_argument("--output", type=Path, default=ROOT / "BENCHMARKS.md")
    args = parser.parse_args(argv)
    topics = args.topics or available()
    unknown = [t for t in topics if t not in available()]
    if unknown:
        parser.error(f"unknown topic(s) {unknown}; available: {available()}")
    command = "python -m bench" + (" " + " ".join(args.topics) if args.topics else "") + (" --quick" if args.quick else "")
    sections, failed = [], []
    for topic in topics:
        print(f"[bench] {topic} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            module = importlib.import_module(f"bench.bench_{topic}")
            sections.append(module.run(quick=args.quick).rstrip() + "\n")
        except Exception:  # a broken benchmark is reported, not hidden
            failed.append(topic)
            sections.append(f"## {topic}\n\n**This benchmark failed in this run:**\n\n```\n{traceback.format_exc()}```\n")
        print(f"[bench] {topic} done in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    report = (
        "# Benchmarks\n\n"
        f"Produced by `{command}` (every figure below comes from that one run).\n\n"
        + machine_section() + "\n"
        "Figures are medians of repeated runs and comparisons are ratios measured in the same run: "
        "the machine is shared and noisy, so absolute times move between runs while ratios hold.\n\n"
        + "\n".join(sections)
    )
    if args.topics and not args.write:
        print(report)
    else:
        args.output.write_text(report)
        print(f"[bench] wrote {args.output}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
