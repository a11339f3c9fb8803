"""position.source = "gps" end to end (issue 18): the daemon flies sitl_stub in lockstep on
GPS_RAW_INT and the barometer alone, judged on the simulator's truth; a GPS lost or jumping in
flight is a failsafe within its documented time that hands the vehicle to the autopilot's LAND
(docs/failsafes.md), and nothing non-finite is ever sent."""
from __future__ import annotations

import math

import pytest

from e2e_harness import E2EFlight, log_events

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

GPS = {"position": {"source": "gps"}}
GOAL = (10.0, 5.0, -8.0)
T = 12.0                  # fault time (s, simulation): in the hold at (0, 0, -5)
HOLD = (0.0, 0.0, -5.0)


def hold_window_truth(f, log, goal):
    """Truth positions over the daemon's last hold at ``goal`` (the 5 s before the landing began).

    The landing's start is the IMU time of the first controller step in the land phase: the truth
    is on the simulator's clock, which the IMU's time_usec is, while a log time is the daemon's
    vehicle-clock estimate, 0.4 s off it in a quiet run and 1.5 s on a loaded machine (the window
    then slid into the descent: 0.6 m "vertical error" at a hold of 0.1 m)."""
    states = log.messages["/controller/state"]
    land = [m for m in states if m["phase"] == "land"]
    assert land, f.report()
    t_land = land[0]["imu_time_usec"] * 1e-6
    pts = f.truth_between(t_land - 5.0, t_land)
    assert len(pts) > 50, f.report()
    return ([math.dist(s.p[:2], goal[:2]) for s in pts], [abs(s.p[2] - goal[2]) for s in pts])


def all_setpoints_finite(log):
    for m in log.messages["/mavlink/out/SET_ATTITUDE_TARGET"]:
        vals = (m["body_roll_rate"], m["body_pitch_rate"], m["body_yaw_rate"], m["thrust"])
        if not all(x is not None and math.isfinite(x) for x in vals):
            return False
    return True


@pytest.mark.parametrize("autopilot,mode", [("px4", "OFFBOARD"), ("ardupilot", "GUIDED_NOGPS")])
def test_gps_source_flies_the_mission_on_the_raw_gps(tmp_path, autopilot, mode):
    with E2EFlight(target="10,5,-8", hold=5, land=True, log_dir=tmp_path, autopilot=autopilot,
                   config=GPS) as f:
        code = f.wait(120)
        assert code == 0, f.report()
        assert f.console_lines(rf"mode {mode} confirmed"), f.report()
        assert f.console_lines(r"^position source: GPS_RAW_INT and the barometer"), f.report()
        s = f.summary
        assert s["position_source"].startswith("GPS_RAW_INT") and s["gps"]["counters"]["used"] > 100, s
        assert s["home"]["source"] == "GPS_RAW_INT", s["home"]
    log = f.open_log()
    horiz, vert = hold_window_truth(f, log, GOAL)
    # truth, the whole 5 s hold (the stub's receiver: 0.2 m white noise per axis and fix, the
    # origin the mean of ~20 of them; with the estimate the same flight holds 0.2 m)
    assert max(horiz) < 0.3 and sorted(horiz)[len(horiz) // 2] < 0.2, (max(horiz), sorted(horiz)[len(horiz) // 2])
    assert max(vert) < 0.25, max(vert)
    assert all_setpoints_finite(log)
    assert log.metadata_json("vtol-offboard", "position_source") == "gps"   # the log says which source flew


@pytest.mark.parametrize("vehicle,autopilot,mode", [("px4-sih", "px4", "OFFBOARD"),
                                                   ("arducopter", "ardupilot", "GUIDED_NOGPS")])
def test_gps_source_flies_where_the_autopilot_has_no_position(tmp_path, vehicle, autopilot, mode):
    """The measured presets (their receivers as the real stacks': PX4 SIH 8 Hz white 0.2 m, no
    delay; ArduCopter 5 Hz, noiseless, 155 ms late and each fix sent twice) with the stub's
    autopilot told it has no position (EKF2_GPS_CTRL = 0 / EK3_SRC1_POSXY = VELXY = 0): its own
    controller could not fly, the daemon flies on the raw GPS, judged on the truth."""
    # The arducopter preset holds in a slow 0.2 m circle on its noiseless 5 Hz receiver (period
    # ~8 s, the integral in it) where the real ArduCopter SITL holds p50 0.02 m, p95 0.07 m
    # (docs/gps.md): the preset is the harsher one here, so its hold is given 0.3 m to complete.
    cfg = {**GPS, "reference": {"arrive_radius_m": 0.3}} if vehicle == "arducopter" else GPS
    with E2EFlight(target="10,5,-8", hold=5, land=True, log_dir=tmp_path, autopilot=autopilot,
                   config=cfg, sitl_args=["--vehicle", vehicle, "--no-position-estimate"]) as f:
        code = f.wait(150)
        assert code == 0, f.report()
        assert f.console_lines(rf"mode {mode} confirmed"), f.report()
        s = f.summary
        if vehicle == "arducopter":
            assert s["gps"]["counters"]["repeated"] > 100, s["gps"]     # each fix came twice
    log = f.open_log()
    horiz, vert = hold_window_truth(f, log, GOAL)
    med = sorted(horiz)[len(horiz) // 2]
    # the bounds on the real stacks are PX4 SIH p50 <= 0.45 m, ArduCopter <= 0.15 m;
    # the arducopter preset's circle (above) sits at 0.15-0.2 m: it is held to 0.25 m here
    assert med <= (0.45 if autopilot == "px4" else 0.25), (med, max(horiz))
    # height from the barometer: PX4 SIH's has 0.06 m of white noise and 30 ms of lag
    assert max(vert) < (0.5 if autopilot == "px4" else 0.2), max(vert)
    assert all_setpoints_finite(log)


def fault_flight(tmp_path, fault: str, reason: str):
    """A gps-source hold at (0, 0, -5) with the sitl_stub ``fault``, failing safe with ``reason``
    (exit 2); returns the flight (its processes stopped) and its summary."""
    with E2EFlight(target="0,0,-5", hold=10, land=True, log_dir=tmp_path, config={
            **GPS, "reference": {"arrive_radius_m": 0.5}}, sitl_args=["--fault", fault]) as f:
        assert f.wait(120) == 2, f.report()
        assert f.summary["failsafe"][0] == reason, f.summary["failsafe"]
        assert f.texts(r"autopilot in AUTO.LAND"), f.report()
    return f, f.summary


def test_gps_loss_in_gps_mode_is_a_failsafe_that_lands(tmp_path):
    f, s = fault_flight(tmp_path, f"gps_loss@{T}", "position_stale")
    assert s["failsafe_action"] == "land"
    reaction = s["failsafe"][1]           # vehicle time from the last fix used to the failsafe
    assert 0.5 <= reaction <= 0.52, reaction       # failsafe.position_timeout_s, seen at an IMU sample
    assert T <= s["failsafe_t"] <= T + 0.5 + 0.3, s["failsafe_t"]   # + the receiver's latency and a fix period
    assert "no fix" in s["reason"], s["reason"]
    # handed to the autopilot's LAND (its hold would need the position it may not have);
    # the landing itself is the autopilot's: tests/test_real_sitl.py watches PX4 SIH do it
    assert s["failsafe_t"] < min(x.t for x in f.texts(r"autopilot in AUTO.LAND"))
    log = f.open_log()
    assert all_setpoints_finite(log)
    assert log_events(log, r"FAILSAFE position_stale")


def test_gps_jump_in_gps_mode_is_a_position_jump_failsafe(tmp_path):
    f, s = fault_flight(tmp_path, f"gps_glitch@{T}:3=20", "position_jump")
    # two fixes refused in a row (gps.jump_fixes), 10 Hz, after the receiver's delay
    assert s["failsafe_t"] - T <= 0.45, s["failsafe_t"]
    assert s["gps"]["counters"]["refused_jump"] >= 2
    pts = f.truth_between(T, s["failsafe_t"])
    assert max(math.dist(p.p, HOLD) for p in pts) < 0.5     # the law never followed the jump
    assert all_setpoints_finite(f.open_log())


@pytest.mark.parametrize("fault,why", [("gps_eph@12:5=5", "h_acc 5.0 m > gps.max_h_acc_m 3"),
                                       ("gps_fix@12:5=2", "2D fix (fix type 2 < 3)")])
def test_a_degraded_fix_fails_the_gate_and_is_a_failsafe(tmp_path, fault, why):
    """The gate reads the receiver's own words: an accuracy worse than [gps] max_h_acc_m, or a
    2D fix, is no fix for the law; 0.5 s of it is the position failsafe, and the detail says why."""
    f, s = fault_flight(tmp_path, fault, "position_stale")
    assert 0.5 <= s["failsafe"][1] <= 0.52, s["failsafe"]
    assert why in s["reason"], s["reason"]
