"""The rooms moved out of the daemon's shell (issue 21 item 3): the vehicle clock
(vtol_offboard/vehicle_clock.py) and the stream negotiation (vtol_offboard/streams.py), each
driven here with explicit times, as the daemon drives them."""

import pytest

from vtol_offboard.streams import StreamNegotiation
from vtol_offboard.vehicle_clock import SupervisionGrid, VehicleClock


# ---------------------------------------------------------------- the vehicle clock
def test_sources_with_different_epochs_share_one_clock_from_their_first_stamp():
    c = VehicleClock()
    assert c.now(wall=50.0) == 0.0 and c.monotone_now(50.0) is None and c.duration(50.0) is None
    assert c.align("imu", 100.0, wall=50.0) == 100.0                 # the first source sets the clock
    # GPS stamps in another epoch (ArduPilot's Unix time), first seen 0.2 s of wall later
    assert c.align("gps", 1.7e9, wall=50.2) == pytest.approx(100.2)
    assert c.align("gps", 1.7e9 + 1.0, wall=51.2) == pytest.approx(101.2)   # the offset stays
    assert c.align("imu", 101.0, wall=51.3) == pytest.approx(101.0)        # older: the clock stays
    assert c.t == pytest.approx(101.2)
    assert c.duration(51.2) == pytest.approx(1.2)


def test_real_time_now_runs_on_the_wall_between_samples_lockstep_stands_still():
    rt, ls = VehicleClock(), VehicleClock(lockstep=True)
    for c in (rt, ls):
        c.align("imu", 10.0, wall=0.0)
    assert rt.now(0.25) == pytest.approx(10.25)
    assert ls.now(0.25) == 10.0          # the simulation waits for the setpoint


def test_lockstep_supervision_falls_on_a_grid_of_vehicle_time_whatever_the_wall_says():
    # two runs of the same samples at different wall paces supervise at the same vehicle times
    runs = []
    for wall_per_sample in (0.0005, 0.013):
        g = SupervisionGrid(period=0.01, stand_by_s=0.5)
        runs.append([k for k in range(1, 200) if g.due(k * 0.004, wall=k * wall_per_sample)])
    assert runs[0] == runs[1]
    ts = [k * 0.004 for k in runs[0]]
    assert all(0.008 - 1e-9 <= b - a <= 0.012 + 1e-9 for a, b in zip(ts, ts[1:]))   # each grid point once (+- a sample)
    g = SupervisionGrid(period=0.01, stand_by_s=0.5)
    assert not g.wall_stands_by(100.0)                 # before any sample: the wall timer supervises
    assert g.due(1.0, wall=100.0) and g.wall_stands_by(100.4)
    assert not g.due(1.004, wall=100.41)
    assert not g.wall_stands_by(100.6)                 # the samples stopped: the wall timer takes over


def test_monotone_now_never_steps_back_when_a_sample_comes_late():
    c = VehicleClock()
    c.align("imu", 10.0, wall=0.0)
    assert c.monotone_now(0.010) == pytest.approx(10.010)
    c.align("imu", 10.004, wall=0.010)   # came 6 ms late: now() = 10.004 < 10.010
    assert c.now(0.010) == pytest.approx(10.004)
    assert c.monotone_now(0.010) == pytest.approx(10.010)
    assert c.monotone_now(0.020) == pytest.approx(10.014)


def test_forget_realigns_a_rebooted_source_at_its_next_stamp():
    c = VehicleClock(lockstep=True)
    c.align("imu", 500.0, wall=0.0)
    c.forget("imu", "pos", "never-seen")
    assert c.align("imu", 0.004, wall=1.0) == 500.0    # the restarted stamps continue the clock
    assert c.align("imu", 0.008, wall=1.0) == pytest.approx(500.004)


# ---------------------------------------------------------------- the stream negotiation
REQ = [(105, 250.0), (32, 50.0), (24, 10.0)]


def test_requests_go_out_together_and_are_resent_each_second_until_accepted():
    s = StreamNegotiation()
    assert s.due(REQ, wall=0.0) == (REQ, None)
    assert s.due(REQ, wall=0.5) == ([], None)                # paced
    assert s.on_ack(REQ, 0) is None                          # the oldest unaccepted: 105
    assert s.acks == {105: 0}
    assert s.due(REQ, wall=1.0) == (REQ[1:], None)
    assert s.on_ack(REQ, 0) is None and s.on_ack(REQ, 0) is None
    assert s.due(REQ, wall=5.0) == ([], None)                # all accepted: nothing more


def test_a_refused_interval_is_said_once_and_not_asked_again():
    s = StreamNegotiation()
    s.due(REQ, 0.0)
    assert s.on_ack(REQ, 0) is None
    assert s.on_ack(REQ, 4) == "message interval for id 32 refused (result 4)"
    assert s.due(REQ, 2.0) == ([(24, 10.0)], None)


def test_unanswered_requests_give_up_after_five_tries_with_one_warning():
    s = StreamNegotiation()
    sent = [s.due(REQ, float(k)) for k in range(8)]
    assert [len(x[0]) for x in sent] == [3, 3, 3, 3, 3, 0, 0, 0]
    warnings = [w for _, w in sent if w]
    assert warnings == ["stream requests not acknowledged for message ids [105, 32, 24]"]
    s.restart()                                               # a new autopilot: ask again
    assert s.due(REQ, 100.0) == (REQ, None)


def test_the_rate_check_runs_once_three_seconds_after_the_imu_started():
    s = StreamNegotiation()
    rows = [("HIGHRES_IMU", 240.0, 250.0), ("position", None, 50.0), ("GPS_RAW_INT", 4.0, 10.0)]
    assert s.rate_check(5.0, rows, 0.8) == []                 # no IMU yet
    s.on_imu(10.0)
    s.on_imu(11.0)                                            # the first sample counts
    assert s.rate_check(12.9, rows, 0.8) == []
    out = s.rate_check(13.0, rows, 0.8)
    assert out == [(6, "HIGHRES_IMU at 240 Hz (250 Hz requested)", False),
                   (4, "WARNING: position arrives at 0 Hz, 50 Hz requested", True),
                   (4, "WARNING: GPS_RAW_INT arrives at 4 Hz, 10 Hz requested", True)]
    assert s.rate_check(20.0, rows, 0.8) == []                # once
    assert s.started_t == 10.0


def test_in_lockstep_the_sequencer_answers_samples_while_it_waits_and_configures():
    # a lockstep simulator free-runs on the wall clock until the first setpoint: idle setpoints
    # from the first samples put the estimate wait and the parameter reads on its clock; on a
    # real-time link nothing is sent before the idle phase, as before
    from vtol_offboard.autopilot.px4 import PX4
    from vtol_offboard.autopilot.sequence import Phase, Sequencer
    from vtol_offboard.config import Config
    from vtol_offboard.reference import Waypoint
    for lockstep, want in ((True, "idle"), (False, "none")):
        s = Sequencer(PX4(), Config().with_(link={"lockstep": lockstep}), [Waypoint(1.0, 0.0, -2.0)])
        for ph in (Phase.WAIT_ESTIMATE, Phase.CONFIGURE):
            s._enter(ph, 0.0)
            assert s.setpoints == want, (lockstep, ph)
        s._enter(Phase.IDLE, 0.0)
        assert s.setpoints == "idle"
        s._enter(Phase.WAIT_HEARTBEAT, 0.0)
        assert s.setpoints == "none"
