"""Physics steps per second of the one plant (``sitl_stub.plant.Plant``) on one core.

Goal (issue 3): at least 150,000 steps/s, i.e. under ~6.7 us per 1 kHz step, with the rate loop,
mixer, rotor lag, drag and ground check all running.  Three cases are timed, each the median of
several repeats of ``step_n(N)`` (the fast path):

* hover: level, zero rates (the cheapest realistic case: no yaw headroom search);
* manoeuvre: body-rate commands on all three axes, one rotor at 70 %, so the yaw-priority
  branch of the mixer runs every step;
* turbulent: the manoeuvre plus a Dryden-like wind (evaluated every 10 ms).
Also the per-call overhead of ``step()`` (one step per call, as a lockstep SITL might use).
"""
from __future__ import annotations

import statistics
import time

GOAL_STEPS_PER_S = 150_000


def _plant(case: str):
    from sitl_stub.plant import IRIS, Plant, PlantState
    from sitl_stub.wind import WindModel

    wind = WindModel(steady=(3.0, 1.0, 0.0), turbulence_sigma=1.0, seed=1) if case == "turbulent" else None
    plant = Plant(IRIS, state=PlantState(p=(0.0, 0.0, -1e5)), wind=wind)
    if case == "hover":
        plant.set_command((0.0, 0.0, 0.0), IRIS.hover_thrust)
    else:
        plant.rotor_efficiency[0] = 0.7
        plant.set_command((0.3, -0.2, 0.5), 0.55)
    return plant


def _rate(case: str, n: int, repeats: int, single: bool = False) -> float:
    rates = []
    for _ in range(repeats):
        plant = _plant(case)
        plant.step_n(100)                         # warm up
        t0 = time.perf_counter()
        if single:
            step = plant.step
            for _ in range(n):
                step()
        else:
            plant.step_n(n)
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates)


def run(quick: bool = False) -> str:
    n = 20_000 if quick else 200_000
    repeats = 3 if quick else 7
    rows = []
    for case in ("hover", "manoeuvre", "turbulent"):
        rows.append((f"`step_n` {case}", _rate(case, n, repeats)))
    rows.append(("`step()` per call, manoeuvre", _rate("manoeuvre", n // 4, repeats, single=True)))
    lines = [
        "## Physics: plant steps per second (one core)",
        "",
        f"Median of {repeats} repeats of {n:,} steps at dt = 1 ms (iris preset; rate loop, mixer,"
        " rotor lag, drag, ground check every step).",
        "",
        "| case | steps/s | us/step | goal | met |",
        "|---|---:|---:|---:|:-:|",
    ]
    for name, r in rows:
        lines.append(f"| {name} | {r:,.0f} | {1e6 / r:.2f} | >= {GOAL_STEPS_PER_S:,} | "
                     f"{'yes' if r >= GOAL_STEPS_PER_S else 'NO'} |")
    lines += ["", f"Command: `python -m bench physics{' --quick' if quick else ''}`", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    print(run())
