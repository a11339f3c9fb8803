"""Issue 19 item 4: recovery from any attitude at the product's gains (docs/gains.md, campaign 4).

Far from the reference kp, kv grow to kp_far, kv_far (26u) and the integral is tapered off with
the speed error (26u'); near the reference the law is what it was (tests/test_controller_equations.py
holds that to the last bit).  Here the product's per-sample path (``certify`` "product": the
learned thrust map, the integral as the daemon gates it) flies seeded starts that begin upside
down or nearly (initial tilt > 135 deg), |e_p| <= 20 m, |v| <= 5 m/s, 40 s at most, on the iris
plant with its PX4 rate loop, rotor lag, drag and sensor noise.  Seeded; no wall-clock assertions.
"""
import math
import statistics

import pytest

from sitl_stub.closed_loop import random_scenario
from vtol_offboard.certify import CaseSpec, run_case
from vtol_offboard.gains import Gains

MAX_POS, MAX_SPEED, DURATION = 20.0, 5.0, 40.0


def _tilt_deg(seed):
    w, x, y, z = random_scenario(seed, max_pos_error=MAX_POS, max_speed=MAX_SPEED).quat0
    return math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y)))))


# the first 12 seeds of the product Monte Carlo's (bench control, run_campaign) that start > 135 deg tilted
UPSIDE_DOWN = [s for s in range(200) if _tilt_deg(s) > 135.0][:12]


def _fly(gains, seeds):
    return [run_case(CaseSpec("product", gains, s, MAX_POS, MAX_SPEED, DURATION)) for s in seeds]


@pytest.mark.slow
def test_product_recovers_from_upside_down_starts_within_40_s():
    assert len(UPSIDE_DOWN) == 12 and min(_tilt_deg(s) for s in UPSIDE_DOWN) > 135.0
    results = _fly(Gains(), UPSIDE_DOWN)
    bad = [(r.seed, round(r.final_error, 2), r.ground_hit) for r in results if not r.converged]
    assert not bad, f"not settled within {DURATION:g} s (seed, final error m, ground hit): {bad}"
    med = statistics.median(r.settling_time for r in results)
    # measured 2026-12-22 (campaign 4): 12/12, median 15.6 s, slowest 21.9 s with the far
    # schedule; with it switched off (kp_far = kv_far = 0, ki_speed_m_s = 0: the defaults before)
    # 7/12 within 40 s, median 35.6 s, which fails both assertions
    assert med < 20.0, [(r.seed, round(r.settling_time, 1)) for r in results]
    assert all(r.u_t_in_band for r in results)           # inside (28) with the far gains' band
