"""`vtol-offboard gains check` / `gains search`: certify gains by simulation before flying them."""
from __future__ import annotations

import sys

HELP = "certify gains by simulation over seeded random initial conditions (check one set, search a grid)"
DESCRIPTION = """\
Certify gains of the observer-free law by simulation (vtol_offboard.certify).

Condition (27), kp + kv < g, is necessary but not enough: Theorem 1 needs k1, gamma1 and
gamma2 large enough, with no bound usable in the field.  Both actions fly the closed-loop
harness (plant with PX4 rate loop, 30 ms rotor lag, drag, noisy sensors, GPS-following position
estimate, body rates clipped at --rate-limit like the daemon) from N seeded random initial
conditions (any attitude, |e_p| <= --max-pos-error, |v| <= --max-speed).

  check   one gain set: success rate, worst case (its seed, to rerun it), altitude loss.
  search  a grid (comma-separated values per gain), every set on the same seeds, in parallel;
          prints a ranked Markdown table (success rate, then largest altitude loss, then median
          settling time) and the best set.  docs/gains.md records the campaign behind the defaults.

Exit code: 0 when (the best set's) success rate reaches --required (default 100 %), 1 when it
does not, 2 for invalid gains (e.g. kp + kv >= g) or arguments.

Examples:
  vtol-offboard gains check --kp 4 --kv 5 --k1 5 --gamma1 2 --gamma2 0.5 -n 20
  vtol-offboard gains search --kp 6 --kv 3.5 --k1 10,20 --gamma1 2,3,5 --gamma2 0.1,0.3 -n 40
"""


def _common(p, d) -> None:
    p.add_argument("-n", "--runs", type=int, default=50, help="number of random initial conditions (default 50)")
    p.add_argument("--seed", type=int, default=0, help="first seed (runs use seed .. seed+n-1)")
    p.add_argument("--max-pos-error", type=float, default=10.0, help="initial |e_p| bound, m (default 10)")
    p.add_argument("--max-speed", type=float, default=3.0, help="initial |v| bound, m/s (default 3)")
    p.add_argument("--tol", type=float, default=0.1, help="convergence tolerance, m (default 0.1)")
    p.add_argument("--noise-scale", type=float, default=1.0, help="sensor noise multiplier (default 1)")
    p.add_argument("--rate-limit", type=float, default=6.0,
                   help="body-rate clip per axis, rad/s, as the daemon's limits.max_body_rate (default 6; 0: none)")
    p.add_argument("--required", type=float, default=100.0, help="success rate needed to pass, %% (default 100)")
    p.add_argument("-j", "--processes", type=int, default=None, help="parallel processes (default: up to 2)")
    p.add_argument("--controller", default="observer_free",
                   choices=("observer_free", "product", "oracle", "mahony", "px4", "px4_truth"),
                   help="which law to fly: the bare law with the plant's true thrust map (observer_free), "
                        "the daemon's own per-sample path with the thrust map learned from the hover the "
                        "autopilot reports and the gated integral (product), or a baseline")
    p.add_argument("--vehicle", default="iris", choices=("iris", "x500", "px4-sih", "arducopter"),
                   help="sitl_stub preset flown (plant and sensors; px4-sih and arducopter are identified on "
                        "the real stacks, docs/real_stacks.md)")
    p.add_argument("--judge", default="truth", choices=("truth", "estimate"),
                   help="converged on the true position (default) or on the estimate the law saw: use "
                        "'estimate' with a larger --tol on px4-sih, whose estimate wanders 0.3-0.5 m")
    p.add_argument("--ki", type=float, default=d.ki, help=f"integral gain (default {d.ki}; 0: the paper's law)")
    p.add_argument("--gamma2-floor", type=float, default=d.gamma2_floor,
                   help=f"gamma2 near equilibrium, a fraction of gamma2 (default {d.gamma2_floor}; 1: constant)")


def add_arguments(parser) -> None:
    from ..gains import Gains  # light: a dataclass

    d = Gains()
    sub = parser.add_subparsers(dest="gains_command", metavar="<action>")
    p = sub.add_parser("check", help="certify one gain set by simulation", description=DESCRIPTION,
                       formatter_class=_raw())
    p.add_argument("--kp", type=float, default=d.kp, help=f"position gain (default {d.kp})")
    p.add_argument("--kv", type=float, default=d.kv, help=f"velocity gain (default {d.kv})")
    p.add_argument("--k1", type=float, default=d.k1, help=f"v_hat bandwidth, 1/s (default {d.k1})")
    p.add_argument("--gamma1", type=float, default=d.gamma1, help=f"magnetometer weight (default {d.gamma1})")
    p.add_argument("--gamma2", type=float, default=d.gamma2, help=f"accelerometer weight (default {d.gamma2})")
    p.add_argument("--duration", type=float, default=90.0, help="longest run, s (default 90)")
    _common(p, d)
    s = sub.add_parser("search", help="certify a grid of gain sets on the same seeds and rank them",
                       description=DESCRIPTION, formatter_class=_raw())
    s.add_argument("--kp", default=str(d.kp), help=f"position gain(s), comma-separated (default {d.kp})")
    s.add_argument("--kv", default=str(d.kv), help=f"velocity gain(s) (default {d.kv})")
    s.add_argument("--k1", default="10,20", help="v_hat bandwidth(s), 1/s (default 10,20)")
    s.add_argument("--gamma1", default="2,3,5", help="magnetometer weight(s) (default 2,3,5)")
    s.add_argument("--gamma2", default="0.1,0.3,0.5", help="accelerometer weight(s) (default 0.1,0.3,0.5)")
    s.add_argument("--duration", type=float, default=60.0, help="longest run, s (default 60)")
    _common(s, d)


def _raw():
    import argparse

    return argparse.RawDescriptionHelpFormatter


def _floats(text: str, name: str) -> list[float]:
    try:
        vals = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError as exc:
        raise ValueError(f"--{name}: a comma-separated list of numbers, got {text!r}") from exc
    if not vals:
        raise ValueError(f"--{name}: no value given")
    return vals


def main(args) -> int:
    action = getattr(args, "gains_command", None)
    if action not in ("check", "search"):
        print("usage: vtol-offboard gains check|search [--kp ..] [--kv ..] [--k1 ..] [--gamma1 ..] [--gamma2 ..]",
              file=sys.stderr)
        return 2
    if args.runs < 1:
        print("invalid -n: at least one run is needed", file=sys.stderr)
        return 2
    rate_limit = args.rate_limit if args.rate_limit and args.rate_limit > 0 else None
    if action == "search":
        return _search(args, rate_limit)
    from ..certify import certify
    from ..gains import Gains

    try:
        gains = Gains(args.kp, args.kv, args.k1, args.gamma1, args.gamma2, ki=args.ki,
                      gamma2_floor=args.gamma2_floor).validate()
    except ValueError as exc:
        print(f"invalid gains: {exc}", file=sys.stderr)
        return 2
    n_ok = [0]

    def progress(done, total, r):
        n_ok[0] += bool(r.converged)
        mark = "ok" if r.converged else f"FAILED (seed {r.seed}, final error {r.final_error:.3g} m)"
        print(f"[{done}/{total}] seed {r.seed}: {mark}; altitude loss {r.altitude_loss:.1f} m; "
              f"{n_ok[0]}/{done} converged so far", flush=True)

    cert = certify(gains, n=args.runs, seed=args.seed, controller=args.controller,
                   max_pos_error=args.max_pos_error, max_speed=args.max_speed,
                   duration=args.duration, tol=args.tol, noise_scale=args.noise_scale,
                   required_rate=args.required / 100.0, processes=args.processes, progress=progress,
                   rate_limit=rate_limit, vehicle=args.vehicle, judge=args.judge)
    print(cert.summary())
    if cert.failures:
        print(f"failed seeds: {', '.join(map(str, cert.failures))}")
    return 0 if cert.passed else 1


def _search(args, rate_limit) -> int:
    from ..certify import gain_grid, search, search_table

    try:
        lists = {k: _floats(getattr(args, k), k) for k in ("kp", "kv", "k1", "gamma1", "gamma2")}
    except ValueError as exc:
        print(f"invalid grid: {exc}", file=sys.stderr)
        return 2
    grid = gain_grid(lists["kp"], lists["kv"], lists["k1"], lists["gamma1"], lists["gamma2"],
                     ki=args.ki, gamma2_floor=args.gamma2_floor)
    if not grid:
        print("invalid grid: every gain set violates kp + kv < g (27) or positivity", file=sys.stderr)
        return 2
    total = len(grid) * args.runs
    step = max(1, total // 20)
    n_ok = [0]

    def progress(done, tot, r):
        n_ok[0] += bool(r.converged)
        if done % step == 0 or done == tot:
            print(f"[{done}/{tot}] runs done, {n_ok[0]} converged", flush=True)

    print(f"gains search: {len(grid)} gain sets x {args.runs} seeds ({args.seed}..{args.seed + args.runs - 1}), "
          f"|e_p| <= {args.max_pos_error:g} m, |v| <= {args.max_speed:g} m/s, {args.duration:g} s, "
          f"rate limit {rate_limit if rate_limit else 'none'} rad/s, controller {args.controller}, "
          f"vehicle {args.vehicle}, judged on the {args.judge}", flush=True)
    certs = search(grid, n=args.runs, seed=args.seed, controller=args.controller,
                   max_pos_error=args.max_pos_error, max_speed=args.max_speed, duration=args.duration,
                   tol=args.tol, noise_scale=args.noise_scale, rate_limit=rate_limit,
                   required_rate=args.required / 100.0, processes=args.processes, progress=progress,
                   vehicle=args.vehicle, judge=args.judge)
    print()
    print(search_table(certs))
    print()
    best = certs[0]
    print(f"best: {best.summary()}")
    if best.failures:
        print(f"failed seeds of the best set: {', '.join(map(str, best.failures))}")
    return 0 if best.passed else 1
