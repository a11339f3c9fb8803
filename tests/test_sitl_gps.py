"""The stub's raw GPS and barometer against the real stacks' measurements (issue 18).

The numbers are ``sitl_stub/data/gps_px4-sih.json`` and ``gps_arducopter.json`` (written by
``python -m bench.measure_gps``, docs/gps.md).  Everything runs in-process on simulation time: a
Server with its two UDP links ticked directly (no wall clock, no sleeps), a plain socket on the
companion side that also talks back (PARAM_SET, COMMAND_LONG), messages stamped with the
simulation time of the tick that sent them.  Seeded; each test takes a second or two.
"""
from __future__ import annotations

import json
import math
import socket
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from bench.measure_gps import _best_lag
from sitl_stub.ardupilot import GUIDED, GUIDED_NOGPS, LAND, LOITER, ALT_HOLD
from sitl_stub.faults import FaultSyntaxError, parse_fault
from sitl_stub.mavlink_io import GPS_RAW_INT, HIGHRES_IMU, Server, ServerConfig
from sitl_stub.presets import DATA_DIR
from sitl_stub.sim import SimConfig, Simulation

pytestmark = pytest.mark.timeout(120)

R_EARTH = 6378137.0


def measured(name: str) -> dict:
    return json.loads((DATA_DIR / f"gps_{name}.json").read_text())


class Harness:
    """A Server ticked by hand; the companion socket records (sim t, message) and can send."""

    def __init__(self, **cfg):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.setblocking(False)
        self.rx = mavlink.MAVLink(None)
        self.tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.sim = Simulation(SimConfig(**cfg))
        self.srv = Server(self.sim, ServerConfig(companion_port=0, gcs_port=0,
                                                 companion_remote=self.sock.getsockname(),
                                                 gcs_remote=("127.0.0.1", 9)))
        self.log = []
        self.truth = []           # (t, north, east, down, vn, ve, vd) per tick
        self.each_tick = None

    @property
    def v(self):
        return self.sim.vehicle

    def rate(self, mid: int, hz: float):
        self.srv.streams[self.srv.companion].set_rate(mid, hz)
        return self

    def run(self, seconds: float):
        for _ in range(int(round(seconds / self.sim.tick_s))):
            if self.each_tick is not None:
                self.each_tick(self)
            self.srv.tick()
            p, v = self.sim.plant.p, self.sim.plant.v
            self.truth.append((self.sim.t, *p, *v))
            self._drain()
        return self

    def _drain(self):
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                break
            for m in self.rx.parse_buffer(data) or ():
                self.log.append((self.sim.t, m))

    def send(self, msg):
        """One message to the stub's companion port, processed at once (as Server.poll does)."""
        self.sock.sendto(msg.pack(self.tx), ("127.0.0.1", self.srv.companion.port))
        for m in self.srv.companion.receive():
            self.srv.handle(self.srv.companion, m)
        self.srv.companion.flush(self.sim.t)
        self._drain()

    def command(self, cmd, *p):
        p = list(p) + [0.0] * (7 - len(p))
        n0 = len(self.log)
        self.send(self.tx.command_long_encode(1, 1, cmd, 0, *p))
        acks = [m for _, m in self.log[n0:] if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        return acks[0].result if acks else None

    def param_set_int32_bytewise(self, name: str, value: int):
        """As a PX4-aware client (QGC, MAVSDK) sets an INT32 parameter: the int's bytes as the float."""
        f = struct.unpack("<f", struct.pack("<i", value))[0]
        n0 = len(self.log)
        self.send(self.tx.param_set_encode(1, 1, name.encode(), f, mavlink.MAV_PARAM_TYPE_INT32))
        return [m for _, m in self.log[n0:] if m.get_type() == "PARAM_VALUE"]

    def msgs(self, typ: str, t0: float = 0.0, t1: float = 1e9):
        return [(t, m) for (t, m) in self.log if m.get_type() == typ and t0 <= t < t1]

    def texts(self, t0: float = 0.0):
        return [m.text for t, m in self.msgs("STATUSTEXT", t0)]

    def close(self):
        self.srv.close()
        self.sock.close()


def _ne(sim, lat_e7, lon_e7):
    """North, east [m] of a GPS_RAW_INT position about the simulation's home."""
    lat0, lon0, _ = sim.cfg.home
    n = math.radians(lat_e7 * 1e-7 - lat0) * R_EARTH
    e = math.radians(lon_e7 * 1e-7 - lon0) * R_EARTH * math.cos(math.radians(lat0))
    return n, e


def _errors_at_rest(h: Harness, t0: float):
    """GPS_RAW_INT minus the (resting) truth: north, east, down [m] and velocity [m/s] arrays."""
    sim = h.sim
    p = sim.plant.p
    rows = []
    for t, m in h.msgs("GPS_RAW_INT", t0):
        n, e = _ne(sim, m.lat, m.lon)
        cog = math.radians(m.cog * 1e-2)
        rows.append((n - p[0], e - p[1], (sim.cfg.home[2] - p[2]) - m.alt * 1e-3,
                     m.vel * 1e-2 * math.cos(cog), m.vel * 1e-2 * math.sin(cog)))
    return np.array(rows)


def _lag1(x):
    x = np.asarray(x) - np.mean(x)
    return float(np.dot(x[:-1], x[1:]) / np.dot(x, x))


# ------------------------------------------------------------------ rates
def test_px4_sih_gps_raw_int_follows_its_8_hz_fixes():
    rec = measured("px4-sih")
    h = Harness(vehicle="px4-sih", seed=3).rate(GPS_RAW_INT, 10.0).run(20.0)
    g = h.msgs("GPS_RAW_INT", 1.0)
    t = np.array([x for x, _ in g])
    stamps = np.array([m.time_usec for _, m in g])
    rate = (len(t) - 1) / (t[-1] - t[0])
    assert rate == pytest.approx(rec["gps_rate_hz"], rel=0.03)         # 10 Hz asked, 7.94 measured
    assert len(set(stamps)) == len(stamps)                               # every message a new fix
    assert np.percentile(np.diff(t), 50) == pytest.approx(rec["gps_gap_s"]["p50"], abs=0.005)
    assert np.percentile(np.diff(t), 99) <= rec["gps_gap_s"]["p99"] + 0.005
    # asked slower than the fixes: at most the asked rate, each message the newest fix
    h2 = Harness(vehicle="px4-sih", seed=3).rate(GPS_RAW_INT, 5.0).run(10.0)
    t2 = [x for x, _ in h2.msgs("GPS_RAW_INT", 1.0)]
    assert (len(t2) - 1) / (t2[-1] - t2[0]) == pytest.approx(5.0, rel=0.05)
    h.close()
    h2.close()


def test_arducopter_gps_raw_int_repeats_each_5_hz_fix_at_the_asked_rate():
    rec = measured("arducopter")
    h = Harness(autopilot="ardupilot", vehicle="arducopter", seed=1).rate(GPS_RAW_INT, 10.0).run(20.0)
    g = h.msgs("GPS_RAW_INT", 2.0)
    assert g and all(m.fix_type == 6 for _, m in g)
    t = np.array([x for x, _ in g])
    stamps = np.array([m.time_usec for _, m in g])
    assert (len(t) - 1) / (t[-1] - t[0]) == pytest.approx(rec["gps_rate_hz"], rel=0.03)     # 10 Hz
    new = np.concatenate([[True], np.diff(stamps) != 0])
    tn = t[new]
    assert (len(tn) - 1) / (tn[-1] - tn[0]) == pytest.approx(rec["gps_fix_rate_hz"], rel=0.03)  # 5 Hz
    assert len(t) / len(tn) == pytest.approx(rec["gps_messages_per_fix"], abs=0.05)          # 2.0
    assert np.percentile(np.diff(tn), 50) == pytest.approx(rec["gps_fix_gap_s"]["p50"], abs=0.005)
    h.close()


# ------------------------------------------------------------------ latency (in motion)
def _fly_leg(h: Harness, ardupilot: bool, seconds: float = 14.0):
    """The stack's own controller flies a setpoint moving north at 5 m/s at 5 m (as measured)."""
    v = h.v
    if ardupilot:
        h.run(3.5)
        assert v.set_mode(GUIDED, h.sim.t) == 0 and v.command(400, [1], h.sim.t) == 0
        assert v.command(22, [0, 0, 0, 0, 0, 0, 5.0], h.sim.t) == 0
        h.run(6.0)
    else:
        h.run(1.0)
        v.on_position_target_local(h.sim.t, 0x0FF8, (0.0, 0.0, -5.0), (0, 0, 0), 0.0, 0.0)
        assert v.command(176, [1, 6], h.sim.t) == 0 and v.command(400, [1], h.sim.t) == 0
        h.each_tick = lambda hh: hh.v.on_position_target_local(hh.sim.t, 0x0FF8, (0.0, 0.0, -5.0), (0, 0, 0), 0.0, 0.0)
        h.run(6.0)
    t0 = h.sim.t

    def leg(hh):
        s = 5.0 * (hh.sim.t - t0)
        hh.v.on_position_target_local(hh.sim.t, 0x0FC0, (s, 0.0, -5.0), (5.0, 0.0, 0.0), 0.0, 0.0)
    h.each_tick = leg
    h.run(seconds)


@pytest.mark.parametrize("stack", ["px4-sih", "arducopter"])
def test_gps_latency_against_truth_matches_the_stack(stack):
    rec = measured(stack)
    ardu = stack == "arducopter"
    h = Harness(vehicle=stack, autopilot="ardupilot" if ardu else "px4", seed=2).rate(GPS_RAW_INT, 10.0)
    _fly_leg(h, ardu)
    tr = np.array(h.truth)
    g = h.msgs("GPS_RAW_INT", 2.0)
    tg = np.array([t for t, _ in g])
    gp = np.array([_ne(h.sim, m.lat, m.lon) for _, m in g])
    gv = np.array([(m.vel * 1e-2 * math.cos(math.radians(m.cog * 1e-2)),
                    m.vel * 1e-2 * math.sin(math.radians(m.cog * 1e-2))) for _, m in g])
    stamps = np.array([m.time_usec for _, m in g])
    new = np.concatenate([[True], np.diff(stamps) != 0])
    moving = np.hypot(np.interp(tg, tr[:, 0], tr[:, 4]), np.interp(tg, tr[:, 0], tr[:, 5])) > 1.0
    assert moving.sum() > 30
    lags = np.arange(-0.1, 0.5001, 0.005)
    lag_p, _, _ = _best_lag(tg, gp, tr[:, 0], tr[:, 1:3], moving & new, lags)
    lag_v, _, _ = _best_lag(tg, gv, tr[:, 0], tr[:, 4:6], moving & new, lags)
    want = rec["gps_latency_s"]
    # one 4 ms tick of the stub's clock plus the measurement's 5 ms grid
    assert lag_p == pytest.approx(want["position_new_fixes"], abs=0.012)
    assert lag_v == pytest.approx(want["velocity_new_fixes"], abs=0.012)
    if ardu:   # over all messages (repeats included) the latency is ~50 ms more, as measured
        lag_all, _, _ = _best_lag(tg, gp, tr[:, 0], tr[:, 1:3], moving, lags)
        assert lag_all == pytest.approx(want["position"], abs=0.02)
    h.close()


# ------------------------------------------------------------------ noise and reported fields
def test_px4_sih_gps_noise_is_white_and_sized_as_measured():
    rec = measured("px4-sih")
    rest = rec["gps_noise_rest"]
    h = Harness(vehicle="px4-sih", seed=5).rate(GPS_RAW_INT, 10.0).run(60.0)
    e = _errors_at_rest(h, 0.5)
    assert len(e) > 400
    std_n, std_e = e[:, 0].std(), e[:, 1].std()
    assert std_n == pytest.approx(rest["std_ne_m"][0], rel=0.15)        # 0.21 m
    assert std_e == pytest.approx(rest["std_ne_m"][1], rel=0.15)        # 0.134 m (east: 0.2 cos(lat))
    eh = np.hypot(e[:, 0], e[:, 1])
    assert np.percentile(eh, 50) == pytest.approx(rest["horiz_err_m"]["p50"], rel=0.15)
    assert np.percentile(eh, 95) == pytest.approx(rest["horiz_err_m"]["p95"], rel=0.15)
    assert abs(_lag1(e[:, 0])) < 0.12 and abs(_lag1(e[:, 1])) < 0.12    # white, as measured (-0.03)
    assert e[:, 2].std() == pytest.approx(rest["alt_err_m"]["std"], rel=0.15)   # 0.50 m
    assert e[:, 3].std() == pytest.approx(rest["vel_err_m_s"]["std_ne"][0], rel=0.2)
    assert e[:, 4].std() == pytest.approx(rest["vel_err_m_s"]["std_ne"][1], rel=0.2)
    rep = rec["gps_reported"]
    _, m = h.msgs("GPS_RAW_INT")[-1]
    assert m.fix_type in rep["fix_type"] and m.satellites_visible in rep["satellites"]
    assert m.eph * 1e-2 == pytest.approx(rep["eph_m"][0]) and m.epv * 1e-2 == pytest.approx(rep["epv_m"][0])
    assert m.h_acc * 1e-3 == pytest.approx(rep["h_acc_m"]["p50"])
    assert m.v_acc * 1e-3 == pytest.approx(rep["v_acc_m"]["p50"])
    assert m.vel_acc * 1e-3 == pytest.approx(rep["vel_acc_m_s"]["p50"])
    h.close()


def test_gps_noise_can_be_correlated():
    """gps_pos_noise_tau > 0: a Gauss-Markov error with the same std (the white default fails this)."""
    from sitl_stub.sensors import SensorParams, SensorSuite
    from sitl_stub.plant import Plant, PlantState, preset

    def lag1_of(tau):
        s = SensorSuite(SensorParams.noiseless(gps_pos_noise_xy=0.3, gps_pos_noise_tau=tau, gps_delay_s=0.0), seed=4)
        pl = Plant(params=preset("iris"), state=PlantState())
        xs = []
        for _ in range(20000):
            pl.step_n(4)
            fx = s.gps(pl)
            if fx is not None:
                xs.append(fx.p[0] - pl.p[0])
        return np.std(xs), _lag1(xs)
    std_w, r_w = lag1_of(0.0)
    std_c, r_c = lag1_of(2.0)
    assert abs(r_w) < 0.1 and r_c == pytest.approx(math.exp(-0.1 / 2.0), abs=0.05)
    assert std_w == pytest.approx(0.3, rel=0.1) and std_c == pytest.approx(0.3, rel=0.35)


def test_arducopter_gps_is_the_truth_at_rest_and_reports_as_measured():
    rec = measured("arducopter")
    h = Harness(autopilot="ardupilot", vehicle="arducopter", seed=5).rate(GPS_RAW_INT, 10.0).run(10.0)
    e = _errors_at_rest(h, 1.0)
    assert len(e) > 80
    assert np.abs(e[:, :2]).max() < 0.012 and np.abs(e[:, 2]).max() < 0.002   # the 1e-7 deg quantum
    assert np.abs(e[:, 3:]).max() == 0.0
    rep = rec["gps_reported"]
    _, m = h.msgs("GPS_RAW_INT")[-1]
    assert (m.fix_type, m.satellites_visible) == (rep["fix_type_in_flight"][0], rep["satellites"][0])
    assert (m.eph, m.epv, m.h_acc, m.v_acc, m.vel_acc) == (121, 200, 300, 300, 0)
    h.close()


# ------------------------------------------------------------------ barometer
def _baro(h: Harness, t0: float):
    rows = [(t, m.abs_pressure, m.pressure_alt, m.temperature, m.fields_updated) for t, m in h.msgs("HIGHRES_IMU", t0)]
    return np.array(rows)


def test_px4_sih_baro_as_measured():
    rec = measured("px4-sih")["baro"]
    h = Harness(vehicle="px4-sih", seed=6).rate(HIGHRES_IMU, 100.0).run(30.0)
    b = _baro(h, 1.0)
    fu = b[:, 4].astype(int)
    span = b[-1, 0] - b[0, 0]
    # the baro bits are set only in the sample after a new reading: ~10 Hz of the 100 Hz stream
    # (as a rate: the preset also loses HIGHRES_IMU samples as the stack does, their bits carry over)
    for bit in (9, 11, 12):
        assert np.sum((fu >> bit) & 1) / span == pytest.approx(rec["bit11_set_rate_hz"], rel=0.05)
    assert not np.any((fu >> 10) & 1)
    changes = np.nonzero(np.diff(b[:, 2]) != 0)[0] + 1
    assert len(changes) / span == pytest.approx(rec["pressure_alt_change_rate_hz"], rel=0.05)
    assert np.all((fu[changes] >> 11) & 1)                   # never a new value with the bit clear
    truth_amsl = h.sim.cfg.home[2] - h.sim.plant.p[2]
    vals = b[changes, 2] - truth_amsl
    assert vals.mean() == pytest.approx(rec["pressure_alt_minus_truth_amsl_rest_m"], abs=0.02)   # AMSL + 0.35
    assert vals.std() == pytest.approx(rec["noise_rest_std_m"], rel=0.15)                         # 0.062 m
    assert abs(_lag1(vals)) < 0.15
    assert b[:, 1].mean() == pytest.approx(rec["abs_pressure_rest_mean_hpa"], abs=15.0)   # in Pa, as PX4 sends
    assert np.all(b[:, 3] == rec["temperature_rest_c"])
    h.close()


@pytest.mark.parametrize("stack", ["px4-sih", "arducopter"])
def test_baro_lag_in_a_climb_matches_the_stack(stack):
    rec = measured(stack)["baro"]
    ardu = stack == "arducopter"
    h = Harness(vehicle=stack, autopilot="ardupilot" if ardu else "px4", seed=16).rate(HIGHRES_IMU, 100.0)
    if ardu:
        h.run(3.5)
        assert h.v.set_mode(GUIDED, h.sim.t) == 0 and h.v.command(400, [1], h.sim.t) == 0
        h.v.params.set("GUID_OPTIONS", 8)
    else:
        h.run(1.0)
        h.v.on_attitude_target(h.sim.t, 0b111, (1.0, 0.0, 0.0, 0.0), (0, 0, 0), 0.6)
        assert h.v.command(176, [1, 6], h.sim.t) == 0 and h.v.command(400, [1], h.sim.t) == 0
    h.each_tick = lambda hh: hh.v.on_attitude_target(hh.sim.t, 0b111, (1.0, 0.0, 0.0, 0.0), (0, 0, 0),
                                                     0.45 if ardu else 0.6)
    t0 = h.sim.t
    h.run(8.0)
    tr = np.array(h.truth)
    b = _baro(h, t0)
    ch = np.nonzero(np.diff(b[:, 2]) != 0)[0] + 1
    tc, vc = b[ch, 0], b[ch, 2] - h.sim.sensors.params.baro_alt_offset_m
    truth_amsl = h.sim.cfg.home[2] - tr[:, 3]
    climbing = np.abs(np.interp(tc, tr[:, 0], tr[:, 6])) > 0.5
    assert climbing.sum() > 20
    lag, _, _ = _best_lag(tc, vc[:, None], tr[:, 0], truth_amsl[:, None], climbing, np.arange(-0.05, 0.2, 0.005))
    assert lag == pytest.approx(rec["lag_s"]["value"], abs=0.015)
    h.close()


def test_arducopter_baro_as_measured():
    rec = measured("arducopter")["baro"]
    h = Harness(autopilot="ardupilot", vehicle="arducopter", seed=6).rate(HIGHRES_IMU, 100.0).run(10.0)
    b = _baro(h, 1.0)
    assert set(b[:, 4].astype(int)) == set(rec["fields_updated_values"])            # 8191, always
    assert len(set(b[:, 2])) == 1                                                    # constant at rest
    assert b[0, 2] - (h.sim.cfg.home[2] - h.sim.plant.p[2]) == pytest.approx(
        rec["pressure_alt_minus_truth_amsl_rest_m"], abs=0.01)                       # AMSL
    assert b[0, 1] == pytest.approx(rec["abs_pressure_rest_mean_hpa"], abs=1.5)     # hPa
    assert b[0, 3] == pytest.approx(rec["temperature_rest_c"], abs=0.5)
    h.close()


# ------------------------------------------------------------------ PX4: EKF2_GPS_CTRL = 0, INJECT_FAILURE
def test_px4_ekf2_gps_ctrl_0_as_measured():
    h = Harness(vehicle="px4-sih", seed=7).rate(GPS_RAW_INT, 10.0).rate(mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS, 5.0)
    h.run(3.0)
    es = h.msgs("ESTIMATOR_STATUS")
    assert es and all(m.flags == 1023 and math.isfinite(m.pos_horiz_ratio) for _, m in es)
    assert all(m.pos_horiz_accuracy == pytest.approx(0.29, abs=0.01) for _, m in es)   # [rec] p50 0.290
    pv = h.param_set_int32_bytewise("EKF2_GPS_CTRL", 0)
    assert pv and pv[0].param_value == 0.0 and h.sim.horizontal_aiding is False
    t0 = h.sim.t
    h.run(10.0)
    es = h.msgs("ESTIMATOR_STATUS", t0 + 0.3)
    assert es and all(m.flags == 229 and math.isnan(m.pos_horiz_ratio) and math.isnan(m.vel_ratio) for _, m in es)
    # LOCAL_POSITION_NED keeps coming (20-50 Hz), its horizontal position held
    lp = h.msgs("LOCAL_POSITION_NED", t0 + 0.5)
    assert len(lp) > 20 * 9
    xs = np.array([(m.x, m.y) for _, m in lp])
    assert np.ptp(xs[:, 0]) < 0.1 and np.ptp(xs[:, 1]) < 0.1
    assert len(h.msgs("GLOBAL_POSITION_INT", t0 + 0.5)) > 10
    g = h.msgs("GPS_RAW_INT", t0)
    assert len(g) / 10.0 == pytest.approx(7.94, rel=0.05) and all(m.fix_type == 3 for _, m in g)
    assert len(h.msgs("HIGHRES_IMU", t0)) > 1000
    # AUTO.LOITER accepted on the ground, arming in it denied; OFFBOARD on rate setpoints arms
    assert h.command(176, 1, 4, 3) == mavlink.MAV_RESULT_ACCEPTED
    assert h.command(400, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    h.run(0.1)   # STATUSTEXT goes out with the next tick (50 characters, as PX4 splits it)
    assert any(x.startswith("Arming denied: Resolve system health failures") for x in h.texts(t0))
    h.v.on_attitude_target(h.sim.t, 128, (1, 0, 0, 0), (0, 0, 0), 0.3)
    assert h.command(176, 1, 6) == mavlink.MAV_RESULT_ACCEPTED
    assert h.command(400, 1) == mavlink.MAV_RESULT_ACCEPTED
    # the frozen estimate is why the daemon must fly on the raw GPS: truth moves, LOCAL_POSITION_NED not
    h.close()


def test_px4_without_gps_fusion_the_estimate_wanders_once_airborne():
    """Measured in a 50 s hop on attitude setpoints (docs/gps.md): held on the ground, then
    LOCAL_POSITION_NED's horizontal part wanders off the truth by metres to tens of metres, its
    velocity disagreeing with its own position; ESTIMATOR_STATUS flags 229 -> 101."""
    h = Harness(vehicle="px4-sih", seed=15, no_position_estimate=True)
    h.rate(mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS, 5.0).rate(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20.0)
    h.run(2.0)
    level = lambda hh: hh.v.on_attitude_target(hh.sim.t, 0b111, (1.0, 0.0, 0.0, 0.0), (0, 0, 0), 0.53)
    level(h)
    assert h.command(176, 1, 6) == mavlink.MAV_RESULT_ACCEPTED and h.command(400, 1) == mavlink.MAV_RESULT_ACCEPTED
    h.each_tick = level
    t0 = h.sim.t
    h.run(25.0)
    assert {m.flags for _, m in h.msgs("ESTIMATOR_STATUS", 0.5, t0)} == {229}
    es = h.msgs("ESTIMATOR_STATUS", t0 + 1.0)
    assert {m.flags for _, m in es} == {101}
    # the accuracy it claims grows (measured 1.4 m after 7 s, 17 m after 22 s)
    acc = [(t, m.pos_horiz_accuracy) for t, m in es]
    assert acc[-1][1] > 10.0 and all(b[1] >= a[1] for a, b in zip(acc, acc[1:]))
    tr = np.array(h.truth)
    lp = h.msgs("LOCAL_POSITION_NED", t0 + 10.0)
    t = np.array([x for x, _ in lp])
    est = np.array([(m.x, m.y, m.vx, m.vy) for _, m in lp])
    err = est[:, :2] - np.column_stack([np.interp(t, tr[:, 0], tr[:, k]) for k in (1, 2)])
    assert np.median(np.hypot(err[:, 0], err[:, 1])) > 2.0          # measured: p50 17 m over 50 s
    dpos = np.diff(est[:, :2], axis=0) / np.diff(t)[:, None]
    assert np.sqrt(np.mean((dpos - est[1:, 2:]) ** 2)) > 0.5        # position and velocity disagree
    h.close()


def test_idealised_presets_send_estimator_status_only_without_aiding():
    """iris / x500 have no measured accuracy: no ESTIMATOR_STATUS while aided (the daemon would
    size its hold on it), flags 229 once EKF2_GPS_CTRL = 0."""
    h = Harness(seed=17).rate(mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS, 5.0).run(2.0)
    assert not h.msgs("ESTIMATOR_STATUS")
    h.sim.params.set("EKF2_GPS_CTRL", 0)
    h.run(1.0)
    assert {m.flags for _, m in h.msgs("ESTIMATOR_STATUS")} == {229}
    h.close()


def test_px4_position_setpoints_without_gps_fusion_cannot_arm():
    h = Harness(vehicle="px4-sih", seed=8, no_position_estimate=True).run(2.0)
    assert h.sim.params["EKF2_GPS_CTRL"] == 0
    h.v.on_position_target_local(h.sim.t, 0x0FF8, (0.0, 0.0, -5.0), (0, 0, 0), 0.0, 0.0)
    assert h.command(176, 1, 6) == mavlink.MAV_RESULT_ACCEPTED
    assert h.command(400, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    h.close()


def test_px4_inject_failure_gps_is_unanswered_and_changes_nothing():
    h = Harness(vehicle="px4-sih", seed=9).rate(GPS_RAW_INT, 10.0).run(1.0)
    pv = h.param_set_int32_bytewise("SYS_FAILURE_EN", 1)
    assert pv and pv[0].param_value == 1.0            # read bytewise (1.4e-45), not truncated to 0
    n0 = len(h.log)
    assert h.command(mavlink.MAV_CMD_INJECT_FAILURE, 7, 1) is None          # GPS, OFF: no COMMAND_ACK
    t0 = h.sim.t
    h.run(3.0)
    assert not [m for _, m in h.log[n0:] if m.get_type() == "COMMAND_ACK"]
    g = h.msgs("GPS_RAW_INT", t0)
    assert len(g) / 3.0 == pytest.approx(7.94, rel=0.1) and all(m.fix_type == 3 and m.lat != 0 for _, m in g)
    assert h.command(mavlink.MAV_CMD_INJECT_FAILURE, 7, 0) is None          # GPS, OK: likewise
    # the other commands are still acknowledged
    assert h.command(511, GPS_RAW_INT, 2e5) == mavlink.MAV_RESULT_ACCEPTED
    h.close()


# ------------------------------------------------------------------ ArduPilot: no position source
def test_ardupilot_without_a_position_source_as_measured():
    h = Harness(autopilot="ardupilot", vehicle="arducopter", seed=10, no_position_estimate=True,
                ekf_origin_delay=0.5, arm_ready_delay=0.5)
    for mid, hz in ((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20.0), (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0),
                    (GPS_RAW_INT, 10.0), (HIGHRES_IMU, 50.0), (mavlink.MAVLINK_MSG_ID_HEARTBEAT, 5.0)):
        h.rate(mid, hz)
    h.run(3.0)
    p = h.sim.params
    assert (p["EK3_SRC1_POSXY"], p["EK3_SRC1_VELXY"]) == (0.0, 0.0)
    assert not h.msgs("LOCAL_POSITION_NED")
    gpi = h.msgs("GLOBAL_POSITION_INT", 1.0)
    assert gpi and all(m.lat != 0 and m.lon != 0 for _, m in gpi)
    assert len(h.msgs("GPS_RAW_INT", 1.0)) > 15 and len(h.msgs("HIGHRES_IMU", 1.0)) > 90
    # GUIDED: mode accepted on the ground, arming refused with the real text
    assert h.command(176, 1, GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert h.command(400, 1) == mavlink.MAV_RESULT_FAILED
    h.run(0.1)
    assert "Arm: Need Position Estimate" in h.texts()
    assert h.command(176, 1, LOITER) == mavlink.MAV_RESULT_ACCEPTED       # disarmed: accepted
    assert h.command(400, 1) == mavlink.MAV_RESULT_FAILED
    # GUIDED_NOGPS arms and takes SET_ATTITUDE_TARGET as GUIDED does (GUID_OPTIONS = 8: thrust)
    h.send(h.tx.param_set_encode(1, 1, b"GUID_OPTIONS", 8.0, mavlink.MAV_PARAM_TYPE_INT32))
    assert h.command(176, 1, GUIDED_NOGPS) == mavlink.MAV_RESULT_ACCEPTED
    assert h.command(400, 1) == mavlink.MAV_RESULT_ACCEPTED
    z0 = h.sim.plant.p[2]
    h.each_tick = lambda hh: hh.v.on_attitude_target(hh.sim.t, 128, (1, 0, 0, 0), (0, 0, 0), 0.5)
    h.run(3.0)
    assert z0 - h.sim.plant.p[2] > 3.0                                     # 0.5 > hover 0.36: climbs
    t0 = h.sim.t
    assert h.command(176, 1, LOITER) == mavlink.MAV_RESULT_FAILED           # in the air: refused
    h.run(0.02)
    assert "Mode change to LOITER failed: requires position" in h.texts(t0)
    assert h.command(176, 1, GUIDED) == mavlink.MAV_RESULT_FAILED
    assert h.v.mode == GUIDED_NOGPS
    assert h.command(176, 1, ALT_HOLD) == mavlink.MAV_RESULT_ACCEPTED
    h.each_tick = None
    assert h.command(176, 1, LAND) == mavlink.MAV_RESULT_ACCEPTED
    h.run(30.0)
    assert not h.v.armed and h.sim.plant.on_ground                        # landed and disarmed
    h.close()


def test_ardupilot_sources_off_in_guided_flight_is_an_ekf_failsafe_to_land():
    h = Harness(autopilot="ardupilot", vehicle="arducopter", seed=18, ekf_origin_delay=0.5, arm_ready_delay=0.5)
    h.run(1.0)
    assert h.v.set_mode(GUIDED, h.sim.t) == 0 and h.v.command(400, [1], h.sim.t) == 0
    assert h.v.command(22, [0, 0, 0, 0, 0, 0, 5.0], h.sim.t) == 0
    h.run(8.0)
    assert h.sim.plant.p[2] < -3.0 and h.v.mode == GUIDED
    for name in (b"EK3_SRC1_POSXY", b"EK3_SRC1_VELXY"):
        h.send(h.tx.param_set_encode(1, 1, name, 0.0, mavlink.MAV_PARAM_TYPE_INT32))
    t0 = h.sim.t
    h.run(7.5)
    assert h.v.mode == GUIDED and "EKF variance" not in h.texts(t0)
    h.run(1.0)
    assert "EKF variance" in h.texts(t0) and "EKF Failsafe: changed to LAND Mode" in h.texts(t0)
    assert h.v.mode == LAND
    h.run(25.0)
    assert not h.v.armed and h.sim.plant.on_ground
    h.close()


def test_ardupilot_sources_off_at_run_time_dead_reckon_then_stop():
    h = Harness(autopilot="ardupilot", vehicle="arducopter", seed=11, ekf_origin_delay=0.5, arm_ready_delay=0.5)
    h.rate(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20.0).run(2.0)
    assert h.msgs("LOCAL_POSITION_NED")
    for name in (b"EK3_SRC1_POSXY", b"EK3_SRC1_VELXY"):
        h.send(h.tx.param_set_encode(1, 1, name, 0.0, mavlink.MAV_PARAM_TYPE_INT32))
    t0 = h.sim.t
    h.run(18.0)
    lp = h.msgs("LOCAL_POSITION_NED", t0)
    assert lp and lp[-1][0] - t0 == pytest.approx(15.0, abs=0.2)           # measured: stops at +15 s
    m = lp[-1][1]
    assert math.hypot(m.vx, m.vy) == pytest.approx(0.057 * 15.0, rel=0.1)  # dead reckoning (0.86 m/s measured)
    assert not h.msgs("LOCAL_POSITION_NED", t0 + 15.5)
    assert h.command(176, 1, GUIDED) == mavlink.MAV_RESULT_ACCEPTED and h.command(400, 1) == mavlink.MAV_RESULT_FAILED
    h.close()


# ------------------------------------------------------------------ faults
def test_gps_eph_and_gps_fix_fault_syntax():
    f = parse_fault("gps_eph@10:5=5")
    assert (f.kind, f.start, f.duration, f.value) == ("gps_eph", 10.0, 5.0, (5.0,))
    assert parse_fault("gps_fix@10:5=2").value == (2.0,)
    assert parse_fault("gps_fix@1").value == (2.0,) and parse_fault("gps_eph@1").value == (5.0,)
    for bad in ("gps_eph@1=0", "gps_eph@1=-2", "gps_fix@1=7", "gps_fix@1=2.5", "gps_fix.x@1=2", "gps_eph@1=1,2,3"):
        with pytest.raises(FaultSyntaxError):
            parse_fault(bad)


def test_gps_eph_fault_reports_and_makes_the_fixes_that_bad():
    h = Harness(vehicle="px4-sih", seed=12, faults=["gps_eph@5:40=5"]).rate(GPS_RAW_INT, 10.0).run(46.0)
    before = h.msgs("GPS_RAW_INT", 1.0, 5.0)
    during = h.msgs("GPS_RAW_INT", 5.2, 45.0)
    after = h.msgs("GPS_RAW_INT", 45.2)
    assert all(m.h_acc == 900 and m.eph == 70 for _, m in before + after)
    assert during and all(m.h_acc == 5000 and m.eph == round(70 * 5 / 0.9) for _, m in during)
    assert all(m.v_acc == round(1780 * 5 / 0.9) for _, m in during)
    p = h.sim.plant.p
    e = np.array([np.subtract(_ne(h.sim, m.lat, m.lon), p[:2]) for _, m in during])
    rms = math.sqrt(np.mean(np.sum(e ** 2, axis=1)))
    assert rms == pytest.approx(math.sqrt(5.0 ** 2 + 0.2 ** 2 + 0.135 ** 2), rel=0.15)
    h.close()


def test_gps_fix_fault_drops_the_fix_type_and_the_estimate():
    h = Harness(seed=13, faults=["gps_fix@2:7=2"]).run(11.0)
    # a fix carries the fault of its measurement time (time_usec), released gps_delay_s later
    fix = [(m.time_usec * 1e-6, m.fix_type) for t, m in h.msgs("GPS_RAW_INT")]
    assert {f for t, f in fix if 2.01 < t < 8.99} == {2} and {f for t, f in fix if 0.3 < t < 1.99 or t > 9.01} == {3}
    assert all(m.lat != 0 for _, m in h.msgs("GPS_RAW_INT", 2.3, 9.1))   # the position is still there
    # the estimator stops fusing a 2D fix: EKF2_NOAID_TOUT (5 s) later LOCAL_POSITION_NED stops
    assert h.msgs("LOCAL_POSITION_NED", 2.0, 6.8)
    assert not h.msgs("LOCAL_POSITION_NED", 7.3, 9.0)
    assert h.msgs("LOCAL_POSITION_NED", 9.5)
    h.close()


def test_gps_faults_through_parameters():
    h = Harness(seed=14).run(1.0)
    h.sim.params.set("SIM_FLT_GPS_EPH", 3.0)
    h.sim.params.set("SIM_FLT_GPS_FIX", 1)
    h.run(1.0)
    _, m = h.msgs("GPS_RAW_INT")[-1]
    assert (m.fix_type, m.h_acc) == (1, 3000)
    h.sim.params.set("SIM_FLT_GPS_EPH", 0.0)
    h.sim.params.set("SIM_FLT_GPS_FIX", -1)
    h.run(1.0)
    _, m = h.msgs("GPS_RAW_INT")[-1]
    assert (m.fix_type, m.h_acc) == (3, 800)
    h.close()


def test_cli_no_position_estimate_sets_the_parameters():
    from sitl_fixtures import start_stub, wait_msg

    for personality, names in (("px4", ("EKF2_GPS_CTRL",)), ("ardupilot", ("EK3_SRC1_POSXY", "EK3_SRC1_VELXY"))):
        with start_stub("--autopilot", personality, "--no-position-estimate") as stub:
            comp = stub.companion()
            assert wait_msg(comp, "HEARTBEAT", 5.0) is not None
            for n in names:
                comp.mav.param_request_read_send(1, 1, n.encode(), -1)
                pv = wait_msg(comp, "PARAM_VALUE", 3.0, cond=lambda m: m.param_id == n)
                assert pv is not None and pv.param_value == 0.0, n
