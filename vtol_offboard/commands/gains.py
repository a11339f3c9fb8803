"""`vtol-offboard gains check`: certify a gain set by simulation before flying it."""
from __future__ import annotations

import sys

HELP = "certify gains by simulation over seeded random initial conditions"
DESCRIPTION = """\
Certify a gain set of the observer-free law by simulation (vtol_offboard.certify).

Condition (27), kp + kv < g, is necessary but not enough: Theorem 1 needs k1, gamma1 and
gamma2 large enough, with no bound usable in the field.  `gains check` flies the gain set in the
closed-loop harness (plant with PX4 rate loop, rotor lag, drag, noisy sensors) from N seeded
random initial conditions (any attitude, |e_p| <= --max-pos-error, |v| <= --max-speed) and
prints the success rate and the worst case (its seed, to rerun it).

Exit code: 0 when the success rate reaches --required (default 100 %), 1 when it does not,
2 for invalid gains (e.g. kp + kv >= g).

Example:  vtol-offboard gains check --kp 4 --kv 5 --k1 5 --gamma1 2 --gamma2 0.5 -n 20
"""


def add_arguments(parser) -> None:
    from ..gains import Gains  # light: a dataclass

    d = Gains()
    sub = parser.add_subparsers(dest="gains_command", metavar="<action>")
    p = sub.add_parser("check", help="certify a gain set by simulation", description=DESCRIPTION)
    p.add_argument("--kp", type=float, default=d.kp, help=f"position gain (default {d.kp})")
    p.add_argument("--kv", type=float, default=d.kv, help=f"velocity gain (default {d.kv})")
    p.add_argument("--k1", type=float, default=d.k1, help=f"v_hat bandwidth, 1/s (default {d.k1})")
    p.add_argument("--gamma1", type=float, default=d.gamma1, help=f"magnetometer weight (default {d.gamma1})")
    p.add_argument("--gamma2", type=float, default=d.gamma2, help=f"accelerometer weight (default {d.gamma2})")
    p.add_argument("-n", "--runs", type=int, default=50, help="number of random initial conditions (default 50)")
    p.add_argument("--seed", type=int, default=0, help="first seed (runs use seed .. seed+n-1)")
    p.add_argument("--max-pos-error", type=float, default=10.0, help="initial |e_p| bound, m (default 10)")
    p.add_argument("--max-speed", type=float, default=3.0, help="initial |v| bound, m/s (default 3)")
    p.add_argument("--duration", type=float, default=90.0, help="longest run, s (default 90)")
    p.add_argument("--tol", type=float, default=0.1, help="convergence tolerance, m (default 0.1)")
    p.add_argument("--noise-scale", type=float, default=1.0, help="sensor noise multiplier (default 1)")
    p.add_argument("--required", type=float, default=100.0, help="success rate needed to pass, %% (default 100)")
    p.add_argument("-j", "--processes", type=int, default=None, help="parallel processes (default: up to 2)")
    p.add_argument("--controller", default="observer_free",
                   choices=("observer_free", "oracle", "mahony", "px4"), help="which law to fly")


def main(args) -> int:
    if getattr(args, "gains_command", None) != "check":
        print("usage: vtol-offboard gains check [--kp ..] [--kv ..] [--k1 ..] [--gamma1 ..] [--gamma2 ..]",
              file=sys.stderr)
        return 2
    from ..certify import certify
    from ..gains import Gains

    try:
        gains = Gains(args.kp, args.kv, args.k1, args.gamma1, args.gamma2).validate()
    except ValueError as exc:
        print(f"invalid gains: {exc}", file=sys.stderr)
        return 2
    if args.runs < 1:
        print("invalid -n: at least one run is needed", file=sys.stderr)
        return 2
    n_ok = [0]

    def progress(done, total, r):
        n_ok[0] += bool(r.converged)
        mark = "ok" if r.converged else f"FAILED (seed {r.seed}, final error {r.final_error:.3g} m)"
        print(f"[{done}/{total}] seed {r.seed}: {mark}; {n_ok[0]}/{done} converged so far", flush=True)

    cert = certify(gains, n=args.runs, seed=args.seed, controller=args.controller,
                   max_pos_error=args.max_pos_error, max_speed=args.max_speed,
                   duration=args.duration, tol=args.tol, noise_scale=args.noise_scale,
                   required_rate=args.required / 100.0, processes=args.processes, progress=progress)
    print(cert.summary())
    if cert.failures:
        print(f"failed seeds: {', '.join(map(str, cert.failures))}")
    return 0 if cert.passed else 1
