"""Hostile datagrams at the daemon's port while it flies sitl_stub in lockstep (bench/reliability.py's
rig: the daemon is the real ``vtol-offboard run`` subprocess; a proxy between it and the SITL
parses everything the daemon sends, and injects ``sitl_stub.injector`` datagrams, one per
simulated IMU sample, from a stranger's address).  The long run (100,000) is
``python -m bench.reliability fuzz --count 100000 --seed 1`` (RELIABILITY.md)."""
from __future__ import annotations

import pytest

from bench import reliability
from sitl_stub import injector

pytestmark = pytest.mark.e2e


@pytest.mark.timeout(150)
def test_hostile_datagrams_while_flying_change_nothing(tmp_path):
    res = reliability.run_fuzz(count=4000, seed=11, workdir=str(tmp_path), timeout=120)
    out = res["output_tail"]
    t = res["truth"]
    assert res["exit_code"] == 0, out                          # no crash, the flight completed
    assert res["injected_total"] == 4000 and set(res["injected"]) == set(injector.KINDS), res["injected"]
    assert t.nonfinite == [], t.nonfinite                      # no non-finite field ever sent
    assert t.wrong_target == [], t.wrong_target                # only the autopilot, or broadcast
    assert t.out_of_range == []
    assert t.daemon_unparsed == 0
    assert t.stranger_received == 0                            # the stranger got not one byte
    link = res["summary"]["link"]
    # the link stayed bound to the vehicle: every injected datagram was dropped as a stranger's
    assert link["stranger_datagrams"] == res["injected_sent"], (link, res["injected_sent"])
    assert link["other_system"] == 0 and link["blocked_nonfinite"] == 0
    counters = res["summary"]["counters"]
    assert not counters.get("dispatch_errors") and not counters.get("read_errors"), counters
    assert res["summary"]["failsafe"] is None, res["summary"]
    # ground truth from the SITL: it flew (armed, climbed) and ended landed and disarmed
    assert t.armed_ever and not t.armed and t.landed_state == 1, t.modes_seen
    assert t.min_z < -2.5
    assert t.setpoints > 5000


@pytest.mark.timeout(150)
def test_garbage_from_the_autopilot_address_fails_safe_never_sends_garbage(tmp_path):
    """The same injector from the address the daemon is bound to (as if the autopilot sent
    it), from t = 12 s (in flight): it goes through the parser and the control path.  The
    daemon may fail safe (a spoofed MANUAL heartbeat is a takeover; a jump of the sensor clock
    is stale data), but it never crashes and never sends anything non-finite or to another
    system, and the vehicle ends in the autopilot's hands."""
    res = reliability.run_fuzz(count=1500, seed=12, workdir=str(tmp_path), timeout=120,
                               as_autopilot=True, from_t=12.0)
    out = res["output_tail"]
    t = res["truth"]
    assert isinstance(res["exit_code"], int) and res["exit_code"] in (0, 2), out
    assert t.nonfinite == [] and t.wrong_target == [] and t.out_of_range == [], out
    assert t.stranger_received == 0
    counters = res["summary"]["counters"]
    assert not counters.get("dispatch_errors") and not counters.get("read_errors"), counters
    if res["exit_code"] == 2:       # failed safe: the autopilot holds, or the "pilot" has it
        main, sub = t.mode
        reason = (res["summary"]["failsafe"] or [""])[0]
        assert (main, sub) in ((4, 3), (4, 6)) or reason in ("takeover", "autopilot_reboot"), (t.modes_seen, reason)
