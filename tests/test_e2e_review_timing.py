"""Issue 10: the review of a lockstep SITL flight tells the flight's own time, and the daemon's
end-of-flight summary and `review` agree on settling and final error.

The demo's mission (vtol_offboard.commands.demo.DEMO_MISSION), flown by `vtol-offboard run
--lockstep` against sitl_stub, about 70 s of simulated time flown several times faster than
real time.  Before the fix the log's times were the wall clock: "duration 10 s", HIGHRES_IMU
"1800 Hz", settling times 7x too short."""
from __future__ import annotations

import time

import numpy as np
import pytest

from e2e_harness import E2EFlight

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

# review recomputes settling from /controller/state with the daemon's own code: the only
# differences are the ns rounding of log_time and the 9 significant digits of recorded floats
TOL_S = 1e-6
TOL_M = 1e-6


def _mission_toml(path, mission):
    text = "".join(f"[[waypoint]]\nn = {n}\ne = {e}\nd = {d}\nhold = {h}\n\n" for n, e, d, h in mission)
    path.write_text(text)
    return str(path)


def test_lockstep_flight_reviews_on_the_vehicle_clock_and_agrees_with_the_daemon(tmp_path):
    from vtol_offboard.commands.demo import DEMO_MISSION
    from vtol_offboard.review import build_report, format_table

    mission = _mission_toml(tmp_path / "mission.toml", DEMO_MISSION)
    wall_start = time.time_ns()
    with E2EFlight(target=None, mission=mission, land=True, log_dir=tmp_path) as f:
        code = f.wait(timeout=200)
        wall_end = time.time_ns()
        assert code == 0 and f.summary["phase"] == "done", f.report()
    s = f.summary
    log = f.open_log()
    rep = build_report(log)
    table = format_table(rep)
    assert rep["recorder"]["dropped"] == "0", table

    # the flight's time: the daemon's vehicle clock, which is the simulator's (time_usec)
    flight_s = s["duration_s"]
    assert flight_s > 40, s
    imu_us = np.array([m["time_usec"] for m in log.messages["/mavlink/in/HIGHRES_IMU"]], dtype=np.int64)
    imu_log = log.times["/mavlink/in/HIGHRES_IMU"]
    assert (imu_log[-1] - imu_log[0]) * 1e-9 == pytest.approx((imu_us[-1] - imu_us[0]) * 1e-6, abs=0.01)
    # the daemon's duration runs from the first vehicle stamp it aligned; the log's from its
    # first record, and what the daemon recorded before any stamp (its start-up lines, its first
    # heartbeats) sits at vehicle time 0.  A busy machine stretches that start (the stub free-runs
    # at 1x until the first setpoint): 5.8 s under a load of 9, so the two agree to within the
    # part of the log before the first HIGHRES_IMU, not to a fixed share
    before_stamps = (imu_log[0] - log.t0_ns) * 1e-9
    assert rep["duration_s"] - before_stamps - 0.5 <= flight_s <= rep["duration_s"] + 0.5, (before_stamps, table)
    imu = rep["streams"]["/mavlink/in/HIGHRES_IMU"]
    assert imu["rate_hz"] == pytest.approx(250.0, rel=0.10), table
    assert rep["streams"]["/mavlink/out/SET_ATTITUDE_TARGET"]["rate_hz"] == pytest.approx(250.0, rel=0.10)
    # publish_time is the wall clock of this run; log_time never goes back in file order
    pubs = np.concatenate([t for t in log.publish_times.values() if len(t)])
    assert wall_start <= pubs.min() and pubs.max() <= wall_end
    order = np.concatenate(list(log.order.values()))
    times = np.concatenate(list(log.times.values()))
    assert np.all(np.diff(times[np.argsort(order)]) >= 0)

    # one definition of settling and final error: the review of the log equals the summary
    settle_review = rep["settling"]["settle_times_s"]
    settle_daemon = s["settle_times_s"]
    assert len(settle_daemon) == len(DEMO_MISSION) and len(settle_review) == len(settle_daemon), (s, table)
    for a, b in zip(settle_review, settle_daemon):
        assert (a is None and b is None) or (a is not None and b is not None and abs(a - b) <= TOL_S), \
            (settle_review, settle_daemon)
    # the long transits of the demo cannot settle before their planned trajectory ends (11.6 m at
    # reference.max_speed 3 m/s, max_accel 2.5 m/s^2: 5.5 s); the 7x fast-forward read ~0.8 s
    from vtol_offboard.config import Config
    from vtol_offboard.trajectory import TrajectoryLimits, plan
    r = Config().reference
    leg = plan((0, 0, -5), (0, 0, 0), (0, 0, 0), (10, 5, -8),
               TrajectoryLimits(r.max_speed, r.max_vertical_speed, r.max_accel, r.max_jerk))
    # (the band, 2 % of 11.6 m, is entered a little before the reference stops)
    assert settle_daemon[1] is not None and settle_daemon[1] > 0.75 * leg.duration > 3.0, (settle_daemon, leg.duration)
    assert rep["control"]["final_error_m"] == pytest.approx(s["final_error_m"], abs=TOL_M)
    assert s["final_error_m"] < 2 * Config().reference.arrive_radius_m, s   # the hold ended inside the radius (loose bound)
    mission_steps = [st for st in rep["steps"] if st["phase"] == "mission"]
    assert [tuple(st["target"]) for st in mission_steps] == [w[:3] for w in DEMO_MISSION]
    # the summary recorded in the log says the same, and the table says they agree
    assert log.metadata_json("summary", "settle_times_s") == pytest.approx(settle_daemon, abs=1e-9)
    assert "(the same as here)" in table, table
