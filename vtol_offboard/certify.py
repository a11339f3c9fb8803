"""A gain certificate by simulation: Theorem 1 asks k1, gamma1, gamma2 to be "large enough".

The paper gives no usable bound (its constants depend on the initial condition), and kp + kv < g
(27) alone does not make a gain set fly (``docs/frames.md``).  So a gain set is certified by
flying it in the closed-loop harness (``sitl_stub.closed_loop``: the plant with its PX4 rate
loop, rotor lag, drag and the sensor suite with noise) from seeded random initial conditions:
uniform random attitude (upside down included), position error uniform in a ball of
``max_pos_error`` m, velocity in a ball of ``max_speed`` m/s.  A run succeeds when the mean true
position error over ``hold`` s falls below ``tol`` m within ``duration`` s (the mean, because
the GPS-following position estimate alone wanders ~0.07 m mean, ~0.15 m peak, in a perfect
hover; see ``Trajectory.converged``), u_t stays in (28) and nothing diverged or hit the ground.

``certify(gains, n=..., seed=...) -> Certificate`` with the success rate, the worst case (its
seed and final error: rerun it with ``case_scenario(seed, ...)``), settling-time statistics and
the altitude loss.  ``search(gain_grid(...), n=...)`` certifies a grid of gain sets on the same
seeds and ranks them (``rank_key``); ``search_table`` renders the ranking (docs/gains.md).
Runs are independent, so they go to parallel processes (``processes``), or to any executor with
``map`` (``executor=``, e.g. a dask ``Client``'s futures via ``bench/bench_control.py``).

Pure apart from the process pool; deterministic for given arguments (seeds fix everything).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from .gains import GRAVITY, Gains

CONTROLLERS = ("observer_free", "product", "oracle", "mahony", "px4", "px4_truth")
JUDGES = ("truth", "estimate")

# The aggressive set of issue 2 (kp=6, kv=3.5, kp + kv = 9.5 < g): k1, gamma1, gamma2 chosen by
# `vtol-offboard gains search --kp 6 --kv 3.5 --k1 10,20 --gamma1 2,3,5 --gamma2 0.1,0.3,0.5 -n 30`
# (all 18 sets converged 30/30; this one lost the least height, 24.9 m worst; docs/gains.md).
AGGRESSIVE_GAINS = Gains(kp=6.0, kv=3.5, k1=20.0, gamma1=3.0, gamma2=0.1, ki=0.0, gamma2_floor=1.0)  # the paper's law


@dataclass(frozen=True)
class CaseSpec:
    """One run of a campaign: which controller, which gains, which initial condition."""

    controller: str
    gains: Gains
    seed: int
    max_pos_error: float = 10.0
    max_speed: float = 3.0
    duration: float = 60.0
    tol: float = 0.1
    hold: float = 2.0
    noise_scale: float = 1.0
    r1: tuple = (0.2, 0.0, 0.45)
    position_source: str = "estimate"
    rate_limit: float | None = 6.0   # rad/s per axis, the daemon's limits.max_body_rate
    vehicle: str = "iris"            # sitl_stub preset (its plant and its sensors)
    judge: str = "truth"             # converged on the true position, or on the estimate the law
                                     # saw (a stack whose estimate wanders: px4-sih)


@dataclass(frozen=True)
class CaseResult:
    """The verdict on one run; settling_time [s] is when the mean true error over the last
    ``hold`` s first fell below ``tol`` (inf when it never did)."""

    seed: int
    converged: bool
    final_error: float       # m, at the end of the run
    max_error: float         # m, over the run
    settling_time: float     # s (inf when it did not settle)
    u_t_min: float           # m/s^2
    u_t_max: float
    u_t_in_band: bool        # inside (28)
    diverged: bool
    ground_hit: bool
    max_att_err: float       # deg, NaN for the observer-free law
    altitude_loss: float = 0.0  # m below both start and reference altitude (Trajectory.altitude_loss)


def make_controller(name: str, gains: Gains, r1, hover_thrust: float = 0.5, reported_hover: float | None = None):
    """A fresh controller of the contract shape by name (see ``CONTROLLERS``).

    "observer_free": the bare law, the plant's true thrust map; "product": the daemon's own
    per-sample path (``control_step.StepController``: the thrust map learned in flight from the
    hover the autopilot reports, ``reported_hover``, the integral gated as the daemon gates it)."""
    from . import baselines
    from .controller import ObserverFreeController

    if name == "observer_free":
        return ObserverFreeController(gains=gains, r1=r1)
    if name == "product":
        from .control_step import StepController
        from .thrust import ThrustModel

        return StepController(gains, r1, ThrustModel(reported_hover or hover_thrust))
    if name == "oracle":
        return baselines.AttitudeOracleController(gains, r1)
    if name == "mahony":
        return baselines.MahonyController(gains, r1)
    if name == "px4":
        return baselines.PX4CascadeController(gains, r1, hover_thrust=hover_thrust)
    if name == "px4_truth":
        return baselines.PX4CascadeController(gains, r1, hover_thrust=hover_thrust, attitude="truth")
    raise ValueError(f"unknown controller {name!r}; one of {CONTROLLERS}")


def case_scenario(spec: CaseSpec):
    """The ``Scenario`` of one case (to rerun the worst case by hand)."""
    from sitl_stub.closed_loop import Scenario, random_scenario

    from sitl_stub.presets import preset

    base = Scenario(duration=spec.duration, noise_scale=spec.noise_scale, r1=tuple(spec.r1),
                    position_source=spec.position_source, rate_limit=spec.rate_limit,
                    vehicle=preset(spec.vehicle))
    return random_scenario(spec.seed, max_pos_error=spec.max_pos_error, max_speed=spec.max_speed,
                           base=base, name="certify")


def run_case(spec: CaseSpec) -> CaseResult:
    """Fly one case (top-level so process pools and dask workers can pickle it)."""
    from sitl_stub.closed_loop import simulate

    sc = case_scenario(spec)
    ctrl = make_controller(spec.controller, spec.gains, spec.r1, sc.vehicle.hover_thrust,
                           getattr(sc.vehicle, "reported_hover_thrust", None))
    seen = spec.judge == "estimate"
    tr = simulate(ctrl, sc, spec.seed, stop_when_settled=None if seen else (spec.tol, spec.hold))
    lo, hi = tr.u_t_range()
    c_lo, c_hi = spec.gains.thrust_bounds(GRAVITY)
    in_band = spec.controller not in ("observer_free", "product") or (lo >= c_lo - 1e-9 and hi <= c_hi + 1e-9)
    e = tr.error
    if seen:   # the mean error of the estimate over the last `hold` s
        es = np.linalg.norm(tr.p_seen - tr.p_ref, axis=1)
        last = es[tr.t > tr.t[-1] - spec.hold]
        settled = bool(not (tr.diverged or tr.ground_hit) and np.isfinite(last).all() and last.mean() < spec.tol)
        e = es
    else:
        settled = tr.converged(spec.tol, spec.hold)  # False if diverged or on the ground
    # settling time of a campaign: when the mean error over the last `hold` s first fell below
    # tol (the flight stops there, stop_when_settled), measured from the start
    settle = float(tr.t[-1] - tr.t[0]) + 1.0 / sc.imu_rate if settled else math.inf
    return CaseResult(spec.seed, bool(settled and in_band), float(e[-1]), float(e.max()),
                      settle, lo, hi, bool(in_band),
                      tr.diverged, tr.ground_hit, tr.max_att_err(), tr.altitude_loss())


@dataclass(frozen=True)
class Certificate:
    """The verdict on one gain set over n seeded initial conditions."""

    gains: Gains
    controller: str
    n: int
    successes: int
    success_rate: float
    required_rate: float
    passed: bool
    worst_seed: int
    worst_final_error: float
    worst_max_error: float
    median_settling_time: float
    max_settling_time: float
    u_t_band_violations: int
    failures: tuple = field(default=())     # seeds that failed
    settings: dict = field(default_factory=dict)
    max_altitude_loss: float = 0.0          # m, largest over the runs (Trajectory.altitude_loss)
    altitude_loss_seed: int = -1            # the seed that lost the most height
    median_altitude_loss: float = 0.0       # m
    def summary(self) -> str:
        g = self.gains
        verdict = "PASS" if self.passed else "FAIL"
        return (f"{verdict}: kp={g.kp:g} kv={g.kv:g} k1={g.k1:g} gamma1={g.gamma1:g} gamma2={g.gamma2:g} "
                f"({self.controller}): {self.successes}/{self.n} converged "
                f"({100 * self.success_rate:.1f} %, required {100 * self.required_rate:.1f} %); "
                f"settling median {self.median_settling_time:.1f} s, max {self.max_settling_time:.1f} s; "
                f"worst case seed {self.worst_seed}: final error {self.worst_final_error:.3g} m "
                f"(max {self.worst_max_error:.3g} m); largest altitude loss {self.max_altitude_loss:.1f} m "
                f"(seed {self.altitude_loss_seed}); u_t outside (28): {self.u_t_band_violations}")


def _map(fn, items, processes, executor, progress):
    if executor is not None:
        results = []
        for r in executor.map(fn, items):
            results.append(r)
            if progress:
                progress(len(results), len(items), r)
        return results
    if processes is None:
        processes = min(2, os.cpu_count() or 1)
    if processes <= 1:
        out = []
        for it in items:
            out.append(fn(it))
            if progress:
                progress(len(out), len(items), out[-1])
        return out
    import multiprocessing as mp

    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    out = [None] * len(items)
    with ctx.Pool(processes) as pool:
        done = 0
        for i, r in pool.imap_unordered(_indexed, [(fn, i, it) for i, it in enumerate(items)]):
            out[i] = r
            done += 1
            if progress:
                progress(done, len(items), r)
    return out


def _indexed(arg):
    fn, i, item = arg
    return i, fn(item)


def certify(gains: Gains, n: int = 50, seed: int = 0, *, controller: str = "observer_free",
            max_pos_error: float = 10.0, max_speed: float = 3.0, duration: float = 60.0,
            tol: float = 0.1, hold: float = 2.0, noise_scale: float = 1.0,
            r1=(0.2, 0.0, 0.45), required_rate: float = 1.0, processes: int | None = None,
            executor=None, progress=None, rate_limit: float | None = 6.0, vehicle: str = "iris",
            judge: str = "truth") -> Certificate:
    """Fly ``n`` seeded random initial conditions (seeds seed .. seed+n-1) and judge.

    ``required_rate``: the success rate a pass needs (1.0: every run).  ``progress(done, n,
    CaseResult)`` is called after each run.  ``processes``: pool size (default: up to 2);
    ``executor``: anything with ``map`` (used instead of the pool).
    """
    gains = gains.validate(GRAVITY)
    if n < 1:
        raise ValueError("n must be at least 1")
    specs = [CaseSpec(controller, gains, seed + i, max_pos_error, max_speed, duration, tol, hold,
                      noise_scale, tuple(r1), "estimate", rate_limit, vehicle, judge) for i in range(n)]
    results = _map(run_case, specs, processes, executor, progress)
    return summarise(gains, controller, results, required_rate,
                     settings=dict(seed=seed, max_pos_error=max_pos_error, max_speed=max_speed,
                                   duration=duration, tol=tol, hold=hold, noise_scale=noise_scale,
                                   r1=tuple(r1), rate_limit=rate_limit, vehicle=vehicle, judge=judge))


def summarise(gains, controller, results, required_rate=1.0, settings=None) -> Certificate:
    """A ``Certificate`` from a list of ``CaseResult``."""
    n = len(results)
    ok = [r for r in results if r.converged]
    rate = len(ok) / n
    # worst: a failure with the largest final error, else the slowest success
    fails = [r for r in results if not r.converged]
    if fails:
        worst = max(fails, key=lambda r: (r.final_error if math.isfinite(r.final_error) else math.inf))
    else:
        worst = max(results, key=lambda r: r.settling_time)
    st = sorted(r.settling_time for r in ok)
    med = st[len(st) // 2] if st else math.inf
    alt = max(results, key=lambda r: r.altitude_loss)
    losses = sorted(r.altitude_loss for r in results)
    return Certificate(gains, controller, n, len(ok), rate, required_rate, rate >= required_rate - 1e-12,
                       worst.seed, worst.final_error, worst.max_error, med, st[-1] if st else math.inf,
                       sum(1 for r in results if not r.u_t_in_band), tuple(r.seed for r in fails),
                       dict(settings or {}), alt.altitude_loss, alt.seed, losses[len(losses) // 2])


# ------------------------------------------------------------------------------ gain search
def gain_grid(kp, kv, k1s, gamma1s, gamma2s, **fixed) -> list[Gains]:
    """The Cartesian grid of gain sets (each list of values may hold one value; ``fixed``: the
    other gains, e.g. ki=0.5); sets that violate (27) or positivity are dropped."""
    out = []
    for a in _listify(kp):
        for b in _listify(kv):
            for c in _listify(k1s):
                for d in _listify(gamma1s):
                    for e in _listify(gamma2s):
                        g = Gains(float(a), float(b), float(c), float(d), float(e), **fixed)
                        try:
                            out.append(g.validate(GRAVITY))
                        except ValueError:
                            pass
    return out


def _listify(x):
    return list(x) if isinstance(x, (list, tuple)) else [x]


def rank_key(cert: Certificate):
    """The order ``search`` ranks gain sets in: highest success rate, then the smallest
    largest altitude loss (the cost of a bad start), then the shortest median settling time."""
    return (-cert.success_rate, cert.max_altitude_loss, cert.median_settling_time)


def search(grid, n: int = 50, seed: int = 0, *, controller: str = "observer_free",
           max_pos_error: float = 10.0, max_speed: float = 3.0, duration: float = 60.0,
           tol: float = 0.1, hold: float = 2.0, noise_scale: float = 1.0, r1=(0.2, 0.0, 0.45),
           rate_limit: float | None = 6.0, required_rate: float = 1.0,
           processes: int | None = None, executor=None, progress=None, vehicle: str = "iris",
           judge: str = "truth") -> list[Certificate]:
    """Certify every gain set of ``grid`` on the SAME n seeded initial conditions (seeds
    seed .. seed+n-1) and return the certificates ranked by ``rank_key`` (best first).

    All (gain set, seed) runs go to one pool (``processes``, default up to 2) or ``executor``,
    so the cores stay busy; each run is a pure function of its ``CaseSpec``.
    ``progress(done, total, CaseResult)`` after each run.
    """
    grid = [g.validate(GRAVITY) for g in grid]
    if not grid:
        raise ValueError("the gain grid is empty (every set violated (27) or positivity?)")
    if n < 1:
        raise ValueError("n must be at least 1")
    specs = [CaseSpec(controller, g, seed + i, max_pos_error, max_speed, duration, tol, hold,
                      noise_scale, tuple(r1), "estimate", rate_limit, vehicle, judge)
             for g in grid for i in range(n)]
    results = _map(run_case, specs, processes, executor, progress)
    settings = dict(seed=seed, n=n, max_pos_error=max_pos_error, max_speed=max_speed,
                    duration=duration, tol=tol, hold=hold, noise_scale=noise_scale, r1=tuple(r1),
                    rate_limit=rate_limit, vehicle=vehicle, judge=judge)
    certs = [summarise(g, controller, results[j * n:(j + 1) * n], required_rate, settings)
             for j, g in enumerate(grid)]
    return sorted(certs, key=rank_key)


def search_table(certs) -> str:
    """A Markdown table of ranked certificates (as ``search`` returns them)."""
    lines = ["| rank | kp | kv | k1 | gamma1 | gamma2 | converged | worst case (seed: final error m) | "
             "largest altitude loss m (seed) | median altitude loss m | settling median / max s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for i, c in enumerate(certs, 1):
        g = c.gains
        worst = (f"{c.worst_seed}: {c.worst_final_error:.3g}" if c.failures
                 else f"none failed (slowest seed {c.worst_seed})")
        lines.append(f"| {i} | {g.kp:g} | {g.kv:g} | {g.k1:g} | {g.gamma1:g} | {g.gamma2:g} | "
                     f"{c.successes}/{c.n} ({100 * c.success_rate:.1f} %) | {worst} | "
                     f"{c.max_altitude_loss:.1f} ({c.altitude_loss_seed}) | {c.median_altitude_loss:.1f} | "
                     f"{c.median_settling_time:.1f} / {c.max_settling_time:.1f} |")
    return "\n".join(lines)
