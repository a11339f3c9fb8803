"""Control quality: the observer-free law against the baselines, and a Monte Carlo campaign.

    python -m bench control            # full run (scenario table + 1000-run campaign), 2 processes
    python -m bench.bench_control --quick
    python -m bench.bench_control --campaign-only -n 1000 --dask tcp://scheduler:8786

``run(quick=False) -> str`` returns the Markdown section (no file is written here).  Every flight
is a ``sitl_stub.closed_loop.simulate`` run on the plant (IRIS preset: PX4 rate loop, 30 ms rotor
lag, drag) with the noisy sensor suite and the GPS-following position estimate, the daemon's
6 rad/s body-rate clip, the law at 250 Hz and the plant at 1 kHz; scenarios are seeded.
The campaign runs in parallel processes (2 by default) or, with ``--dask ADDRESS``, on a
dask.distributed cluster (same cases, same results: each case is a pure function of its seed).

Metrics (``sitl_stub.closed_loop.Trajectory``): RMS and max position error [m] over the flight;
settling time [s] to 0.25 m (the GPS-following estimate alone wanders ~0.07 m mean, 0.15 m peak
in a perfect hover, more with noise x3 or a 5 Hz GPS, so 0.1 m would time the GPS); steady error
= mean true error over the last 5 s [m]; overshoot [m] along the approach direction; peak tilt
[deg]; effort, the integrals of u_t^2 [m^2/s^3] and |omega|^2 [rad^2/s]; the largest
attitude-estimate error of the baselines [deg]; altitude loss [m] below both start and reference.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace

from vtol_offboard.certify import AGGRESSIVE_GAINS, CaseSpec, make_controller, run_case, summarise
from vtol_offboard.gains import Gains
from vtol_offboard.magfield import field_from_inclination

CONTROLLERS = ("product", "product_traj", "observer_free", "oracle", "mahony", "px4")
DIAGNOSTIC = ("px4_truth",)  # the PX4 cascade on the true attitude: tells filter from cascade
LABELS = {"product": "product (defaults, learned thrust map, integral)",
          "product_traj": "product + trajectory feedforward",
          "observer_free": "observer-free, the paper's law", "oracle": "attitude oracle [8]",
          "mahony": "Mahony + law of [8]", "px4": "PX4 cascade + Mahony",
          "px4_truth": "PX4 cascade on true attitude (diagnostic)"}
BENCH_GAINS = Gains()          # the defaults: what the product flies
# the paper's law as the product flew it before the extensions: constant gamma2, no integral
PAPER_GAINS = Gains(k1=20.0, ki=0.0, gamma2_floor=1.0, kp_far=0.0, kv_far=0.0)
# issue 19's yardstick for recovery from any attitude: the paper's law at constant, aggressive
# gains (no schedule, no integral); docs/gains.md campaign 4
PAPER_CONSTANT_GAINS = Gains(kp=6.0, kv=3.5, k1=20.0, gamma1=5.0, gamma2=2.0, ki=0.0, gamma2_floor=1.0,
                             kp_far=0.0, kv_far=0.0, ki_speed_m_s=0.0)
AGGRESSIVE = AGGRESSIVE_GAINS  # kp=6, kv=3.5 with k1, gamma1, gamma2 from `gains search`
GOAL_RATE = 0.995


def _roll(deg):
    return (math.cos(math.radians(deg) / 2), math.sin(math.radians(deg) / 2), 0.0, 0.0)


def scenarios(quick: bool = False):
    """(name, Scenario, Gains) of the comparison table (issue 6's list)."""
    from sitl_stub.closed_loop import Scenario
    from sitl_stub.wind import Gust, WindModel

    z = -100.0
    dur = 30.0 if quick else 40.0
    step = Scenario(name="10 m step", p0=(0.0, 0.0, z), p_ref=(10.0, 0.0, z), duration=dur)
    hold = replace(step, p_ref=(0.0, 0.0, z), duration=dur + 20.0)  # inverted starts need longer
    out = [
        ("10 m step", step, BENCH_GAINS),
        # exactly inverted at the reference: eta_e(t0) = 0, the initial condition Theorem 1
        # excludes (noise breaks the symmetry); listed because issue 6 asks for it
        ("upside-down start (eta_e(t0)=0)", replace(hold, name="upside down", quat0=_roll(180.0)), BENCH_GAINS),
        ("178 deg roll", replace(hold, name="178 roll", quat0=_roll(178.0)), BENCH_GAINS),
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


def _controller(ctrl_name, gains, sc):
    if ctrl_name == "observer_free":
        return make_controller(ctrl_name, PAPER_GAINS if gains is BENCH_GAINS else gains, sc.r1,
                               sc.vehicle.hover_thrust)
    if ctrl_name == "product_traj":
        # the daemon's way: the step through the jerk-limited planner with its derivatives
        from vtol_offboard.config import Config
        from vtol_offboard.control_step import Reference, StepController
        from vtol_offboard.thrust import ThrustModel
        from vtol_offboard.trajectory import Planner, TrajectoryLimits

        r = Config().reference
        pl = Planner(tuple(sc.p0), TrajectoryLimits(r.max_speed, r.max_vertical_speed, r.max_accel, r.max_jerk),
                     accel_budget=Config().limits.max_feedforward_accel)
        pl.set_goal(tuple(sc.p_ref))

        def ref(dt):
            st = pl.step(dt)
            return Reference(st.p, st.v, st.a, st.j)
        return StepController(gains, sc.r1, ThrustModel(0.5), reference=ref)
    return make_controller(ctrl_name, gains, sc.r1, sc.vehicle.hover_thrust, 0.5)


def _fly(args):
    name, sc, gains, ctrl_name, seed = args
    import numpy as np

    from sitl_stub.closed_loop import simulate

    tr = simulate(_controller(ctrl_name, gains, sc), sc, seed)
    s = tr.summary(0.1)
    s["settling_time"] = tr.settling_time(0.25)
    s["converged"] = tr.converged(0.1, window=5.0)
    last = tr.error[tr.t > tr.t[-1] - 5.0]
    s["steady_error"] = float(np.mean(last)) if len(last) and not (tr.ground_hit or tr.diverged) else math.inf
    s["crashed"] = bool(tr.ground_hit or tr.diverged)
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
        return pool.map(fn, items, chunksize=1)


def scenario_results(quick: bool = False, processes: int = 2, controllers=CONTROLLERS + DIAGNOSTIC):
    cases = [(name, sc, g, c, 1) for name, sc, g in scenarios(quick) for c in controllers]
    return _pool_map(_fly, cases, processes)


def scenario_table(quick: bool = False, processes: int = 2, results=None) -> str:
    results = results if results is not None else scenario_results(quick, processes)
    lines = ["| scenario | controller | converged (5 s mean < 0.1 m) | steady err m | RMS err m | max err m | "
             "settling (0.25 m) s | overshoot m | peak tilt deg | int u_t^2 | int abs(omega)^2 | "
             "max att-est err deg | altitude loss m |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, ctrl, s in results:
        conv = "CRASH" if s["crashed"] else _fmt(s["converged"])
        lines.append(f"| {name} | {LABELS[ctrl]} | {conv} | {_fmt(s['steady_error'], 3)} | {_fmt(s['rms_error'])} | "
                     f"{_fmt(s['max_error'])} | {_fmt(s['settling_time'], 1)} | {_fmt(s['overshoot'])} | "
                     f"{_fmt(s['peak_tilt'], 0)} | {_fmt(s['effort_u2'], 0)} | {_fmt(s['effort_w2'], 1)} | "
                     f"{_fmt(s['max_att_err'], 1)} | {_fmt(s['altitude_loss'], 1)} |")
    return "\n".join(lines)


def head_to_head(results) -> str:
    """Per controller: scenarios converged, median settling, worst altitude loss."""
    import statistics

    by = {}
    for name, ctrl, s in results:
        by.setdefault(ctrl, []).append(s)
    lines = ["| controller | converged | crashed | median settling (0.25 m) s | median peak tilt deg | "
             "largest att-est err deg | largest altitude loss m |", "|---|---|---|---|---|---|---|"]
    for ctrl, ss in by.items():
        st = [s["settling_time"] for s in ss]
        ae = [s["max_att_err"] for s in ss if not math.isnan(s["max_att_err"])]
        lines.append(f"| {LABELS[ctrl]} | {sum(s['converged'] for s in ss)}/{len(ss)} | "
                     f"{sum(s['crashed'] for s in ss)} | {_fmt(statistics.median(st), 1)} | "
                     f"{_fmt(statistics.median(s['peak_tilt'] for s in ss), 0)} | "
                     f"{_fmt(max(ae), 1) if ae else '-'} | {_fmt(max(s['altitude_loss'] for s in ss), 1)} |")
    return "\n".join(lines)


def run_campaign(n: int = 1000, seed: int = 0, *, gains: Gains = BENCH_GAINS, controller: str = "product",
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


def campaign_table(certs) -> str:
    lines = ["| controller | gains | runs | converged | goal | worst case (seed: final error m) | "
             "largest altitude loss m (seed) | median altitude loss m | settling median / max s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c in certs:
        g = c.gains
        gs = (f"kp={g.kp:g} kv={g.kv:g} k1={g.k1:g} g1={g.gamma1:g} g2={g.gamma2:g}"
              + (f" (x{g.gamma2_floor:g} near equilibrium) ki={g.ki:g}" if g.gamma2_floor < 1 or g.ki else "")
              + (f", far (26u) kp={g.far_gains[0]:g} kv={g.far_gains[1]:g} from {g.far_from_m:g}-{g.far_to_m:g} m"
                 if g.scheduled else "")
              if c.controller in ("observer_free", "product") else
              (f"kp={g.kp:g} kv={g.kv:g}" if c.controller in ("oracle", "mahony") else "PX4 defaults"))
        worst = f"{c.worst_seed}: {_fmt(c.worst_final_error)}" if c.failures else f"none failed (slowest {c.worst_seed})"
        goal = f">= {100 * GOAL_RATE:.1f} %" if c.controller == "product" else "-"
        lines.append(f"| {LABELS[c.controller]} | {gs} | {c.n} | {c.successes} ({100 * c.success_rate:.1f} %) | "
                     f"{goal} | {worst} | {_fmt(c.max_altitude_loss, 1)} ({c.altitude_loss_seed}) | "
                     f"{_fmt(c.median_altitude_loss, 1)} | {_fmt(c.median_settling_time, 1)} / "
                     f"{_fmt(c.max_settling_time, 1)} |")
    return "\n".join(lines)


def campaign_section(cert, others=()) -> str:
    c = cert
    lines = [f"Monte Carlo: seeded random initial conditions (uniform attitude, upside down included; "
             f"|e_p| <= {c.settings.get('max_pos_error')} m, |v| <= {c.settings.get('max_speed')} m/s; "
             f"{c.settings.get('duration')} s at most; converged = mean true error over 2 s < 0.1 m, "
             f"u_t inside (28), no ground contact from the 100 m start):", "",
             campaign_table([c, *others]), ""]
    if c.success_rate < GOAL_RATE:
        why = _failure_note(c)
        lines.append(f"**Goal missed**: {100 * c.success_rate:.1f} % < {100 * GOAL_RATE:.1f} %: "
                     f"{c.n - c.successes} of {c.n} runs did not converge (seeds "
                     f"{', '.join(map(str, c.failures[:20]))}{' ...' if len(c.failures) > 20 else ''}). {why}")
    else:
        lines.append(f"Goal met: {100 * c.success_rate:.1f} % >= {100 * GOAL_RATE:.1f} %.")
    return "\n".join(lines)


def _failure_note(cert) -> str:
    """Describe the failures of a campaign by re-flying them (cheap: a few runs)."""
    from vtol_offboard.certify import CaseSpec, case_scenario

    import numpy as np

    notes = []
    for seed in cert.failures[:5]:
        spec = CaseSpec(cert.controller, cert.gains, seed, cert.settings.get("max_pos_error", 20.0),
                        cert.settings.get("max_speed", 5.0), cert.settings.get("duration", 120.0))
        sc = case_scenario(spec)
        w, x, y, z = sc.quat0
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y)))))
        r = run_case(spec)
        kind = "hit the ground" if r.ground_hit else ("diverged" if r.diverged else
                                                        f"still {r.final_error:.2f} m off at the end")
        notes.append(f"seed {seed}: initial tilt {tilt:.0f} deg, v_z0 {sc.v0[2]:+.1f} m/s, "
                     f"|e_p0| {float(np.linalg.norm(np.subtract(sc.p0, sc.p_ref))):.1f} m, {kind}, "
                     f"altitude loss {r.altitude_loss:.1f} m")
    return "Re-flown: " + "; ".join(notes) + "."


def run(quick: bool = False, dask_address: str | None = None, processes: int = 2) -> str:
    t0 = time.time()
    n = 40 if quick else 1000
    n_base = 10 if quick else 100
    g, a = BENCH_GAINS, AGGRESSIVE
    res = scenario_results(quick, processes)
    parts = ["## Control quality", "",
             "Command: `python -m bench control` (quick: `python -m bench.bench_control --quick`). "
             "Plant `sitl_stub.plant` (IRIS preset, PX4 rate loop, 30 ms rotor lag, drag), sensors "
             "`sitl_stub.sensors` (Gazebo noise, GPS-following position estimate), body rates clipped "
             "at the daemon's 6 rad/s, law at 250 Hz, plant at 1 kHz, seed 1. Settling to 0.25 m; "
             "converged = mean true error over the last 5 s < 0.1 m (noise x3 and the 5 Hz GPS move the "
             "estimate itself by more than that: compare the steady error column across controllers).",
             "",
             f"Gains: the defaults kp={g.kp:g} kv={g.kv:g} k1={g.k1:g} gamma1={g.gamma1:g} gamma2={g.gamma2:g} "
             f"scheduled x{g.gamma2_floor:g} near equilibrium, ki={g.ki:g} (docs/gains.md) for the product "
             f"(the daemon's per-sample path: thrust map learned in flight from a 0.5 prior, the integral at "
             f"rest); the paper's law with kp={PAPER_GAINS.kp:g} kv={PAPER_GAINS.kv:g} k1={PAPER_GAINS.k1:g} "
             f"gamma2={PAPER_GAINS.gamma2:g} constant, no integral, the plant's true thrust map; aggressive row kp={a.kp:g} kv={a.kv:g} k1={a.k1:g} gamma1={a.gamma1:g} "
             f"gamma2={a.gamma2:g}. The oracle and Mahony baselines use the same kp, kv (mu_d (26)) with "
             "an attitude gain k_q = 6.5 1/s (PX4's MC_ROLL_P); the PX4 cascade uses PX4's default gains "
             "(mc_pos_control, mc_att_control) and ignores these.", "",
             head_to_head(res), "", scenario_table(results=res), ""]
    cert = run_campaign(n=n, dask_address=dask_address, duration=60.0 if quick else 120.0, processes=processes)
    others = [run_campaign(n=n_base, controller=c, gains=PAPER_GAINS if c == "observer_free" else g,
                           duration=60.0 if quick else 120.0, dask_address=dask_address, processes=processes)
              for c in ("observer_free", "oracle", "mahony", "px4")]
    parts += [campaign_section(cert, others), "",
              f"The baselines fly the first {n_base} seeds only (the same initial conditions as the "
              f"observer-free law's first {n_base}).", "", f"({time.time() - t0:.0f} s)"]
    return "\n".join(parts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--campaign-only", action="store_true")
    ap.add_argument("-n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=120.0, help="--campaign-only: seconds per run")
    ap.add_argument("--baselines", action="store_true",
                    help="--campaign-only: also the paper's constant gains (same seeds) and the oracle (first 200)")
    ap.add_argument("-j", "--processes", type=int, default=2)
    ap.add_argument("--dask", metavar="ADDRESS", default=None, help="dask.distributed scheduler address")
    a = ap.parse_args(argv)
    if a.campaign_only:
        cert = run_campaign(n=a.n, seed=a.seed, dask_address=a.dask, processes=a.processes, duration=a.duration)
        others = []
        if a.baselines:
            others = [run_campaign(n=a.n, seed=a.seed, controller="observer_free", gains=PAPER_CONSTANT_GAINS,
                                   duration=a.duration, dask_address=a.dask, processes=a.processes),
                      run_campaign(n=min(a.n, 200), seed=a.seed, controller="oracle", gains=BENCH_GAINS,
                                   duration=a.duration, dask_address=a.dask, processes=a.processes)]
        print(campaign_section(cert, others))
        return 0 if cert.success_rate >= GOAL_RATE else 1
    print(run(quick=a.quick, dask_address=a.dask, processes=a.processes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
