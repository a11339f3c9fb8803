"""The fault matrix of issue 7, each a lockstep flight against sitl_stub with the reaction that
docs/failsafes.md documents, within the documented time, and a flight log that tells the story
(read back with vtol_offboard.review: the failsafe events, phases, and the recorded streams that
show the fault itself).

The vehicle takes off to (0,0,-5) and holds there for 10 s, then lands; faults start at t = 12 s
of simulation time (in the hold).  "continue" faults must leave the flight complete (exit 0) with
the true position within the documented bound of the hold point while the fault lasts."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from e2e_harness import E2EFlight, log_events

from vtol_offboard.review import build_report

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]

T = 12.0
HOLD = (0.0, 0.0, -5.0)


# These flights judge a fault by the deviation it causes (< 0.5-0.6 m) and by the flight going
# on; their hold straddles the fault.  A hold restarts whenever the estimate leaves the hold
# tolerance, so the tolerance is told the same 0.5 m: a hold that rides through the fault within
# what the test allows is a completed hold (with 0.2 m it would start again after every fault and
# could run into the waypoint timeout, exit 8, which is not what these tests are about).
FAULT_HOLD_RADIUS_M = 0.5


def fly(tmp_path, sitl_args=(), config=None, hold=10.0, **kw):
    cfg = {"reference": {"arrive_radius_m": FAULT_HOLD_RADIUS_M}}
    for sec, table in (config or {}).items():
        cfg.setdefault(sec, {}).update(table)
    return E2EFlight(target="0,0,-5", hold=hold, land=True, log_dir=tmp_path, sitl_args=list(sitl_args),
                     config=cfg, **kw)


def max_dev(f, t0, t1):
    pts = [s for s in f.truth_between(t0, t1)]
    assert pts, f.report()
    return max(math.dist(s.p, HOLD) for s in pts)


def story(f):
    """The log, and the review's verdict on it (which must be readable)."""
    log = f.open_log()
    report = build_report(log)
    return log, report


def stream_times(log, topic, key="time_usec", scale=1e-6):
    return np.array([m[key] for m in log.messages[topic]]) * scale


# ------------------------------------------------------------------ continue: the flight completes
def test_gps_loss_2s_continues_on_the_dead_reckoned_estimate(tmp_path):
    with fly(tmp_path, ["--fault", f"gps_loss@{T}:2"]) as f:
        assert f.wait(90) == 0, f.report()
        assert max_dev(f, T, T + 4) < 0.6, f.report()
    log, rep = story(f)
    assert not rep["failsafes"] or not any("FAILSAFE" in e["text"] for e in rep["failsafes"])
    # the story: GPS_RAW_INT says no fix during the loss, 3D fix before and after; the estimate
    # (LOCAL_POSITION_NED) never stopped
    fix = [(m["time_usec"] * 1e-6, m["fix_type"]) for m in log.messages["/mavlink/in/GPS_RAW_INT"]]
    assert any(T + 0.3 < t < T + 1.8 and ft < 2 for t, ft in fix)
    assert any(t > T + 2.5 and ft >= 3 for t, ft in fix)
    lp = stream_times(log, "/mavlink/in/LOCAL_POSITION_NED", "time_boot_ms", 1e-3)
    during = np.diff(lp[(lp > T - 0.1) & (lp < T + 2.1)])
    assert during.max() < 0.05


def test_magnetometer_disturbance_continues(tmp_path):
    with fly(tmp_path, ["--fault", f"mag_dist@{T}:5=0.3"]) as f:
        assert f.wait(90) == 0, f.report()
        assert max_dev(f, T, T + 6) < 0.5, f.report()
    log, _ = story(f)
    st = log.messages["/controller/state"]
    t = np.array([m["imu_time_usec"] for m in st]) * 1e-6
    n = np.array([math.hypot(*m["b1"]) for m in st])
    before, during = n[(t > T - 2) & (t < T)].mean(), n[(t > T + 0.5) & (t < T + 4.5)].mean()
    assert abs(during - before) > 0.1, (before, during)        # the field the law saw changed


def test_accelerometer_bias_step_continues(tmp_path):
    with fly(tmp_path, ["--fault", f"acc_bias@{T}=0.5"]) as f:
        assert f.wait(90) == 0, f.report()
        assert max_dev(f, T, T + 8) < 0.5, f.report()
    log, _ = story(f)
    st = log.messages["/controller/state"]
    t = np.array([m["imu_time_usec"] for m in st]) * 1e-6
    bx = np.array([m["b2"][0] for m in st])
    assert bx[(t > T + 0.5) & (t < T + 8)].mean() - bx[(t > T - 3) & (t < T)].mean() > 0.3


def test_one_rotor_at_70_percent_continues_but_sags(tmp_path):
    # no failsafe: the law keeps it airborne (PX4's rate loop trims the torque), but without
    # integral action it hovers ~0.75 m low and never settles within 0.2 m, so the hold never
    # completes: the operator ends it (SIGTERM -> the autopilot's hold), see docs/failsafes.md
    with fly(tmp_path, ["--fault", f"rotor_loss.1@{T}=30"], hold=30.0) as f:
        assert f.wait_sim_time(T + 8, 60), f.report()
        assert max_dev(f, T, T + 8) < 1.2, f.report()
        assert min(-s.p[2] for s in f.truth_between(T, T + 8)) > 3.5
        assert f.summary == {} and f.daemon.poll() is None      # still flying, no failsafe
        f.daemon.terminate()
        assert f.wait(30) == 1, f.report()                       # stopped before landing
        assert f.summary["failsafe"] is None, f.report()
    log, _ = story(f)
    st = log.messages["/controller/state"]
    t = np.array([m["imu_time_usec"] for m in st]) * 1e-6
    thr = np.array([m["thrust"] for m in st])
    # the story: more collective thrust for the same hover
    assert thr[(t > T + 2) & (t < T + 8)].mean() > thr[(t > T - 3) & (t < T)].mean() + 0.01


def test_packet_loss_20pct_each_way_with_20ms_jitter_continues(tmp_path):
    # lockstep stalls on every lost datagram: a short --lockstep-timeout lets the stub free-run
    # at real time over the gap (the daemon's watchdogs still run on the simulated clock)
    with fly(tmp_path, ["--fault", f"packet_loss.companion@{T}:5=20", "--fault", f"jitter.companion@{T}:5=20",
                        "--lockstep-timeout", "0.02"], hold=8.0) as f:
        assert f.wait(110) == 0, f.report()
        assert max_dev(f, T, T + 5) < 1.0, f.report()
    log, _ = story(f)
    imu = stream_times(log, "/mavlink/in/HIGHRES_IMU")
    sel = (imu > T + 0.2) & (imu < T + 4.8)
    got = sel.sum() / (4.6 * 250)
    assert 0.6 < got < 0.95, got                    # ~80 % of the samples arrived
    # jitter reorders: late samples were skipped by the daemon (time_usec going back), counted
    assert f.summary["counters"].get("imu_backwards", 0) > 0


# ------------------------------------------------------------------ failsafe reactions
def test_gps_glitch_20m_is_a_position_jump_failsafe(tmp_path):
    with fly(tmp_path, ["--fault", f"gps_glitch@{T}:3=20"]) as f:
        assert f.wait(60) == 2, f.report()
        assert f.summary["failsafe"][0] == "position_jump", f.report()
        reaction = f.summary["failsafe_t"] - T
        assert reaction <= 0.40, reaction             # GPS delay 150 ms + fix period + detection
        assert max_dev(f, T, f.summary["failsafe_t"]) < 0.3, f.report()   # before it followed the glitch
    log, rep = story(f)
    assert any("FAILSAFE position_jump" in e["text"] for e in rep["failsafes"]), rep["failsafes"]
    assert log_events(log, r"autopilot in AUTO.LOITER")


def test_imu_dropout_100ms_continues_under_the_imu_timeout(tmp_path):
    # 100 ms without HIGHRES_IMU is shorter than failsafe.imu_timeout_s (0.3 s: real stacks deliver
    # gaps up to 213 ms, docs/failsafes.md): no failsafe; the law does not step over the gap
    # (MAX_STEP_DT 0.1 s), the autopilot flies the last setpoint meanwhile
    with fly(tmp_path, ["--fault", f"imu_drop@{T}:0.1"]) as f:
        assert f.wait(90) == 0, f.report()
        assert f.summary["failsafe"] is None, f.report()
        assert max_dev(f, T, T + 3) < 0.3, f.report()
        # the watchdog saw the gap (it looks at each position sample, 20 ms apart) and let it be
        assert 0.08 <= f.summary["watchdog_max_age_s"]["imu"] < 0.3, f.summary["watchdog_max_age_s"]
        assert f.console_lines(r"^IMU gap of 10\d ms: no step over it"), f.report()
    log, rep = story(f)
    imu = stream_times(log, "/mavlink/in/HIGHRES_IMU")
    assert np.diff(imu).max() >= 0.1                    # the gap itself is in the log
    assert not any("FAILSAFE" in e["text"] for e in rep["failsafes"])


def test_imu_dropout_400ms_is_an_imu_failsafe(tmp_path):
    with fly(tmp_path, ["--fault", f"imu_drop@{T}:0.4"]) as f:
        assert f.wait(60) == 2, f.report()
        assert f.summary["failsafe"][0] == "imu_stale", f.report()
        # > 300 ms without IMU, seen at the next position sample (50 Hz); latched: the stream
        # coming back 100 ms later does not resume the flight
        assert 0.300 <= f.summary["failsafe_t"] - T <= 0.325, f.summary["failsafe_t"]
    log, rep = story(f)
    imu = stream_times(log, "/mavlink/in/HIGHRES_IMU")
    # the gap itself is in the log: no sample from the fault to the failsafe.  (Not a diff across
    # the gap: after the failsafe the daemon stops stepping the lockstep stub, which resumes the
    # stream only after its lockstep timeout, 2 s of wall time; a daemon that has handed over and
    # exited by then never records the stream's return: flake hunt run 6.)
    fs_t = f.summary["failsafe_t"]
    assert imu[imu <= T].size and not np.any((imu > T + 0.004) & (imu < fs_t)), (imu[imu > T - 0.02][:10], fs_t)
    assert fs_t - imu[imu <= fs_t].max() >= 0.3
    assert any("FAILSAFE imu_stale" in e["text"] for e in rep["failsafes"])


def test_link_cut_5s_reconnects_and_does_not_resume(tmp_path):
    with fly(tmp_path, ["--fault", f"packet_loss.companion@{T}:5=100"]) as f:
        assert f.wait(60) == 3, f.report()
        assert f.console_lines(r"^FAILSAFE link_lost: no autopilot heartbeat for 3\.0 s"), f.report()
        assert f.console_lines(r"^link back"), f.report()
    log, rep = story(f)
    ev = [e["text"] for e in rep["failsafes"]]
    assert any("FAILSAFE link_lost" in e for e in ev), ev
    # the story: the stream ran up to the cut, then no HIGHRES_IMU for the 5 s of it (a sample
    # after the link came back is in the log only if one arrived before the daemon's exit: a
    # race with the exit under load, so the gap is judged from the cut, not as a diff across it)
    imu = stream_times(log, "/mavlink/in/HIGHRES_IMU")
    assert imu[imu <= T + 0.01].max() > T - 0.01
    after = imu[imu > T + 0.01]
    assert after.size == 0 or after.min() > T + 4.5, after[:3]
    sp = log.messages["/mavlink/out/SET_ATTITUDE_TARGET"][-1]["time_boot_ms"] * 1e-3
    assert sp < T + 0.01


def test_sitl_restart_mid_flight_stops_commanding(tmp_path):
    with fly(tmp_path, hold=30.0) as f:
        assert f.wait_sim_time(T, 40), f.report()
        f.restart_sitl()                                  # same ports, a fresh boot
        # Lockstep runs many times faster than the wall clock, so the old boot ran on a little
        # after T before it was stopped: its own exit line says when its clock stopped.
        t_end = float(re.search(r"sitl_stub: t=([0-9.]+)s", f.sitl_stderr).group(1))
        code = f.wait(60)
        assert code == 2, f.report()
        # the new boot's first HEARTBEAT (POSCTL, disarmed) or its IMU clock restarting at 0,
        # whichever arrives first, ends the control at once
        reason = f.summary["failsafe"][0]
        assert reason in ("takeover", "autopilot_reboot"), f.report()
        assert f.texts(rf"^FAILSAFE {reason}"), [t.text for t in f.statustexts]
        # the failsafe came with the new boot: at the old boot's last sample, not later
        assert t_end >= T and abs(f.summary["failsafe_t"] - t_end) < 0.1, (t_end, f.report())
    log, rep = story(f)
    assert any(f"FAILSAFE {reason}" in e["text"] for e in rep["failsafes"])
    # The reason is decided by which of the new boot's first messages the daemon reads first;
    # the log must hold that message, whichever it was (not a timing-dependent side effect).
    if reason == "autopilot_reboot":
        assert log_events(log, r"went backwards")       # the new boot's IMU clock, restarted
    else:
        # the new boot's HEARTBEAT: disarmed and not OFFBOARD (main mode 6), after the flight's
        # armed OFFBOARD heartbeats (the log keeps the receive order)
        hbs = [m for m in log.messages["/mavlink/in/HEARTBEAT"] if m["autopilot"] == 12]
        flying = [i for i, m in enumerate(hbs) if m["base_mode"] & 128 and (m["custom_mode"] >> 16) & 0xFF == 6]
        assert flying, "no armed OFFBOARD heartbeat in the log"
        assert any(not m["base_mode"] & 128 and (m["custom_mode"] >> 16) & 0xFF != 6
                   for m in hbs[flying[-1] + 1:]), "no heartbeat of the new boot in the log"
    arms = [m for m in log.messages["/mavlink/out/COMMAND_LONG"] if m["command"] == 400 and m["param1"] == 1.0]
    assert len(arms) == 1, arms                        # the new boot was never armed by us
    # nothing was sent to the new boot: every setpoint is from the first one's clock
    sps = [m["time_boot_ms"] for m in log.messages["/mavlink/out/SET_ATTITUDE_TARGET"]]
    assert sps == sorted(sps)


def test_autopilot_leaving_offboard(tmp_path):
    with fly(tmp_path, hold=30.0) as f:
        assert f.wait_sim_time(T, 40), f.report()
        f.gcs_set_mode_px4(4, 3)                           # AUTO.LOITER from the GCS
        assert f.wait(60) == 2, f.report()
        assert f.summary["failsafe"][0] == "takeover", f.report()
    log, rep = story(f)
    assert any("FAILSAFE takeover" in e["text"] for e in rep["failsafes"])
    modes = [m for m in log.messages["/mavlink/out/COMMAND_LONG"] if m["command"] == 176]
    assert len(modes) == 1                             # OFFBOARD once, never re-entered
