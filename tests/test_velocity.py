"""The velocity the law flies on (vtol_offboard/velocity.py): the complementary filter against
its transfer function, and its guards (off, jumps, the bound, gaps)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from vtol_offboard.velocity import ComplementaryVelocity, VelocityBlendConfig


def _feed(f, t, p, v):
    return np.array([f.update(ti, pi, vi) for ti, pi, vi in zip(t, p, v)])


def _stream(n=2000, dt=0.02, bias=lambda t: 0.0):
    """A vehicle moving on a smooth curve; the estimate's position is exact, its velocity is
    the true one plus ``bias(t)`` on the east axis."""
    t = np.arange(n) * dt
    p_true = np.stack([np.sin(0.3 * t), 0.5 * t, -5.0 + 0.2 * np.cos(0.7 * t)], axis=1)
    v_true = np.stack([0.3 * np.cos(0.3 * t), 0.5 + 0 * t, -0.14 * np.sin(0.7 * t)], axis=1)
    v_est = v_true.copy()
    v_est[:, 1] += np.array([bias(x) for x in t])
    return t, p_true, v_true, v_est


def test_off_is_the_estimate_velocity_to_the_bit():
    f = ComplementaryVelocity(VelocityBlendConfig(omega=0.0))
    t, p, _, v = _stream(50, bias=lambda t: 0.3)
    out = _feed(f, t, p, v)
    assert np.array_equal(out, v)


def test_a_consistent_estimate_passes_unchanged():
    """When the velocity is what moves the position, the correction stays at the discretisation
    error of the trapezoid-free prediction (sub-mm/s)."""
    f = ComplementaryVelocity()
    t, p, v_true, v = _stream(3000, dt=0.004)
    out = _feed(f, t, p, v)
    assert np.max(np.abs(out[100:] - v_true[100:])) < 2e-3


def test_a_velocity_bias_is_removed_as_the_second_order_step_response():
    """A 0.3 m/s bias appearing at t = 0: c(t) = -0.3 (1 - step response of
    k_b / (s^2 + k_a s + k_b)), with k_b = omega^2, k_a = 2 zeta omega."""
    cfg = VelocityBlendConfig(omega=3.0, zeta=0.7, c_dead=0.0)   # the linear filter
    dt = 0.001
    f = ComplementaryVelocity(cfg)
    t, p, v_true, v = _stream(4000, dt=dt, bias=lambda t: 0.3)
    out = _feed(f, t, p, v)
    w, z = cfg.omega, cfg.zeta
    wd = w * math.sqrt(1 - z * z)
    step = 1 - np.exp(-z * w * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t))
    expected_err = 0.3 * (1 - step)            # what is left of the bias in v
    err = out[:, 1] - v_true[:, 1]
    assert np.max(np.abs(err - expected_err)) < 0.01 * 0.3 + 2e-3
    assert abs(err[-1]) < 1e-3                 # after 4 s: gone


def test_a_wandering_bias_is_attenuated_as_the_high_pass_says():
    """The part of a sinusoidal bias left in v is |(s^2 + k_a s) / (s^2 + k_a s + k_b)| of it:
    at 0.25 rad/s (PX4 SIH's ~4 s correlation) about 12 %."""
    cfg = VelocityBlendConfig(c_dead=0.0)
    w_b = 0.25
    f = ComplementaryVelocity(cfg)
    t, p, v_true, v = _stream(20000, dt=0.02, bias=lambda t: 0.3 * math.sin(w_b * t))
    err = _feed(f, t, p, v)[:, 1] - v_true[:, 1]
    s = 1j * w_b
    k_a, k_b = 2 * cfg.zeta * cfg.omega, cfg.omega ** 2
    gain = abs((s * s + k_a * s) / (s * s + k_a * s + k_b))
    amp = np.max(np.abs(err[len(err) // 2:]))
    assert amp == pytest.approx(0.3 * gain, rel=0.05)
    assert 0.10 < gain < 0.13


@pytest.mark.parametrize("bias,left", [(0.03, 0.03), (-0.03, -0.03), (0.3, 0.05), (-0.3, -0.05)])
def test_the_deadband_leaves_a_small_disagreement_and_caps_what_is_left_of_a_large_one(bias, left):
    """c_dead = 0.05 m/s: only the part of the correction beyond it acts (per axis), so a
    3 cm/s disagreement stays in v and a 0.3 m/s one leaves 5 cm/s."""
    f = ComplementaryVelocity(VelocityBlendConfig(c_dead=0.05))
    t, p, v_true, v = _stream(1000, bias=lambda t: bias)
    out = _feed(f, t, p, v)
    assert out[-1, 1] - v_true[-1, 1] == pytest.approx(left, abs=1e-3)
    assert np.max(np.abs(out[-1, [0, 2]] - v_true[-1, [0, 2]])) < 2e-3


def test_a_position_jump_reanchors_without_a_velocity_jump():
    f = ComplementaryVelocity()
    t, p, v_true, v = _stream(500)
    p = p.copy()
    p[300:, 0] += 20.0                         # a GPS glitch passed to the position only
    out = _feed(f, t, p, v)
    assert f.reanchors == 1
    assert np.max(np.abs(out - v_true)) < 2e-3


def test_the_correction_is_bounded():
    f = ComplementaryVelocity(VelocityBlendConfig(c_max=1.0))
    t, p, _, v = _stream(1000, bias=lambda t: 3.0)
    _feed(f, t, p, v)
    assert math.hypot(*f.correction) == pytest.approx(1.0, abs=1e-9)


def test_a_gap_restarts_the_correction():
    f = ComplementaryVelocity()
    t, p, _, v = _stream(400, bias=lambda t: 0.3)
    _feed(f, t, p, v)
    assert abs(f.correction[1] + 0.3) < 0.01
    f.update(t[-1] + 1.0, p[-1], v[-1])        # 1 s without a position sample
    assert f.correction == (0.0, 0.0, 0.0)


def test_a_non_finite_sample_passes_through_and_leaves_the_state_alone():
    f = ComplementaryVelocity()
    t, p, _, v = _stream(400, bias=lambda t: 0.3)
    _feed(f, t[:300], p[:300], v[:300])
    c = f.correction
    out = f.update(t[300], (math.nan, 0.0, 0.0), v[300])
    assert out == tuple(v[300])
    assert f.correction == c and all(math.isfinite(x) for x in c)
    nxt = f.update(t[301], p[301], v[301])
    assert all(math.isfinite(x) for x in nxt)


# ------------------------------------------------------------------ in closed loop, both ways
def _mean_hold_errors(vehicle, omega, seeds=(0, 1, 2)):
    from bench.velocity_blend import hold_errors
    true50, _, est50 = np.mean([hold_errors(vehicle, omega, s) for s in seeds], axis=0)
    return true50, est50


def test_on_the_px4_sih_preset_the_blend_halves_the_hold_error_on_the_estimate():
    """px4-sih reproduces PX4 SIH's estimate, whose velocity disagrees with its own position
    (docs/real_stacks.md).  The product's per-sample path, 30 s from 3.6 m off, last 15 s,
    seeds 0-2: with the estimate's velocity as it is the law holds p50 0.37 m off on the
    estimate; with the default blend 0.18 m (and the truth moves closer too)."""
    true_off, est_off = _mean_hold_errors("px4-sih", 0.0)
    true_on, est_on = _mean_hold_errors("px4-sih", VelocityBlendConfig().omega)
    assert est_off > 0.3
    assert est_on < 0.6 * est_off and est_on < 0.25, (est_on, est_off)
    assert true_on < true_off, (true_on, true_off)


def test_on_the_iris_the_deadband_keeps_the_true_hold_error():
    """The iris estimate's velocity is nearly exact and its position carries smoothed GPS noise;
    following that position more closely would move the true vehicle more.  The deadband keeps
    the true error where it was (p50 0.072 against 0.069 m, seeds 0-2)."""
    true_off, _ = _mean_hold_errors("iris", 0.0)
    true_on, _ = _mean_hold_errors("iris", VelocityBlendConfig().omega)
    assert true_on <= 1.1 * true_off, (true_on, true_off)
