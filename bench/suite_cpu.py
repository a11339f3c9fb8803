"""Where the test suite's CPU goes: sums the per-test CPU that ``VTOL_TEST_CPU_LOG`` records.

    VTOL_TEST_CPU_LOG=/tmp/cpu.jsonl python -m pytest        # tests/conftest.py appends one line per test
    python -m bench.suite_cpu /tmp/cpu.jsonl [--top 30]

CPU (user + system of the pytest worker and the subprocesses it waited for: the daemon, sitl_stub,
the recorder, the real stacks) does not depend on how busy the machine was, unlike wall time; on
2 cores the suite's wall time is about its CPU over 1.9.
"""
from __future__ import annotations

import argparse
import collections
import json
import sys


def load(path: str) -> list[dict]:
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def table(rows: list[dict], top: int = 30) -> str:
    by_file = collections.defaultdict(lambda: [0.0, 0.0, 0])
    for r in rows:
        acc = by_file[r["nodeid"].split("::")[0]]
        acc[0] += r["cpu_s"]
        acc[1] += r["wall_s"]
        acc[2] += 1
    total = sum(r["cpu_s"] for r in rows) or 1.0
    out = [f"{len(rows)} tests, CPU {total:.0f} s (wall on 2 cores at least {total / 2:.0f} s)", "",
           "| file | tests | CPU s | share | wall s (summed) |", "|---|---|---|---|---|"]
    for name, (c, w, n) in sorted(by_file.items(), key=lambda kv: -kv[1][0]):
        out.append(f"| {name} | {n} | {c:.1f} | {100 * c / total:.1f} % | {w:.1f} |")
    out += ["", f"| costliest {top} tests | CPU s | wall s |", "|---|---|---|"]
    for r in sorted(rows, key=lambda r: -r["cpu_s"])[:top]:
        out.append(f"| {r['nodeid']} | {r['cpu_s']:.1f} | {r['wall_s']:.1f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.suite_cpu", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", help="the JSON-lines file VTOL_TEST_CPU_LOG named")
    ap.add_argument("--top", type=int, default=30, help="how many of the costliest tests to list (default 30)")
    a = ap.parse_args(argv)
    try:
        rows = load(a.log)
    except (OSError, ValueError) as exc:
        print(f"cannot read {a.log}: {exc}", file=sys.stderr)
        return 2
    if not rows:
        print(f"{a.log} has no tests: run pytest with VTOL_TEST_CPU_LOG={a.log} first", file=sys.stderr)
        return 2
    print(table(rows, a.top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
