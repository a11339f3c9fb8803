"""System identification of a flight stack below the offboard interface: the pure part.

The same functions measure a real stack's recording (``bench/identify_real.py``) and the
in-repo plant (``tests/test_presets_real.py``), so "the preset matches the stack" compares
like with like.  No I/O, no wall clock: arrays in, numbers out; the plant experiments run
the plant on its own simulation time.

Definitions (used for both):

* **Body-rate step** of amplitude A on one axis, from a steady hover at zero rate.  The
  response y(t) is the measured body rate on that axis minus its mean over the 0.1 s before the
  step, divided by A (so 1.0 = tracked).  t = 0 is when the command left the companion (real
  stack) or was given to the plant (``set_command``).
  - ``final``: mean of y over the last 30 % of the step window (the value it settles to);
  - ``t10``, ``t50``, ``t90``: first crossing of 10/50/90 % of ``final`` (linear interpolation,
    on a 12 ms centred moving average: gyro noise);
  - ``rise_time`` = t90 - t10;
  - ``delay``: apparent dead time: the dead time d of the first-order-plus-dead-time curve
    1 - exp(-(t - d) / tau) that fits the rise (t <= t90) best.  For a lag behind a pure
    delay it is the delay; for the real loops it is "how long nothing happens", what a
    controller's phase margin pays;
  - ``overshoot``: max(y) / final - 1 over the step window (0 when it never exceeds final);
  - ``settling``: last time |y - final| > 10 % of final (10 %, not 2 %: gyro noise).
* **Thrust step** from hover to a level c (zero body rates): the body-z specific force
  a(t) = -acc_z.  ``accel`` = mean of a over the part of the step after the rotor lag
  (from ``settle_s`` to the end), corrected for the vertical drag the climb or sink adds
  (fitted jointly over all levels, see ``fit_thrust_steps``).  ``lag_tau``: first-order time
  constant fitted to the normalised rise of a(t), with a pure delay.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

GRAVITY = 9.80665
AXES = ("roll", "pitch", "yaw")


# ---- step responses --------------------------------------------------------------------------
@dataclass(frozen=True)
class StepMetrics:
    final: float
    t10: float
    t50: float
    t90: float
    rise_time: float
    delay: float
    overshoot: float
    settling: float

    def as_dict(self) -> dict:
        return {k: (None if (v is None or not math.isfinite(v)) else round(float(v), 5))
                for k, v in self.__dict__.items()}


def _first_crossing(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time y rises through ``level`` (linear interpolation), NaN if never."""
    above = np.nonzero(y >= level)[0]
    if above.size == 0:
        return math.nan
    i = int(above[0])
    if i == 0:
        return float(t[0])
    y0, y1 = y[i - 1], y[i]
    f = (level - y0) / (y1 - y0) if y1 != y0 else 0.0
    return float(t[i - 1] + f * (t[i] - t[i - 1]))


def smooth(t: np.ndarray, y: np.ndarray, span_s: float) -> np.ndarray:
    """Centred moving average over about ``span_s`` seconds (an odd number of samples; the
    window shrinks at the ends instead of padding, so the ends are not pulled toward 0)."""
    if t.size < 3 or span_s <= 0.0:
        return y
    dt = float(np.median(np.diff(t)))
    h = max(0, int(round(span_s / dt / 2.0)))
    if h == 0:
        return y
    c = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(y.size)
    lo = np.maximum(0, i - h)
    hi = np.minimum(y.size, i + h + 1)
    return (c[hi] - c[lo]) / (hi - lo)


SMOOTH_S = 0.012   # s: the moving average before crossings, slope and peak (gyro noise)


_DEAD = np.arange(0.0, 0.2005, 0.001)                 # s: candidate dead times
_TAU = np.geomspace(0.002, 1.0, 60)                  # s: candidate time constants


def dead_time(t: np.ndarray, y: np.ndarray, t_end: float) -> float:
    """Dead time d of the first-order-plus-dead-time curve 1 - exp(-(t - d) / tau) (0 before d)
    that fits y(t) best (least squares, grid search) over the rise, t in [0, t_end]."""
    m = (t >= 0.0) & (t <= t_end)
    tt, yy = t[m], y[m]
    if tt.size < 3:
        return math.nan
    x = np.clip(tt[None, None, :] - _DEAD[:, None, None], 0.0, None) / _TAU[None, :, None]
    err = np.sum((yy[None, None, :] - (1.0 - np.exp(-x))) ** 2, axis=2)
    i, _ = np.unravel_index(int(np.argmin(err)), err.shape)
    return float(_DEAD[i])


def step_metrics(t: Sequence[float], y: Sequence[float], window: float,
                 smooth_s: float = SMOOTH_S) -> StepMetrics:
    """Metrics of a normalised step response y(t) (t = 0 at the step), over [0, window].

    Crossings, the dead-time fit and the peak are taken on a ``smooth_s`` moving average
    (gyro noise would otherwise fire the 10 % crossing early); ``final`` on the raw samples.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    keep = (t >= 0.0) & (t <= window)
    t, y = t[keep], y[keep]
    nan = math.nan
    if t.size < 8:
        return StepMetrics(nan, nan, nan, nan, nan, nan, nan, nan)
    final = float(np.mean(y[t >= 0.7 * window]))
    if not final > 0.05:
        return StepMetrics(final, nan, nan, nan, nan, nan, nan, nan)
    yn = smooth(t, y / final, smooth_s)
    t10 = _first_crossing(t, yn, 0.1)
    t50 = _first_crossing(t, yn, 0.5)
    t90 = _first_crossing(t, yn, 0.9)
    delay = dead_time(t, yn, t90 if math.isfinite(t90) else window)
    overshoot = max(0.0, float(np.max(yn)) - 1.0)
    out = np.nonzero(np.abs(yn - 1.0) > 0.1)[0]
    settling = float(t[out[-1]]) if out.size else 0.0
    return StepMetrics(final, t10, t50, t90, t90 - t10, delay, overshoot, settling)


def normalised_segment(t: Sequence[float], y: Sequence[float], t_step: float, amplitude: float,
                       window: float, pre: float = 0.1) -> Tuple[np.ndarray, np.ndarray]:
    """(t - t_step, (y - baseline) / amplitude) over [-pre, window]; baseline = mean before."""
    t = np.asarray(t, dtype=float) - t_step
    y = np.asarray(y, dtype=float)
    before = (t >= -pre) & (t < 0.0)
    base = float(np.mean(y[before])) if np.any(before) else 0.0
    keep = (t >= -pre) & (t <= window)
    return t[keep], (y[keep] - base) / amplitude


def mean_response(segments: Sequence[Tuple[np.ndarray, np.ndarray]], window: float,
                  dt: float = 0.002, pre: float = 0.05) -> Tuple[np.ndarray, np.ndarray]:
    """Average of normalised segments on a common grid (linear interpolation)."""
    grid = np.arange(-pre, window + 1e-9, dt)
    ys = [np.interp(grid, ts, ys_) for ts, ys_ in segments if len(ts) > 3]
    if not ys:
        return grid, np.full_like(grid, np.nan)
    return grid, np.mean(ys, axis=0)


def summarise(values: Sequence[float]) -> dict:
    """mean / std / min / max / n of the finite values (None where there are none)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {"mean": round(float(v.mean()), 5), "std": round(float(v.std()), 5),
            "min": round(float(v.min()), 5), "max": round(float(v.max()), 5), "n": int(v.size)}


# ---- thrust curve ---------------------------------------------------------------------------
def expo_curve(x, expo: float):
    """ArduPilot's thrust curve shape: thrust fraction = (1 - e) x + e x^2 (x = actuator 0..1).

    AP_Motors_Thrust_Linearization::apply_thrust_curve_and_volt_scaling inverts it (with
    lift_max = 1): actuator = ((e - 1) + sqrt((1 - e)^2 + 4 e thrust)) / (2 e).
    """
    x = np.asarray(x, dtype=float)
    return (1.0 - expo) * x + expo * x * x


def thrust_model(c, hover: float, expo: float = 0.0, g: float = GRAVITY):
    """Specific force [m/s^2] at normalised thrust command c: g * f(c) / f(hover), f = expo_curve."""
    return g * expo_curve(c, expo) / expo_curve(hover, expo)


def fit_thrust_curve(levels: Sequence[float], accels: Sequence[float], g: float = GRAVITY) -> dict:
    """Least-squares fit of ``thrust_model`` (hover, expo) to measured (command, accel) pairs.

    Also reports a straight line through the origin (hover = g / slope) for comparison.
    """
    c = np.asarray(levels, dtype=float)
    a = np.asarray(accels, dtype=float)
    ok = np.isfinite(c) & np.isfinite(a)
    c, a = c[ok], a[ok]
    # a = k1 c + k2 c^2  (linear least squares), then hover and expo from k1, k2
    A = np.stack([c, c * c], axis=1)
    (k1, k2), *_ = np.linalg.lstsq(A, a, rcond=None)
    expo = k2 / (k1 + k2) if (k1 + k2) != 0 else 0.0
    scale = k1 + k2                       # a at c = 1
    # hover: f(h) = g / scale with f = expo_curve
    target = g / scale
    if abs(expo) < 1e-9:
        hover = target
    else:
        hover = ((expo - 1.0) + math.sqrt((1.0 - expo) ** 2 + 4.0 * expo * target)) / (2.0 * expo)
    pred = thrust_model(c, hover, expo, g)
    k_lin = float(np.dot(c, a) / np.dot(c, c))
    pred_lin = k_lin * c
    return {"hover": round(float(hover), 5), "expo": round(float(expo), 5),
            "accel_at_full_mps2": round(float(scale), 4),
            "rms_mps2": round(float(np.sqrt(np.mean((pred - a) ** 2))), 4),
            "linear_hover": round(float(g / k_lin), 5),
            "linear_rms_mps2": round(float(np.sqrt(np.mean((pred_lin - a) ** 2))), 4)}


def fit_thrust_steps(steps: Sequence[dict], settle_s: float) -> dict:
    """Steady specific force per thrust level, with the vertical drag fitted jointly.

    ``steps``: dicts with ``level`` (command), ``t`` (s from the step), ``a`` (body-z specific
    force, m/s^2, = -acc_z) and ``w`` (body-z velocity, m/s, down positive; zeros if unknown).
    Model over t >= settle_s: a = A_level + d w, with one drag coefficient d [1/s] for all
    levels (linear drag: a climbing vehicle, w < 0, feels less specific force along -z).
    Returns per-step A (drag-corrected), d, and the fit's residual.
    """
    rows, rhs, idx = [], [], []
    n = len(steps)
    for k, s in enumerate(steps):
        t = np.asarray(s["t"], float)
        m = t >= settle_s
        for a, w in zip(np.asarray(s["a"], float)[m], np.asarray(s["w"], float)[m]):
            r = [0.0] * (n + 1)
            r[k] = 1.0
            r[n] = w
            rows.append(r)
            rhs.append(a)
            idx.append(k)
    if not rows:
        return {"accel": [math.nan] * n, "drag_per_s": math.nan, "residual_mps2": math.nan}
    A = np.asarray(rows)
    b = np.asarray(rhs)
    has_w = np.any(np.abs(A[:, n]) > 1e-6)
    if not has_w:
        A = A[:, :n]
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    res = b - A @ x
    return {"accel": [float(v) for v in x[:n]], "drag_per_s": float(x[n]) if has_w else 0.0,
            "residual_mps2": float(np.std(res))}


def fit_first_order(t: Sequence[float], y: Sequence[float], t_max: float) -> dict:
    """Fit y = 1 - exp(-(t - d) / tau) for t > d (0 before) to a normalised rise, by grid search.

    Returns ``tau`` and ``delay`` [s] and the rms residual.
    """
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    m = (t >= 0.0) & (t <= t_max)
    t, y = t[m], y[m]
    best = (math.inf, math.nan, math.nan)
    if t.size < 5:
        return {"tau": math.nan, "delay": math.nan, "rms": math.nan}
    for d in np.arange(0.0, 0.08, 0.001):
        tt = np.clip(t - d, 0.0, None)
        for tau in np.arange(0.005, 0.3, 0.0025):
            r = y - (1.0 - np.exp(-tt / tau))
            e = float(np.mean(r * r))
            if e < best[0]:
                best = (e, tau, d)
    return {"tau": round(float(best[1]), 4), "delay": round(float(best[2]), 4),
            "rms": round(math.sqrt(best[0]), 4)}


# ---- stream timing --------------------------------------------------------------------------
def percentiles(x: Sequence[float], ps=(50, 90, 99)) -> dict:
    x = np.asarray(x, float)
    if x.size == 0:
        return {f"p{p}": None for p in ps} | {"max": None}
    out = {f"p{p}": round(float(np.percentile(x, p)), 3) for p in ps}
    out["max"] = round(float(np.max(x)), 3)
    return out


def gilbert_fit(kept_flags: Sequence[bool]) -> dict:
    """Two-state (Gilbert) loss model from a sequence of kept (True) / lost (False) samples.

    p = P(lost | previous kept), q = P(lost | previous lost); mean burst = 1 / (1 - q).
    """
    k = np.asarray(kept_flags, bool)
    if k.size < 2:
        return {"p_loss": 0.0, "p_stay_lost": 0.0, "loss_fraction": 0.0, "mean_burst": 0.0}
    prev, cur = k[:-1], k[1:]
    n_kept = int(np.sum(prev))
    n_lost = int(np.sum(~prev))
    p = float(np.sum(prev & ~cur) / n_kept) if n_kept else 0.0
    q = float(np.sum(~prev & ~cur) / n_lost) if n_lost else 0.0
    return {"p_loss": round(p, 6), "p_stay_lost": round(q, 4),
            "loss_fraction": round(float(np.mean(~k)), 6),
            "mean_burst": round(1.0 / (1.0 - q), 3) if q < 1.0 else math.inf}


def sample_timing(stamps_s: Sequence[float], nominal_hz: Optional[float] = None) -> dict:
    """Rate, dt percentiles [ms] and losses of a stream from its sample times (seconds).

    Lost samples: a dt of k nominal periods (rounded) means k - 1 samples were not sent; the
    nominal period is 1/nominal_hz, or the median dt when None.
    """
    s = np.asarray(stamps_s, float)
    if s.size < 3:
        return {"n": int(s.size)}
    dt = np.diff(s)
    period = 1.0 / nominal_hz if nominal_hz else float(np.median(dt))
    k = np.maximum(1, np.rint(dt / period)).astype(int)
    kept = []
    for ki in k:
        kept.extend([False] * (ki - 1))
        kept.append(True)
    span = float(s[-1] - s[0])
    return {"n": int(s.size), "span_s": round(span, 2), "rate_hz": round((s.size - 1) / span, 2),
            "nominal_period_ms": round(period * 1e3, 3),
            "dt_ms": percentiles(dt * 1e3), "dt_std_ms": round(float(np.std(dt) * 1e3), 3),
            "gaps_over_20ms": int(np.sum(dt > 0.020)), "gaps_over_50ms": int(np.sum(dt > 0.050)),
            "gaps_over_80ms": int(np.sum(dt > 0.080)), "losses": gilbert_fit(kept)}


# ---- estimate error -------------------------------------------------------------------------
def error_stats(t: Sequence[float], err: np.ndarray, smooth_s: float = 1.0) -> dict:
    """Noise and wander of an estimate error e(t) (N x 3): mean, std, a linear drift, the
    split into white noise (sample-to-sample) and wander (moving average over ``smooth_s``),
    and the 1/e correlation time of the wander."""
    t = np.asarray(t, float)
    e = np.asarray(err, float)
    out = {}
    if t.size < 20:
        return {"n": int(t.size)}
    for i, name in enumerate(("north", "east", "down")):
        x = e[:, i]
        slope = float(np.polyfit(t - t[0], x, 1)[0])
        d = np.diff(x)
        white = float(np.std(d[d != 0]) / math.sqrt(2.0)) if np.any(d != 0) else 0.0
        dtm = float(np.median(np.diff(t)))
        k = max(1, int(round(smooth_s / dtm)))
        if x.size > 2 * k:
            sm = np.convolve(x - x.mean(), np.ones(k) / k, mode="valid")
            wander = float(np.std(sm))
        else:
            wander = float(np.std(x))
        xc = x - x.mean()
        ac = np.correlate(xc, xc, mode="full")[xc.size - 1:]
        ac = ac / ac[0] if ac[0] > 0 else ac
        below = np.nonzero(ac < math.exp(-1.0))[0]
        corr = float(below[0] * dtm) if below.size else float(t[-1] - t[0])
        out[name] = {"mean": round(float(x.mean()), 4), "std": round(float(x.std()), 4),
                     "drift_per_min": round(slope * 60.0, 4), "white_std": round(white, 5),
                     "wander_std": round(wander, 4), "corr_time_s": round(corr, 2),
                     "p95_abs": round(float(np.percentile(np.abs(x), 95)), 4)}
    h = np.hypot(e[:, 0], e[:, 1])
    out["horizontal"] = {"p50": round(float(np.percentile(h, 50)), 4),
                         "p95": round(float(np.percentile(h, 95)), 4)}
    out["samples"] = int(t.size)
    out["span_s"] = round(float(t[-1] - t[0]), 1)
    return out


# ---- the same experiments on the in-repo plant ----------------------------------------------
def plant_rate_step(params, axis: int, amplitude: float, window: float = 0.4,
                    pre: float = 0.3, dt: float = 0.001, sample_hz: float = 1000.0,
                    filtered: bool = False):
    """Fly a body-rate step on the pure plant from trimmed hover: (t, rate on ``axis``).

    t = 0 at the ``set_command`` of the step; samples every 1/sample_hz s from 0.  The rate is
    the true one, or with ``filtered`` the one the rate loop sees (``Plant.omega_filtered``:
    what ArduPilot's HIGHRES_IMU reports).
    """
    from .plant import Plant, PlantState

    plant = Plant(params, state=PlantState(p=(0.0, 0.0, -50.0)), dt=dt)
    hover = params.hover_thrust
    plant.set_command((0.0, 0.0, 0.0), hover)
    per = max(1, int(round(1.0 / (sample_hz * dt))))
    ts, ys = [], []
    n_pre = int(round(pre / dt))
    plant.step_n(n_pre)
    cmd = [0.0, 0.0, 0.0]
    cmd[axis] = amplitude
    t0 = plant.t
    read = (lambda: plant.omega_filtered[axis]) if filtered else (lambda: plant.omega[axis])
    ts.append(plant.t - t0)
    ys.append(read())
    plant.set_command(tuple(cmd), hover)
    for _ in range(int(round(window / (per * dt)))):
        plant.step_n(per)
        ts.append(plant.t - t0)
        ys.append(read())
    return np.asarray(ts), np.asarray(ys)


def plant_step_metrics(params, axis: int, amplitude: float, window: float = 0.4,
                       filtered: bool = False, sample_hz: float = 250.0) -> StepMetrics:
    """``step_metrics`` of ``plant_rate_step`` (sampled like the stacks' 250 Hz HIGHRES_IMU)."""
    t, y = plant_rate_step(params, axis, amplitude, window, sample_hz=sample_hz, filtered=filtered)
    return step_metrics(t, y / amplitude, window)


def plant_thrust_step(params, level: float, duration: float = 0.4, dt: float = 0.001,
                      acc_lpf_hz: float = 0.0):
    """Thrust step from hover to ``level`` on the pure plant: (t, -acc_z body, w body-z vel).

    ``acc_lpf_hz``: the accelerometer's 2-pole low-pass, as the stack reports it (ArduPilot's
    INS_ACCEL_FILTER; SensorParams.acc_lpf_hz).
    """
    from .plant import Plant, PlantState, _butter2

    plant = Plant(params, state=PlantState(p=(0.0, 0.0, -50.0)), dt=dt)
    plant.set_command((0.0, 0.0, 0.0), params.hover_thrust)
    plant.step_n(200)
    t0 = plant.t
    plant.set_command((0.0, 0.0, 0.0), level)
    b0, b1, b2, a1, a2 = _butter2(acc_lpf_hz, dt)
    d1 = d2 = -plant.specific_force[2] / (1.0 + a1 + a2)
    ts, a, w = [], [], []
    for _ in range(int(round(duration / dt))):
        plant.step_n(1)
        ts.append(plant.t - t0)
        d0 = -plant.specific_force[2] - a1 * d1 - a2 * d2
        a.append(b0 * d0 + b1 * d1 + b2 * d2)
        d2, d1 = d1, d0
        w.append(plant.v[2])
    return np.asarray(ts), np.asarray(a), np.asarray(w)


def plant_thrust_experiment(params, levels: Sequence[float], acc_lpf_hz: float = 0.0,
                            settle_s: float = 0.2, duration: float = 0.4) -> dict:
    """The recorded thrust experiment on the plant: steady, drag-corrected specific force per
    level (``fit_thrust_steps``), the curve fit and the lag fit, as bench/identify_real.py
    analyses a stack."""
    steps, raw = [], []
    a0 = GRAVITY
    for c in levels:
        t, a, w = plant_thrust_step(params, c, duration, acc_lpf_hz=acc_lpf_hz)
        steps.append({"level": c, "t": t, "a": a, "w": w})
    fit = fit_thrust_steps(steps, settle_s)
    d = fit["drag_per_s"]
    segs = [(s["t"], (s["a"] - d * s["w"] - a0) / (A - a0))
            for s, A in zip(steps, fit["accel"]) if abs(A - a0) > 2.0]
    g, ym = mean_response(segs, 0.35, dt=0.002)
    return {"levels": list(levels), "accel_mps2": fit["accel"], "vertical_drag_per_s": d,
            "fit": fit_thrust_curve(list(levels) + [0.0], list(fit["accel"]) + [0.0]),
            "lag": fit_first_order(g, ym, 0.15)}
