"""Nothing lost: SIGKILL mid-flight and recovery, SIGTERM hand-over, memory over a long hold.

All against sitl_stub in lockstep through bench/reliability.py's proxy (the wire is the ground
truth).  Longer versions: ``python -m bench.reliability kill|term|memory`` (RELIABILITY.md).

On the SIGKILL figure: the recorder closes a chunk every 0.5 s of *wall* time, so a kill loses
at most the last ~0.5 s of wall time.  In lockstep the flight runs ~7x faster than real time,
so that half second holds ~7x more messages than in a real flight; the test therefore checks
(a) >= 99 % of everything that crossed the wire up to 1 s (wall) before the kill was recovered,
and (b) >= 95 % of everything up to the kill.  The real-time figure (the field case) is
``python -m bench.reliability kill --realtime`` in RELIABILITY.md.
"""
from __future__ import annotations

import pytest

from bench import reliability

pytestmark = pytest.mark.e2e


@pytest.mark.timeout(150)
def test_sigkill_mid_flight_then_recover(tmp_path):
    res = reliability.run_kill(seed=4, kill_at=50.0, workdir=str(tmp_path))
    assert res["recover_exit"] == 0, res["recover_text"]
    assert res["wire_total"] > 20000
    assert res["recovered_mavlink"] >= 0.99 * res["wire_before_margin"], res
    assert res["fraction"] >= 0.95, res
    # both directions are there (what came in and what the daemon commanded)
    assert res["fraction_in"] >= 0.95 and res["fraction_out"] >= 0.95, res


@pytest.mark.timeout(120)
def test_sigterm_closes_the_log_and_hands_the_vehicle_to_the_autopilot_hold(tmp_path):
    res = reliability.run_term(term_at=16.0, workdir=str(tmp_path))
    assert res["exit_code"] == 0, res["output"]
    assert res["log_complete"], res            # indexed, with its summary: no recovery needed
    assert res["review_exit"] == 0, res["review_head"]
    assert res["mode_at_end"] == (4, 3) and res["armed_at_end"], res["modes_seen"]   # AUTO.LOITER, armed
    assert res["loiter_after_s"] is not None and res["loiter_after_s"] < 0.5, res["modes_seen"]


@pytest.mark.timeout(400)   # ~70 s alone; >150 s beside a CPU-bound process per core (flake hunt)
def test_memory_flat_over_five_simulated_minutes(tmp_path):
    res = reliability.run_memory(minutes=5.0, sample_every_s=30.0, warmup_s=60.0, workdir=str(tmp_path))
    assert res["exit_code"] == 0, res
    assert res["sim_s"] >= 300
    samples = res["samples"]
    assert len(samples) >= 9, samples
    # ~75,000 control steps and ~300,000 messages between the first and the last sample: a leak
    # of 10 bytes per message would show as 3 MiB
    assert res["rss_growth_kib"] < 3 * 1024, samples
    assert res["mcap_mib_per_hour"] < 1024, res
