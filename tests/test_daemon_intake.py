"""The flight's rooms (vtol_offboard/flight_rooms.py) and the intake (vtol_offboard/intake.py):
what each message means, driven with explicit times and no link, no recorder, no event loop;
then the small pure helpers the shell calls (startup lines, the summary's parts, the status
snapshot, the mission messages' encoding)."""
from __future__ import annotations

import datetime
import math
import os
import types

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from vtol_offboard import effects as fx, flight_metadata, flight_summary, intake  # noqa: E402
from vtol_offboard.autopilot.px4 import custom_mode  # noqa: E402
from vtol_offboard.autopilot.sequence import Phase  # noqa: E402
from vtol_offboard.config import Config  # noqa: E402
from vtol_offboard.flight_rooms import FlightRooms  # noqa: E402
from vtol_offboard.mission_protocol import encode_send  # noqa: E402
from vtol_offboard.reference import Waypoint  # noqa: E402
from vtol_offboard.status_line import snapshot_of, status_line  # noqa: E402

PX4_AUTOPILOT = 12
R1 = (0.2, 0.0, 0.45)
LAT, LON, ALT = 47.397742, 8.545594, 488.0
E7 = (round(LAT * 1e7), round(LON * 1e7), round(ALT * 1e3))
PEER = types.SimpleNamespace(target_system=1, target_component=1)


def decoded(msg, sysid=1, comp=1):
    m = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=comp)
    return m.decode(bytearray(msg.pack(m)))


ENC = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def rooms(**cfg):
    r = FlightRooms(Config().with_(link={"lockstep": True}, **cfg), [Waypoint(0, 0, -3, 1.0)])
    return r


def bound(**cfg):
    r = rooms(**cfg)
    r.bind(PX4_AUTOPILOT, 0.0)
    return r


def heartbeat(armed=False, mode=custom_mode(4, 3), comp=1):
    base = 0x80 * armed | 1
    return decoded(ENC.heartbeat_encode(2, PX4_AUTOPILOT, base, mode, 3), comp=comp)


def run(r, name, msg, vwall=0.0, wall=0.0):
    return intake.HANDLERS[name](r, msg, vwall, wall, PEER)


# ---------------------------------------------------------------- the rooms
def test_rooms_from_the_configuration_and_the_bind():
    r = rooms(magfield={"vector": R1})
    assert r.r1 == R1 and r.r1_source == "configuration (magfield.vector)" and r.home.why == ""
    assert r.gps is None and r.seq is None and r.inputs.clock is r.clock
    r.bind(PX4_AUTOPILOT, 0.0)
    seq = r.seq
    assert r.dialect.name == "px4" and seq.extra_wait == "" and r.mission is None
    r.bind(PX4_AUTOPILOT, 1.0)
    assert r.seq is seq                                          # bound again: the same flight
    assert (0, 10.0) in r.stream_list()                          # [streams] heartbeat_hz
    w = bound()                                                  # no vector: the home is waited for
    assert w.home.why == "for the World Magnetic Model r1"
    assert w.seq.extra_wait.startswith("HOME_POSITION or a 3D GPS fix (for the World Magnetic Model r1)")
    g = FlightRooms(Config().with_(position={"source": "gps"}), [], mission_source="autopilot")
    g.bind(PX4_AUTOPILOT, 0.0)
    assert g.gps is not None and g.home.why == "" and g.mission is not None and g.safety.action.value == "land"
    assert [x for x in g.stream_list() if x[0] in (24, 42)] == [(24, g.cfg.gps.stream_hz), (42, 1.0)]
    assert g.rate_rows()[1][0] == "GPS_RAW_INT" and w.rate_rows()[1][0] == "position"


def test_r1_from_a_configured_home_and_the_controller_needs_it():
    r = rooms(magfield={"home_lat_deg": LAT, "home_lon_deg": LON, "home_alt_m": ALT})
    with pytest.raises(RuntimeError, match="r1 unknown"):
        r.start_controller()
    r.r1_from_configured_home(datetime.datetime(2026, 12, 15, tzinfo=datetime.timezone.utc))
    assert r.r1_source.startswith("World Magnetic Model at ") and 0.4 < r.r1[2] < 0.5     # dips ~64 deg there
    r.start_controller()
    assert r.step.ctrl is not None


# ---------------------------------------------------------------- the intake
def test_a_heartbeat_of_an_armed_vehicle_at_the_start_is_not_taken_over():
    r = bound(magfield={"vector": R1})
    assert run(r, "heartbeat", heartbeat(comp=2)) == []                   # another component
    assert run(r, "heartbeat", heartbeat(), wall=5.0) == [] and r.inputs.last_hb_wall == 5.0
    assert r.seq.phase is Phase.WAIT_ESTIMATE
    out = run(r, "heartbeat", heartbeat(armed=True))
    assert out == [fx.say(3, "the vehicle is already armed: not taking it over", True)]
    assert r.seq.phase is Phase.ERROR and r.seq.exit_code == 6 and run(r, "heartbeat", heartbeat(armed=True)) == []


def test_acks_go_to_the_stream_negotiation_the_home_counter_or_the_sequencer():
    r = bound(magfield={"vector": R1})
    r.streams.due(r.stream_list(), 0.0)
    assert run(r, "command_ack", decoded(ENC.command_ack_encode(511, 4, 0, 0, 255, 0))) == \
        [fx.say(4, "message interval for id 105 refused (result 4)")]
    assert run(r, "command_ack", decoded(ENC.command_ack_encode(512, 0, 0, 0, 255, 0))) == []
    assert r.inputs.counters["home_request_result_0"] == 1


def test_positions_reach_the_sequencer_and_a_gcs_target_outside_a_flight_is_refused():
    r = bound(magfield={"vector": R1})
    msg = decoded(ENC.local_position_ned_encode(1000, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0))
    assert run(r, "local_position", msg) == [] and r.inputs.p == (1.0, 2.0, -3.0) and r.seq.p == (1.0, 2.0, -3.0)
    t = decoded(ENC.set_position_target_local_ned_encode(0, 1, 191, 1, 0xFF8, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert run(r, "gcs_target", t) == [fx.say(5, "GCS target ignored: not in the mission or hold phase")]
    run(r, "statustext", decoded(ENC.statustext_encode(6, b"hello")))
    yaw = math.radians(90)
    run(r, "attitude_quaternion", decoded(ENC.attitude_quaternion_encode(0, math.cos(yaw / 2), 0, 0,
                                                                         math.sin(yaw / 2), 0, 0, 0)))
    assert r.inputs.autopilot_yaw == pytest.approx(yaw)


def test_the_global_source_has_no_position_before_the_home_and_then_is_ned_about_it():
    r = bound(position={"source": "global"}, magfield={"vector": R1})
    glob = decoded(ENC.global_position_int_encode(1000, *E7, 0, 150, -50, 20, 65535))
    assert run(r, "global", glob) == [] and r.inputs.p is None
    assert run(r, "home_position", decoded(ENC.home_position_encode(*E7, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0))) \
        == [fx.HOME_KNOWN]
    assert run(r, "global", glob) == [] and r.inputs.p == pytest.approx((0, 0, 0), abs=1e-6)
    assert r.inputs.v == pytest.approx((1.5, -0.5, 0.2))
    zero = decoded(ENC.global_position_int_encode(1100, 0, 0, 0, 0, 0, 0, 0, 65535))
    assert run(r, "global", zero) == [] and r.inputs.counters["global_position_at_0_0"] == 1


def test_home_known_takes_r1_from_the_field_model_on_the_date_given():
    r = bound()
    r.home_sel.on_home_position(0.0, *E7)
    out = intake.home_known(r, datetime.datetime(2026, 12, 15, tzinfo=datetime.timezone.utc))
    assert r.r1_source == "World Magnetic Model at HOME_POSITION 47.39774, 8.54559, 488 m"
    assert out == [fx.say(6, f"r1 from the {r.r1_source}: N {r.r1[0]:.4f} E {r.r1[1]:.4f} D {r.r1[2]:.4f} gauss",
                          True)] and r.seq.extra_wait == ""
    assert intake.home_known(r, None) == [fx.say(6, f"home from HOME_POSITION 47.39774, 8.54559, 488 m; "
                                                    f"r1 from the {r.r1_source}", True)]


def test_the_imu_sample_s_compute_part():
    r = bound(magfield={"vector": R1})
    imu = decoded(ENC.highres_imu_encode(4000, 0, 0, -9.81, 0, 0, 0, *R1, 0, 0, 0, 0, 0x1FF))
    out, res, sample = intake.imu(r, imu, 0.0)
    assert out == [] and sample.time_usec == 4000 and r.inputs.last_imu_t == 0.004 and r.seq.imu_seen
    stale = decoded(ENC.highres_imu_encode(8000, 0, 0, -9.81, 0, 0, 0, *R1, 0, 0, 0, 0, 0x1C0))
    assert intake.imu(r, stale, 0.0) == ([], None, None)
    bad = decoded(ENC.highres_imu_encode(8000, math.nan, 0, -9.81, 0, 0, 0, *R1, 0, 0, 0, 0, 0x1FF))
    assert intake.imu(r, bad, 0.0) == ([], None, None) and r.inputs.counters["nonfinite_imu"] == 1
    assert r.inputs.non_finite == ""          # not commanding: counted, not a failsafe


def test_the_safety_check_before_a_flight_and_while_commanding():
    r = rooms(magfield={"vector": R1})
    assert intake.check_safety(r, 0.0, 0.0) == (None, None)              # no autopilot yet
    r.bind(PX4_AUTOPILOT, 0.0)
    assert intake.check_safety(r, 0.0, 0.0) == (None, 0.0)
    r.seq.phase = Phase.HOLD                                             # commanding, no sample ever
    r.inputs.last_hb_wall = 0.0
    d, now = intake.check_safety(r, 0.0, 100.0)
    assert d is not None and r.inputs.failsafe_reaction[0] == d.reason.value and r.seq.phase is not Phase.HOLD


# ---------------------------------------------------------------- the shell's small pure helpers
def test_startup_lines():
    cfg = Config().with_(position={"source": "gps"})
    assert flight_metadata.startup_lines(cfg, "udpin:0.0.0.0:14540", None, None, None) == [
        "listening on udpin:0.0.0.0:14540 as system 1 component 191; waiting for the autopilot heartbeat",
        "position source: GPS_RAW_INT and the barometer (no autopilot estimate); failsafe and hand-over: land "
        "(the autopilot may have no position to hold)"]
    lines = flight_metadata.startup_lines(Config(), "x", "logs/f.mcap", R1, "configuration (magfield.vector)")
    assert lines[1:] == ["recording to logs/f.mcap", "position source: LOCAL_POSITION_NED (the autopilot's estimate)",
                         "r1 from the configuration (magfield.vector): N 0.2000 E 0.0000 D 0.4500"]


def test_the_summary_and_the_status_line_of_the_rooms():
    r = bound(magfield={"vector": R1})
    s = flight_summary.summary(flight_summary.parts_of(r, 0, 1.5, link_stats={"a": 1}, log="f.mcap",
                                                       recorder_dropped=2))
    assert (s["phase"], s["duration_s"], s["link"], s["log"], s["recorder_dropped"]) == \
        ("wait_heartbeat", 1.5, {"a": 1}, "f.mcap", 2)
    assert s["failsafe_action"] == r.safety.action.value and s["r1_source"] == "configuration (magfield.vector)"
    line = status_line(snapshot_of(r, 2.0, 7))
    assert line.startswith("wait_heartbeat t=   2.00s pos N   nan") and line.endswith("sat=0 rec_drop=7")


def test_mission_messages_are_encoded_for_the_bound_autopilot():
    S = types.SimpleNamespace
    m = encode_send(ENC, 1, 1, S(kind="request_int", seq=3))
    assert (m.get_type(), m.target_system, m.target_component, m.seq) == ("MISSION_REQUEST_INT", 1, 1, 3)
    assert encode_send(ENC, None, None, S(kind="request_list")).target_system == 0
    assert encode_send(ENC, 1, 1, S(kind="current", seq=2, total=5)).get_type() == "MISSION_CURRENT"
    assert encode_send(ENC, 1, 1, S(kind="reached", seq=2)).get_type() == "MISSION_ITEM_REACHED"
    assert encode_send(ENC, 1, 1, S(kind="ack", result=0)).type == 0
    with pytest.raises(KeyError):
        encode_send(ENC, 1, 1, S(kind="nonsense"))
