"""The mission protocol's client state machine, the item conversion, the progress and the change
watch (vtol_offboard/mission_protocol.py), and the stub's mission store (sitl_stub/missions.py):
pure, no sockets."""
from __future__ import annotations

import math
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from vtol_offboard import mission_protocol as mp  # noqa: E402
from vtol_offboard.reference import Geofence, MissionTracker, Waypoint  # noqa: E402
from sitl_stub.missions import MissionStore, mission_current  # noqa: E402

HOME = (47.397742, 8.545594, 488.0)


def geo(n, e, home=HOME):
    import pymap3d
    lat, lon, _ = pymap3d.ned2geodetic(n, e, 0.0, *home)
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def wp_item(seq, n, e, alt, hold=0.0, radius=0.0, yaw=math.nan, frame=mp.FRAME_GLOBAL_RELATIVE_ALT_INT):
    x, y = geo(n, e)
    return mp.MissionItem(seq, frame, mp.NAV_WAYPOINT, hold, radius, 0.0, yaw, x, y, alt)


# ---------------------------------------------------------------------------- the download
def test_download_requests_each_item_and_acknowledges_at_the_end():
    d = mp.MissionDownload()
    assert d.start(0.0) == [mp.Send("request_list")]
    assert d.on_count(0.1, 2) == [mp.Send("request_int", 0)]
    assert d.on_item(0.2, wp_item(1, 0, 0, 5)) == []          # out of order: ignored
    assert d.on_item(0.2, wp_item(0, 0, 0, 5)) == [mp.Send("request_int", 1)]
    assert d.on_item(0.3, wp_item(1, 1, 0, 5)) == [mp.Send("ack", result=0)]
    assert d.done and [i.seq for i in d.items] == [0, 1] and d.resent == 0


def test_download_retries_a_lost_answer_then_times_out_naming_the_step():
    d = mp.MissionDownload(timeout_s=1.0, retries=2)
    d.start(0.0)
    assert d.tick(0.9) == []
    assert d.tick(1.0) == [mp.Send("request_list")]            # retry 1
    d.on_count(2.0, 3)
    assert d.tick(2.5) == []
    assert d.tick(3.0) == [mp.Send("request_int", 0)]          # the item request is retried too
    assert d.on_item(3.5, wp_item(0, 0, 0, 5)) == [mp.Send("request_int", 1)]
    assert d.tick(4.5) == [mp.Send("request_int", 1)]
    assert d.tick(5.5) == [mp.Send("request_int", 1)]
    assert d.tick(6.5) == [] and not d.done
    assert "no MISSION_ITEM_INT 1 after 3 x MISSION_REQUEST_INT 1" in d.error, d.error
    assert d.resent == 4


def test_download_of_an_empty_mission_and_an_error_ack():
    d = mp.MissionDownload()
    d.start(0.0)
    assert d.on_count(0.1, 0) == [] and d.done and d.items == []
    d = mp.MissionDownload()
    d.start(0.0)
    d.on_count(0.1, 2)
    d.on_ack(0.2, 13)
    assert "MISSION_ACK invalid sequence" in d.error and not d.active


# ---------------------------------------------------------------------------- the conversion
def four_waypoints(first=0):
    """The 4-waypoint mission of the real-stack flights: take-off, a speed change, two headings,
    a land (relative altitudes, like a QGroundControl plan)."""
    s = first
    return [mp.MissionItem(s, 6, mp.NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 5.0),
            mp.MissionItem(s + 1, 2, mp.DO_CHANGE_SPEED, 1, 2.0, -1, 0, 0, 0, 0.0),
            wp_item(s + 2, 8, 0, 6, hold=1.0, radius=1.0, yaw=90.0),
            wp_item(s + 3, 8, 6, 6, hold=1.0, radius=1.0, yaw=180.0),
            wp_item(s + 4, 0, 6, 5, radius=0.75),
            mp.MissionItem(s + 5, 6, mp.NAV_LAND, 0, 0, 0, math.nan, *geo(0, 6), 0.0)]


def test_plan_converts_about_home_into_the_daemons_frame():
    items = four_waypoints()
    plan = mp.plan_from_items(items, home_geo=HOME, home_local=(1.0, -2.0, 0.3), fence=Geofence())
    w = plan.waypoints
    assert [(round(x.n, 1), round(x.e, 1), round(x.d, 2)) for x in w] == [
        (1.0, -2.0, -4.7), (9.0, -2.0, -5.7), (9.0, 4.0, -5.7), (1.0, 4.0, -4.7)]
    assert [x.speed for x in w] == [None, 2.0, 2.0, 2.0]          # from the DO_CHANGE_SPEED on
    assert [x.radius for x in w] == [None, 1.0, 1.0, 0.75]
    assert [x.yaw_deg for x in w] == [None, 90.0, 180.0, None]
    assert [x.hold_s for x in w] == [0.0, 1.0, 1.0, 0.0]
    assert plan.reached == [0, 2, 3, 4] and plan.land and plan.land_seq == 5


def test_amsl_frames_local_frame_and_the_ardupilot_home_item():
    home_item = mp.MissionItem(0, 0, mp.NAV_WAYPOINT, 0, 0, 0, 0, *geo(0, 0), 488.0)
    amsl = wp_item(1, 5, 0, 488.0 + 7.0, frame=mp.FRAME_GLOBAL_INT)
    local = mp.MissionItem(2, mp.FRAME_LOCAL_NED, mp.NAV_WAYPOINT, 0, 0, 0, 0, 30000, -10000, -4.0)
    plan = mp.plan_from_items([home_item, amsl, local], home_geo=HOME, home_local=(0, 0, 0), skip_home=True)
    assert plan.first_seq == 1 and plan.reached == [1, 2] and not plan.land
    assert math.isclose(plan.waypoints[0].n, 5.0, abs_tol=0.02) and math.isclose(plan.waypoints[0].d, -7.0)
    assert plan.waypoints[1].p == (3.0, -1.0, -4.0)


def test_refusals_name_every_item_and_why():
    items = [mp.MissionItem(0, 6, mp.NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0),
             mp.MissionItem(1, 6, 177, 1, 3, 0, 0, 0, 0, 0.0),                      # DO_JUMP
             wp_item(2, 80, 0, 5),                                                  # outside the fence
             wp_item(3, 5, 0, 5, frame=10),                                         # terrain frame
             mp.MissionItem(4, 2, mp.DO_CHANGE_SPEED, 1, 40.0, -1, 0, 0, 0, 0.0),   # too fast
             mp.MissionItem(5, 6, mp.NAV_LAND, 0, 0, 0, 0, 0, 0, 0.0),
             wp_item(6, 1, 1, 5)]                                                   # after the landing
    with pytest.raises(mp.MissionRefused) as exc:
        mp.plan_from_items(items, home_geo=HOME, fence=Geofence())
    r = {x.seq: x.reason for x in exc.value.refusals}
    assert sorted(r) == [1, 2, 3, 4, 6], r
    assert "DO_JUMP is not supported" in r[1]
    assert "outside the geofence" in r[2]
    assert "GLOBAL_TERRAIN_ALT, an unsupported frame" in r[3]
    assert "40 m/s outside" in r[4]
    assert "after item 5 (NAV_LAND)" in r[6]
    assert "item 1: DO_JUMP" in str(exc.value)


def test_no_mission_is_refused():
    with pytest.raises(mp.MissionRefused, match="holds no mission"):
        mp.plan_from_items([mp.MissionItem(0, 0, 16, 0, 0, 0, 0, 0, 0, 0.0)], home_geo=HOME, skip_home=True)


def test_a_waypoints_own_radius_only_tightens_the_hold():
    class AtGoal:
        at_goal = True

        def set_goal(self, goal, speed=None):
            pass
    tr = MissionTracker([Waypoint(0, 0, -5, 0.0, radius=0.1), Waypoint(9, 0, -5, 0.0, radius=2.0),
                         Waypoint(0, 0, -5, 0.0)], arrive_radius=0.2)
    tr.update(0.0, (0.15, 0, -5), AtGoal())
    assert tr.index == 0                      # inside the daemon's 0.2 m, not the item's 0.1 m
    tr.update(0.1, (0.05, 0, -5), AtGoal())
    assert tr.index == 1
    tr.update(0.2, (8.0, 0, -5), AtGoal())
    assert tr.index == 1                      # 1 m is inside the item's 2 m: not enough, 0.2 m holds
    tr.update(0.3, (8.85, 0, -5), AtGoal())
    assert tr.index == 2


# ---------------------------------------------------------------------------- progress and changes
def test_progress_current_and_reached_follow_the_flight():
    plan = mp.plan_from_items(four_waypoints(first=1), home_geo=HOME, skip_home=False)
    pr = mp.MissionProgress(plan, period_s=1.0)
    assert pr.update("takeoff", None, 0.0) == [("current", 1)]
    assert pr.update("takeoff", None, 0.5) == []
    assert pr.update("takeoff", None, 1.0) == [("current", 1)]           # again every period
    assert pr.update("mission", 0, 1.1) == []
    assert pr.update("mission", 2, 1.2) == [("current", 4), ("reached", 1), ("reached", 3)]
    assert pr.update("mission", 4, 1.3) == [("current", 6), ("reached", 4), ("reached", 5)]
    assert pr.update("land", 4, 1.4) == []
    assert pr.update("disarm", 4, 1.5) == [("reached", 6)]
    assert pr.reached == [1, 3, 4, 5, 6]


def test_watch_notices_a_new_mission_once_per_change():
    w = mp.MissionWatch(count=6)
    assert w.on_current(6, 0x1234) == ""                  # the baseline
    assert w.on_current(6, 0x1234) == ""
    text = w.on_current(6, 0x9999)
    assert "mission_id 0x00001234 -> 0x00009999" in text and "flying on with the mission downloaded" in text
    assert w.on_current(6, 0x9999) == ""
    assert "total 6 -> 3" in w.on_current(3, 0x9999)
    assert "MISSION_CLEAR_ALL" in w.on_clear("system 255 component 190")
    assert len(w.changes) == 3


def test_mission_current_id_survives_the_wire():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    buf = mission_current(mav, 2, 6, 2, 0xDEADBEEF).pack(mav)
    parser = mavlink.MAVLink(None)
    m = parser.parse_buffer(buf)[0]
    assert (m.get_type(), m.seq, m.total) == ("MISSION_CURRENT", 2, 6)
    assert mp.mission_current_id(m.get_msgbuf()) == 0xDEADBEEF
    plain = parser.parse_buffer(mav.mission_current_encode(2, 6, 2, 0).pack(mav))[0]
    assert mp.mission_current_id(plain.get_msgbuf()) is None


# ---------------------------------------------------------------------------- the stub's store
def _roundtrip(store, msgs, home=None):
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink.MAVLink(None)
    out = []
    for m in msgs:
        m = parser.parse_buffer(m.pack(gcs))[0]
        out += [parser.parse_buffer(r.pack(ap))[0] for r in store.handle("gcs", m, ap, home)]
    return out


def _upload(store, items):
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    replies = _roundtrip(store, [mav.mission_count_encode(1, 1, len(items), 0)])
    for it in items:
        assert replies[-1].get_type() == "MISSION_REQUEST_INT" and replies[-1].seq == it.seq, replies
        replies = _roundtrip(store, [mav.mission_item_int_encode(1, 1, it.seq, it.frame, it.command, 0, 1,
                                                                 it.param1, it.param2, it.param3, it.param4,
                                                                 it.x, it.y, it.z, 0)])
    return replies


@pytest.mark.parametrize("ardupilot", [False, True])
def test_stub_store_upload_download_clear(ardupilot):
    store = MissionStore(ardupilot=ardupilot)
    items = four_waypoints()
    assert [(r.get_type(), r.type) for r in _upload(store, items)] == [("MISSION_ACK", 0)]
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    count = _roundtrip(store, [mav.mission_request_list_encode(1, 1, 0)], HOME)[0]
    assert count.count == len(items)
    got = [_roundtrip(store, [mav.mission_request_int_encode(1, 1, k, 0)], HOME)[0] for k in range(count.count)]
    back = [mp.MissionItem.from_msg(m) for m in got]
    if ardupilot:      # item 0 is the home, whatever was uploaded there
        assert (back[0].command, back[0].frame, back[0].z) == (16, 0, 488.0)
        back, items = back[1:], items[1:]
    assert [dataclass_key(b) for b in back] == [dataclass_key(i) for i in items]
    assert _roundtrip(store, [mav.mission_request_int_encode(1, 1, 99, 0)])[0].type == 13
    assert _roundtrip(store, [mav.mission_clear_all_encode(1, 1, 0)])[0].type == 0
    assert _roundtrip(store, [mav.mission_request_list_encode(1, 1, 0)])[0].count == (1 if ardupilot else 0)


def dataclass_key(it):
    return (it.seq, it.frame, it.command, it.x, it.y, it.z, it.param2, it.param4 if math.isfinite(it.param4) else None)


# ---------------------------------------------------------------------------- the daemon's side
def _msg(mav, m):
    parser = mavlink.MAVLink(None)
    return parser.parse_buffer(m.pack(mav))[0]


def test_autopilot_mission_waits_for_the_home_then_downloads_and_places_the_plan():
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    am = mp.AutopilotMission(fence=Geofence())
    assert am.tick(0.0, None, None).sends == [] and "the home and the position" in am.wait_text
    out = am.tick(0.1, HOME, (0.0, 0.0, 0.0))
    assert out.sends == [mp.Send("request_list")]
    items = four_waypoints()
    out = am.on_message(0.2, _msg(ap, ap.mission_count_encode(1, 191, len(items), 0)), True)
    assert out.sends == [mp.Send("request_int", 0)]
    for it in items:
        out = am.on_message(0.3, _msg(ap, ap.mission_item_int_encode(
            1, 191, it.seq, it.frame, it.command, 0, 1, it.param1, it.param2, it.param3, it.param4,
            it.x, it.y, it.z, 0)), True)
    assert out.sends == [mp.Send("ack", result=0)]
    out = am.tick(0.4, HOME, (0.0, 0.0, 0.0))
    assert out.plan is not None and len(out.plan.waypoints) == 4 and not am.wait_text
    assert any("mission from the autopilot: 6 item(s) -> 4 waypoint(s), then land (item 5)" in n[1]
               for n in out.notes), out.notes
    # a GCS's MISSION_COUNT seen afterwards (an upload): said, to the GCS too
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    out = am.on_message(5.0, _msg(gcs, gcs.mission_count_encode(1, 0, 3, 0)), False, "system 255 component 190")
    assert out.notes and out.notes[0][2] and "MISSION_COUNT 3 from system 255" in out.notes[0][1]


def test_autopilot_mission_refusal_and_timeout_are_errors_with_the_reason():
    am = mp.AutopilotMission(fence=Geofence(), timeout_s=1.0, retries=1)
    am.tick(0.0, HOME, (0, 0, 0))
    am.tick(1.0, HOME, (0, 0, 0))
    out = am.tick(2.0, HOME, (0, 0, 0))
    assert out.error.startswith("mission download timed out: no MISSION_COUNT after 2 x MISSION_REQUEST_LIST")
    am = mp.AutopilotMission()
    am.tick(0.0, HOME, (0, 0, 0))
    am.download.on_count(0.1, 1)
    am.download.on_item(0.2, mp.MissionItem(0, 2, 177, 1, 1, 0, 0, 0, 0, 0.0))
    out = am.tick(0.3, HOME, (0, 0, 0))
    assert "mission refused before arming: 1 item(s) cannot be flown: item 0: DO_JUMP" in out.error
    assert (3, "mission item 0 refused: DO_JUMP is not supported (supported: NAV_TAKEOFF, NAV_WAYPOINT, "
               "DO_CHANGE_SPEED, NAV_LAND, NAV_RETURN_TO_LAUNCH)", True) in out.notes


def test_run_arguments_for_the_autopilots_mission():
    import argparse
    from vtol_offboard.commands import run
    p = argparse.ArgumentParser()
    run.add_arguments(p)
    cfg, wps = run.build(p.parse_args(["--connect", "udpin:127.0.0.1:0", "--mission", "autopilot"]))
    assert wps == []
    with pytest.raises(ValueError, match="--mission autopilot flies the autopilot's mission"):
        run.build(p.parse_args(["--connect", "x", "--mission", "autopilot", "--target", "1,2,-3"]))


def _download(am, ap, items, t):
    out = am.on_message(t, _msg(ap, ap.mission_count_encode(1, 191, len(items), 0)), True)
    for it in items:
        out = am.on_message(t, _msg(ap, ap.mission_item_int_encode(
            1, 191, it.seq, it.frame, it.command, 0, 1, it.param1, it.param2, it.param3, it.param4,
            it.x, it.y, it.z, 0)), True)
    return out


def test_without_a_mission_id_the_mission_is_asked_again_in_flight_and_compared():
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    home = mp.MissionItem(0, 0, mp.NAV_WAYPOINT, 0, 0, 0, 0, *geo(0, 0), 488.0)
    items = [home] + four_waypoints(first=1)
    am = mp.AutopilotMission(skip_home=True, recheck_s=5.0)
    am.tick(0.0, HOME, (0, 0, 0), vt=10.0)
    _download(am, ap, items, 0.1)
    flown = am.tick(0.2, HOME, (0, 0, 0), vt=10.2).plan.waypoints
    assert am.tick(0.3, vt=14.9).sends == []                        # the period is on the vehicle clock
    assert am.tick(0.4, vt=15.2).sends == [mp.Send("request_list")]
    moved_home = [mp.MissionItem(0, 0, mp.NAV_WAYPOINT, 0, 0, 0, 0, *geo(1, 1), 489.0)] + items[1:]
    out = _download(am, ap, moved_home, 0.5)                         # ArduCopter moves its home at arming
    assert out.sends[-1] == mp.Send("ack") and out.notes == []
    assert am.tick(0.6, vt=20.3).sends == [mp.Send("request_list")]
    higher = items[:3] + [mp.MissionItem(3, 6, 16, 1, 1, 0, 90, items[3].x, items[3].y, 9.0)] + items[4:]
    out = _download(am, ap, higher, 0.7)
    assert len(out.notes) == 1 and "its items differ from the ones flown" in out.notes[0][1], out.notes
    am.tick(0.8, vt=25.4)
    assert _download(am, ap, higher, 0.9).notes == []                # said once per change
    assert am.summary()["changes"] and am.plan.waypoints == flown      # the flight keeps its plan
