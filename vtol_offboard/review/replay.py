"""Re-run ``ObserverFreeController`` on a recorded flight and compare with what was commanded.

Inputs, per recorded HIGHRES_IMU sample (in arrival order = file order; float fields restored to the exact
float32 the message carried): b2 = (xacc, yacc, zacc), b1 =
(xmag, ymag, zmag); p, v = the latest LOCAL_POSITION_NED received before it; but where the
daemon's recorded step holds p, v, b1, b2 (what it really fed the law, after its own source
selection and filtering) those are used; p_ref and dt from
the recorded ``/controller/state`` step that used this sample (matched by ``imu_time_usec``),
else dt from the IMU's own ``time_usec``.  The replayed controller starts at the first recorded step
with v_hat = that step's recorded v (the daemon creates its controller with v_hat0 = v).  With the recorded gains the replay reproduces the
recorded commands up to the float32 rounding of the MAVLink fields (a check of the recording);
with other gains it shows how the commands would have differed, open loop: the vehicle's
response to the different commands is of course not in the log.

Gains: ``--config`` (``vtol_offboard.config.load``) or flags; by default the ones recorded in
the log's metadata ("gains", or parsed from the daemon's "config" text), else the defaults.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass

import numpy as np

from ..gains import Gains

IMU = "/mavlink/in/HIGHRES_IMU"
POS = "/mavlink/in/LOCAL_POSITION_NED"
STATE = "/controller/state"


@dataclass
class ReplayResult:
    gains: Gains
    r1: tuple
    steps: int
    matched: int
    rejected: int
    t: np.ndarray              # s, replayed steps that matched a recorded one
    u_t_recorded: np.ndarray
    u_t_replayed: np.ndarray
    omega_recorded: np.ndarray
    omega_replayed: np.ndarray

    def summary(self) -> dict:
        du = self.u_t_replayed - self.u_t_recorded
        dw = self.omega_replayed - self.omega_recorded

        def stats(x):
            x = x[np.isfinite(x)]
            return {"rms": float(np.sqrt(np.mean(x * x))) if x.size else None,
                    "max_abs": float(np.max(np.abs(x))) if x.size else None}

        return {"gains": self.gains.__dict__, "r1": list(self.r1), "replayed_steps": self.steps,
                "matched_steps": self.matched, "rejected_samples": self.rejected,
                "u_t_diff_mps2": stats(du),
                "omega_diff_rad_s": {axis: stats(dw[:, i]) for i, axis in enumerate("pqr")}}

    def describe(self) -> str:
        s = self.summary()
        g = ", ".join(f"{k}={v:g}" for k, v in s["gains"].items())
        lines = [f"Replay with {g}; r1 = ({', '.join(f'{c:.3f}' for c in self.r1)})",
                 f"  {self.steps} steps replayed, {self.matched} matched to recorded steps, "
                 f"{self.rejected} samples rejected by the law"]
        u = s["u_t_diff_mps2"]
        if u["rms"] is not None:
            lines.append(f"  thrust u_t   differs by RMS {u['rms']:.4g} m/s^2, max {u['max_abs']:.4g} m/s^2")
            for axis, v in s["omega_diff_rad_s"].items():
                lines.append(f"  body rate {axis}  differs by RMS {math.degrees(v['rms']):.4g} deg/s, "
                             f"max {math.degrees(v['max_abs']):.4g} deg/s")
        return "\n".join(lines)


_GAINS_RE = re.compile(r"Gains\(([^)]*)\)")
_VECTOR_RE = re.compile(r"MagConfig\(vector=\(([^)]*)\)")


# what a log recorded before a gain existed was flown without it: the paper's law
_PAPER_DEFAULTS = {"ki": 0.0, "gamma2_floor": 1.0, "gamma_heading": 0.0}


def recorded_gains(log) -> Gains | None:
    """The gains the flight was flown with, from the log's metadata, if recorded (a gain the
    log does not name did not exist yet: the paper's law, ``_PAPER_DEFAULTS``)."""
    meta = log.metadata.get("vtol-offboard", {})
    raw = meta.get("gains")
    if raw:
        try:
            d = dict(_PAPER_DEFAULTS, **json.loads(raw))
            return Gains(**{k: float(d[k]) for k in Gains.__dataclass_fields__ if k in d})
        except (ValueError, TypeError, KeyError):
            pass
    m = _GAINS_RE.search(meta.get("config", ""))
    if m:
        try:
            kv = dict(_PAPER_DEFAULTS, **dict(part.split("=") for part in m.group(1).replace(" ", "").split(",")))
            return Gains(**{k: float(v) for k, v in kv.items()})
        except (ValueError, TypeError):
            pass
    return None


def recorded_r1(log):
    meta = log.metadata.get("vtol-offboard", {})
    raw = meta.get("r1")
    if raw:
        try:
            v = json.loads(raw)
            if len(v) == 3:
                return tuple(float(c) for c in v)
        except (ValueError, TypeError):
            pass
    m = _VECTOR_RE.search(meta.get("config", ""))
    if m:
        try:
            v = tuple(float(c) for c in m.group(1).split(","))
            if len(v) == 3:
                return v
        except ValueError:
            pass
    return None


def replay(log, gains: Gains | None = None, r1=None) -> ReplayResult:
    from ..controller import InvalidMeasurement, ObserverFreeController

    log.require(IMU)
    log.require(POS)
    gains = gains or recorded_gains(log) or Gains()
    r1 = tuple(r1) if r1 is not None else (recorded_r1(log) or (0.2, 0.0, 0.45))
    ctrl = None  # made at the first recorded step: v_hat starts at that step's v, as the daemon's

    # recorded steps by the IMU sample they used
    rec_steps: dict[int, dict] = {}
    state_order = []
    if log.has(STATE):
        for t, row in zip(log.times[STATE], log.messages[STATE]):
            key = row.get("imu_time_usec")
            if key is not None:
                rec_steps[int(key)] = row
            state_order.append((int(t), row))

    # merge IMU and position streams in arrival order: the order they were recorded in, which
    # is the file's (log_time is the vehicle clock: equal for messages of one simulated step)
    def merged(topic, kind):
        order = log.order.get(topic)
        if order is None or len(order) != len(log.messages[topic]):   # a FlightLog built by hand
            order = log.times[topic]
        return [(int(o), kind, int(t), m) for o, t, m in zip(order, log.times[topic], log.messages[topic])]

    events = sorted(merged(POS, 0) + merged(IMU, 1), key=lambda e: (e[0], e[1]))
    p = v = None
    last_us = None
    p_ref = None
    si = 0
    out_t, ur, uu, wr, ww = [], [], [], [], []
    steps = rejected = 0
    t0 = log.t0_ns
    for _, kind, t_ns, m in events:
        if kind == 0:
            p = _f32(m["x"], m["y"], m["z"])
            v = _f32(m["vx"], m["vy"], m["vz"])
            continue
        us = int(m["time_usec"])
        rec = rec_steps.get(us)
        while si < len(state_order) and state_order[si][0] <= t_ns:
            if state_order[si][1].get("p_ref") is not None:
                p_ref = tuple(state_order[si][1]["p_ref"])
            si += 1
        if rec is not None and rec.get("p_ref") is not None:
            p_ref = tuple(rec["p_ref"])
        dt = rec.get("dt") if rec is not None else None
        if dt is None:
            dt = (us - last_us) * 1e-6 if last_us is not None else None
        last_us = us
        if p is None or p_ref is None or dt is None or (rec_steps and rec is None):
            continue  # the daemon did not step on this sample either
        b1 = _f32(m["xmag"], m["ymag"], m["zmag"])
        b2 = _f32(m["xacc"], m["yacc"], m["zacc"])
        sp, sv = p, v
        if rec is not None:  # the inputs the daemon used, when its step recorded them
            sp, sv = _vec3(rec.get("p")) or p, _vec3(rec.get("v")) or v
            b1, b2 = _vec3(rec.get("b1")) or b1, _vec3(rec.get("b2")) or b2
        if ctrl is None:
            ctrl = ObserverFreeController(gains=gains, r1=r1, v_hat0=sv if rec is not None else (0.0, 0.0, 0.0))
        ff = {}
        integrate = False
        chi = chi_dot = 0.0
        if rec is not None:   # the reference's derivatives, its heading and the integral flag the step used
            ff = {k: _vec3(rec.get(k)) for k in ("v_ref", "a_ref", "j_ref")}
            integrate = bool(rec.get("integrate"))
            chi, chi_dot = _f(rec.get("chi_ref") or 0.0), _f(rec.get("chi_dot_ref") or 0.0)
        try:
            cmd = ctrl.update(dt, sp, sv, b1, b2, p_ref, ff.get("v_ref"), ff.get("a_ref"), ff.get("j_ref"),
                              integrate=integrate, chi=chi, chi_dot=chi_dot)
        except InvalidMeasurement:
            rejected += 1
            continue
        steps += 1
        if rec is not None and rec.get("u_t") is not None and rec.get("omega") is not None:
            out_t.append((t_ns - t0) * 1e-9)
            ur.append(_f(rec["u_t"]))
            uu.append(cmd.thrust)
            wr.append([_f(c) for c in rec["omega"]])
            ww.append(cmd.body_rate)
    return ReplayResult(gains, r1, steps, len(out_t), rejected, np.asarray(out_t),
                        np.asarray(ur, float), np.asarray(uu, float),
                        np.asarray(wr, float).reshape(-1, 3), np.asarray(ww, float).reshape(-1, 3))


def _f32(*values) -> tuple:
    """MAVLink float fields are float32; the JSON holds 9 significant digits of them, which
    round back to the exact float32 (null -> nan)."""
    return tuple(float(np.float32(_f(x))) for x in values)


def _vec3(x):
    """A recorded 3-vector as floats, or None (absent, null, or holding a null)."""
    if x is None or len(x) != 3 or any(c is None for c in x):
        return None
    return (float(x[0]), float(x[1]), float(x[2]))


def _f(x) -> float:
    return float("nan") if x is None else float(x)


def plot_replay(result: ReplayResult, path: str) -> str:
    from .plots import _plt

    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(10, 8), sharex=True)
    axes[0].plot(result.t, result.u_t_recorded, lw=1.2, label="recorded")
    axes[0].plot(result.t, result.u_t_replayed, lw=1.0, ls="--", label="replayed")
    axes[0].set_ylabel("u_t [m/s^2]")
    axes[0].legend(fontsize=8)
    for i, axis in enumerate("pqr"):
        axes[i + 1].plot(result.t, np.degrees(result.omega_recorded[:, i]), lw=1.2)
        axes[i + 1].plot(result.t, np.degrees(result.omega_replayed[:, i]), lw=1.0, ls="--")
        axes[i + 1].set_ylabel(f"{axis} [deg/s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title("Recorded vs replayed commands (open loop)")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
