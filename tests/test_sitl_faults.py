"""Every fault of sitl_stub.faults, seen in the MAVLink streams a companion receives.

In-process and socket-real: a Server with its two UDP links, ticked directly (no wall clock),
and a plain socket receiving the companion (and GCS) streams. Fast and deterministic.
"""
from __future__ import annotations

import math
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_stub.faults import FaultSyntaxError, parse_fault, FaultSchedule
from sitl_stub.mavlink_io import Server, ServerConfig
from sitl_stub.sim import SimConfig, Simulation

pytestmark = pytest.mark.timeout(60)


class Harness:
    def __init__(self, *faults: str, **cfg):
        self.rx = {}
        self.sock = {}
        for name in ("companion", "gcs"):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
            s.setblocking(False)
            self.sock[name] = s
            self.rx[name] = mavlink.MAVLink(None)
        self.sim = Simulation(SimConfig(faults=list(faults), **cfg))
        self.srv = Server(self.sim, ServerConfig(companion_port=0, gcs_port=0,
                                                 companion_remote=self.sock["companion"].getsockname(),
                                                 gcs_remote=self.sock["gcs"].getsockname()))
        self.log = {"companion": [], "gcs": []}

    def run(self, seconds: float):
        for _ in range(int(round(seconds / self.sim.tick_s))):
            self.srv.tick()
            self._drain()
        return self

    def _drain(self):
        for name, s in self.sock.items():
            while True:
                try:
                    data = s.recv(65536)
                except BlockingIOError:
                    break
                for m in self.rx[name].parse_buffer(data) or ():
                    self.log[name].append((self.sim.t, m))

    def msgs(self, typ: str, t0: float = 0.0, t1: float = 1e9, link: str = "companion"):
        return [m for (t, m) in self.log[link] if m.get_type() == typ and t0 <= t < t1]

    def command(self, cmd, *p):
        self.sim.vehicle.command(cmd, list(p), self.sim.t)

    def close(self):
        self.srv.close()
        for s in self.sock.values():
            s.close()


def _mean(xs):
    return sum(xs) / len(xs)


def test_fault_syntax():
    f = parse_fault("gps_loss@10:2")
    assert (f.kind, f.start, f.duration) == ("gps_loss", 10.0, 2.0)
    assert f.active(10.0) and f.active(11.9) and not f.active(12.0) and not f.active(9.9)
    assert parse_fault("rotor_loss.2@8=25").target == "2"
    assert parse_fault("packet_loss.gcs@2:5=50").value == (50.0,)
    assert parse_fault("gps_glitch@5:3=20,1,0").vec3() == (20.0, 1.0, 0.0)
    for bad in ("gps_loss", "nope@1", "gps_loss.gcs@1", "latency.moon@1", "gps_loss@1=3", "acc_bias@-1", "mag_dist@1=1,2"):
        with pytest.raises(FaultSyntaxError):
            parse_fault(bad)
    a = FaultSchedule.from_strings(["latency.companion@1=100", "packet_loss@0=10"]).active(1.5)
    assert a.latency_s == {"companion": 0.1, "gcs": 0.0} and a.loss_pct == {"companion": 10.0, "gcs": 10.0}
    # battery_sag: a ramp over DURATION that is kept afterwards (not switched off at its end)
    sag = FaultSchedule.from_strings(["battery_sag@10:20=15"])
    assert [round(sag.active(t).thrust_gain, 6) for t in (0.0, 10.0, 20.0, 30.0, 100.0)] == [1.0, 1.0, 0.925, 0.85, 0.85]
    assert sag.active(20.0).names() == ["battery_sag"] and sag.active(5.0).names() == []
    assert FaultSchedule.from_strings(["battery_sag@3"]).active(3.0).thrust_gain == pytest.approx(0.85)
    for bad in ("battery_sag@1=100", "battery_sag@1=-5", "battery_sag.2@1=10"):
        with pytest.raises(FaultSyntaxError):
            parse_fault(bad)


def test_gps_loss():
    h = Harness("gps_loss@1:7").run(8.0)
    before = h.msgs("GPS_RAW_INT", 0.3, 1.0)
    during = h.msgs("GPS_RAW_INT", 1.3, 8.0)
    assert all(m.fix_type == 3 and m.satellites_visible > 6 for m in before)
    assert during and all(m.fix_type <= 1 and m.satellites_visible == 0 for m in during)
    ss = h.msgs("SYS_STATUS", 1.3, 8.0)
    assert all(not m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS for m in ss)
    # EKF2_NOAID_TOUT (5 s) later the position is invalid: LOCAL_POSITION_NED stops.
    assert h.msgs("LOCAL_POSITION_NED", 1.0, 5.5)
    assert not h.msgs("LOCAL_POSITION_NED", 6.5, 8.0)
    h.close()


def test_gps_glitch():
    h = Harness("gps_glitch@1:4=20", noiseless=True).run(5.0)
    lat0 = _mean([m.lat for m in h.msgs("GPS_RAW_INT", 0.5, 1.0)])
    lat1 = _mean([m.lat for m in h.msgs("GPS_RAW_INT", 2.0, 5.0)])
    assert (lat1 - lat0) * 1e-7 * 111_200 == pytest.approx(20.0, abs=1.0)
    x = [m.x for m in h.msgs("LOCAL_POSITION_NED", 4.5, 5.0)]
    assert _mean(x) > 10.0  # the estimate follows the glitch (smoothly)
    h.close()


def test_mag_disturbance_and_acc_bias():
    h = Harness("mag_dist@1=0.3", "acc_bias@1=0.5,0,0", noiseless=True).run(2.0)
    b = h.msgs("HIGHRES_IMU", 0.5, 1.0)
    a = h.msgs("HIGHRES_IMU", 1.2, 2.0)
    assert _mean([m.xmag for m in a]) - _mean([m.xmag for m in b]) == pytest.approx(0.3, abs=0.01)
    assert _mean([m.xacc for m in a]) - _mean([m.xacc for m in b]) == pytest.approx(0.5, abs=0.02)
    assert _mean([m.zmag for m in a]) == pytest.approx(_mean([m.zmag for m in b]), abs=0.01)
    h.close()


def test_imu_dropout():
    h = Harness("imu_drop@1:1").run(3.0)
    assert len(h.msgs("HIGHRES_IMU", 0.0, 1.0)) > 240
    assert not h.msgs("HIGHRES_IMU", 1.01, 2.0)
    assert len(h.msgs("HIGHRES_IMU", 2.01, 3.0)) > 240
    ss = h.msgs("SYS_STATUS", 1.1, 2.0)
    assert ss and all(not m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL for m in ss)
    h.close()


def test_packet_loss_per_link():
    h = Harness("packet_loss.companion@1:1").run(3.0)
    assert not h.msgs("HIGHRES_IMU", 1.01, 2.0)
    assert h.msgs("HEARTBEAT", 1.0, 2.01, link="gcs")
    assert h.msgs("HIGHRES_IMU", 2.01, 3.0)
    h2 = Harness("packet_loss@0=50").run(2.0)
    n = len(h2.msgs("HIGHRES_IMU"))
    assert 150 < n < 350  # about half of 500
    h.close(), h2.close()


def test_latency():
    h = Harness("latency.companion@1=200").run(3.0)
    # A message stamped at sim time T arrives at T + 0.2 s.
    late = [(t, m) for (t, m) in h.log["companion"] if m.get_type() == "LOCAL_POSITION_NED" and t > 1.5]
    assert late and all(t - m.time_boot_ms * 1e-3 == pytest.approx(0.2, abs=0.005) for t, m in late)
    early = [(t, m) for (t, m) in h.log["gcs"] if m.get_type() == "LOCAL_POSITION_NED" and t > 1.5]
    assert all(t - m.time_boot_ms * 1e-3 < 0.01 for t, m in early)
    h.close()


def _hover(h: Harness, secs: float):
    h.command(22, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
    h.run(secs)


def test_wind_gust_pushes_the_vehicle():
    h = Harness("wind_gust@8:3=10", noiseless=True)
    _hover(h, 12.0)
    x_before = [m.x for m in h.msgs("LOCAL_POSITION_NED", 7.0, 8.0)]
    x_during = [m.x for m in h.msgs("LOCAL_POSITION_NED", 8.0, 12.0)]
    assert max(abs(x) for x in x_before) < 0.1
    assert max(x_during) > 0.3  # pushed north by air moving north, then the hold brings it back
    h.close()


def test_rotor_loss_disturbs_attitude():
    def yaw_span(*faults):
        h = Harness(*faults, noiseless=True)
        _hover(h, 10.0)
        q = [m for m in h.msgs("ATTITUDE_QUATERNION", 7.0, 10.0)]
        yaws = [math.atan2(2 * (m.q1 * m.q4 + m.q2 * m.q3), 1 - 2 * (m.q3 ** 2 + m.q4 ** 2)) for m in q]
        z = [m.z for m in h.msgs("LOCAL_POSITION_NED", 7.0, 10.0)]
        h.close()
        return max(yaws) - min(yaws), max(z) - min(z)
    nominal = yaw_span()
    faulty = yaw_span("rotor_loss.1@7=40")
    assert faulty[0] > nominal[0] + 0.05 or faulty[1] > nominal[1] + 0.1, (nominal, faulty)


def test_fault_parameters_at_run_time():
    h = Harness(noiseless=True).run(1.0)
    h.sim.params.set("SIM_FLT_MAG_DIST", 0.2)
    h.run(1.0)
    b = h.msgs("HIGHRES_IMU", 0.5, 1.0)
    a = h.msgs("HIGHRES_IMU", 1.2, 2.0)
    assert _mean([m.xmag for m in a]) - _mean([m.xmag for m in b]) == pytest.approx(0.2, abs=0.01)
    h.close()


def _thrust_per_command(h: Harness, t0: float, t1: float) -> float:
    """Delivered specific force per unit of commanded collective thrust, from the streams a
    companion sees: -HIGHRES_IMU zacc (thrust / mass along body z, whatever the vehicle's
    acceleration) over ATTITUDE_TARGET thrust (what the stack commands), means over [t0, t1)."""
    sf = _mean([-m.zacc for m in h.msgs("HIGHRES_IMU", t0, t1)])
    cmd = _mean([m.thrust for m in h.msgs("ATTITUDE_TARGET", t0, t1)])
    return sf / cmd


def test_battery_sag_lowers_thrust_per_unit_command_by_the_fraction():
    # the stack's own take-off and hold fly the iris (linear thrust map, hover 0.5: 19.6 m/s^2 per
    # unit command); the sag ramps 15 % from t = 6 s to t = 10 s and stays
    h = Harness("battery_sag@6:4=15", noiseless=True)
    _hover(h, 13.0)
    before = _thrust_per_command(h, 4.0, 6.0)
    mid = _thrust_per_command(h, 7.5, 8.5)              # around half the ramp
    after = _thrust_per_command(h, 11.0, 13.0)
    assert before == pytest.approx(9.80665 / 0.5, rel=0.01)
    assert mid / before == pytest.approx(1.0 - 0.075, abs=0.01)
    assert after / before == pytest.approx(1.0 - 0.15, abs=0.005)
    # the vehicle still hovers (on more command: 0.5 / 0.85), MPC_THR_HOVER does not know
    z = [m.z for m in h.msgs("LOCAL_POSITION_NED", 11.0, 13.0)]
    assert max(z) - min(z) < 0.2 and _mean([m.thrust for m in h.msgs("ATTITUDE_TARGET", 11.0, 13.0)]) > 0.57
    assert h.sim.params.get("MPC_THR_HOVER") == pytest.approx(0.5)
    h.close()


def test_battery_sag_parameter_at_run_time():
    h = Harness(noiseless=True)
    _hover(h, 5.0)
    h.sim.params.set("SIM_FLT_SAG", 10.0)
    h.run(2.0)
    h.sim.params.set("SIM_FLT_SAG", 0.0)
    h.run(2.0)
    before = _thrust_per_command(h, 3.5, 5.0)
    assert _thrust_per_command(h, 5.5, 7.0) / before == pytest.approx(0.90, abs=0.005)
    assert _thrust_per_command(h, 7.5, 9.0) / before == pytest.approx(1.0, abs=0.005)   # cleared: back
    h.close()
