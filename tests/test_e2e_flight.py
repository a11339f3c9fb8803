"""Acceptance flight (issue 4 "Done when"), the real sitl_stub over UDP in lockstep and the
daemon as a subprocess: take off to (0,0,-5), fly to (10,5,-8), hold 5 s within 0.2 m, land,
disarm, exit 0 -- positions checked against the simulator's ground truth (HIL_STATE_QUATERNION
on the GCS link), not only the exit code.  Also: the recorded log tells the same story."""
from __future__ import annotations

import math

import pytest

from e2e_harness import E2EFlight, phase_times

from vtol_offboard.gains import Gains

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]


def test_acceptance_flight_against_ground_truth(tmp_path):
    mission = tmp_path / "mission.toml"
    mission.write_text("[[waypoint]]\nn = 0.0\ne = 0.0\nd = -5.0\nhold = 1.0\n\n"
                       "[[waypoint]]\nn = 10.0\ne = 5.0\nd = -8.0\nhold = 5.0\n")
    with E2EFlight(target=None, mission=str(mission), land=True, log_dir=tmp_path) as f:
        code = f.wait(timeout=90)
        rep = f.report()
        assert code == 0, rep
        assert f.summary["phase"] == "done", rep

        # take-off: the truth reaches 5 m up over the home point
        truth = [s for s in f.truth if math.isfinite(s.t)]
        assert truth, rep
        up = [s for s in truth if abs(s.p[2] + 5.0) < 0.3 and math.hypot(s.p[0], s.p[1]) < 0.5]
        assert up, "never at (0,0,-5) in the truth\n" + rep
        # the hold at (10,5,-8): find the 5 s window the daemon held (its last waypoint) in the
        # truth; every true position of the last 5 s before landing started within 0.2 m
        goal = (10.0, 5.0, -8.0)
        near = [s for s in truth if math.dist(s.p, goal) < 0.2]
        assert near, rep
        # the longest contiguous run of truth samples within 0.2 m of the goal
        best, run, prev_t = 0.0, None, None
        for s in truth:
            inside = math.dist(s.p, goal) < 0.2
            if inside:
                run = s.t if run is None else run
                best = max(best, s.t - run)
            else:
                run = None
        assert best >= 5.0 - 0.05, f"held within 0.2 m of the goal for {best:.2f} s only\n{rep}"
        max_alt = -min(s.p[2] for s in truth)
        assert max_alt < 8.6, f"overshoot to {max_alt:.2f} m\n{rep}"
        # landed: on the ground at the end, and not far from below the goal
        last = truth[-1]
        assert last.p[2] > -0.15, rep
        assert math.hypot(last.p[0] - 10.0, last.p[1] - 5.0) < 0.5, rep
        assert f.summary["final_error_m"] < 0.2, rep
        # disarmed: the vehicle's own heartbeat on the GCS link says so (1 Hz; the stub free-runs
        # once the daemon is gone)
        beat = f.next_vehicle_heartbeat()
        assert beat is not None and not beat.base_mode & 128, rep
        assert not f.console_lines("denied"), rep
        # every phase went to the GCS as STATUSTEXT from the daemon (system 1, component 191)
        for ph in ("takeoff", "mission", "land", "disarm", "done"):
            assert f.texts(rf"^phase {ph}"), (ph, [t.text for t in f.statustexts])
        assert f.summary["counters"].get("dispatch_errors", 0) == 0, rep

    # the log tells the story: phases in order, ground truth recorded, gains and r1 in metadata
    log = f.open_log()
    ph = phase_times(log)
    order = [ph[k] for k in ("takeoff", "mission", "land", "disarm", "done")]
    assert order == sorted(order), ph
    assert log.has("/mavlink/in/HIL_STATE_QUATERNION")
    assert log.metadata_json("vtol-offboard", "gains")["k1"] == Gains().k1
    r1 = log.metadata_json("vtol-offboard", "r1")
    assert len(r1) == 3 and 0.4 < math.hypot(*r1) < 0.55, r1   # gauss, WMM at Zurich
