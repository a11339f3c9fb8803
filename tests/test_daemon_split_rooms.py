"""The rooms moved out of the daemon's shell in the split (issue 21 item 3), each driven with
explicit times and small fakes, without a link or an event loop: the vehicle inputs
(vtol_offboard/vehicle_inputs.py), the raw-GPS wiring (gps_wiring.py), the home watch
(home_watch.py), the dispatch table (dispatch.py), the status line (status_line.py), the flight
summary (flight_summary.py), the log's metadata (flight_metadata.py) and the stream list
(streams.stream_list)."""
from __future__ import annotations

import datetime
import math
import os
import types

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from vtol_offboard import dispatch, effects as fx, flight_metadata, flight_summary, gps_wiring  # noqa: E402
from vtol_offboard.autopilot.sequence import Phase  # noqa: E402
from vtol_offboard.config import Config  # noqa: E402
from vtol_offboard.control_step import StepResult  # noqa: E402
from vtol_offboard.home import Home, HomeSelector  # noqa: E402
from vtol_offboard.home_watch import HomeWatch, ned_from_global  # noqa: E402
from vtol_offboard.reference import Waypoint  # noqa: E402
from vtol_offboard.safety import Action, Decision, Reason  # noqa: E402
from vtol_offboard.settling import SettlingMeter  # noqa: E402
from vtol_offboard.status_line import StatusPacing, StatusSnapshot, status_line  # noqa: E402
from vtol_offboard.streams import StreamNegotiation, stream_list  # noqa: E402
from vtol_offboard.takeoff import LiftoffState  # noqa: E402
from vtol_offboard.vehicle_clock import VehicleClock  # noqa: E402
from vtol_offboard.vehicle_inputs import (NONFINITE, VehicleInputs, baro_altitude, decode_imu,  # noqa: E402
                                          step_record)

MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
LAT, LON, ALT = 47.397742, 8.545594, 488.0
E7 = (round(LAT * 1e7), round(LON * 1e7), round(ALT * 1e3))


def imu(tus, acc=(0.0, 0.0, -9.81), mag=(0.2, 0.0, 0.45), fu=0x1FF, abs_pressure=0.0, pressure_alt=0.0):
    return MAV.highres_imu_encode(tus, *acc, 0, 0, 0, *mag, abs_pressure, 0, pressure_alt, 0, fu)


class FakeSeq:
    """The sequencer's side the rooms touch."""

    def __init__(self, commanding=False, phase=Phase.HOLD):
        self.commanding, self.phase, self.in_control_mode = commanding, phase, True
        self.imu_times, self.positions, self.accuracy, self.liftoff = [], [], None, None
        self.ground_contact_s, self.extra_wait, self.imu_seen, self.p = 0.0, "", True, None
        self.setpoints, self.airborne = "control", True
        self.goal, self.heading_goal = (1.0, 2.0, -3.0), 0.5

    def on_imu(self, t): self.imu_times.append(t)
    def on_position(self, t, p, v): self.positions.append((t, p, v))
    def on_position_accuracy(self, m): self.accuracy = m
    def on_liftoff(self, t, p, v): self.liftoff = ("lifted", t)
    def on_liftoff_failed(self, t, reason): self.liftoff = ("failed", reason)


def fake_step(contact_s=0.0, ramp=None):
    est = types.SimpleNamespace(hover_thrust=0.42, rel_std=0.1)
    dist = types.SimpleNamespace(c=0.3, b=(0.1, -0.2))
    return types.SimpleNamespace(contact_s=contact_s, ramp=ramp, estimator=est, b1=(0.2, 0.0, 0.45), disturbance=dist)


# ---------------------------------------------------------------- vehicle inputs: decoding
def test_decode_imu_needs_a_fresh_accelerometer_and_keeps_a_stale_magnetometer_out():
    assert decode_imu(imu(1000, fu=0x1C0)) is None                  # magnetometer only: no sample
    s = decode_imu(imu(2000, fu=0x03F))                              # acc + gyro, magnetometer stale
    assert s.time_usec == 2000 and s.acc == pytest.approx((0, 0, -9.81)) and s.mag is None
    assert decode_imu(imu(3000)).mag == pytest.approx((0.2, 0.0, 0.45))
    assert decode_imu(imu(4000, acc=(math.nan, 0, 0))) is NONFINITE
    assert decode_imu(imu(5000, mag=(math.inf, 0, 0))) is NONFINITE
    assert decode_imu(imu(6000, mag=(math.inf, 0, 0), fu=0x03F)) is not NONFINITE   # stale: not judged


def test_baro_altitude_prefers_the_raw_pressure_over_pressure_alt():
    assert baro_altitude(imu(1, abs_pressure=1013.25, pressure_alt=488.0, fu=0x1FF | 0x200 | 0x800)) \
        == pytest.approx(0.0, abs=0.5)
    assert baro_altitude(imu(1, pressure_alt=12.5, fu=0x1FF | 0x800)) == 12.5
    assert baro_altitude(imu(1, abs_pressure=1013.25)) is None        # not fresh


# ---------------------------------------------------------------- vehicle inputs: position
def test_position_samples_align_on_the_vehicle_clock_and_non_finite_ones_are_flagged_when_flying():
    vi = VehicleInputs(VehicleClock(lockstep=True))
    vi.clock.align("imu", 10.0, wall=0.0)
    assert vi.on_position(500.0, (1.0, 2.0, -3.0), (0.1, 0.0, 0.0), wall=0.0, commanding=False) == 10.0
    assert vi.p == (1.0, 2.0, -3.0) and vi.v_est == (0.1, 0.0, 0.0) and vi.last_pos_t == 10.0
    assert vi.on_position(500.02, (1.0, 2.0, -3.0), (0.1, 0.0, 0.0), 0.0, False) == pytest.approx(10.02)
    assert vi.on_position(500.04, (math.nan, 0, 0), (0, 0, 0), 0.0, commanding=False) is None
    assert vi.non_finite == "" and vi.counters["nonfinite_position"] == 1
    vi.on_position(500.06, (0, 0, 0), (math.inf, 0, 0), 0.0, commanding=True)
    assert vi.non_finite == "position" and vi.p == (1.0, 2.0, -3.0)


# ---------------------------------------------------------------- vehicle inputs: a step's outcome
def test_a_step_outcome_before_the_setpoint_goes_out():
    vi, seq, streams = VehicleInputs(VehicleClock(lockstep=True)), FakeSeq(commanding=True), StreamNegotiation()
    out, go = vi.on_step(StepResult("control", send=True, notes=[(6, "hello")]), 4000, None, 0.0, seq,
                         fake_step(contact_s=0.5), streams)
    assert go and out == [fx.say(6, "hello", True)]
    assert vi.last_imu_t == 0.004 and seq.imu_times == [0.004] and seq.ground_contact_s == 0.5
    assert streams.started_t == 0.004
    out, go = vi.on_step(StepResult("gap", dt=0.25), 254000, 4000, 0.0, seq, fake_step(), streams)
    assert not go and out == [fx.say(4, "IMU gap of 250 ms: no step over it")] and vi.counters["imu_gaps"] == 1
    for k in range(4):
        out, go = vi.on_step(StepResult("rejected", error="bad"), 258000 + k, 0, 0.0, seq, fake_step(), streams)
    assert vi.bad_samples == 4 and out == [] and not go      # said three times, counted four
    vi.on_sent(StepResult("control", thrust=0.5, cmd="cmd"))
    assert vi.bad_samples == 0 and vi.last_cmd == "cmd" and vi.last_thrust == 0.5
    assert vi.on_step(StepResult("nonfinite_command"), 262000, 0, 0.0, seq, fake_step(), streams)[1] is False
    assert vi.non_finite == "command"


def test_a_repeated_stamp_is_skipped_and_a_reboot_while_flying_asks_for_the_safety_check():
    vi, seq, streams = VehicleInputs(VehicleClock(lockstep=True)), FakeSeq(commanding=True), StreamNegotiation()
    vi.clock.align("imu", 5.0, 0.0)
    out, go = vi.on_step(StepResult("repeat"), 5000000, 5000000, 0.0, seq, fake_step(), streams)
    assert not go and out == [fx.say(4, "IMU time_usec went backwards or repeated (5000000 -> 5000000): "
                                        "sample skipped")]
    out, go = vi.on_step(StepResult("reboot"), 4000, 5000000, 0.0, seq, fake_step(), streams)
    assert out[-1] == fx.CHECK_SAFETY and vi.rebooted and "imu" not in vi.clock.offsets
    assert seq.imu_times == []      # neither sample reached the sequencer


def test_lift_off_seen_is_said_and_told_to_the_sequencer():
    vi, seq = VehicleInputs(VehicleClock(lockstep=True)), FakeSeq(phase=Phase.LIFTOFF)
    ramp = types.SimpleNamespace(state=LiftoffState.LIFTED, liftoff_thrust=0.47, t=1.25, hover_prior=0.5)
    out, go = vi.on_step(StepResult("liftoff", send=True), 4000, None, 0.0, seq, fake_step(ramp=ramp),
                         StreamNegotiation())
    assert go and seq.liftoff == ("lifted", 0.004)
    assert out == [fx.say(6, "lift-off seen at thrust 0.47 after 1.2 s: hover about 0.42 (prior 0.50)", True),
                   fx.TICK]
    ramp.state, ramp.reason = LiftoffState.FAILED, "no lift"
    assert vi.liftoff_progress(seq, fake_step(ramp=ramp), 1.0) == [fx.TICK] and seq.liftoff == ("failed", "no lift")
    assert vi.liftoff_progress(FakeSeq(phase=Phase.HOLD), fake_step(ramp=ramp), 1.0) == []


def test_safety_inputs_keep_the_largest_ages_while_commanding_and_the_first_failsafe():
    vi = VehicleInputs(VehicleClock(lockstep=True))
    vi.last_imu_t, vi.last_pos_t, vi.last_hb_wall = 1.0, 0.9, 50.0
    s = vi.safety_inputs(1.1, FakeSeq(commanding=False), wall=51.0)
    assert vi.watchdog_max_age == {"imu": 0.0, "position": 0.0}
    assert (s.now, s.last_imu, s.last_position, s.wall_now, s.last_heartbeat_wall) == (1.1, 1.0, 0.9, 51.0, 50.0)
    vi.safety_inputs(1.3, FakeSeq(commanding=True), wall=51.2)
    assert vi.watchdog_max_age == pytest.approx({"imu": 0.3, "position": 0.4})
    assert vi.safety_inputs(1.3, FakeSeq(True, Phase.LINK_LOST), 51.2).last_heartbeat_wall is None
    gps = types.SimpleNamespace(jump=7.0, why="GPS: jumped")
    s = vi.safety_inputs(1.3, FakeSeq(True), 51.2, gps)
    assert (s.position_jump, s.position_why) == (7.0, "GPS: jumped")
    vi.on_failsafe(Decision(Reason.IMU_STALE, Action.HOLD, "imu"), 1.5)
    vi.on_failsafe(Decision(Reason.GEOFENCE, Action.HOLD, "fence"), 2.0)
    assert vi.failsafe_reaction == ("imu_stale", pytest.approx(0.5)) and vi.failsafe_t == 1.5


def test_step_record_has_the_fields_the_log_has_always_had():
    ref = types.SimpleNamespace(p=(0, 0, -3), v=(0, 0, 0), a=(0, 0, 0), j=(0, 0, 0), chi=0.1, chi_dot=0.0)
    r = StepResult("control", thrust=0.5, ref=ref, sat_thrust=True, integrated=True)
    vi = VehicleInputs(VehicleClock())
    vi.p, vi.v, vi.v_est = (0, 0, -2.9), (0, 0, 0.1), (0, 0, 0.2)
    rec = step_record(vi, fake_step(), FakeSeq(), r, (0, 0, -9.8), 4000, 0.002)
    assert list(rec) == ["p", "v", "v_est", "b1", "b2", "p_ref", "v_ref", "a_ref", "j_ref", "target", "thrust",
                         "chi_ref", "chi_dot_ref", "heading_goal", "sat_thrust", "sat_rate", "imu_time_usec",
                         "latency", "phase", "integrate", "hover_thrust", "thrust_map_rel_std",
                         "a_delta", "drag_c", "dist_b"]      # issue 19's disturbance feedforward
    assert rec["phase"] == "hold" and rec["target"] == (1.0, 2.0, -3.0) and rec["latency"] == 0.002


# ---------------------------------------------------------------- the raw-GPS wiring
class FakeGps:
    ALT_CHECK_WARN_M, ALT_CHECK_TAU_S = 2.0, 5.0

    def __init__(self):
        self.origin, self.counters, self.scatter_m, self.why, self.alt_disagreement = None, {"used": 0}, 0.6, "", 0.0
        self.imu = []

    def on_fix(self, fix):
        self.counters["used"] += 1
        self.origin = (LAT, LON, ALT)

    def origin_text(self): return "47.39774, 8.54559, 488 m"
    def on_imu(self, t, acc, baro, q_d): self.imu.append((t, baro, q_d))
    def sample(self, t): return types.SimpleNamespace(p=(1.0, 0.0, 0.0), v=(0.0, 0.0, 0.0))


def test_the_first_fix_with_an_origin_is_the_home_and_later_fixes_feed_the_watchdog():
    gps, vi, sel, seq = FakeGps(), VehicleInputs(VehicleClock()), HomeSelector(), FakeSeq()
    fix = types.SimpleNamespace(t=3.0)
    out = gps_wiring.on_fix(gps, vi, sel, seq, fix, now=3.0)
    assert out == [fx.say(6, "position source: GPS_RAW_INT and the barometer, no autopilot estimate; "
                             "origin 47.39774, 8.54559, 488 m", True), fx.HOME_KNOWN]
    assert sel.home.source == "GPS_RAW_INT" and seq.accuracy == 0.6 and vi.last_pos_t == 3.0
    gps.alt_disagreement, seq.commanding = 2.5, True
    out = gps_wiring.on_fix(gps, vi, sel, seq, types.SimpleNamespace(t=3.1), now=3.1)
    assert out == [fx.say(4, "WARNING: the barometer's height and the GPS's disagree by +2.5 m (low-passed over "
                             "5 s): the height flown is the barometer's", True), fx.CHECK_SAFETY]
    assert gps_wiring.on_fix(gps, vi, sel, seq, types.SimpleNamespace(t=3.2), 3.2) == [fx.CHECK_SAFETY]   # once


def test_the_law_s_attitude_goes_into_the_gps_prediction_only_in_free_flight():
    gps, vi, seq = FakeGps(), VehicleInputs(VehicleClock()), FakeSeq()
    vi.last_cmd = types.SimpleNamespace(q_d=(1, 0, 0, 0))
    gps_wiring.on_imu(gps, vi, seq, 0.0, 1.0, (0, 0, -9.8), 10.0, now=1.0)
    gps_wiring.on_imu(gps, vi, seq, 0.2, 1.004, (0, 0, -9.8), None, now=1.004)   # touching the ground
    assert gps.imu == [(1.0, 10.0, (1, 0, 0, 0)), (1.004, None, None)]
    assert vi.p == (1.0, 0.0, 0.0) and seq.positions[-1] == (1.004, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0))


# ---------------------------------------------------------------- the home watch
def test_what_the_home_is_needed_for():
    assert HomeWatch.needs(magfield_vector=None, position_source="local", mission_source=None,
                           raw_gps=False).why == "for the World Magnetic Model r1"
    w = HomeWatch.needs(magfield_vector=(0.2, 0, 0.4), position_source="global", mission_source="autopilot",
                        raw_gps=False)
    assert w.why == ('for the NED origin of position.source = "global" and for the mission\'s geodetic positions')
    assert w.global_source
    assert HomeWatch.needs(magfield_vector=None, position_source="gps", mission_source=None, raw_gps=True).why == ""


def test_home_requests_go_once_a_second_until_decided():
    w, sel = HomeWatch("for r1"), HomeSelector()
    assert [w.request_due(sel, t) for t in (0.0, 0.5, 1.0, 1.9, 2.0)] == [True, False, True, False, True]
    sel.on_home_position(0.0, *E7)
    assert not w.request_due(sel, 10.0)
    assert not HomeWatch("").request_due(HomeSelector(), 0.0)


def test_home_position_decides_and_a_late_one_is_reported_not_used():
    w, sel, seq = HomeWatch("for r1"), HomeSelector(wait_s=3.0), FakeSeq()
    assert w.progress(sel, seq, 0.0) == [] and seq.extra_wait.startswith("HOME_POSITION or a 3D GPS fix (for r1)")
    assert w.on_home_position(sel, seq, 1.0, *E7) == [fx.HOME_KNOWN]
    fallback = HomeSelector(wait_s=0.0)
    fallback.on_gps_raw(0.0, 3, 10)
    fallback.on_global(0.0, *E7)
    assert w.progress(fallback, seq, 1.0) == []               # no position yet: the wait has not begun
    seq.p = (0.0, 0.0, 0.0)
    assert w.progress(fallback, seq, 1.0) == [fx.HOME_KNOWN]
    out = w.on_home_position(fallback, seq, 2.0, E7[0] + 1000, E7[1], E7[2])
    assert len(out) == 1 and out[0][:2] == ("say", 5) and "11.1 m away horizontally; keeping the first" in out[0][2]
    assert w.on_home_position(fallback, seq, 3.0, *E7) == []      # said once


def test_global_position_in_ned_about_the_home():
    assert ned_from_global(*E7, (LAT, LON, ALT)) == pytest.approx((0, 0, 0), abs=1e-6)
    n, e, d = ned_from_global(E7[0] + 1000, E7[1], E7[2] - 2000, (LAT, LON, ALT))
    assert n == pytest.approx(11.1, abs=0.1) and e == pytest.approx(0, abs=1e-3) and d == pytest.approx(2, abs=0.01)


# ---------------------------------------------------------------- the dispatch table
def test_routes_by_type_and_configuration():
    kw = dict(position_source="local", raw_gps=False, home_needed=True, mission=False)
    assert dispatch.route("LOCAL_POSITION_NED", **kw) == "local_position"
    assert dispatch.route("LOCAL_POSITION_NED", **{**kw, "position_source": "global"}) is None
    assert dispatch.route("HOME_POSITION", **kw) == "home_position"
    assert dispatch.route("HOME_POSITION", **{**kw, "home_needed": False}) is None
    raw = {**kw, "position_source": "gps", "raw_gps": True}
    assert [dispatch.route(t, **raw) for t in sorted(dispatch.ESTIMATOR_ONLY)] == [None] * 4
    assert dispatch.route("GPS_RAW_INT", **raw) == "gps_raw"
    assert dispatch.route("MISSION_COUNT", **kw) is None and dispatch.route("MISSION_COUNT", **{**kw, "mission": True}) \
        == "mission"
    assert dispatch.route("SYS_STATUS", **kw) is None and dispatch.route("HIGHRES_IMU", **kw) is None


def test_only_an_autopilot_heartbeat_binds():
    def hb(typ=2, ap=12, sysid=1, comp=1):
        m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=comp)
        return m.decode(bytearray(m.heartbeat_encode(typ, ap, 0, 0, 3).pack(m)))
    assert dispatch.is_autopilot(hb())
    assert not dispatch.is_autopilot(hb(typ=6)) and not dispatch.is_autopilot(hb(typ=18))   # GCS, companion
    assert not dispatch.is_autopilot(hb(ap=8))
    assert not dispatch.is_autopilot(hb(sysid=2), target_system=1) and dispatch.is_autopilot(hb(sysid=2))
    assert not dispatch.is_autopilot(hb(comp=2), target_component=1)


def test_small_decodings():
    assert dispatch.text(b"EKF3 origin\x00\x00") == "EKF3 origin" and dispatch.text("ok\x00") == "ok"
    yaw = math.radians(30)
    assert dispatch.quaternion_yaw(math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)) == pytest.approx(yaw)
    t = MAV.set_position_target_local_ned_encode(0, 1, 1, 1, 0xFF8, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert dispatch.gcs_target(t, 1, 1) == ((1.0, 2.0, -3.0), None)
    assert dispatch.gcs_target(t, 2, 1) == (None, None)                      # not for us: silent
    t.coordinate_frame = 8
    assert dispatch.gcs_target(t, 1, 1) == (None, "gcs_target_ignored")
    t.coordinate_frame, t.x = 1, math.nan
    assert dispatch.gcs_target(t, 1, 1) == (None, "gcs_target_nonfinite")


# ---------------------------------------------------------------- the status line
def test_status_line_text_and_pacing():
    snap = StatusSnapshot("hold", 12.345, (1.0, 2.0, -3.0), (1.0, 2.0, -2.0), (1.0, 2.0, -5.0), math.radians(90),
                          0.0, math.radians(180), 0.47, 249.6, 50.2, 3, 0)
    assert status_line(snap) == (
        "hold           t=  12.35s pos N  1.00 E  2.00 D -3.00 ref N  1.00 E  2.00 D -2.00 e_ref=1.00 "
        "e_goal= 2.00m hdg= 90.0 (ref   0.0 goal 180.0) deg thr=0.47 imu=250Hz pos=50Hz sat=3 rec_drop=0")
    assert "pos N   nan" in status_line(StatusSnapshot("takeoff", 0.0, None)) \
        and "hdg=  n/a" in status_line(StatusSnapshot("takeoff", 0.0, None))
    pace = StatusPacing(1.0, last_wall=0.0)
    assert [pace.due(t) for t in (0.5, 1.0, 1.5, 2.05)] == [False, True, False, True]
    line = status_line(snap)
    assert pace.new(line) and not pace.new(line.replace("imu=250Hz", "imu=0Hz")) and pace.new(line.replace("hold ", "land "))


# ---------------------------------------------------------------- the flight summary
SUMMARY_KEYS = ["exit_code", "phase", "reason", "duration_s", "settle_times_s", "final_position", "final_error_m",
                "targets", "log", "steps", "thrust_saturations", "rate_clips", "warnings", "mission", "hold_radius_m",
                "hover_thrust", "disturbance", "r1_source", "position_source", "failsafe_action", "gps", "home", "failsafe",
                "failsafe_t", "watchdog_max_age_s", "link", "counters", "recorder_dropped"]


def control_step():
    from vtol_offboard import config as config_mod
    from vtol_offboard.control_step import ControlStep
    cfg = Config()
    return ControlStep(cfg.gains, config_mod.thrust_prior(cfg.thrust), prior_source="the configuration")


def test_the_summary_keys_and_the_end_line():
    parts = flight_summary.FlightParts(5, None, control_step(), SettlingMeter(), None, None, True, None, "local",
                                       "hold")
    s = flight_summary.summary(parts)
    assert list(s) == SUMMARY_KEYS
    assert (s["phase"], s["reason"], s["warnings"], s["steps"], s["gps"], s["home"], s["link"]) == \
        ("no autopilot", "", [], 0, None, None, {})
    assert s["position_source"] == "LOCAL_POSITION_NED (the autopilot's estimate)"
    assert s["hover_thrust"]["prior_source"] == "the configuration" and s["hover_thrust"]["learned"] is not None
    assert flight_summary.end_line(None, 5) is None
    seq = types.SimpleNamespace(phase=Phase.DONE, reason="landed", warnings=["w"], hold_radius=0.3)
    assert flight_summary.end_line(seq, 0) == "end: done (landed), exit 0"
    seq.reason = ""
    assert flight_summary.end_line(seq, 0) == "end: done, exit 0"
    meter = SettlingMeter(band_min=0.2)
    for k in range(200):
        meter.update(k * 0.02, (0.0, 0.0, -3.0 + 0.5 * math.exp(-k * 0.1)), (0.0, 0.0, -3.0), "hold")
    s = flight_summary.summary(flight_summary.FlightParts(
        0, seq, control_step(), meter, 4.0, (0.0, 0.0, -3.0), False, "configuration (magfield.vector)", "gps",
        "land", home=Home(LAT, LON, ALT, "GPS_RAW_INT"), failsafe=("imu_stale", 0.1), failsafe_t=3.0,
        counters={"imu_gaps": 2}, link_stats={"stranger_datagrams": 1}, recorder_dropped=4))
    assert s["phase"] == "done" and s["warnings"] == ["w"] and s["hold_radius_m"] == 0.3
    assert s["final_error_m"] == pytest.approx(0.0, abs=1e-3) and len(s["targets"]) == 1
    assert s["hover_thrust"]["learned"] is None and s["home"]["source"] == "GPS_RAW_INT"
    assert (s["failsafe"], s["failsafe_t"], s["counters"], s["link"], s["recorder_dropped"]) == \
        (("imu_stale", 0.1), 3.0, {"imu_gaps": 2}, {"stranger_datagrams": 1}, 4)
    assert flight_summary.for_log(s) == {k: s[k] for k in flight_summary.LOG_KEYS}
    assert flight_summary.position_source_text("elsewhere") == "elsewhere"


# ---------------------------------------------------------------- the log's metadata
def test_the_metadata_record_is_written_again_complete_once_r1_is_known():
    cfg = Config()
    meta = flight_metadata.initial(cfg, "udpin:0.0.0.0:14540", [Waypoint(0, 0, -3, 1.0)], land=True, dry_run=False,
                                   settling=SettlingMeter(band_min=0.3))
    assert meta["settling"] == {"band_frac": SettlingMeter().band_frac, "band_min_m": 0.3}
    assert "r1" not in meta and meta["waypoints"][0]["d"] == -3 and meta["position_source"] == "local"
    started = datetime.datetime(2026, 12, 22, tzinfo=datetime.timezone.utc)
    full = flight_metadata.with_r1(meta, (0.2, 0.0, 0.45), "configuration", started=started)
    assert full["r1"] == [0.2, 0.0, 0.45] and full["start_time_utc"] == started.isoformat()
    assert full["nonfinite_floats"] == "null" and "start_time_utc" not in meta and meta["r1"] == [0.2, 0.0, 0.45]
    assert flight_metadata.with_r1(meta, (0.2, 0.0, 0.45), "configuration") is None      # unchanged
    again = flight_metadata.with_r1(meta, (0.2, 0.0, 0.45), "configuration", force=True)
    assert again is not None and "start_time_utc" not in again                           # no recorder start


# ---------------------------------------------------------------- the stream list
def test_the_stream_list():
    base = [(105, 250.0), (32, 50.0), (24, 5.0)]
    assert stream_list(base, heartbeat_hz=1.0) == base
    assert stream_list(base, heartbeat_hz=10.0, truth=(115, 50.0), gps_hz=10.0, mission=True) == \
        [(105, 250.0), (32, 50.0), (24, 10.0), (0, 10.0), (115, 50.0), (42, 1.0)]
    assert stream_list(base, heartbeat_hz=0.0, truth=(115, 0.0)) == base
