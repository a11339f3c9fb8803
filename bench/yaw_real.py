"""The heading on the real stacks (issue 20): ``--yaw 90`` against no yaw, and against the
stack's own controller given the same yaw, over several flights.

Each flight is `bench.bench_real`'s mission (take off, (10, 5, -8), hold 20 s, land) on a fresh
instance of the stack, judged on the simulator's truth and on the autopilot's own ATTITUDE:

- ``native_yaw``: the stack's position controller (PX4 OFFBOARD / ArduCopter GUIDED) with the
  setpoint's yaw at 90 deg (SET_POSITION_TARGET_LOCAL_NED, type_mask bit 10 cleared);
- ``daemon_yaw``: ``vtol-offboard run ... --yaw 90``;
- ``daemon``: the same without ``--yaw`` (the nose north), the hold to compare with.

The three alternate, so that a stack's drift over an afternoon falls on all of them alike.  Per
flight: the true yaw's circular mean in the truth's hold window (5-20 s after arrival within
1 m), ATTITUDE's yaw error against the truth there (p50, p95), and the hold error p50 on the
estimate (15-30 s after the goal) and on the truth.  What it answers: whether the daemon holds
the heading on the truth, whether the autopilot's estimator agrees, and whether the hold is worse
with a yaw than without, as medians over the flights (PX4 SIH's own hold varies run to run).

    python -m bench.yaw_real --kinds px4 arducopter --flights 3 --instance 2

Pure shell around `bench.bench_real`'s flights; the table is printed as markdown for
BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from pathlib import Path

from bench.bench_real import KINDS, fly_daemon, fly_native
from bench.real_stacks import unavailable_reason

YAW_DEG = 90.0
WHO = ("native_yaw", "daemon_yaw", "daemon")
LABEL = {"native_yaw": "native, yaw 90", "daemon_yaw": "daemon --yaw 90", "daemon": "daemon, no yaw"}


def fly(who: str, kind: str, instance: int) -> dict:
    """One flight of ``who`` (one of WHO)."""
    if who == "native_yaw":
        return fly_native(kind, instance, yaw_deg=YAW_DEG, label=LABEL[who])
    return fly_daemon(kind, instance, yaw_deg=YAW_DEG if who == "daemon_yaw" else None, label=LABEL[who])


def row(info: dict) -> dict:
    """The figures of one flight (None where a stream or the arrival is missing)."""
    yaw, truth, metrics = info.get("yaw", {}), info.get("truth", {}), info.get("metrics", {})
    return {"exit_code": info.get("exit_code"), "error": info.get("error"),
            "true_yaw_deg": yaw.get("true_yaw_deg"),
            "attitude_yaw_error_p50_deg": yaw.get("yaw_error_p50_deg"),
            "attitude_yaw_error_p95_deg": yaw.get("yaw_error_p95_deg"),
            "hold_p50_m": metrics.get("hold_error_p50_m"),
            "truth_hold_p50_m": truth.get("truth_h_p50_m")}


def _values(rows: list[dict], key: str) -> list:
    return [r[key] for r in rows if r.get(key) is not None]


def median(rows: list[dict], key: str):
    vals = _values(rows, key)
    return statistics.median(vals) if vals else None


def spread(rows: list[dict], key: str, fmt: str) -> str:
    vals = _values(rows, key)
    if not vals:
        return "-"
    return f"{fmt.format(median(rows, key))} ({fmt.format(min(vals))}–{fmt.format(max(vals))})"


COLUMNS = (("true yaw in the hold [deg]", "true_yaw_deg", "{:.1f}"),
           ("ATTITUDE yaw − truth, p50 [deg]", "attitude_yaw_error_p50_deg", "{:.1f}"),
           ("ATTITUDE yaw − truth, p95 [deg]", "attitude_yaw_error_p95_deg", "{:.1f}"),
           ("estimate: hold p50, 15–30 s [m]", "hold_p50_m", "{:.3f}"),
           ("truth: hold p50, 5–20 s after arrival [m]", "truth_hold_p50_m", "{:.3f}"))


def markdown(results: dict, command: str) -> str:
    """A table per stack: a row per flight kind, median (min–max) over the flights."""
    out = ["## The heading on the real stacks", "",
           f"Made by `{command}`. " + re.sub(r"\s+", " ", " ".join(__doc__.split("\n\n")[1:3])).replace(" - ``", " ``").strip(), ""]
    for kind, by_who in results.items():
        out += [f"### {kind}", "",
                "| flights | n | " + " | ".join(c[0] for c in COLUMNS) + " |",
                "|---|---|" + "---|" * len(COLUMNS)]
        for who in WHO:
            rows = by_who.get(who, [])
            ok = [r for r in rows if not r.get("error")]
            out.append(f"| {LABEL[who]} | {len(ok)}/{len(rows)} | "
                       + " | ".join(spread(ok, key, fmt) for _, key, fmt in COLUMNS) + " |")
        d, n = median(by_who.get("daemon_yaw", []), "hold_p50_m"), median(by_who.get("daemon", []), "hold_p50_m")
        if d is not None and n is not None:
            out += ["", f"Hold with `--yaw 90` / without, medians on the estimate: {d / n:.2f}x."]
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.yaw_real", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    p.add_argument("--flights", type=int, default=3, help="flights of each kind per stack (default 3)")
    p.add_argument("--who", nargs="+", choices=WHO, default=list(WHO), help="which flights (default all)")
    p.add_argument("--instance", type=int, default=2, help="stack instance (default 2, off the suite's 0)")
    p.add_argument("--json", metavar="FILE", help="also write every flight's figures as JSON")
    a = p.parse_args(argv)
    if a.flights < 1:
        p.error(f"--flights must be at least 1 (got {a.flights})")
    command = (f"python -m bench.yaw_real --kinds {' '.join(a.kinds)} --flights {a.flights}"
               + (f" --who {' '.join(a.who)}" if a.who != list(WHO) else "") + f" --instance {a.instance}")
    results = {}
    for kind in a.kinds:
        why = unavailable_reason(kind)
        if why:
            print(f"{kind}: not run ({why})", file=sys.stderr)
            continue
        results[kind] = {who: [] for who in a.who}
        for i in range(a.flights):
            for who in a.who:
                print(f"[yaw_real] {kind} {LABEL[who]}: flight {i + 1}/{a.flights}", file=sys.stderr, flush=True)
                try:
                    r = row(fly(who, kind, a.instance))
                except Exception as exc:  # noqa: BLE001 - a failed flight is a result, reported
                    r = {"error": f"{type(exc).__name__}: {exc}"}
                print(f"[yaw_real] {kind} {LABEL[who]}: {json.dumps(r)}", file=sys.stderr, flush=True)
                results[kind][who].append(r)
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=2))
    print(markdown(results, command))
    return 0 if results else 2


if __name__ == "__main__":
    sys.exit(main())
