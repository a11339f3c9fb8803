"""Cost of the jerk-limited reference: ``Planner.step`` (every IMU sample, 250 Hz) beside
``ReferenceShaper.step`` (the reference it is to replace), and ``plan`` (once per new goal).

Goal: step() within a few µs while moving along a leg (next to a ~20 µs controller update).
"""
from __future__ import annotations

import statistics
import time

from vtol_offboard.reference import ReferenceShaper
from vtol_offboard.trajectory import Planner, TrajectoryLimits, plan

GOAL_US = 5.0
LIMITS = TrajectoryLimits(speed=5.0, vertical_speed=1.0, accel=2.0, jerk=4.0)
PLANS = {
    "from rest, 40 m leg (7 segments)": ((0, 0, -5), (0, 0, 0), (0, 0, 0), (40, 0, -5)),
    "from rest, 3 m leg (no cruise)": ((0, 0, -5), (0, 0, 0), (0, 0, 0), (3, 0, -5)),
    "moving along the new line (5 m/s, a = 1)": ((0, 0, -5), (5, 0, 0), (1, 0, 0), (20, 0, -5)),
    "re-plan 90 deg at cruise (blend)": ((0, 0, -5), (5, 0, 0), (0, 0, 0), (0, 40, -5)),
    "re-plan 90 deg, accelerating, climbing (unload, brake, blend)": ((0, 0, -5), (4, 0, 0), (2, 0, 0), (0, 40, -10)),
}


def _steps(obj, n: int, dt: float = 0.004) -> list[float]:
    clock = time.perf_counter_ns
    out = []
    for _ in range(n):
        t0 = clock()
        obj.step(dt)
        out.append((clock() - t0) / 1e3)
    return out


def _p99(xs) -> float:
    return sorted(xs)[int(0.99 * (len(xs) - 1))]


def run(quick: bool = False) -> str:
    n, repeats, n_plan = (5000, 3, 20) if quick else (40000, 5, 200)
    med_p, p99_p, med_s = [], [], []
    for _ in range(repeats):      # interleaved; a 1 km leg so that every step is in motion
        planner = Planner((0, 0, -5), LIMITS)
        planner.set_goal((1000, 0, -5))
        shaper = ReferenceShaper((0, 0, -5), v_max=5.0, vz_max=1.0, a_max=2.0)
        shaper.set_goal((1000, 0, -5))
        a, b = _steps(planner, n), _steps(shaper, n)
        assert not planner.at_goal
        med_p.append(statistics.median(a)); p99_p.append(_p99(a)); med_s.append(statistics.median(b))
    mp, ms = statistics.median(med_p), statistics.median(med_s)
    rows = []
    for name, args in PLANS.items():
        ts = []
        for _ in range(n_plan):
            t0 = time.perf_counter_ns()
            tr = plan(*args, LIMITS)
            ts.append((time.perf_counter_ns() - t0) / 1e3)
        rows.append(f"| {name} | {statistics.median(ts):.0f} | {_p99(ts):.0f} | {len(tr.breakpoints)} |")
    verdict = "met" if mp <= GOAL_US else "MISSED"
    table = "\n".join(rows)
    return f"""## Trajectory reference

`Planner.step(0.004)` moving along a 1 km leg (jerk-limited, p/v/a/j) beside `ReferenceShaper.step`
(p only), {repeats} interleaved repeats of {n} calls; then `plan()` ({n_plan} calls each).
Command: `python -m bench trajectory`.

| per IMU sample | median µs | p99 µs |
|---|---|---|
| Planner.step (p, v, a, j) | {mp:.2f} | {statistics.median(p99_p):.2f} |
| ReferenceShaper.step (p) | {ms:.2f} | – |

| plan() (once per new goal) | median µs | p99 µs | segments |
|---|---|---|---|
{table}

Goal: step() at most {GOAL_US:.0f} µs: **{verdict}** ({mp:.2f} µs).
"""
