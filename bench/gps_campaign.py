"""The raw-GPS source (``[position] source = "gps"``) on the campaign plant: what to do between
fixes, and its filter settings, measured on the presets whose receivers are the real stacks'.

    python -m bench.gps_campaign                               # the default sweep, ~4 min
    python -m bench.gps_campaign --vehicles arducopter --configs predict predict:tau=0 --seeds 4

Each flight: the product's per-sample path (``control_step.StepController``) fed by the daemon's
own ``vtol_offboard.gps_position.GpsBaroPosition`` (``closed_loop`` position_source "gps": the
preset's GPS fixes with their rate, delay, noise and stamps, the barometer, the law's last q_d),
from a seeded start 3.6 m off the reference (3, 2, -101), 30 s.  Over the last 15 s: the true
error's median and 99th percentile (mean over the seeds, and the worst seed), and the number of
seeds that crashed or diverged.  A config is ``name[:key=value,...]`` with name one of
``predict``, ``velocity``, ``hold`` (``GpsConfig.between_fixes``) and keys of ``GpsConfig``
(e.g. ``predict:tau=3`` sets ``accel_bias_tau_s``; ``gamma2_floor=`` and other ``Gains`` keys go
to the gains).  docs/gps.md has the table and what was chosen from it.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from sitl_stub.closed_loop import Scenario, simulate
from sitl_stub.presets import preset
from vtol_offboard.control_step import StepController
from vtol_offboard.gains import Gains
from vtol_offboard.gps_position import GpsConfig
from vtol_offboard.thrust import ThrustModel

ALIASES = {"tau": "accel_bias_tau_s", "kv": "velocity_gain", "kp": "position_gain"}


def parse_config(text: str) -> tuple[GpsConfig, Gains]:
    """"predict:tau=3,gamma2_floor=0.5" -> (GpsConfig, Gains)."""
    name, _, rest = text.partition(":")
    if name not in ("predict", "velocity", "hold"):
        raise ValueError(f"config {text!r}: the name must be predict, velocity or hold")
    gps, gains = {"between_fixes": name}, {}
    gps_fields = {f.name for f in dataclasses.fields(GpsConfig)}
    gain_fields = {f.name for f in dataclasses.fields(Gains)}
    for item in filter(None, rest.split(",")):
        k, _, v = item.partition("=")
        k = ALIASES.get(k, k)
        try:
            val = float(v)
        except ValueError:
            raise ValueError(f"config {text!r}: {k} needs a number, got {v!r}") from None
        if k in gps_fields:
            gps[k] = val
        elif k in gain_fields:
            gains[k] = val
        else:
            raise ValueError(f"config {text!r}: {k!r} is neither a GpsConfig nor a Gains key")
    return GpsConfig(**gps), Gains(**gains)


def fly(vehicle: str, gps: GpsConfig, gains: Gains, seed: int, duration: float = 30.0, window: float = 15.0):
    """(true error p50, p99 over the last ``window`` s, crashed) of one flight."""
    veh = preset(vehicle)
    sc = Scenario(vehicle=veh, duration=duration, p_ref=(3.0, 2.0, -101.0), position_source="gps", gps=gps)
    ctrl = StepController(gains, sc.r1, ThrustModel(veh.hover_thrust), velocity_blend=None)
    tr = simulate(ctrl, sc, seed=seed)
    bad = tr.ground_hit or tr.diverged or tr.t[-1] < duration - 0.1
    if bad:
        return float("nan"), float("nan"), True
    sel = tr.t > tr.t[-1] - window
    return float(np.median(tr.error[sel])), float(np.percentile(tr.error[sel], 99)), False


def table(vehicles, configs, seeds, progress=None) -> str:
    rows = ["| vehicle | config | true error p50, mean / worst seed [m] | p99, mean / worst [m] | crashed |",
            "|---|---|---|---|---|"]
    for veh in vehicles:
        for text in configs:
            gps, gains = parse_config(text)
            res = [fly(veh, gps, gains, s) for s in range(seeds)]
            ok = np.array([r[:2] for r in res if not r[2]])
            crashed = sum(r[2] for r in res)
            cell = (lambda i: f"{ok[:, i].mean():.3f} / {ok[:, i].max():.3f}") if len(ok) else (lambda i: "—")
            line = f"| {veh} | {text} | {cell(0)} | {cell(1)} | {crashed} of {seeds} |"
            if progress:
                progress(line)
            rows.append(line)
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.gps_campaign", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicles", nargs="+", default=["iris", "px4-sih", "arducopter"], help="sitl_stub presets")
    ap.add_argument("--configs", nargs="+", default=["hold", "velocity", "predict:tau=0", "predict"],
                    help="configs to compare (default %(default)s)")
    ap.add_argument("--seeds", type=int, default=6, help="seeds 0..N-1 per row (default 6)")
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error("--seeds must be >= 1")
    try:
        for c in a.configs:
            parse_config(c)
    except ValueError as exc:
        ap.error(str(exc))
    print(table(a.vehicles, a.configs, a.seeds,
                progress=lambda s: print(f"[gps_campaign] {s}", file=sys.stderr, flush=True)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
