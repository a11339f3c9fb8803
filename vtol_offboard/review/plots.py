"""PNG plots of a flight (matplotlib, Agg backend, no display needed).

``write_plots(log, report, out_dir)`` writes, when the data is in the log:
  position.png   north / east / down against the reference, steps and settling marked
  path.png       top-down path (east right, north up) with the reference and the steps' targets
  thrust_rates.png  normalised thrust (saturation shaded) and commanded / measured body rates
  latency.png    histogram of the control-step latency with p50 / p99
  streams.png    message rate per stream over time (1 s bins): gaps show as dips
  eta_e.png      attitude error eta_e against the truth (HIL_STATE_QUATERNION)
and returns the paths written.
"""
from __future__ import annotations

import os

import numpy as np

from .report import flight_data


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str, written: list) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    written.append(path)


def write_plots(log, report: dict, out_dir: str) -> list[str]:
    plt = _plt()
    os.makedirs(out_dir, exist_ok=True)
    fd = flight_data(log)
    written: list[str] = []
    steps = report.get("steps", [])

    if len(fd.t_state):
        fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
        for i, (ax, name) in enumerate(zip(axes, ("north [m]", "east [m]", "down [m]"))):
            ax.plot(fd.t_state, fd.p_ref[:, i], "--", color="0.4", lw=1.2, label="reference p_ref")
            ax.plot(fd.t_state, fd.p[:, i], color="C0", lw=1.4, label="position p")
            for s in steps:
                ax.axvline(s["t_start"], color="C2", lw=0.8, alpha=0.6)
                if s["settling_time_s"] is not None:
                    ax.axvline(s["t_start"] + s["settling_time_s"], color="C3", lw=0.8, ls=":", alpha=0.8)
            ax.set_ylabel(name)
            ax.grid(alpha=0.3)
        axes[2].invert_yaxis()
        axes[0].legend(loc="best", fontsize=8)
        axes[0].set_title("Position vs reference (green: step start, red dotted: settled)")
        axes[-1].set_xlabel("time [s]")
        _save(fig, os.path.join(out_dir, "position.png"), written)
        plt.close(fig)

    p = fd.p if len(fd.p) else fd.pos
    if len(p):
        fig, ax = plt.subplots(figsize=(7, 7))
        if len(fd.p_ref):
            ax.plot(fd.p_ref[:, 1], fd.p_ref[:, 0], "--", color="0.4", lw=1.2, label="reference")
        ax.plot(p[:, 1], p[:, 0], color="C0", lw=1.5, label="path")
        ax.plot(p[0, 1], p[0, 0], "o", color="C2", label="start")
        ax.plot(p[-1, 1], p[-1, 0], "s", color="C3", label="end")
        for s in steps:
            ax.plot(s["target"][1], s["target"][0], "x", color="k", ms=9)
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        ax.set_title("Top-down path (x: step targets)")
        _save(fig, os.path.join(out_dir, "path.png"), written)
        plt.close(fig)

    if len(fd.t_state):
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
        a1.plot(fd.t_state, fd.thrust, color="C1", lw=1.2, label="normalised thrust")
        sat = np.nan_to_num(fd.sat_thrust) > 0.5
        if sat.any():
            a1.fill_between(fd.t_state, 0, 1, where=sat, color="C3", alpha=0.2, step="post",
                            label="saturated", transform=a1.get_xaxis_transform())
        a1.set_ylabel("thrust [0..1]")
        a1.grid(alpha=0.3)
        a1.legend(loc="best", fontsize=8)
        a1.set_title("Thrust and body rates")
        for i, (axis, col) in enumerate(zip("pqr", ("C0", "C1", "C2"))):
            a2.plot(fd.t_state, np.degrees(fd.omega[:, i]), color=col, lw=1.1, label=f"{axis} cmd")
            if len(fd.t_gyro):
                a2.plot(fd.t_gyro, np.degrees(fd.gyro[:, i]), color=col, lw=0.6, alpha=0.5, ls="--",
                        label=f"{axis} gyro")
        a2.set_ylabel("body rate [deg/s]")
        a2.set_xlabel("time [s]")
        a2.grid(alpha=0.3)
        a2.legend(loc="best", fontsize=7, ncol=3)
        _save(fig, os.path.join(out_dir, "thrust_rates.png"), written)
        plt.close(fig)

    lat = fd.latency[np.isfinite(fd.latency)] * 1e6 if len(fd.latency) else np.zeros(0)
    if lat.size:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        ax.hist(lat, bins=min(80, max(10, lat.size // 20)), color="C0", alpha=0.8)
        for q, col in ((50, "C2"), (99, "C3")):
            v = np.percentile(lat, q)
            ax.axvline(v, color=col, lw=1.5, label=f"p{q} = {v:.0f} us")
        ax.axvline(lat.max(), color="k", lw=1, ls=":", label=f"max = {lat.max():.0f} us")
        ax.set_xlabel("control-step latency [us]")
        ax.set_ylabel("steps")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        ax.set_title("Control-step latency (IMU sample in -> command out)")
        _save(fig, os.path.join(out_dir, "latency.png"), written)
        plt.close(fig)

    if fd.streams:
        fig, ax = plt.subplots(figsize=(12, 5))
        end = max(float(t[-1]) for t in fd.streams.values() if len(t))
        bins = np.arange(0.0, end + 1.0, 1.0)
        for topic, t in sorted(fd.streams.items(), key=lambda kv: -len(kv[1])):
            if len(t) < 5:
                continue
            counts, edges = np.histogram(t, bins=bins)
            ax.step(edges[:-1], counts, where="post", lw=1.1, label=topic.replace("/mavlink/", ""))
        ax.set_yscale("log")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("messages per second")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)  # beside the axes: no line hidden
        ax.set_title("Stream rates (1 s bins)")
        _save(fig, os.path.join(out_dir, "streams.png"), written)
        plt.close(fig)

    if len(fd.eta_e) and np.isfinite(fd.eta_e).any():
        fig, ax = plt.subplots(figsize=(10, 4))
        ax.plot(fd.t_state, np.abs(fd.eta_e), color="C4", lw=1.2)
        ax.set_ylim(min(0.0, float(np.nanmin(np.abs(fd.eta_e)))) - 0.02, 1.02)
        ax.set_ylabel("|eta_e|")
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        ax.set_title("Attitude error |eta_e| against the truth (1 = desired attitude reached)")
        _save(fig, os.path.join(out_dir, "eta_e.png"), written)
        plt.close(fig)
    return written
