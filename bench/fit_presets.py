"""Fit the free numbers of the ``px4-sih`` and ``arducopter`` plant presets to the recorded stacks.

    python -m bench.fit_presets [px4-sih|arducopter] [--evals N]

Reads ``sitl_stub/data/real_<stack>.json`` (written by ``python -m bench.identify_real``),
flies the same body-rate steps on the pure plant (``sitl_stub.ident.plant_rate_step``) and
minimises the squared difference between the plant's normalised response and the stack's mean
normalised response (both amplitudes; roll and pitch share their numbers, yaw has its own),
with a Nelder-Mead search over the few numbers that no source gives.  Everything else in a
preset comes from the stack's own parameters or code (see sitl_stub/presets.py).  Prints the
fitted numbers and a table of the step metrics, recorded vs preset; copy the numbers into
presets.py (they are not read at run time, so a preset does not change under you).

No network, no real stack: seconds of CPU.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace

import numpy as np

from sitl_stub import ident
from sitl_stub.presets import PRESETS, data_path, sensor_preset

# Free numbers per preset: name -> (how to apply it, start, lower, upper)
FREE = {
    # px4-sih: nothing is fitted into the preset (the SIH model and PX4's defaults are the
    # plant's own); the fit shows how far the source numbers are from the best ones
    "px4-sih": {
        "rp": [("command_delay", 0.004, 0.0, 0.03), ("rp_torque_gain", 1.0, 0.6, 1.6)],
        "yaw": [("yaw_torque_gain", 1.0, 0.5, 2.0)],
    },
    "arducopter": {
        "rp": [("command_delay", 0.002, 0.0, 0.04), ("rp_torque_gain", 4.0, 0.2, 8.0),
               ("motor_time_constant", 0.005, 0.003, 0.08), ("rp_d_gain", 0.6, 0.0, 4.0)],
        "yaw": [("yaw_torque_gain", 1.0, 0.1, 10.0),
                ("yaw_lpf_hz", 2.5, 0.3, 20.0)],
    },
}


def apply(base, names, x):
    """A copy of the preset ``base`` with the free numbers ``x`` (named ``names``) set."""
    p = base
    ts = list(p.torque_scale)
    lpf = list(p.rate_out_lpf_hz)
    rd = list(p.rate_d)
    kw = {}
    for n, v in zip(names, x):
        if n == "rp_torque_gain":
            ts[0] *= v
            ts[1] *= v
        elif n == "yaw_torque_gain":
            ts[2] *= v
        elif n == "yaw_lpf_hz":
            lpf[2] = v
        elif n == "rp_d_gain":
            rd[0] = base.rate_d[0] * v
            rd[1] = base.rate_d[1] * v
        else:
            kw[n] = v
    return replace(p, torque_scale_override=tuple(ts), rate_out_lpf_hz=tuple(lpf), rate_d=tuple(rd), **kw)


def measured_curves(data: dict, axes) -> list:
    out = []
    for ax in axes:
        name = ident.AXES[ax]
        block = data["rate_step"][name]
        window = block["window_s"]
        for amp, r in block.items():
            if not isinstance(r, dict) or "mean_response" not in r:
                continue
            mr = r["mean_response"]
            out.append((ax, float(amp), window, np.asarray(mr["t_s"]), np.asarray(mr["y"])))
    return out


def cost(params, curves) -> float:
    c = 0.0
    filt = sensor_preset(params.name).gyro_reports_filtered
    for ax, amp, window, t, y in curves:
        tp, yp = ident.plant_rate_step(params, ax, amp, window=window, sample_hz=250.0, filtered=filt)
        m = (t >= 0) & (t <= window)
        ys = ident.smooth(t[m], y[m], ident.SMOOTH_S)
        yq = np.interp(t[m], tp, yp / amp)
        c += float(np.mean((yq - ys) ** 2))
    return c


def nelder_mead(f, x0, lo, hi, evals: int = 200, step: float = 0.15):
    """A small bounded Nelder-Mead (the search lives in the box [lo, hi])."""
    x0 = np.asarray(x0, float)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    clip = lambda x: np.minimum(hi, np.maximum(lo, x))  # noqa: E731
    n = x0.size
    pts = [x0] + [clip(x0 + step * (hi - lo) * np.eye(n)[i]) for i in range(n)]
    vals = [f(p) for p in pts]
    k = n + 1
    while k < evals:
        order = np.argsort(vals)
        pts = [pts[i] for i in order]
        vals = [vals[i] for i in order]
        c = np.mean(pts[:-1], axis=0)
        xr = clip(c + (c - pts[-1]))
        fr = f(xr)
        k += 1
        if fr < vals[0]:
            xe = clip(c + 2.0 * (c - pts[-1]))
            fe = f(xe)
            k += 1
            pts[-1], vals[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < vals[-2]:
            pts[-1], vals[-1] = xr, fr
        else:
            xc = clip(c + 0.5 * (pts[-1] - c))
            fc = f(xc)
            k += 1
            if fc < vals[-1]:
                pts[-1], vals[-1] = xc, fc
            else:
                for i in range(1, len(pts)):
                    pts[i] = clip(pts[0] + 0.5 * (pts[i] - pts[0]))
                    vals[i] = f(pts[i])
                    k += 1
    i = int(np.argmin(vals))
    return pts[i], vals[i]


def metrics_table(params, data) -> list:
    rows = []
    for ax, amp, window, t, y in measured_curves(data, (0, 1, 2)):
        rec = data["rate_step"][ident.AXES[ax]][f"{amp:g}"]
        mm = rec["of_mean_response"]
        pm = ident.plant_step_metrics(params, ax, amp, window,
                                      filtered=sensor_preset(params.name).gyro_reports_filtered)
        rows.append((ident.AXES[ax], amp, mm, pm.as_dict(), rec))
    return rows


def wander_numbers(data: dict) -> dict:
    """Sensor-preset numbers of the estimate wander from the recording: per NED axis the velocity
    error's std and correlation time, and the position leak tau_p that gives the recorded
    position error std: var(e_p) = s_v^2 tau_v tau_p^2 / (tau_v + tau_p) for a first-order
    Gauss-Markov velocity error (s_v, tau_v) integrated with a leak 1/tau_p."""
    est = data["estimate"]
    sv, tv, tp = [], [], []
    for ax in ("north", "east", "down"):
        s_v = est["velocity_error_mps"][ax]["std"]
        t_v = est["velocity_error_mps"][ax]["corr_time_s"]
        s_p = est["position_error_m"][ax]["std"]
        k = s_p ** 2 / (s_v ** 2 * t_v)             # tau_p^2 - k tau_p - k tau_v = 0
        sv.append(round(s_v, 4))
        tv.append(round(t_v, 2))
        tp.append(round(0.5 * (k + math.sqrt(k * k + 4.0 * k * t_v)), 2))
    return {"estimate_wander_vel_std": tuple(sv), "estimate_wander_vel_tau": tuple(tv),
            "estimate_wander_pos_tau": tuple(tp)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.fit_presets", description=__doc__.split("\n\n")[0],
                                 epilog=__doc__.split("\n\n", 2)[2], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("preset", nargs="?", choices=sorted(FREE), default=None, help="one preset (default both)")
    ap.add_argument("--evals", type=int, default=160, help="cost evaluations per axis group (default 160)")
    args = ap.parse_args(argv)
    for name in ([args.preset] if args.preset else sorted(FREE)):
        data = json.loads(data_path(name).read_text())
        base = PRESETS[name]
        params = base
        print(f"== {name} (start from presets.py; data {data_path(name).name}, {data['date']})")
        for group, axes in (("rp", (0, 1)), ("yaw", (2,))):
            free = FREE[name][group]
            names = [f[0] for f in free]
            curves = measured_curves(data, axes)
            x0 = [getattr(params, n) if hasattr(params, n) and not n.endswith("gain") else f[1]
                  for n, f in zip(names, free)]
            x, c = nelder_mead(lambda x: cost(apply(params, names, x), curves), x0,
                               [f[2] for f in free], [f[3] for f in free], evals=args.evals)
            params = apply(params, names, x)
            print(f"  {group}: " + ", ".join(f"{n} = {v:.4g}" for n, v in zip(names, x)) + f"  (cost {c:.5f})")
        print(f"  torque_scale_override = {tuple(round(v, 5) for v in params.torque_scale)}")
        print(f"  rate_d = {tuple(round(v, 6) for v in params.rate_d)}, rate_out_lpf_hz = {params.rate_out_lpf_hz}, "
              f"command_delay = {params.command_delay:.4f}, motor_time_constant = {params.motor_time_constant:.4f}")
        print(f"  sensors: {wander_numbers(data)}")
        print(f"  {'axis':5} {'amp':>4} | {'metric':9} {'stack':>7} {'(spread)':>9} {'preset':>7}")
        for axn, amp, mm, pm, rec in metrics_table(params, data):
            for k in ("delay", "t50", "rise_time", "overshoot"):
                spread = rec[k]["std"]
                print(f"  {axn:5} {amp:4g} | {k:9} {mm[k]:7.4f} {spread if spread is not None else float('nan'):9.4f} {pm[k]:7.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
