"""Acceptance flight (issue 4 "Done when"), the real sitl_stub over UDP in lockstep and the
daemon as a subprocess: take off to (0,0,-5), fly to (10,5,-8), hold 5 s within 0.2 m, land,
disarm, exit 0 -- positions checked against the simulator's ground truth (HIL_STATE_QUATERNION
on the GCS link), not only the exit code.  Also: the recorded log tells the same story."""
from __future__ import annotations

import math
import re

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


def _yaw_deg(q) -> float:
    """Heading of a MAVLink [w, x, y, z] body-to-NED quaternion, degrees in (-180, 180]."""
    w, x, y, z = q
    return math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def _off(a_deg, b_deg) -> float:
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0)


def _autopilot_headings(f):
    """[(t, heading deg)] from the autopilot's ATTITUDE_QUATERNION on the GCS link (what the
    stub sends, as PX4 does: 10 Hz on its normal instance)."""
    return [(t, _yaw_deg((m.q1, m.q2, m.q3, m.q4))) for t, m in f.gcs_messages
            if m.get_type() == "ATTITUDE_QUATERNION"]


def test_yaw_90_flight_holds_the_heading_and_the_position(tmp_path):
    """issue 20 item 1: --target 10,5,-8 --yaw 90 --hold 5 --land, sitl_stub default
    configuration: through the hold the autopilot's heading within 5 deg of 90 (east), the truth
    within 0.2 m of the goal, exit 0."""
    with E2EFlight(target="10,5,-8", hold=5.0, land=True, log_dir=tmp_path, daemon_args=["--yaw", "90"]) as f:
        code = f.wait(timeout=90)
        rep = f.report()
        assert code == 0, rep
        goal = (10.0, 5.0, -8.0)
        truth = [s for s in f.truth if math.isfinite(s.t)]
        best, run, window = 0.0, None, None
        for s in truth:      # the longest run of truth within 0.2 m of the goal: the hold
            if math.dist(s.p, goal) < 0.2:
                run = s.t if run is None else run
                if s.t - run > best:
                    best, window = s.t - run, (run, s.t)
            else:
                run = None
        assert best >= 5.0 - 0.05, f"held within 0.2 m for {best:.2f} s only\n{rep}"
        heads = [(t, y) for t, y in _autopilot_headings(f) if window[0] <= t <= window[1]]
        assert len(heads) >= 40, (len(heads), rep)            # ATTITUDE_QUATERNION at 10 Hz
        worst = max(_off(y, 90.0) for _, y in heads)
        assert worst < 5.0, f"heading off 90 deg by up to {worst:.2f} deg in the hold\n{rep}"
        worst_truth = max(_off(_yaw_deg(s.q), 90.0) for s in truth if window[0] <= s.t <= window[1])
        assert worst_truth < 5.0, worst_truth
        assert f.summary["final_error_m"] < 0.2, rep
        # it started facing north: the turn is the law's doing
        assert _off(_autopilot_headings(f)[0][1], 0.0) < 2.0
        # the status line shows the heading against its goal
        assert any(re.search(r"hdg=\s*\d+\.\d \(ref\s+\d+\.\d goal\s+90\.0\) deg", ln) for ln in f.console), \
            [ln for ln in f.console if "hdg=" in ln][:3]
        print(f"yaw 90: hold {best:.2f} s, heading off by <= {worst:.2f} deg (autopilot), "
              f"{worst_truth:.2f} deg (truth), final error {f.summary['final_error_m']:.3f} m")
    log = f.open_log()
    chi = log.field("/controller/state", "chi_ref", 0)
    assert abs(math.degrees(chi[-1]) - 90.0) < 1e-6       # the recorder has the heading reference


def test_yaw_travel_faces_the_direction_of_a_40_m_leg(tmp_path):
    """yaw = "travel" on a 40 m leg (bearing 53.13 deg): while faster than
    reference.yaw_travel_min_speed the autopilot's heading within 10 deg of the leg's direction."""
    from vtol_offboard.config import ReferenceConfig

    mission = tmp_path / "mission.toml"
    mission.write_text("[[waypoint]]\nn = 0.0\ne = 0.0\nd = -5.0\nhold = 1.0\n\n"
                       "[[waypoint]]\nn = 24.0\ne = 32.0\nd = -5.0\nhold = 1.0\nyaw = \"travel\"\n")
    bearing = math.degrees(math.atan2(32.0, 24.0))
    v_min = ReferenceConfig().yaw_travel_min_speed
    with E2EFlight(target=None, mission=str(mission), land=True, log_dir=None, workdir=tmp_path) as f:
        code = f.wait(timeout=90)
        rep = f.report()
        assert code == 0, rep
        fast = []
        for t, y in _autopilot_headings(f):
            s = f.truth_at(t)
            if s is not None and math.hypot(s.v[0], s.v[1]) > v_min:
                fast.append(_off(y, bearing))
        assert len(fast) >= 100, (len(fast), rep)       # ~13 s of the leg above 1 m/s at 10 Hz
        assert max(fast) < 10.0, f"heading off the leg by up to {max(fast):.2f} deg\n{rep}"
        print(f"travel: {len(fast)} samples above {v_min} m/s, heading off the leg by <= {max(fast):.2f} deg")


def _control_phase_starts(log) -> dict:
    """{phase: first IMU time (s, the simulation's clock)} from /controller/state."""
    out = {}
    for m in log.messages.get("/controller/state", []):
        out.setdefault(m["phase"], m["imu_time_usec"] * 1e-6)
    return out


def test_the_same_lockstep_flight_twice_is_the_same_flight(tmp_path):
    """README: a lockstep flight is reproducible.  The daemon's supervision (the sequencer's
    ticks and the commands they send) runs on the vehicle clock in lockstep, before the step's
    setpoint; it answers every sample from the first (idle setpoints while it waits and reads
    the parameters, so the stub's clock is its own from there); the stub sends each tick's IMU
    sample last.  Two runs of the same seed then start every phase within 0.05 s (0-0.024 s
    measured; three runs beside two busy loops agreed to the sample, pytest's runs not always)
    and are within 0.05 m of each other when the landing starts.  On the wall timer the arming
    and the mode switch, each confirmed by the next 1 Hz HEARTBEAT, moved the mission's start
    by 0.2-0.4 s on a quiet machine (this test failed 3 of 3 there) and anywhere within
    14.8-16.8 s under the suite's load.  What is left was not found: the GCS link's streams
    start on the harness's wall clock, and whether they share the stub's random stream was not
    checked."""
    runs = []
    for k in range(2):
        with E2EFlight(target="10,5,-8", hold=1.0, land=True, log_dir=tmp_path / f"run{k}", seed=3) as f:
            assert f.wait(timeout=90) == 0, f.report()
        ph = _control_phase_starts(f.open_log())
        at_land = min((s for s in f.truth if math.isfinite(s.t)), key=lambda s: abs(s.t - ph["land"]))
        runs.append((ph, at_land))
    (ph0, p0), (ph1, p1) = runs
    assert set(ph0) == set(ph1) >= {"takeoff", "mission", "land"}, runs
    for name in ph0:
        assert ph0[name] == pytest.approx(ph1[name], abs=0.05), (name, runs)
    assert math.dist(p0.p, p1.p) < 0.05, runs
