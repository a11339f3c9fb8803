"""r1 only from a valid position (issue 12): the home decision (vtol_offboard/home.py), then the
daemon fed the messages of a real stack in order (docs/ardupilot.md, "Position and home")."""
from __future__ import annotations

import datetime
import io
import os
import socket

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from vtol_offboard.autopilot.sequence import Phase  # noqa: E402
from vtol_offboard.config import Config  # noqa: E402
from vtol_offboard.home import GLOBAL_POSITION_INT, HOME_POSITION, HomeSelector  # noqa: E402
from vtol_offboard.link import Link  # noqa: E402
from vtol_offboard.magfield import r1_ned  # noqa: E402
from vtol_offboard.reference import Waypoint  # noqa: E402
from vtol_offboard.service import Console, Daemon  # noqa: E402

LAT, LON, ALT = 47.397742, 8.545594, 488.0
E7 = (round(LAT * 1e7), round(LON * 1e7), round(ALT * 1e3))


# ---------------------------------------------------------------- the decision, pure
def test_zero_fix_and_no_fix_never_make_a_home():
    s = HomeSelector(wait_s=3.0)
    s.on_gps_raw(0.0, 0, 0)                       # ArduCopter before its GPS: fix_type 0, no GPS
    s.on_global(0.0, 0, 0, 0)                     # GLOBAL_POSITION_INT at lat = lon = 0
    assert s.update(100.0, ready=True) is None and s.home is None
    text = s.waiting("for the World Magnetic Model r1", 100.0)
    assert text.startswith("HOME_POSITION or a 3D GPS fix (for the World Magnetic Model r1); "
                           "GLOBAL_POSITION_INT is at 0, 0 (no fix yet)"), text
    # a position that is not 0, 0 but without a 3D fix (2D, or no GPS_RAW_INT at all): no home either
    s.on_global(101.0, *E7)
    assert s.update(200.0, ready=True) is None
    s.on_gps_raw(201.0, 2, 5)
    s.on_global(201.0, *E7)
    assert s.update(300.0, ready=True) is None
    assert "GPS_RAW_INT: 2D fix, 5 satellites" in s.waiting("x", 300.0)
    t = HomeSelector(wait_s=0.0)
    t.on_global(0.0, *E7)                         # no GPS_RAW_INT seen
    assert t.update(50.0, ready=True) is None and "no GPS_RAW_INT yet" in t.waiting("x")


def test_a_3d_fix_is_the_fallback_after_the_wait_for_home_position():
    s = HomeSelector(wait_s=3.0)
    s.on_gps_raw(10.0, 3, 12)
    s.on_global(10.0, *E7)                        # valid from t = 10 s
    assert s.update(11.0, ready=False) is None    # the daemon waits for other things too
    assert s.update(12.0, ready=True) is None     # only the home is missing from t = 12 s
    assert s.update(14.9, ready=True) is None     # 3 s after max(valid since, ready since)
    assert "GLOBAL_POSITION_INT is used if HOME_POSITION does not come within 0 s" in s.waiting("x", 14.9)
    h = s.update(15.0, ready=True)
    assert h is not None and h.source == GLOBAL_POSITION_INT
    assert h.geo == pytest.approx((LAT, LON, ALT), abs=1e-7)
    assert h.where == ("GLOBAL_POSITION_INT 47.39774, 8.54559, 488 m "
                       "(GPS 3D fix, 12 satellites; no HOME_POSITION within 3 s)")
    assert s.update(20.0, ready=True) is None     # decided once


def test_a_lost_fix_or_a_zero_position_restarts_the_wait():
    s = HomeSelector(wait_s=3.0)
    s.on_gps_raw(0.0, 3, 9)
    s.on_global(0.0, *E7)
    assert s.update(2.0, ready=True) is None
    s.on_gps_raw(2.5, 1, 3)                        # fix lost
    s.on_global(2.5, *E7)
    assert s.update(10.0, ready=True) is None
    s.on_gps_raw(10.0, 3, 9)
    s.on_global(10.0, *E7)
    s.on_global(11.0, 0, 0, 0)                     # a 0, 0 position in between
    s.on_global(11.5, *E7)
    assert s.update(14.0, ready=True) is None      # 3 s from 11.5, not from 10
    assert s.update(14.5, ready=True).source == GLOBAL_POSITION_INT


def test_home_position_early_wins_and_a_zero_one_is_refused():
    s = HomeSelector(wait_s=3.0)
    assert s.on_home_position(0.0, 0, 0, 0) is None            # lat = lon = 0: refused
    assert "1 HOME_POSITION at 0, 0 refused" in s.waiting("x")
    h = s.on_home_position(0.5, *E7)
    assert h is not None and h.source == HOME_POSITION and h.where == "HOME_POSITION 47.39774, 8.54559, 488 m"
    s.on_gps_raw(1.0, 3, 12)
    s.on_global(1.0, E7[0] + 1000, E7[1], E7[2])
    assert s.update(10.0, ready=True) is None and s.home is h   # a later fix changes nothing


def test_home_position_during_the_wait_is_preferred_and_after_the_decision_is_only_reported():
    s = HomeSelector(wait_s=3.0)
    s.on_gps_raw(0.0, 3, 12)
    s.on_global(0.0, E7[0] + 900, E7[1], E7[2])   # 10 m north of the home
    assert s.update(2.0, ready=True) is None
    h = s.on_home_position(2.5, *E7)               # late, but before the fallback decision
    assert h.source == HOME_POSITION and s.update(9.0, ready=True) is None

    f = HomeSelector(wait_s=3.0)
    f.on_gps_raw(0.0, 3, 12)
    f.on_global(0.0, E7[0] + 900, E7[1], E7[2])
    assert f.update(0.0, ready=True) is None
    assert f.update(3.0, ready=True).source == GLOBAL_POSITION_INT
    assert f.on_home_position(4.0, *E7) is None    # after the decision: kept for the operator
    assert f.late is not None and f.late.source == HOME_POSITION and f.home.source == GLOBAL_POSITION_INT


def test_configured_home_and_config_validation():
    s = HomeSelector.configured(LAT, LON, 500.0)
    assert s.decided and s.home.where.startswith("the configured home 47.39774, 8.54559, 500 m (magfield.")
    assert Config().magfield.home_wait_s == 3.0
    from vtol_offboard.config import ConfigError, from_dict
    assert from_dict({"magfield": {"home_wait_s": 0}}).magfield.home_wait_s == 0.0
    with pytest.raises(ConfigError, match="magfield.home_wait_s"):
        from_dict({"magfield": {"home_wait_s": -1}})


# ---------------------------------------------------------------- the daemon, messages in order
class Rec:
    path = None
    dropped = 0

    def __init__(self):
        self.meta = {}

    def mavlink_in(self, *a, **k): pass
    def mavlink_out(self, *a, **k): pass
    def controller_state(self, *a, **k): pass
    def event(self, *a, **k): pass
    def phase(self, *a, **k): pass
    def close(self, *a, **k): pass

    def metadata(self, name, data):
        self.meta[name] = dict(data)


class Bench:
    """A daemon with a real (bound) link and a scripted autopilot: ``at(t)`` feeds the streams of
    one 4 ms step, ``send(msg)`` one message; what the daemon sends lands in ``sent``."""

    def __init__(self, cfg, autopilot=3):
        self.lines = io.StringIO()
        self.d = d = Daemon(cfg.with_(link={"lockstep": True}), "udpin:127.0.0.1:0", [Waypoint(0, 0, -3, 1.0)],
                            console=Console(stream=self.lines))
        d.rec = Rec()
        d._meta = {}
        d.link = Link(d.url)
        self.sent = []
        d.link.on_sent = self.sent.append
        self.peer_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.peer_sock.bind(("127.0.0.1", 0))
        self.peer = self.peer_sock.getsockname()
        self.enc = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.dec = mavutil.mavlink.MAVLink(None)
        self.k = 0
        self.send(self.enc.heartbeat_encode(2, autopilot, 1, 0, 3))

    def close(self):
        self.d.link.close()
        self.peer_sock.close()

    def send(self, msg):
        self.d._dispatch(self.dec.decode(bytearray(msg.pack(self.enc))), self.peer, 0)

    def step(self, *, local=True, glob=None, gps=None, home=None):
        """One 4 ms step: IMU; LOCAL_POSITION_NED at 50 Hz; GLOBAL_POSITION_INT (lat, lon, alt
        E7/mm) and GPS_RAW_INT (fix, satellites) at 10 Hz; HOME_POSITION when given; the
        supervisor every other step."""
        k = self.k = self.k + 1
        t = k * 0.004
        e = self.enc
        self.send(e.highres_imu_encode(int(t * 1e6), 0.0, 0.0, -9.81, 0, 0, 0, 0.2, 0.0, 0.45,
                                       0, 0, 0, 0, 0x1FFF))
        if local and k % 5 == 0:
            self.send(e.local_position_ned_encode(int(t * 1e3), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        if k % 25 == 0:
            if gps is not None:
                self.send(e.gps_raw_int_encode(int(t * 1e6), gps[0], E7[0] if gps[0] >= 3 else 0,
                                               E7[1] if gps[0] >= 3 else 0, 0, 65535, 65535, 0, 65535, gps[1]))
            if glob is not None:
                self.send(e.global_position_int_encode(int(t * 1e3), *glob, 0, 0, 0, 0, 65535))
        if home is not None:
            self.send(e.home_position_encode(*home, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, int(t * 1e6)))
        if k % 2 == 0:
            self.d._supervise()
        return t

    def run_until(self, t_end, **kw):
        while self.k * 0.004 < t_end - 1e-9:
            self.step(**kw)

    def commands(self, number):
        return [m for m in self.sent if m.get_type() == "COMMAND_LONG" and m.command == number]

    @property
    def console(self):
        d = self.d
        d.console.flush()
        return self.lines.getvalue()


def wmm(lat, lon, alt):
    return r1_ned(lat, lon, alt, datetime.datetime.now(datetime.timezone.utc))


@pytest.fixture
def bench():
    made = []

    def make(cfg=None, **kw):
        b = Bench(cfg or Config(), **kw)
        made.append(b)
        return b
    yield make
    for b in made:
        b.close()


def test_ardupilot_order_zero_fix_then_fix_then_home_position(bench):
    """ArduCopter SITL as measured: GLOBAL_POSITION_INT at 0, 0 and no GPS, then a fix, then
    HOME_POSITION (with the origin). The estimate is there from the start (the worst case): the
    daemon must not leave WAIT_ESTIMATE (nor arm) before the home, and takes HOME_POSITION."""
    b = bench()
    d = b.d
    b.run_until(5.2, glob=(0, 0, 0), gps=(0, 0))
    assert d.seq.phase is Phase.WAIT_ESTIMATE and d.r1 is None and d.home_geo is None
    # the wait note (every 5 s) says what it waits for and why
    assert "waiting for HOME_POSITION or a 3D GPS fix (for the World Magnetic Model r1); " \
           "GLOBAL_POSITION_INT is at 0, 0 (no fix yet); GPS_RAW_INT: no GPS, 0 satellites (5 s; " in b.console, b.console
    asked = b.commands(512)
    assert asked and all(m.param1 == 242 for m in asked)    # MAV_CMD_REQUEST_MESSAGE(HOME_POSITION), 1/s wall
    b.run_until(6.0, glob=E7, gps=(6, 10))        # fix (SITL says RTK fixed): HOME_POSITION gets the wait
    assert d.seq.phase is Phase.WAIT_ESTIMATE and d.home_geo is None
    b.step(glob=E7, gps=(6, 10), home=E7)
    b.run_until(6.5, glob=E7, gps=(6, 10))
    assert d.home_sel.home.source == HOME_POSITION
    assert d.seq.phase is Phase.CONFIGURE          # the estimate was waiting on the home only
    assert d.r1 == pytest.approx(wmm(LAT, LON, ALT), rel=1e-6)
    assert "r1 from the World Magnetic Model at HOME_POSITION 47.39774, 8.54559, 488 m: N " in b.console
    meta = d.rec.meta["vtol-offboard"]
    assert meta["r1_source"] == "World Magnetic Model at HOME_POSITION 47.39774, 8.54559, 488 m"
    assert meta["home"]["source"] == HOME_POSITION
    n = len(b.commands(512))
    b.run_until(8.0, glob=E7, gps=(6, 10))
    assert len(b.commands(512)) == n                # no more requests once the home is known
    assert not b.commands(400)                       # (arming comes after CONFIGURE, IDLE, GUIDED)


def test_no_home_position_a_3d_fix_after_the_wait(bench):
    """A stack that never sends HOME_POSITION: the valid GLOBAL_POSITION_INT after
    magfield.home_wait_s, said with the fix; a late HOME_POSITION is reported, not used."""
    b = bench(Config().with_(magfield={"home_wait_s": 2.0}))
    d = b.d
    b.run_until(1.0, glob=E7, gps=(1, 4))          # a position, but no fix: not a home
    assert d.home_geo is None
    b.run_until(2.9, glob=E7, gps=(3, 12))         # fix from t = 1.1 s: wait until 3.1 s
    assert d.home_geo is None and d.seq.phase is Phase.WAIT_ESTIMATE
    b.run_until(3.3, glob=E7, gps=(3, 12))
    assert d.home_sel.home.source == GLOBAL_POSITION_INT and d.seq.phase is not Phase.WAIT_ESTIMATE
    assert ("r1 from the World Magnetic Model at GLOBAL_POSITION_INT 47.39774, 8.54559, 488 m "
            "(GPS 3D fix, 12 satellites; no HOME_POSITION within 2 s)") in b.console, b.console
    b.step(glob=E7, gps=(3, 12), home=(E7[0] + 900, E7[1], E7[2]))
    assert "HOME_POSITION 47.39783, 8.54559, 488 m came after the home was taken from GLOBAL_POSITION_INT: " \
           "10.0 m away horizontally; keeping the first" in b.console
    assert d.home_sel.home.source == GLOBAL_POSITION_INT


def test_global_position_source_has_no_position_before_the_home(bench):
    """position.source = "global": the NED origin follows the same rule; r1 from magfield.vector."""
    b = bench(Config().with_(position={"source": "global"}, magfield={"vector": (0.2, 0.0, 0.45)}))
    d = b.d
    b.run_until(1.0, local=False, glob=(0, 0, 0), gps=(0, 0))
    assert d.p is None and d.seq.phase is Phase.WAIT_ESTIMATE
    assert 'HOME_POSITION or a 3D GPS fix (for the NED origin of position.source = "global")' in d.seq.extra_wait
    b.step(local=False, glob=E7, gps=(3, 10), home=E7)
    b.run_until(1.5, local=False, glob=(E7[0] + 900, E7[1], E7[2] + 2000), gps=(3, 10))
    assert d.p == pytest.approx((10.0, 0.0, -2.0), abs=0.05)        # NED about HOME_POSITION
    assert d.r1 == (0.2, 0.0, 0.45) and d.r1_source == "configuration (magfield.vector)"
    assert "home from HOME_POSITION 47.39774, 8.54559, 488 m; r1 from the configuration (magfield.vector)" in b.console


def test_configured_vector_needs_no_home(bench):
    b = bench(Config().with_(magfield={"vector": (0.2, 0.0, 0.45)}))
    b.run_until(1.0, glob=(0, 0, 0), gps=(0, 0))
    assert b.d.seq.phase is not Phase.WAIT_ESTIMATE and not b.commands(512)
