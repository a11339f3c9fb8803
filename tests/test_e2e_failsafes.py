"""One end-to-end test per failsafe of issue 4, against the real sitl_stub in lockstep, with the
reaction time asserted on the simulated clock (the daemon's --summary-json gives the vehicle time
at which it fired; the fault's start is the sitl_stub --fault schedule).  Each transition must
reach the GCS link as STATUSTEXT from the daemon (system 1, component 191, forwarded by the
autopilot) and the console as exactly one line.

The vehicle takes off to (0,0,-5) and holds there (30 s, far longer than the tests); faults start
at t = 12 s of simulation time, when it has been hovering for several seconds."""
from __future__ import annotations

import math

import pytest

from e2e_harness import E2EFlight

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(90)]

T_FAULT = 12.0


def hover(tmp_path, sitl_args=(), config=None, **kw):
    return E2EFlight(target="0,0,-5", hold=30.0, land=True, log_dir=tmp_path, sitl_args=list(sitl_args),
                     config=config, **kw)


def one_line(f, pattern):
    lines = f.console_lines(pattern)
    assert len(lines) == 1, (pattern, lines, f.report())
    return lines[0]


def failsafe_checks(f, reason, exit_code=2):
    rep = f.report()
    assert f.exit_code == exit_code, rep
    assert f.summary["failsafe"][0] == reason, rep
    one_line(f, rf"^FAILSAFE {reason}")
    assert f.texts(rf"^FAILSAFE {reason}"), ([t.text for t in f.statustexts], rep)
    return f.summary["failsafe_t"]


def test_imu_dropout_failsafe_within_300ms(tmp_path):
    with hover(tmp_path, ["--fault", f"imu_drop@{T_FAULT}:2"]) as f:
        f.wait(60)
        t = failsafe_checks(f, "imu_stale")
        reaction = t - T_FAULT
        # > 300 ms without IMU (failsafe.imu_timeout_s), seen at the next position sample (50 Hz)
        assert 0.300 <= reaction <= 0.325, (reaction, f.report())
        # the autopilot was asked to hold and confirmed it
        assert f.texts(r"autopilot in AUTO.LOITER"), f.report()


def test_position_loss_failsafe_within_500ms(tmp_path):
    # GPS lost for good at 10 s: the estimate dead-reckons, then LOCAL_POSITION_NED stops after
    # EKF2_NOAID_TOUT (5 s); the daemon must stop commanding within 500 ms of the last sample
    # (failsafe.position_timeout_s), seen at the next IMU sample.
    with hover(tmp_path, ["--fault", "gps_loss@10"]) as f:
        f.wait(60)
        t = failsafe_checks(f, "position_stale")
        log = f.open_log()
        last_pos = max(m["time_boot_ms"] for m in log.messages["/mavlink/in/LOCAL_POSITION_NED"]
                       if m["time_boot_ms"] * 1e-3 <= t) * 1e-3
        reaction = t - last_pos
        assert 0.500 <= reaction <= 0.510, (reaction, f.report())
        assert 14.9 < last_pos < 15.3, last_pos


def test_nonfinite_imu_from_the_autopilot(tmp_path):
    with hover(tmp_path, ["--fault", f"imu_nan@{T_FAULT}:1"]) as f:
        f.wait(60)
        t = failsafe_checks(f, "non_finite")
        assert 0.0 <= t - T_FAULT <= 0.005, (t, f.report())   # the first NaN sample
        # nothing non-finite ever went out
        assert f.summary["link"]["blocked_nonfinite"] == 0
        log = f.open_log()
        for m in log.messages["/mavlink/out/SET_ATTITUDE_TARGET"]:
            assert all(x is not None and math.isfinite(x) for x in
                       (m["body_roll_rate"], m["body_pitch_rate"], m["body_yaw_rate"], m["thrust"]))


def test_geofence_breach(tmp_path):
    # fence: north at most 0.5 m (+0.3 m margin); a 20 m/s northerly gust pushes the vehicle out
    # (12 m/s no longer does: the integral and the lower attitude gain near equilibrium hold it in)
    cfg = {"geofence": {"north": [-50.0, 0.5], "margin_m": 0.3}}
    with hover(tmp_path, ["--fault", f"wind_gust@{T_FAULT}:4=20"], config=cfg) as f:
        f.wait(60)
        t = failsafe_checks(f, "geofence")
        log = f.open_log()
        crossed = min(m["time_boot_ms"] for m in log.messages["/mavlink/in/LOCAL_POSITION_NED"]
                      if m["x"] > 0.8) * 1e-3
        assert 0.0 <= t - crossed <= 0.005, (t, crossed, f.report())   # at that very sample


def test_pilot_takeover_stops_at_once_and_does_not_reenter(tmp_path):
    with hover(tmp_path) as f:
        assert f.wait_sim_time(T_FAULT, 40), f.report()
        f.gcs_set_mode_px4(3)          # POSCTL from the GCS (a pilot taking over)
        f.wait(60)
        t = failsafe_checks(f, "takeover")
        acks = [tm for tm, m in f.gcs_messages if m.get_type() == "COMMAND_ACK" and m.command == 176]
        assert acks, f.report()
        reaction = t - acks[0]
        # seen at the next autopilot HEARTBEAT (10 Hz requested) : <= 0.1 s + one truth period
        assert -0.05 <= reaction <= 0.15, (reaction, f.report())
        log = f.open_log()
        # not one setpoint after the first heartbeat that showed the other mode (log order)
        hb_t = log.t("/mavlink/in/HEARTBEAT")
        hb = log.messages["/mavlink/in/HEARTBEAT"]
        first_offboard = min(tt for tt, m in zip(hb_t, hb) if m["custom_mode"] == 6 << 16)
        first_other = min(tt for tt, m in zip(hb_t, hb) if m["custom_mode"] != 6 << 16 and tt > first_offboard)
        assert log.t("/mavlink/out/SET_ATTITUDE_TARGET")[-1] <= first_other
        # and it did not try to take the vehicle back
        modes = [m for m in log.messages.get("/mavlink/out/COMMAND_LONG", []) if m["command"] == 176]
        assert len(modes) == 1, modes          # the one OFFBOARD request before take-off
        beat = f.next_vehicle_heartbeat()
        assert beat is not None and (beat.custom_mode >> 16) & 0xFF == 3, beat   # still POSCTL


def test_link_loss_reconnects_and_does_not_resume(tmp_path):
    cfg = {"link": {"heartbeat_timeout_s": 1.5}}
    with hover(tmp_path, ["--fault", f"packet_loss.companion@{T_FAULT}:4=100"], config=cfg) as f:
        f.wait(60)
        rep = f.report()
        assert f.exit_code == 3, rep
        assert f.summary["failsafe"][0] == "link_lost", rep
        line = one_line(f, r"^FAILSAFE link_lost")
        assert "no autopilot heartbeat for 1.5 s" in line, line
        # back: a fresh heartbeat, said to the console and (the link works again) to the GCS
        one_line(f, r"^link back: fresh autopilot heartbeat; not resuming")
        assert f.texts(r"^link back"), ([t.text for t in f.statustexts], rep)
        log = f.open_log()
        # nothing was commanded after the link came back: the last setpoint is from before the cut
        last_sp = log.messages["/mavlink/out/SET_ATTITUDE_TARGET"][-1]["time_boot_ms"] * 1e-3
        assert last_sp <= T_FAULT + 0.01, last_sp
        # the autopilot did its own failsafe (offboard loss -> Hold) meanwhile
        assert any("no offboard signal" in t.text for t in f.statustexts if t.src_component == 1)
