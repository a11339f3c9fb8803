"""The one definition of settling time and final error (vtol_offboard/settling.py), against
closed forms, and the review's array function against the daemon's streaming meter."""
from __future__ import annotations

import math

import numpy as np
import pytest

from vtol_offboard import settling as S
from vtol_offboard.review import metrics as M

HZ = 250


def first_order_flight(segments, tau=0.5):
    """Control steps (t, p, target, phase) of a vehicle answering each target as a first-order
    lag in position (time constant tau) along the straight line from where it was."""
    rows, p, t = [], np.zeros(3), 0.0
    for phase, target, length in segments:
        start, target = p.copy(), np.asarray(target, float)
        for k in range(int(round(length * HZ))):
            s = k / HZ
            p = target + (start - target) * math.exp(-s / tau)
            rows.append((t, tuple(p), tuple(target), phase))
            t += 1 / HZ
    return rows


def test_settling_of_a_first_order_step_is_tau_ln_of_size_over_band():
    size, tau = 10.0, 0.5
    rows = first_order_flight([("mission", (size, 0, 0), 8.0)], tau=tau)
    m = S.SettlingMeter()
    for r in rows:
        m.update(*r)
    (w,) = m.windows()
    assert w.size_m == pytest.approx(size) and w.band_m == pytest.approx(0.2)   # 2 % of 10 m
    # |p - target| = size exp(-s / tau) <= band  <=>  s >= tau ln(size / band): the first sample after
    assert w.settling_time_s == pytest.approx(tau * math.log(size / 0.2), abs=1 / HZ)
    assert w.final_error_m == pytest.approx(size * math.exp(-(8.0 - 1 / HZ) / tau), rel=1e-6)
    assert w.steps == len(rows) and w.t_end == pytest.approx(rows[-1][0])


def test_small_steps_use_the_minimum_band_and_never_settling_is_none():
    rows = first_order_flight([("takeoff", (0, 0, -1.0), 3.0)], tau=0.5)
    m = S.SettlingMeter(band_min=0.3)
    for r in rows:
        m.update(*r)
    (w,) = m.windows()
    assert w.band_m == 0.3
    assert w.settling_time_s == pytest.approx(0.5 * math.log(1.0 / 0.3), abs=1 / HZ)
    # a vehicle that is still outside the band at the window's end has not settled, even if it
    # was inside for a while before
    m = S.SettlingMeter()
    for k, e in enumerate([1.0, 0.05, 0.05, 0.05, 1.0]):
        m.update(k * 0.004, (e, 0.0, 0.0), (0.0, 0.0, 0.0), "mission")
    assert m.windows()[0].settling_time_s is None
    # nan counts as outside
    m = S.SettlingMeter()
    for k, e in enumerate([0.0, 0.0, math.nan]):
        m.update(k * 0.004, (e, 0.0, 0.0), (0.0, 0.0, 0.0), "mission")
    assert m.windows()[0].settling_time_s is None


def test_windows_follow_the_target_and_the_final_error_is_the_last_holds():
    rows = first_order_flight([("takeoff", (0, 0, -5), 6.0), ("mission", (0, 0, -5.0001), 2.0),
                               ("mission", (10, 5, -8), 12.0), ("land", (10, 5, 0.3), 1.0)])
    # the sequencer enters "mission" a tick before it sets the first waypoint: no window of its own
    rows[6 * HZ - 1] = rows[6 * HZ - 1][:3] + ("mission",)
    m = S.SettlingMeter()
    for r in rows:
        m.update(*r)
    ws = m.windows()
    assert [w.phase for w in ws] == ["takeoff", "mission", "mission", "land"]
    assert [w.steps for w in ws] == [6 * HZ, 2 * HZ, 12 * HZ, 1 * HZ]
    summary = S.summary(ws)
    assert summary["settle_times_s"] == [ws[1].settling_time_s, ws[2].settling_time_s]
    assert ws[2].settling_time_s == pytest.approx(0.5 * math.log(ws[2].size_m / ws[2].band_m), abs=1 / HZ)
    # final error: the last mission/hold window's last step, not the landing's
    assert summary["final_error_m"] == ws[2].final_error_m
    assert ws[3].final_error_m > 0.1
    assert S.final_error(ws[:1]) is None                 # never reached the mission
    no_phase = [S.TargetWindow(None, (0, 0, 0), (0, 0, 0), 0, 1, 0, 0.2, 0.0, 0.05, 2)]
    assert S.final_error(no_phase) == 0.05               # a log that records no phase: the last window


def test_review_array_function_is_the_meters_fold():
    rng = np.random.default_rng(3)
    t = np.arange(0, 5, 1 / HZ)
    err = np.abs(0.3 * np.exp(-t) + 0.02 * rng.standard_normal(len(t)))
    for band in (0.05, 0.1, 0.3, 1.0, 0.0):
        s = S.Settling(0.5, band)
        for ti, ei in zip(t, err):
            s.update(ti, ei)
        # the offline function of the review (arrays) and the online fold give the same number
        assert M.settling_time(t, err, band, 0.5) == s.time_s
        inside = err <= band
        if inside[-1]:
            last_out = np.flatnonzero(~inside)
            t_in = t[last_out[-1] + 1] if len(last_out) else t[0]
            assert s.time_s == pytest.approx(max(t_in - 0.5, 0.0))
        else:
            assert s.time_s is None
