"""Cost of one ObserverFreeController.update() against the straightforward numpy version.

The numpy version is ``vtol_offboard.equations.reference_step``: the same law, one numpy
function per equation, 3x3 matrices formed and multiplied.  Goal: update() at least 10x faster.
"""
from __future__ import annotations

import statistics
import time

import numpy as np

from vtol_offboard import equations as eq
from vtol_offboard.controller import Gains, ObserverFreeController
from vtol_offboard.gains import GRAVITY

GOAL_RATIO = 10.0


def _inputs(n: int, seed: int = 7):
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n):
        p, v, p_ref = rng.normal(size=3) * 5, rng.normal(size=3), rng.normal(size=3) * 5
        b1 = np.array([0.2, 0.0, 0.45]) + rng.normal(size=3) * 0.01
        b2 = np.array([0.0, 0.0, -GRAVITY]) + rng.normal(size=3) * 0.5
        rows.append((p, v, b1, b2, p_ref))
    return rows


def time_fast(rows, arrays: bool) -> list[float]:
    ctrl = ObserverFreeController(Gains(), r1=(0.2, 0.0, 0.45))
    data = rows if arrays else [tuple(tuple(x.tolist()) for x in r) for r in rows]
    out = []
    clock = time.perf_counter_ns
    for r in data:
        t0 = clock()
        ctrl.update(0.004, *r)
        out.append((clock() - t0) / 1e3)
    return out


def time_reference(rows) -> list[float]:
    G, r1, v_hat = Gains(), np.array([0.2, 0.0, 0.45]), np.zeros(3)
    out = []
    clock = time.perf_counter_ns
    for p, v, b1, b2, p_ref in rows:
        t0 = clock()
        _, _, v_hat = eq.reference_step(G, r1, GRAVITY, v_hat, 0.004, p, v, b1, b2, p_ref)
        out.append((clock() - t0) / 1e3)
        v_hat = np.clip(v_hat, -10, 10)
    return out


def _p99(xs):
    return float(np.percentile(xs, 99))


def run(quick: bool = False) -> str:
    n_fast, n_ref, repeats = (2000, 300, 3) if quick else (20000, 3000, 5)
    rows = _inputs(n_fast)
    med_fast, med_arr, med_ref, p99_fast, p99_ref = [], [], [], [], []
    for _ in range(repeats):  # interleaved, so drift on a shared machine hits both alike
        f = time_fast(rows, arrays=False)
        a = time_fast(rows, arrays=True)
        r = time_reference(rows[:n_ref])
        med_fast.append(statistics.median(f)); p99_fast.append(_p99(f))
        med_arr.append(statistics.median(a))
        med_ref.append(statistics.median(r)); p99_ref.append(_p99(r))
    mf, ma, mr = statistics.median(med_fast), statistics.median(med_arr), statistics.median(med_ref)
    ratio = mr / mf
    ratio_arr = mr / ma
    verdict = "met" if ratio_arr >= GOAL_RATIO else "MISSED"
    return f"""## Controller update()

`ObserverFreeController.update()` (plain floats) against `equations.reference_step` (the same law in
straightforward numpy), {repeats} interleaved repeats of {n_fast} / {n_ref} calls with varied inputs.
Command: `python -m bench controller`.

| implementation | median µs | p99 µs | speed-up vs numpy |
|---|---|---|---|
| update(), inputs as tuples | {mf:.2f} | {statistics.median(p99_fast):.2f} | {ratio:.1f}x |
| update(), inputs as numpy arrays | {ma:.2f} | – | {ratio_arr:.1f}x |
| numpy reference (per-equation) | {mr:.1f} | {statistics.median(p99_ref):.1f} | 1x |

Goal: at least {GOAL_RATIO:.0f}x faster than the numpy version: **{verdict}** ({ratio_arr:.1f}x with numpy inputs, the slower case).
"""
