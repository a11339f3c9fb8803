"""Issue 13's "Done when" in lockstep against sitl_stub (default configuration, vehicle iris,
seed 0): trajectory tracking with feedforward, flown by the daemon subprocess and judged on the
simulator's ground truth.

Definitions (the same for every case):
- p is the ground truth (HIL_STATE_QUATERNION on the GCS link, 50 Hz): the vehicle's real
  position, not the estimate the law sees (which lags the GPS and carries its noise).
- p_ref, v_ref and the active target are the daemon's /controller/state records (one per IMU
  sample, stamped with the IMU's time_usec: the same simulation clock as the truth).  p_ref is
  interpolated linearly to the truth's times (it is C2; at 250 Hz the error is below 1 mm).
- A leg starts when the mission phase begins (cases 1 and 2) or when the previous waypoint's
  hold ends (the daemon's "waypoint k/n done" event; case 3).  The reference leaves one
  sequencer tick later (0.03-0.15 s, the tick runs on the wall clock), at the first control
  step whose target is the leg's waypoint, from rest (the test checks |v_ref| < 1 cm/s
  before it); the tick's delay counts against the vehicle.
- The reference arrives at the first step with p_ref on the waypoint (1 mm) and v_ref = 0:
  "along the leg" is [reference departure, reference arrival].
- The vehicle arrives at the first truth sample after the leg start within 0.5 m of the
  waypoint.
- Tilt is the angle between body z and NED down from the truth quaternion.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
import pytest

from e2e_harness import E2EFlight

from vtol_offboard.review.metrics import tilt_rad
from vtol_offboard.settling import Settling

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

ARRIVE_M = 0.5
# the sequencer's notice when the planner slows a leg (its reasons are joined with "; ")
LIMIT_RE = re.compile(r"^planner: .*\bcruise ([\d.]+) m/s limited to ([\d.]+) m/s")


@dataclass
class Record:
    """A flight's ground truth and controller state as arrays (times in s, simulation clock)."""
    t: np.ndarray        # truth
    p: np.ndarray
    v: np.ndarray
    tilt_deg: np.ndarray
    st: np.ndarray       # /controller/state
    p_ref: np.ndarray
    v_ref: np.ndarray
    a_ref: np.ndarray
    target: np.ndarray
    phase: np.ndarray

    @classmethod
    def of(cls, f: E2EFlight) -> "Record":
        tr = [s for s in f.truth if math.isfinite(s.t)]
        assert tr, f.report()
        st = f.open_log().messages["/controller/state"]
        return cls(t=np.array([s.t for s in tr]), p=np.array([s.p for s in tr]), v=np.array([s.v for s in tr]),
                   tilt_deg=np.degrees(tilt_rad([s.q for s in tr])),
                   st=np.array([m["imu_time_usec"] for m in st]) * 1e-6,
                   p_ref=np.array([m["p_ref"] for m in st]), v_ref=np.array([m["v_ref"] for m in st]),
                   a_ref=np.array([m["a_ref"] for m in st]),
                   target=np.array([m["target"] for m in st]), phase=np.array([m["phase"] for m in st]))

    def p_ref_at(self, t) -> np.ndarray:
        return np.stack([np.interp(t, self.st, self.p_ref[:, k]) for k in range(3)], axis=1)

    def leg_start(self, goal, after: float = -math.inf) -> float:
        """The first control step after ``after`` whose target is ``goal``; p_ref rests there
        (the sequencer moves on with the reference within 1 mm of the previous waypoint)."""
        i = int(np.argmax((self.st > after) & np.all(np.abs(self.target - goal) < 1e-6, axis=1)))
        assert np.allclose(self.target[i], goal, atol=1e-6), (goal, after)
        assert i > 0 and np.linalg.norm(self.v_ref[i - 1]) < 0.01, "the reference was moving at the leg start"
        return float(self.st[i])

    def ref_arrival(self, goal, t0: float) -> float:
        """The first step after t0 with p_ref on ``goal`` and v_ref = 0."""
        ok = (self.st >= t0) & (np.linalg.norm(self.p_ref - goal, axis=1) < 1e-3) \
            & (np.linalg.norm(self.v_ref, axis=1) == 0.0)
        assert ok.any(), f"the reference never reached {goal}"
        return float(self.st[np.argmax(ok)])

    def arrival(self, goal, t0: float, radius: float = ARRIVE_M) -> float:
        ok = (self.t >= t0) & (np.linalg.norm(self.p - goal, axis=1) <= radius)
        assert ok.any(), f"the vehicle never came within {radius} m of {goal}"
        return float(self.t[np.argmax(ok)])

    def window(self, t0: float, t1: float) -> np.ndarray:
        return (self.t >= t0) & (self.t <= t1)

    def tracking_error(self, t0: float, t1: float) -> np.ndarray:
        w = self.window(t0, t1)
        return np.linalg.norm(self.p[w] - self.p_ref_at(self.t[w]), axis=1)

    def phase_start(self, name: str) -> float:
        return float(self.st[np.argmax(self.phase == name)])


def counters(f: E2EFlight, rec: Record) -> dict:
    """The figures reported with every case (summary JSON counters, whole flight)."""
    s = f.summary
    return {"exit": f.exit_code, "flight_s": round(s.get("duration_s") or math.nan, 1),
            "peak_tilt_deg": round(float(rec.tilt_deg.max()), 1),
            "thrust_saturations": s.get("thrust_saturations"), "rate_clips": s.get("rate_clips")}


def landed(f: E2EFlight, rec: Record, goal) -> None:
    """The usual end: exit 0 after the hold and a landing below the last waypoint."""
    assert f.exit_code == 0 and f.summary["phase"] == "done", f.report()
    assert not f.summary["warnings"], f.report()          # every hold was met, none given up
    assert rec.p[-1][2] > -0.15, f.report()
    assert math.hypot(rec.p[-1][0] - goal[0], rec.p[-1][1] - goal[1]) < 0.5, f.report()


# ------------------------------------------------------------------ 1. a 40 m leg at 5 m/s
def test_40m_leg_at_5_m_s_arrives_in_11s_without_overshoot(tmp_path):
    goal = np.array([40.0, 0.0, -8.0])
    with E2EFlight(target="40,0,-8", hold=5, land=True, log_dir=tmp_path, daemon_args=["--speed", "5"]) as f:
        f.wait(timeout=120)
    rec = Record.of(f)
    t_dep = rec.leg_start(goal)             # the reference leaves the take-off point
    t0 = rec.phase_start("mission")         # the leg starts: the stricter (earlier) of the two
    start = rec.p_ref[np.argmax(rec.st >= t_dep)]
    u = (goal - start) / np.linalg.norm(goal - start)
    t_arr = rec.arrival(goal, t0)
    t_ref = rec.ref_arrival(goal, t0)
    t_land = rec.phase_start("land")
    hold = rec.window(t0, t_land)
    overshoot = max(float(np.max((rec.p[hold] - goal) @ u)), 0.0)
    err = rec.tracking_error(t0, t_ref)
    m = dict(departure_lag_s=round(t_dep - t0, 3), arrive_s=round(t_arr - t0, 2), ref_arrive_s=round(t_ref - t0, 2), overshoot_m=round(overshoot, 3),
             track_p95_m=round(float(np.percentile(err, 95)), 3), track_max_m=round(float(err.max()), 3),
             leg_tilt_deg=round(float(rec.tilt_deg[hold].max()), 1), **counters(f, rec))
    print("40 m leg at 5 m/s:", m)
    landed(f, rec, goal)
    assert t_arr - t0 <= 11.0, m
    assert overshoot <= 0.3, m
    assert np.percentile(err, 95) <= 0.5, m


# ------------------------------------------------------------------ 2. a 10 m step
def test_10m_step_settles_within_0_25m_in_7_1s_with_tilt_below_35deg(tmp_path):
    # take-off to 5 m over home (the estimate's home: within a few cm of (0,0,0)), then the step
    # to (10,0,-5) at the default speed (reference.max_speed)
    goal = np.array([10.0, 0.0, -5.0])
    with E2EFlight(target="10,0,-5", hold=5, land=True, log_dir=tmp_path) as f:
        f.wait(timeout=120)
    rec = Record.of(f)
    t0 = rec.phase_start("mission")          # the step: the mission phase starts
    start = rec.p_ref[np.argmax(rec.st >= rec.leg_start(goal))]
    assert np.linalg.norm(start - (0.0, 0.0, -5.0)) < 0.2, start
    t_land = rec.phase_start("land")
    w = rec.window(t0, t_land)
    settle = Settling(t0, 0.25)              # "settled": inside 0.25 m and staying, to the landing
    for t, p in zip(rec.t[w], rec.p[w]):
        settle.update(t, float(np.linalg.norm(p - goal)))
    m = dict(step_m=round(float(np.linalg.norm(goal - start)), 3), settle_s=settle.time_s, hold_until_s=round(t_land - t0, 2),
             step_tilt_deg=round(float(rec.tilt_deg[w].max()), 1), **counters(f, rec))
    print("10 m step:", m)
    landed(f, rec, goal)
    assert settle.time_s is not None and settle.time_s <= 7.1, m
    assert rec.tilt_deg[w].max() <= 35.0, m


# ------------------------------------------------------------------ 3. four legs at 3, 5 and 8 m/s
START = (0.0, 0.0, -5.0)
LEGS = [((30.0, 0.0, -5.0), 3.0), ((30.0, -45.0, -5.0), 5.0), ((-30.0, -45.0, -5.0), 8.0),
        ((-30.0, 15.0, -5.0), 8.0)]      # 30, 45, 60 and 60 m, inside the +-50 m fence


def event_times(log, offset: float, pattern: str) -> list:
    """(IMU-clock time, text) of the daemon's /log events matching the regex: their log_time is
    the vehicle clock, ``offset`` from the IMU's time_usec (measured on /controller/state)."""
    rx = re.compile(pattern)
    return [(float(t) - offset, m["message"]) for t, m in zip(log.t("/log"), log.messages["/log"])
            if rx.search(m["message"])]


def test_limit_notice_parser_reads_the_planners_own_text():
    # the mission's legs are not limited at the defaults: hold the parser to the planner's text
    from vtol_offboard.trajectory import TrajectoryLimits, plan
    lim = TrajectoryLimits(speed=3.0, vertical_speed=1.0, accel=2.5, jerk=5.0)
    for budget, y in ((2.5, 7.8), (2.0, 7.0)):          # drag c = 0.0204 1/m: the iris preset's
        tr = plan((0, 0, -5), (0, 0, 0), (0, 0, 0), (60, 0, -5), lim, speed=8.0, accel_budget=budget, drag=0.0204)
        m = LIMIT_RE.search(f"planner: {tr.limited}")
        assert m and float(m.group(1)) == 8.0 and float(m.group(2)) == y, tr.limited


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    """Fly the mission once: take-off, a 1 s hold at (0,0,-5), then the four legs (1 s holds),
    land.  Returns (flight, record, one dict per leg).

    A leg's time runs from the end of the previous waypoint's hold (the daemon's "waypoint k/n
    done" event) to the first truth sample within 0.5 m of its waypoint; its distance is
    waypoint to waypoint.  A "planner: ... cruise X m/s limited to Y m/s" event between the
    hold's end and the arrival makes Y the leg's speed to fly; the sequencer says each distinct
    text once, so a later leg at the same requested speed without an event of its own keeps the
    earlier leg's Y."""
    tmp = tmp_path_factory.mktemp("mission")
    path = tmp / "mission.toml"
    path.write_text("".join(f"[[waypoint]]\nn = {p[0]}\ne = {p[1]}\nd = {p[2]}\nhold = 1.0\n"
                            + (f"speed = {v}\n" if v else "") + "\n" for p, v in [(START, None)] + LEGS))
    with E2EFlight(target=None, mission=str(path), land=True, log_dir=tmp) as f:
        f.wait(timeout=200)
    rec = Record.of(f)
    log = f.open_log()
    off = float(np.median(np.asarray(log.t("/controller/state")) - rec.st))
    done = {int(re.search(r"waypoint (\d+)/", s).group(1)): t
            for t, s in event_times(log, off, r"^waypoint \d+/\d+ done")}
    limits = [(t, float(x.group(2))) for t, s in event_times(log, off, LIMIT_RE.pattern)
              for x in [LIMIT_RE.search(s)]]
    rows, prev, stated_by_speed = [], np.array(START), {}
    for k, (p, speed) in enumerate(LEGS, start=1):
        goal = np.array(p)
        t_leave = done[k]                                   # waypoint k's hold is over
        t_dep = rec.leg_start(goal, after=t_leave - 1e-6)   # the reference leaves waypoint k
        t_arr = rec.arrival(goal, t_dep)
        t_ref = rec.ref_arrival(goal, t_dep)
        dist = float(np.linalg.norm(goal - prev))
        stated = [y for t, y in limits if t_leave <= t <= t_arr] or stated_by_speed.get(speed, [])
        stated_by_speed[speed] = stated
        # the reference's cruise: at its top speed with no acceleration
        leg = (rec.st >= t_dep) & (rec.st <= t_ref)
        cruise = leg & (np.linalg.norm(rec.a_ref, axis=1) == 0.0) & (np.linalg.norm(rec.v_ref, axis=1) > 0.5)
        t_cruise = rec.st[cruise]
        w = rec.window(t_cruise.min(), t_cruise.max()) if cruise.any() else np.zeros(len(rec.t), bool)
        err = rec.tracking_error(t_dep, t_ref)
        rows.append(dict(leg=k, dist_m=round(dist, 1), request=speed, stated=stated[0] if stated else None,
                         mean_speed=round(dist / (t_arr - t_leave), 2), leg_s=round(t_arr - t_leave, 2),
                         ref_mean_speed=round(dist / (t_ref - t_dep), 2), ref_leg_s=round(t_ref - t_dep, 2),
                         cruise_s=round(float(np.ptp(t_cruise)) if cruise.any() else 0.0, 2),
                         cruise_speed=round(float(np.linalg.norm(rec.v[w], axis=1).mean()), 2) if w.any() else None,
                         track_p95_m=round(float(np.percentile(err, 95)), 3),
                         cruise_err_m=round(float(rec.tracking_error(t_cruise.min(), t_cruise.max()).mean()), 3)
                         if cruise.any() else None,
                         departure_lag_s=round(t_dep - t_leave, 3)))
        prev = goal
    print("mission:", counters(f, rec))
    for r in rows:
        print("  ", r)
    return f, rec, rows


@pytest.mark.xdist_group("tracking-mission")   # one worker flies the module's mission once
def test_mission_flies_and_lands(mission):
    f, rec, rows = mission
    landed(f, rec, LEGS[-1][0])


@pytest.mark.xdist_group("tracking-mission")   # one worker flies the module's mission once
def test_mission_legs_keep_up_with_the_plan_at_the_requested_cruise(mission):
    """What the vehicle can be asked: fly the reference's cruise at the requested speed (or the
    stated limit), within the issue's 10 %, and be within 0.5 m of each waypoint by the time the
    reference comes to rest on it (no lag behind the plan)."""
    f, rec, rows = mission
    for r in rows:
        want = r["request"]     # (the stated limits here are on the mean, not the cruise)
        assert r["cruise_s"] > 1.0, r                       # the leg is long enough to cruise
        assert abs(r["cruise_speed"] - want) <= 0.1 * want, r
        assert r["leg_s"] - r["departure_lag_s"] <= r["ref_leg_s"], r


@pytest.mark.xdist_group("tracking-mission")   # one worker flies the module's mission once
def test_mission_legs_mean_speed_within_10pct_of_the_request_or_the_stated_limit(mission):
    """Issue 13 as stated.  A rest-to-rest leg at the default max_accel 2.5, max_jerk 5 averages
    90 % of its cruise only from L = 9 V (V/A + A/J) (46 m at 3 m/s, 113 m at 5, 266 m at 8, and
    the default fence holds 141 m): the sequencer states the mean the plan gives
    ("planner: leg k (L m): cruise V m/s limited to M m/s on average ..."), and the vehicle's
    mean must be within 10 % of that (or of the request when nothing is stated)."""
    f, rec, rows = mission
    assert all(r["stated"] for r in rows[1:]), rows      # 45-60 m legs at 5-8 m/s are all limited
    for r in rows:
        want = r["stated"] or r["request"]
        # (both are rounded to 0.01 m/s: a tie at exactly 10 % must not fail on the float)
        assert abs(r["mean_speed"] - want) <= 0.1 * want + 1e-9, r
