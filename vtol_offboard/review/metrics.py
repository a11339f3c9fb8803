"""Flight metrics as pure functions: numpy arrays in, numbers (small dataclasses) out.

No I/O and no knowledge of the log format here, so each function is tested against values
known in closed form (``tests/test_review_metrics.py``).  Times are seconds, positions metres.

Definitions
- Settling time and final error are ``vtol_offboard.settling``'s (one definition for the
  daemon's summary and the review): a step is a *target window* (consecutive control steps
  with the same phase and target, as the daemon recorded them in /controller/state);
  ``window_metrics`` adds the tracking metrics below to each.
- For a log whose state has no target, a reference *step* starts when the reference p_ref
  leaves a value it held, and ends when the next one starts (or at the end of the flight); its
  target is where p_ref comes to rest.  A jump and a shaped ramp are both steps; movements
  smaller than ``min_step`` are not.  Its settling time is the same fold
  (``settling.Settling``): from the step's start to the first time after which |p - target|
  stays within the band max(band_frac * |step|, band_min) until the step ends; None if it never
  does.
- Position RMS / max error: of |p - p_ref| over the step (the tracking error of the law).
- Overshoot: the largest excursion of p beyond the target along the step's direction, in m and
  in % of the step size (0 when p never passes the target).
- Tilt: the angle between the body z axis and the NED down axis, acos(1 - 2 (x^2 + y^2)) for
  the body->NED quaternion (w, x, y, z).
- Saturation time: the sum of the sample intervals whose sample had the flag set.
- Stream gaps: a dropout is an interval longer than ``gap_factor`` times the median interval.
- MAVLink sequence loss: the number of sequence numbers skipped (mod 256) per sender.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..settling import BAND_FRAC, BAND_MIN_M, Settling, band_for


@dataclass(frozen=True)
class Step:
    t_start: float
    t_end: float
    start: tuple
    target: tuple

    @property
    def size(self) -> float:
        return float(np.linalg.norm(np.subtract(self.target, self.start)))


@dataclass(frozen=True)
class StepMetrics:
    t_start: float
    t_end: float
    start: tuple
    target: tuple
    size_m: float
    rms_error_m: float
    max_error_m: float
    settling_time_s: float | None
    overshoot_m: float
    overshoot_pct: float
    band_m: float
    final_error_m: float = float("nan")   # |p - target| at the step's last sample
    phase: str | None = None


@dataclass(frozen=True)
class StreamStats:
    count: int
    duration_s: float
    rate_hz: float
    median_interval_s: float
    max_gap_s: float
    dropouts: int
    time_in_dropouts_s: float


def rms(x) -> float:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def norm_rows(v) -> np.ndarray:
    return np.linalg.norm(np.asarray(v, dtype=float).reshape(len(v), -1), axis=1)


def reference_steps(t, p_ref, *, min_step: float = 0.2, still_speed: float = 1e-3) -> list[Step]:
    """The steps of a reference trajectory (see the module docstring)."""
    t = np.asarray(t, dtype=float)
    r = np.asarray(p_ref, dtype=float)
    n = len(t)
    if n < 2:
        return []
    ok = np.all(np.isfinite(r), axis=1)
    t, r = t[ok], r[ok]
    n = len(t)
    if n < 2:
        return []
    d = np.linalg.norm(np.diff(r, axis=0), axis=1)
    dt = np.maximum(np.diff(t), 1e-9)
    moving = (d / dt > still_speed) & (d > 1e-9)
    # movement runs: [i0, i1] intervals of sample indices where r changes from i to i+1
    runs = []
    i = 0
    while i < n - 1:
        if moving[i]:
            j = i
            while j + 1 < n - 1 and moving[j + 1]:
                j += 1
            runs.append((i, j + 1))  # r[i] before, r[j+1] after the movement
            i = j + 1
        else:
            i += 1
    # merge runs separated by short pauses? No: a pause is a hold, and a new step starts after it.
    steps = []
    for k, (a, b) in enumerate(runs):
        start, target = r[a], r[b]
        if np.linalg.norm(target - start) < min_step:
            continue
        t_end = t[runs[k + 1][0]] if k + 1 < len(runs) else t[-1]
        steps.append(Step(float(t[a]), float(t_end), tuple(map(float, start)), tuple(map(float, target))))
    # a small movement that was skipped still ends the previous step's window
    return steps


def settling_time(t, err, band: float, t_start: float) -> float | None:
    """Time from ``t_start`` until ``err`` enters ``band`` for good; None if it never does
    (``settling.Settling`` over the samples: the daemon's definition)."""
    s = Settling(t_start, band)
    for ti, ei in zip(np.asarray(t, dtype=float).tolist(), np.asarray(err, dtype=float).tolist()):
        s.update(ti, ei)
    return s.time_s


def _tracking(ps, rs, target, start, size):
    """RMS / max of |p - p_ref|, overshoot beyond the target along the step's direction."""
    e_track = np.linalg.norm(ps - rs, axis=1) if len(ps) else np.array([])
    direction = (target - np.asarray(start, dtype=float)) / size if size > 0 else np.zeros(3)
    beyond = (ps - target) @ direction if len(ps) else np.array([0.0])
    over = float(max(np.nanmax(beyond), 0.0)) if len(beyond) and np.isfinite(beyond).any() else 0.0
    finite = e_track[np.isfinite(e_track)]
    return rms(e_track), float(finite.max()) if finite.size else float("nan"), over


def step_metrics(t, p, p_ref, step: Step, *, band_frac: float = BAND_FRAC,
                 band_min: float = BAND_MIN_M) -> StepMetrics:
    """A reference step inferred from p_ref (logs without a recorded target)."""
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float)
    p_ref = np.asarray(p_ref, dtype=float)
    sel = (t >= step.t_start) & (t <= step.t_end)
    ts, ps, rs = t[sel], p[sel], p_ref[sel]
    target = np.asarray(step.target)
    size = step.size
    band = band_for(size, band_frac, band_min)
    e_target = np.linalg.norm(ps - target, axis=1) if len(ps) else np.array([])
    rms_e, max_e, over = _tracking(ps, rs, target, step.start, size)
    return StepMetrics(step.t_start, step.t_end, step.start, step.target, size, rms_e, max_e,
                       settling_time(ts, e_target, band, step.t_start), over,
                       100.0 * over / size if size > 0 else 0.0, band,
                       float(e_target[-1]) if len(e_target) else float("nan"))


def window_metrics(p, p_ref, w) -> StepMetrics:
    """A ``settling.TargetWindow`` (its settling time, band and final error as the daemon's
    definition has them) with the tracking metrics over its samples ``p``, ``p_ref`` (n, 3)."""
    ps, rs = np.asarray(p, dtype=float).reshape(-1, 3), np.asarray(p_ref, dtype=float).reshape(-1, 3)
    size = w.size_m
    rms_e, max_e, over = _tracking(ps, rs, np.asarray(w.target, dtype=float), w.start, size)
    return StepMetrics(w.t_start, w.t_end, tuple(w.start), tuple(w.target), size, rms_e, max_e,
                       w.settling_time_s, over, 100.0 * over / size if size > 0 else 0.0, w.band_m,
                       w.final_error_m, w.phase)


def tilt_rad(q_wxyz) -> np.ndarray:
    q = np.asarray(q_wxyz, dtype=float).reshape(-1, 4)
    n2 = np.sum(q * q, axis=1)
    c = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2) / np.where(n2 > 0, n2, np.nan)
    return np.arccos(np.clip(c, -1.0, 1.0))


def euler_tilt_rad(roll, pitch) -> np.ndarray:
    """Tilt from ATTITUDE's roll and pitch: cos(tilt) = cos(roll) cos(pitch)."""
    return np.arccos(np.clip(np.cos(np.asarray(roll, float)) * np.cos(np.asarray(pitch, float)), -1, 1))


def intervals(t) -> np.ndarray:
    """The interval each sample stands for: t[i+1] - t[i], the last one the median."""
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        return np.zeros(len(t))
    d = np.diff(t)
    return np.append(d, np.median(d))


def flag_time(t, flags) -> float:
    f = np.asarray(flags, dtype=float)
    f = np.where(np.isfinite(f), f, 0.0) > 0.5
    return float(np.sum(intervals(t)[f]))


def percentiles(x, qs=(50.0, 99.0)) -> dict:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    out = {f"p{q:g}": (float(np.percentile(x, q)) if x.size else float("nan")) for q in qs}
    out["max"] = float(x.max()) if x.size else float("nan")
    out["count"] = int(x.size)
    return out


def abs_extremes(v) -> list[float]:
    """max |v| per column."""
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:
        v = v[:, None]
    with np.errstate(all="ignore"):
        return [float(np.nanmax(np.abs(v[:, i]))) if np.isfinite(v[:, i]).any() else float("nan")
                for i in range(v.shape[1])]


def stream_stats(t, *, gap_factor: float = 3.0) -> StreamStats:
    t = np.sort(np.asarray(t, dtype=float))
    n = len(t)
    if n < 2:
        return StreamStats(n, 0.0, float("nan"), float("nan"), float("nan"), 0, 0.0)
    d = np.diff(t)
    med = float(np.median(d))
    dur = float(t[-1] - t[0])
    gaps = d[d > gap_factor * med] if med > 0 else d[:0]
    return StreamStats(n, dur, (n - 1) / dur if dur > 0 else float("nan"), med, float(d.max()),
                       int(len(gaps)), float(np.sum(gaps - med)) if len(gaps) else 0.0)


def sequence_loss(seq) -> int | None:
    """Packets lost from one sender, from its 8-bit sequence numbers in arrival order; None when
    the sender does not number its packets (most consecutive packets carry the same number)."""
    s = np.asarray(seq, dtype=np.int64)
    if len(s) < 2:
        return 0
    d = np.diff(s)
    if np.count_nonzero(d == 0) > len(d) // 2:
        return None
    return int(np.sum((d - 1) % 256))


def mode_intervals(t, labels) -> list[tuple[float, float, str]]:
    """Consecutive runs of equal labels: (t_start, t_end, label)."""
    out: list[list] = []
    for ti, lab in zip(t, labels):
        if out and out[-1][2] == lab:
            out[-1][1] = float(ti)
        else:
            if out:
                out[-1][1] = float(ti)
            out.append([float(ti), float(ti), lab])
    return [tuple(x) for x in out]


def eta_e(q_wxyz, q_d_wxyz) -> np.ndarray:
    """Scalar part of Q (.) Q_d^-1: w wd + x xd + y yd + z zd (Roberts & Tayebi, section III-B)."""
    q = np.asarray(q_wxyz, dtype=float).reshape(-1, 4)
    qd = np.asarray(q_d_wxyz, dtype=float).reshape(-1, 4)
    return np.sum(q * qd, axis=1)


def finite_or_none(x):
    """JSON-friendly: nan/inf -> None, numpy scalars -> float."""
    if x is None:
        return None
    if isinstance(x, (list, tuple)):
        return [finite_or_none(v) for v in x]
    x = float(x)
    return x if math.isfinite(x) else None
