"""Control quality: the observer-free law against the baselines, and a Monte Carlo campaign.

    python -m bench control            # full run (scenario table + 1000-run campaign)
    python -m bench.bench_control --quick
    python -m bench.bench_control --campaign-only -n 1000 --dask tcp://scheduler:8786

``run(quick=False) -> str`` returns the Markdown section (no file is written here).  Every flight
is a ``sitl_stub.closed_loop.simulate`` run on the plant with noisy sensors; scenarios are seeded.
The campaign runs in parallel processes (2 by default) or, with ``--dask ADDRESS``, on a
dask.distributed cluster (same cases, same results: each case is a pure function of its seed).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace

from vtol_offboard.certify import CaseSpec, make_controller, run_case, summarise
from vtol_offboard.gains import Gains
from vtol_offboard.magfield import field_from_inclination

CONTROLLERS = ("observer_free", "oracle", "mahony", "px4")
LABELS = {"observer_free": "observer-free (paper)", "oracle": "attitude oracle [8]",
          "mahony": "Mahony + law of [8]", "px4": "PX4 cascade + Mahony"}
# Gains flown by default in the tables; see the note printed with them.
BENCH_GAINS = Gains(kp=2.0, kv=3.0, k1=20.0, gamma1=5.0, gamma2=0.05)
AGGRESSIVE = Gains(kp=6.0, kv=3.5, k1=20.0, gamma1=5.0, gamma2=0.05)
GOAL_RATE = 0.995


def scenarios(quick: bool = False):
    """(name, Scenario, Gains) of the comparison table."""
    from sitl_stub.closed_loop import Scenario
    from sitl_stub.wind import Gust, WindModel

    z = -100.0
    dur = 20.0 if quick else 40.0
    step = Scenario(name="10 m step", p0=(0.0, 0.0, z), p_ref=(10.0, 0.0, z), duration=dur)
    roll = lambda deg: (math.cos(math.radians(deg) / 2), math.sin(math.radians(deg) / 2), 0.0, 0.0)  # noqa: E731
    out = [
        ("10 m step", step, BENCH_GAINS),
        ("upside-down start", replace(step, name="upside down", p_ref=(0.0, 0.0, z), quat0=roll(180.0)), BENCH_GAINS),
        ("178 deg roll", replace(step, name="178 roll", p_ref=(0.0, 0.0, z), quat0=roll(178.0)), BENCH_GAINS),
        ("aggressive gains, 10 m step", step, AGGRESSIVE),
        ("sensor noise x3", replace(step, noise_scale=3.0), BENCH_GAINS),
        ("5 m/s gusts", replace(step, wind=WindModel(gusts=[Gust(2.0, 3.0, (5.0, 0.0, 0.0)),
                                                          Gust(8.0, 3.0, (0.0, -5.0, 0.0))], seed=1)), BENCH_GAINS),
        ("GPS 5 Hz, 150 ms delay", replace(step, gps_rate=5.0, gps_delay=0.15), BENCH_GAINS),
        ("magnetometer disturbance 0.1 G", replace(step, mag_disturbance=(0.1, 0.0, 0.0)), BENCH_GAINS),
        ("inclination 70 deg", replace(step, r1=field_from_inclination(70.0)), BENCH_GAINS),
        ("inclination 45 deg", replace(step, r1=field_from_inclination(45.0)), BENCH_GAINS),
    ]
    return out


def _fly(args):
    name, sc, gains, ctrl_name, seed = args
    from sitl_stub.closed_loop import simulate

    tr = simulate(make_controller(ctrl_name, gains, sc.r1, sc.vehicle.hover_thrust), sc, seed)
    s = tr.summary(0.1)
    s["settling_time"] = tr.settling_time(0.25)
    s["converged"] = tr.converged(0.1, window=5.0)
    return name, ctrl_name, s


def _fmt(x, nd=2):
    if isinstance(x, bool):
        return "yes" if x else "no"
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "never"
    return f"{x:.{nd}f}"


def _pool_map(fn, items, processes=2):
    import multiprocessing as mp

    if processes <= 1:
        return [fn(i) for i in items]
    with mp.get_context("fork").Pool(processes) as pool:
        return pool.map(fn, items)


def scenario_table(quick: bool = False, processes: int = 2) -> str:
    cases = [(name, sc, g, c, 1) for name, sc, g in scenarios(quick) for c in CONTROLLERS]
    results = _pool_map(_fly, cases, processes)
    lines = ["| scenario | controller | converged (0.1 m) | RMS err m | max err m | settling (0.25 m) s | "
             "overshoot m | peak tilt deg | int u_t^2 | int abs(omega)^2 | max att-est err deg |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, ctrl, s in results:
        lines.append(f"| {name} | {LABELS[ctrl]} | {_fmt(s['converged'])} | {_fmt(s['rms_error'])} | "
                     f"{_fmt(s['max_error'])} | {_fmt(s['settling_time'], 1)} | {_fmt(s['overshoot'])} | "
                     f"{_fmt(s['peak_tilt'], 0)} | {_fmt(s['effort_u2'], 0)} | {_fmt(s['effort_w2'], 1)} | "
                     f"{_fmt(s['max_att_err'], 1)} |")
    return "\n".join(lines)


def run_campaign(n: int = 1000, seed: int = 0, *, gains: Gains = BENCH_GAINS, controller: str = "observer_free",
                 max_pos_error: float = 20.0, max_speed: float = 5.0, duration: float = 120.0,
                 processes: int = 2, dask_address: str | None = None, progress=None):
    """Monte Carlo over n seeded ICs; returns a ``vtol_offboard.certify.Certificate``.

    ``dask_address``: run the same cases on that dask.distributed scheduler instead of the
    local process pool (results are identical: each case depends only on its seed).
    """
    specs = [CaseSpec(controller, gains, seed + i, max_pos_error, max_speed, duration) for i in range(n)]
    if dask_address:
        from distributed import Client

        with Client(dask_address) as client:
            futures = client.map(run_case, specs, pure=True)
            results = client.gather(futures)
    else:
        results = _pool_map(run_case, specs, processes)
    return summarise(gains, controller, results, GOAL_RATE,
                     settings=dict(n=n, seed=seed, max_pos_error=max_pos_error, max_speed=max_speed,
                                   duration=duration))


def campaign_section(cert, default_cert=None) -> str:
    c = cert
    g = c.gains
    lines = [f"Monte Carlo: {c.n} seeded random initial conditions (uniform attitude, |e_p| <= "
             f"{c.settings.get('max_pos_error')} m, |v| <= {c.settings.get('max_speed')} m/s, "
             f"{c.settings.get('duration')} s max), gains kp={g.kp:g} kv={g.kv:g} k1={g.k1:g} "
             f"gamma1={g.gamma1:g} gamma2={g.gamma2:g}:", "",
             "| success rate | goal | worst case (seed) | worst final error m | median settling s |",
             "|---|---|---|---|---|",
             f"| {100 * c.success_rate:.1f} % | >= {100 * GOAL_RATE:.1f} % | {c.worst_seed} | "
             f"{_fmt(c.worst_final_error)} | {_fmt(c.median_settling_time, 1)} |", ""]
    if c.success_rate < GOAL_RATE:
        lines.append(f"Goal missed: {c.n - c.successes} runs did not converge (seeds "
                     f"{', '.join(map(str, c.failures[:20]))}{' ...' if len(c.failures) > 20 else ''}); "
                     "most are near-inverted starts that fall out of the 100 m start altitude.")
    if default_cert is not None:
        d = default_cert
        lines.append(f"The default Gains() (gamma2={d.gains.gamma2:g}) on the same cases: "
                     f"{100 * d.success_rate:.1f} % of {d.n} converged (worst seed {d.worst_seed}).")
    return "\n".join(lines)


def run(quick: bool = False, dask_address: str | None = None) -> str:
    t0 = time.time()
    n = 40 if quick else 1000
    parts = ["## Control quality", "",
             "Command: `python -m bench control` (quick: `python -m bench.bench_control --quick`). "
             "Plant `sitl_stub.plant` (IRIS preset, PX4 rate loop, rotor lag, drag), sensors "
             "`sitl_stub.sensors` (Gazebo noise, GPS-following position estimate), law at 250 Hz, "
             "plant at 1 kHz; settling to 0.25 m; converged = mean error over the last 5 s < 0.1 m.",
             "",
             f"Gains in the tables: kp={BENCH_GAINS.kp:g} kv={BENCH_GAINS.kv:g} k1={BENCH_GAINS.k1:g} "
             f"gamma1={BENCH_GAINS.gamma1:g} gamma2={BENCH_GAINS.gamma2:g} (the default gamma2=2 does "
             "not converge on this plant; see the campaign line below). The baselines use kp, kv of "
             "the same set (PX4 uses its own defaults).", "",
             scenario_table(quick), ""]
    cert = run_campaign(n=n, dask_address=dask_address, duration=60.0 if quick else 120.0)
    dflt = run_campaign(n=min(n, 40), gains=Gains(), duration=60.0)
    parts += [campaign_section(cert, dflt), "", f"({time.time() - t0:.0f} s)"]
    return "\n".join(parts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--campaign-only", action="store_true")
    ap.add_argument("-n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dask", metavar="ADDRESS", default=None, help="dask.distributed scheduler address")
    a = ap.parse_args(argv)
    if a.campaign_only:
        cert = run_campaign(n=a.n, seed=a.seed, dask_address=a.dask)
        print(campaign_section(cert))
        return 0 if cert.success_rate >= GOAL_RATE else 1
    print(run(quick=a.quick, dask_address=a.dask))
    return 0


if __name__ == "__main__":
    sys.exit(main())
