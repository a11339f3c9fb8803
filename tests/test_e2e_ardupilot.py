"""ArduPilot personality end to end (sitl_stub --autopilot ardupilot, lockstep): every stream
requested (none arrive until asked), the daemon waits for the position estimate and says so,
sets GUID_OPTIONS bit 3 and reads it back, GUIDED, arms (retried while the arming checks fail),
flies, lands, disarms, exits 0 -- positions against the ground truth."""
from __future__ import annotations

import math

import pytest

from e2e_harness import E2EFlight

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]


def test_ardupilot_flight(tmp_path):
    goal = (3.0, 2.0, -5.0)
    with E2EFlight(target="3,2,-5", hold=2.0, land=True, log_dir=tmp_path, autopilot="ardupilot",
                   sitl_args=["--ekf-delay", "2", "--arm-delay", "4"]) as f:
        code = f.wait(90)
        rep = f.report()
        assert code == 0, rep
        assert f.console_lines(r"dialect ardupilot"), rep
        assert f.console_lines(r"waiting for the .*ArduPilot needs tens of seconds"), rep
        assert f.console_lines(r"GUID_OPTIONS = 8 \(read back, bit mask 8 set\)"), rep
        assert f.console_lines(r"mode GUIDED confirmed"), rep
        truth = [s for s in f.truth if math.isfinite(s.t)]
        best, run = 0.0, None
        for s in truth:
            if math.dist(s.p, goal) < 0.2:
                run = s.t if run is None else run
                best = max(best, s.t - run)
            else:
                run = None
        assert best >= 2.0 - 0.05, (best, rep)
        assert truth[-1].p[2] > -0.15, rep
        beat = f.next_vehicle_heartbeat()
        assert beat is not None and not beat.base_mode & 128, beat

    log = f.open_log()
    # every stream was asked for with SET_MESSAGE_INTERVAL (ArduPilot streams nothing unasked)
    asked = {int(m["param1"]) for m in log.messages["/mavlink/out/COMMAND_LONG"] if m["command"] == 511}
    assert {105, 32, 33, 245, 242, 24, 30, 83, 1} <= asked, asked
    # GUID_OPTIONS: set with bit 3, and the autopilot's PARAM_VALUE read back before arming
    sets = [m for m in log.messages["/mavlink/out/PARAM_SET"] if m["param_id"].rstrip("\x00") == "GUID_OPTIONS"]
    assert sets and int(sets[0]["param_value"]) & 8
    vals = [m for m in log.messages["/mavlink/in/PARAM_VALUE"] if m["param_id"].rstrip("\x00") == "GUID_OPTIONS"]
    assert any(int(m["param_value"]) & 8 for m in vals)
    # GUIDED = DO_SET_MODE(1, 4) before arming
    cmds = [(m["command"], m["param1"], m["param2"]) for m in log.messages["/mavlink/out/COMMAND_LONG"]
            if m["command"] in (176, 400)]
    first_guided = cmds.index((176, 1.0, 4.0))
    first_arm = cmds.index((400, 1.0, 0.0))
    assert first_guided < first_arm, cmds


def test_r1_waits_for_the_gps_fix_and_home_position(tmp_path):
    """ArduCopter before its GPS fix sends GLOBAL_POSITION_INT at lat = lon = 0 (docs/ardupilot.md):
    the daemon takes no home from it, waits (saying why), takes HOME_POSITION once the autopilot
    sets its home, and arms only after that; r1 in the log is the WMM at the true home."""
    from vtol_offboard.magfield import r1_ned
    from e2e_harness import HOME, log_events
    import datetime

    with E2EFlight(target="0,0,-2", hold=0.0, land=True, log_dir=tmp_path, autopilot="ardupilot",
                   config={"reference": {"takeoff_altitude_m": 2.0}},
                   sitl_args=["--gps-fix-delay", "6", "--ekf-delay", "7", "--arm-delay", "7.5",
                              "--speed", "3"]) as f:
        code = f.wait(90)
        rep = f.report()
        assert code == 0, rep
        # the wait note (every 5 s of vehicle time: the one at 5 s falls before the fix at 6 s)
        assert f.console_lines(r"waiting for .*HOME_POSITION or a 3D GPS fix \(for the World Magnetic Model r1\); "
                               r"GLOBAL_POSITION_INT is at 0, 0 \(no fix yet\)"), rep
        assert len(f.console_lines(r"^r1 from the World Magnetic Model")) == 1, rep
    log = f.open_log()
    meta = log.metadata["vtol-offboard"]
    assert meta["r1_source"] == "World Magnetic Model at HOME_POSITION 47.39774, 8.54559, 488 m", meta
    r1 = log.metadata_json("vtol-offboard", "r1")
    want = r1_ned(*HOME, datetime.datetime.now(datetime.timezone.utc))
    assert r1 == pytest.approx(want, rel=1e-3), (r1, want)
    # the case was there: GLOBAL_POSITION_INT at 0, 0 first, then the fix
    gpi = log.messages["/mavlink/in/GLOBAL_POSITION_INT"]
    assert gpi[0]["lat"] == 0 and gpi[0]["lon"] == 0 and gpi[-1]["lat"] != 0
    # arming only after r1 was known (log times are the vehicle clock)
    t_r1 = [t for t, m in zip(log.t("/log"), log.messages["/log"]) if m["message"].startswith("r1 from")]
    arms = [t for t, m in zip(log.t("/mavlink/out/COMMAND_LONG"), log.messages["/mavlink/out/COMMAND_LONG"])
            if m["command"] == 400 and m["param1"] == 1.0]
    assert t_r1 and arms and t_r1[0] < arms[0], (t_r1, arms[:3])
    fix = [t for t, m in zip(log.t("/mavlink/in/GPS_RAW_INT"), log.messages["/mavlink/in/GPS_RAW_INT"])
           if m["fix_type"] >= 3]
    assert fix and fix[0] < t_r1[0], (fix[:1], t_r1)
    assert log_events(log, r"^r1 from the World Magnetic Model at HOME_POSITION")
