"""``--mission autopilot`` end to end (issue 20): the mission stored on the stub (as if planned
and uploaded in QGroundControl, ``sitl_stub --mission FILE``) is downloaded with the mission
protocol, flown, and followed on the GCS link (MISSION_CURRENT, MISSION_ITEM_REACHED from the
daemon, forwarded by the autopilot), judged on the ground truth; a mission with an item the
daemon cannot fly is refused before arming (exit 4, nothing armed); a mission changed on the
autopilot mid-flight is noticed and said, and the flight goes on with the one downloaded."""
from __future__ import annotations

import math

import pytest

from bench.mission_flight import four_waypoint_wpl, nav_targets
from e2e_harness import E2EFlight

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]


def _reached_on_gcs(f):
    return [(t, m.seq) for t, m in f.gcs_messages
            if m.get_type() == "MISSION_ITEM_REACHED" and m.get_srcComponent() == 191]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_the_autopilots_mission_is_flown_and_followed_on_the_gcs(tmp_path, autopilot):
    ardu = autopilot == "ardupilot"
    text = four_waypoint_wpl(ardupilot=ardu)
    plan = tmp_path / "plan.waypoints"
    plan.write_text(text)
    targets = nav_targets(text, ardupilot=ardu)
    with E2EFlight(target=None, mission="autopilot", land=True, log_dir=tmp_path, autopilot=autopilot,
                   sitl_args=["--mission", str(plan)]) as f:
        code = f.wait(120)
        assert code == 0, f.report()
        reached = _reached_on_gcs(f)
        assert [s for _, s in reached] == sorted(targets), (reached, f.report())
        assert 0 not in [s for _, s in reached] or not ardu          # ArduPilot's item 0 is its home
        # at each MISSION_ITEM_REACHED the vehicle (truth) is within the item's acceptance radius
        for t, seq in reached:
            n, e, up, radius = targets[seq]
            s = f.truth_at(t)
            err = math.hypot(s.p[0] - n, s.p[1] - e) if seq == max(targets) else math.dist(s.p, (n, e, -up))
            assert err <= radius, (seq, err, radius, f.report())
        current = [m.seq for _, m in f.gcs_messages if m.get_type() == "MISSION_CURRENT" and m.get_srcComponent() == 191]
        assert sorted(set(current)) == sorted(targets), current    # the plan view's active item, each in turn
        assert f.texts(r"^mission from the autopilot: \d+ item"), [t.text for t in f.statustexts]
        m = f.summary["mission"]
        assert m["reached"] == sorted(targets) and not m["refused"] and not m["changes"], m


def test_an_item_the_daemon_cannot_fly_is_refused_before_arming(tmp_path):
    lines = four_waypoint_wpl().splitlines()
    # item 3 becomes a DO_JUMP (177), item 4 a waypoint 80 m north (outside the default +-50 m fence)
    a = lines[4].split("\t")
    a[3] = "177"
    lines[4] = "\t".join(a)
    b = lines[5].split("\t")
    b[8] = f"{47.397742 + 80 / 111_200:.8f}"
    lines[5] = "\t".join(b)
    plan = tmp_path / "plan.waypoints"
    plan.write_text("\n".join(lines) + "\n")
    with E2EFlight(target=None, mission="autopilot", land=True, log_dir=tmp_path,
                   sitl_args=["--mission", str(plan)]) as f:
        code = f.wait(60)
        assert code == 4, f.report()
        assert f.console_lines(r"mission item 3 refused: DO_JUMP is not supported"), f.report()
        assert f.console_lines(r"mission item 4 refused: NAV_WAYPOINT at N 8\d\.\d .* outside the geofence"), f.report()
        assert f.texts(r"^mission item 3 refused"), [t.text for t in f.statustexts]
        assert not f.console_lines(r"^phase arming|^armed"), f.report()
        assert not any(b.base_mode & 128 for b in f.heartbeats if b.src_component == 1)   # never armed
        assert "mission refused before arming" in f.summary["reason"], f.summary
        assert f.console_lines(r"^phase error \(mission refused before arming: 2 item\(s\) cannot be flown: item 3"), \
            f.report()
        assert [s for s, _ in f.summary["mission"]["refused"]] == [3, 4]


def test_no_mission_on_the_autopilot_is_refused_before_arming(tmp_path):
    with E2EFlight(target=None, mission="autopilot", land=True, log_dir=None, workdir=tmp_path) as f:
        code = f.wait(60)
        assert code == 4, f.report()
        assert f.console_lines(r"mission item 0 refused: the autopilot holds no mission to fly"), f.report()
        assert not any(b.base_mode & 128 for b in f.heartbeats if b.src_component == 1)


def _gcs_upload(f, items, timeout=20.0):
    """Upload ``items`` from the harness's GCS socket (MISSION_COUNT, then each requested item)."""
    out = f._out
    n0 = len(f.gcs_messages)
    f.gcs_send(out.mission_count_encode(1, 1, len(items), 0))
    for k, (fr, c, cur, ac, p1, p2, p3, p4, x, y, z) in enumerate(items):
        def asked(k=k):
            return any(m.get_type() == "MISSION_REQUEST_INT" and m.seq == k for _, m in f.gcs_messages[n0:])
        assert f.wait_until(asked, timeout), f"no MISSION_REQUEST_INT {k}"
        f.gcs_send(out.mission_item_int_encode(1, 1, k, fr, c, cur, ac, p1, p2, p3, p4, x, y, z, 0))
    assert f.wait_until(lambda: any(m.get_type() == "MISSION_ACK" for _, m in f.gcs_messages[n0:]), timeout)


@pytest.mark.parametrize("autopilot, how", [("px4", r"MISSION_CURRENT mission_id"),
                                            ("ardupilot", r"its items differ from the ones flown")])
def test_a_mission_changed_mid_flight_is_said_and_the_flight_goes_on(tmp_path, autopilot, how):
    """PX4's MISSION_CURRENT carries a mission_id; ArduCopter's does not, so the daemon asks for
    the mission again in flight and compares (its home item, moved at arming, left out)."""
    from sitl_stub.missions import load_wpl
    ardu = autopilot == "ardupilot"
    text = four_waypoint_wpl(ardupilot=ardu)
    plan = tmp_path / "plan.waypoints"
    plan.write_text(text)
    items = load_wpl(str(plan))
    changed = [it[:10] + (it[10] + 3.0,) if it[1] == 16 and (k or not ardu) else it
               for k, it in enumerate(items)]   # same count, 3 m higher
    first = 3 if ardu else 2
    with E2EFlight(target=None, mission="autopilot", land=True, log_dir=tmp_path, autopilot=autopilot,
                   sitl_args=["--mission", str(plan)]) as f:
        assert f.wait_console(rf"mission item {first} reached", 90), f.report()
        assert not f.console_lines(r"the mission on the autopilot changed"), f.report()   # no false alarm
        _gcs_upload(f, changed)
        assert f.wait_console(rf"the mission on the autopilot changed \({how}", 30), f.report()
        code = f.wait(120)
        assert code == 0, f.report()
        assert f.texts(r"^the mission on the autopilot changed"), [t.text for t in f.statustexts]
        reached = [s for _, s in _reached_on_gcs(f)]
        assert reached == sorted(nav_targets(text, ardupilot=ardu)), reached
        # the old mission's altitude (5 m) was flown on, not the new one's 8 m
        assert max(-s.p[2] for s in f.truth) < 6.0
        assert len(f.summary["mission"]["changes"]) == 1, f.summary["mission"]
