"""The velocity blend's crossover (vtol_offboard/velocity.py), swept on the campaign plant.

    python -m bench.velocity_blend                       # iris and px4-sih; ~2 min
    python -m bench.velocity_blend --vehicles px4-sih --blends 0 3:0 3:0.1 --seeds 4

Each flight: the product's per-sample path (``control_step.StepController``) from a seeded
start 3.6 m off the reference (3, 2, -101), 30 s, the position and velocity from the preset's
estimate (``position_source="estimate"``).  Over the last 15 s: the median and the 99th percentile
of the true error and the median error of the estimate the law saw, each averaged over the
seeds (and the worst seed).
A blend is ``omega:deadband`` (rad/s : m/s); ``0`` is the estimate's velocity as it is.  docs/gains.md (campaign 3) has the table.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from sitl_stub.closed_loop import Scenario, simulate
from sitl_stub.presets import preset
from vtol_offboard.control_step import StepController
from vtol_offboard.gains import Gains
from vtol_offboard.thrust import ThrustModel
from vtol_offboard.velocity import VelocityBlendConfig


def hold_errors(vehicle: str, omega: float, seed: int, duration: float = 30.0, window: float = 15.0,
                deadband: float | None = None):
    """(median true error, 99th percentile of the true error, median estimate error) over the
    last ``window`` s of one flight; ``deadband`` None: the default's."""
    veh = preset(vehicle)
    sc = Scenario(vehicle=veh, duration=duration, p_ref=(3.0, 2.0, -101.0), position_source="estimate")
    kw = {} if deadband is None else {"c_dead": deadband}
    blend = VelocityBlendConfig(omega=omega, **kw) if omega > 0 else None
    ctrl = StepController(Gains(), sc.r1, ThrustModel(veh.hover_thrust), velocity_blend=blend)
    tr = simulate(ctrl, sc, seed=seed)
    sel = tr.t > tr.t[-1] - window
    seen = np.linalg.norm(tr.p_seen - tr.p_ref, axis=1)
    return (float(np.median(tr.error[sel])), float(np.percentile(tr.error[sel], 99)),
            float(np.median(seen[sel])))


def parse_blend(text: str) -> tuple[float, float]:
    """"3:0.1" -> (3.0, 0.1); "0" -> (0.0, 0.0); "3" -> (3.0, the default deadband)."""
    om, _, dead = text.partition(":")
    try:
        omega = float(om)
        deadband = float(dead) if dead else (0.0 if omega == 0 else VelocityBlendConfig().c_dead)
    except ValueError:
        raise ValueError(f"blend {text!r}: expected omega[:deadband], numbers, e.g. 3:0.1") from None
    if omega < 0 or deadband < 0:
        raise ValueError(f"blend {text!r}: omega and deadband must be >= 0")
    return omega, deadband


def table(vehicles, blends, seeds, progress=None) -> str:
    rows = ["| vehicle | omega [rad/s] : deadband [m/s] | true error p50, mean / worst seed [m] "
            "| true error p99, mean / worst [m] | estimate error p50, mean / worst [m] |", "|---|---|---|---|---|"]
    for veh in vehicles:
        for om, dead in blends:
            res = np.array([hold_errors(veh, om, s, deadband=dead) for s in range(seeds)])
            name = "off" if om == 0 else f"{om:g} : {dead:g}"
            if progress:
                progress(f"{veh} {name}: true {res[:, 0].mean():.3f} m, estimate {res[:, 2].mean():.3f} m")
            rows.append(f"| {veh} | {name} | " + " | ".join(f"{res[:, i].mean():.3f} / {res[:, i].max():.3f}"
                                                           for i in range(3)) + " |")
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.velocity_blend", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicles", nargs="+", default=["iris", "px4-sih"], help="sitl_stub presets")
    ap.add_argument("--blends", nargs="+", default=["0", "1:0", "3:0", "3:0.05", "3:0.1", "3:0.15"],
                    help="omega:deadband pairs to compare (rad/s : m/s; 0 = off; default %(default)s)")
    ap.add_argument("--seeds", type=int, default=8, help="seeds 0..N-1 per row (default 8)")
    a = ap.parse_args(argv)
    try:
        blends = [parse_blend(b) for b in a.blends]
    except ValueError as exc:
        ap.error(str(exc))
    if a.seeds < 1:
        ap.error("--seeds must be >= 1")
    print(table(a.vehicles, blends, a.seeds,
                progress=lambda s: print(f"[velocity_blend] {s}", file=sys.stderr, flush=True)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
