"""The raw-GPS position source (vtol_offboard/gps_position.py): decoding, the fix gate, the
origin, the vertical filter against its design, the prediction over the receiver's latency,
the jump gate, and the daemon's choice of modes for it."""
from __future__ import annotations

import math
import random

import pytest

from vtol_offboard import gps_position as G
from vtol_offboard.autopilot.ardupilot import ArduPilot
from vtol_offboard.autopilot.px4 import PX4
from vtol_offboard.config import ConfigError, from_dict
from vtol_offboard.geometry import rotation_paper


def quat_to_R_paper(q):
    return rotation_paper(q[0], q[1:]).tolist()

HOME = (47.397742, 8.545594, 488.0)
M_PER_DEG_LAT = 111_194.9   # about, at this latitude (pymap3d does the real conversion)


def _fix(t, n=0.0, e=0.0, vn=0.0, ve=0.0, *, fix_type=3, sats=12, h_acc_mm=900, eph=80):
    import pymap3d
    lat, lon, alt = pymap3d.ned2geodetic(n, e, 0.0, *HOME)
    speed = math.hypot(vn, ve)
    cog = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100)) if speed >= 0.1 else 65535
    return G.decode_gps_raw(t, fix_type, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                            eph, int(round(speed * 100)), cog, sats, h_acc_mm)


def _source(**cfg):
    src = G.GpsBaroPosition(G.GpsConfig(**cfg))
    t = 0.0
    for k in range(40):          # 2 s of fixes at 10 Hz, the IMU at 250 Hz, the baro 488 m
        for _ in range(25):
            src.on_imu(t, (0.0, 0.0, -G.GRAVITY), 488.0)
            t += 0.004
        src.on_fix(_fix(t))
    assert src.ready, src.why
    return src, t


# ---------------------------------------------------------------------- decoding and the gate
def test_decode_gps_raw_course_and_speed_to_ned_velocity():
    f = G.decode_gps_raw(1.0, 3, 473977420, 85455940, 488000, 80, 500, 9000, 12, 900)
    assert f.vel_ne == pytest.approx((0.0, 5.0), abs=1e-9)      # 5 m/s towards the east
    assert f.h_acc_m == pytest.approx(0.9) and f.hdop == pytest.approx(0.8)
    f = G.decode_gps_raw(1.0, 3, 473977420, 85455940, 488000, 80, 300, 22500, 12)
    assert f.vel_ne == pytest.approx((-3 / math.sqrt(2), -3 / math.sqrt(2)))
    assert f.h_acc_m is None                                     # no extension: HDOP is the gate
    rest = G.decode_gps_raw(1.0, 3, 1, 1, 0, 80, 5, 65535, 12)   # at rest a receiver states no course
    assert rest.vel_ne == (0.0, 0.0)
    moving = G.decode_gps_raw(1.0, 3, 1, 1, 0, 80, 50, 65535, 12)
    assert moving.vel_ne is None


@pytest.mark.parametrize("kw,why", [({"fix_type": 2}, "2D fix"), ({"sats": 4}, "4 satellites"),
                                    ({"h_acc_mm": 5000}, "h_acc 5.0 m"), ({"fix_type": 1}, "no fix")])
def test_fix_gate_names_the_problem(kw, why):
    f = _fix(1.0, **kw)
    assert why in G.fix_problem(f, G.GpsConfig())
    assert G.fix_problem(_fix(1.0), G.GpsConfig()) == ""


def test_a_gated_fix_is_not_used_and_the_source_says_why():
    src, t = _source()
    used = src.counters["used"]
    src.on_fix(_fix(t + 0.1, fix_type=1))
    assert src.counters["used"] == used and "no fix" in src.why
    assert src.last_fix_t == pytest.approx(t)      # the watchdog's clock did not move


# ---------------------------------------------------------------------- origin
def test_origin_is_the_mean_of_the_ground_fixes_and_scatter_their_rms():
    rng = random.Random(3)
    src = G.GpsBaroPosition(G.GpsConfig(origin_s=2.0))
    t, noise = 0.0, []
    while not src.ready:
        src.on_imu(t, (0.0, 0.0, -G.GRAVITY), 500.0 + rng.gauss(0, 0.1))
        if round(t / 0.004) % 25 == 0:
            dn, de = rng.gauss(0.3, 0.2), rng.gauss(-0.2, 0.2)
            noise.append((dn, de))
            src.on_fix(_fix(t, dn, de))
        t += 0.004
    n = len(noise)
    mn = sum(x for x, _ in noise) / n
    me = sum(y for _, y in noise) / n
    on, oe, _ = G.ned_of(*src.origin, HOME)   # the origin seen from HOME
    assert (on, oe) == pytest.approx((mn, me), abs=2e-3)    # 1e-7 deg quantisation: ~1 cm
    rms = math.sqrt(sum((x - mn) ** 2 + (y - me) ** 2 for x, y in noise) / n)
    assert src.scatter_m == pytest.approx(rms, abs=3e-3)
    assert src.baro_ref == pytest.approx(500.0, abs=0.05)


def test_origin_only_on_the_ground():
    src = G.GpsBaroPosition(G.GpsConfig(), on_ground=lambda: False)
    for k in range(50):
        src.on_imu(k * 0.1, (0.0, 0.0, -G.GRAVITY), 488.0)
        src.on_fix(_fix(k * 0.1))
    assert not src.ready and "on the ground" in src.why


# ---------------------------------------------------------------------- vertical
def test_down_acceleration_from_the_specific_force_magnitude_needs_no_attitude():
    rng = random.Random(1)
    for _ in range(20):   # any attitude: |b2| is frame-invariant
        q = [rng.gauss(0, 1) for _ in range(4)]
        nq = math.sqrt(sum(x * x for x in q))
        R = quat_to_R_paper([x / nq for x in q])
        a_d = rng.uniform(-3, 3)
        f_inertial = (0.0, 0.0, a_d - G.GRAVITY)           # b2 = R (v_dot - g e3)  (12)
        b2 = tuple(sum(R[i][j] * f_inertial[j] for j in range(3)) for i in range(3))
        assert G.VerticalFilter.down_acceleration(b2) == pytest.approx(a_d, abs=1e-9)


def test_vertical_filter_tracks_a_climb_and_takes_up_an_accelerometer_bias():
    """A 1 m/s climb with a 0.3 m/s^2 accelerometer error: the filter's poles at -w (triple)
    give no steady error in height or speed against a ramp and a constant bias."""
    vf = G.VerticalFilter(omega=2.0)
    vf.reset(0.0)
    dt = 0.004
    z = 0.0
    for k in range(int(30 / dt)):
        z -= 1.0 * dt                                  # climbing: down position decreasing
        vf.predict(dt, (0.0, 0.0, -(G.GRAVITY + 0.3)))  # reads 0.3 m/s^2 of phantom climb
        if k % 5 == 0:
            vf.correct(z)
    assert vf.z == pytest.approx(z, abs=0.01)
    assert vf.w == pytest.approx(-1.0, abs=0.01)
    assert vf.b == pytest.approx(-0.3, abs=0.01)


def test_vertical_filter_bandwidth_is_the_design_crossover():
    """The closed loop from barometer to height is (3w s^2 + 3w^2 s + w^3) / (s + w)^3: a slow
    baro sine passes, a fast one is cut (no accelerometer motion: baro noise only)."""
    def gain(freq, omega=2.0):
        vf = G.VerticalFilter(omega=omega)
        vf.reset(0.0)
        dt, out, inp = 0.004, [], []
        for k in range(int(40 / dt)):
            zb = math.sin(2 * math.pi * freq * k * dt)
            vf.predict(dt, (0.0, 0.0, -G.GRAVITY))
            vf.correct(zb)
            if k * dt > 20:
                out.append(vf.z)
                inp.append(zb)
        return max(out) / max(inp)
    w = 2.0
    for f in (0.05, 2.0):
        s = 2j * math.pi * f
        want = abs((3 * w * s * s + 3 * w * w * s + w ** 3) / (s + w) ** 3)
        assert gain(f) == pytest.approx(want, rel=0.05)


# ---------------------------------------------------------------------- horizontal
def test_inertial_acceleration_is_g_e3_plus_Rd_transpose_b2():
    rng = random.Random(2)
    for _ in range(20):
        q = [rng.gauss(0, 1) for _ in range(4)]
        nq = math.sqrt(sum(x * x for x in q))
        q = [x / nq for x in q]
        R = quat_to_R_paper(q)
        b2 = [rng.uniform(-12, 12) for _ in range(3)]
        want = [sum(R[j][i] * b2[j] for j in range(3)) for i in range(3)]
        want[2] += G.GRAVITY
        assert G.inertial_acceleration(q, b2) == pytest.approx(want, abs=1e-9)


def test_prediction_removes_the_receivers_latency():
    """A vehicle accelerating at 2 m/s^2 north, level (R_d = R = I), fixes 0.2 s late: the source's
    position now is the truth now, not the truth 0.2 s ago (which lags by v L = up to 0.8 m)."""
    L = 0.2
    src, t0 = _source(latency_s=L, position_gain=0.3)
    level = (1.0, 0.0, 0.0, 0.0)
    a = 2.0
    b2 = (a, 0.0, -G.GRAVITY)       # R = I: b2 = v_dot - g e3
    pending = []
    t = t0
    worst = 0.0
    for k in range(int(2.0 / 0.004)):
        t += 0.004
        tau = t - t0
        src.on_imu(t, b2, 488.0, level)
        if k % 25 == 0:
            tm = tau - L                               # what the receiver measured then
            n_m = 0.5 * a * max(tm, 0.0) ** 2
            v_m = a * max(tm, 0.0)
            pending.append(_fix(t, n_m, 0.0, v_m, 0.0))
        while pending:
            src.on_fix(pending.pop(0))
        s = src.sample(t)
        if tau > 0.5:
            worst = max(worst, abs(s.p[0] - 0.5 * a * tau * tau), abs(s.v[0] - a * tau) * 0.1)
    assert worst < 0.03, worst
    assert src.counters["refused_jump"] == 0


def test_without_prediction_the_same_flight_lags_by_the_latency():
    """The case the prediction exists for: with no q_d (no command flown) the state carries the
    fix's velocity only and lags the truth by about v L."""
    L = 0.2
    src, t0 = _source(latency_s=L, position_gain=1.0, jump_m=0.0)
    t = t0
    for k in range(int(2.0 / 0.004)):
        t += 0.004
        tau = t - t0
        src.on_imu(t, (2.0, 0.0, -G.GRAVITY), 488.0, None)
        if k % 25 == 0:
            tm = tau - L
            src.on_fix(_fix(t, max(tm, 0.0) ** 2, 0.0, 2.0 * max(tm, 0.0), 0.0))
    assert 2.0 * 2.0 - src.sample(t).v[0] > 0.3


def test_white_fix_noise_is_averaged():
    rng = random.Random(7)
    src, t = _source(position_gain=0.3)
    errs = []
    for k in range(int(30 / 0.004)):
        t += 0.004
        src.on_imu(t, (0.0, 0.0, -G.GRAVITY), 488.0, (1.0, 0.0, 0.0, 0.0))
        if k % 25 == 0:
            src.on_fix(_fix(t, rng.gauss(0, 0.2), rng.gauss(0, 0.2)))
            errs.append(src.sample(t).p[0])
    sd = math.sqrt(sum(x * x for x in errs[20:]) / len(errs[20:]))
    k = 0.3
    assert sd == pytest.approx(0.2 * math.sqrt(k / (2 - k)), rel=0.2)   # alpha filter on white noise


def test_a_jump_is_refused_then_reported_after_jump_fixes():
    src, t = _source(jump_m=1.0, jump_fixes=2)
    src.on_imu(t + 0.004, (0.0, 0.0, -G.GRAVITY), 488.0, (1.0, 0.0, 0.0, 0.0))
    src.on_fix(_fix(t + 0.004, 10.0, 0.0))
    assert src.counters["refused_jump"] == 1 and src.jump == 0.0     # one outlier: skipped
    assert abs(src.sample(t + 0.004).p[0]) < 0.05
    src.on_imu(t + 0.1, (0.0, 0.0, -G.GRAVITY), 488.0, (1.0, 0.0, 0.0, 0.0))
    src.on_fix(_fix(t + 0.1, 10.0, 0.0))
    assert src.jump == pytest.approx(10.0, abs=0.1) and "10.0 m" in src.why
    src.on_fix(_fix(t + 0.1, 0.02, 0.0))                            # back: the jump clears
    assert src.jump == 0.0 and src.why == ""


# ---------------------------------------------------------------------- modes and configuration
def test_gps_source_modes_need_no_autopilot_position():
    a = ArduPilot().for_position_source("gps")
    assert a.control_mode == "GUIDED_NOGPS" and a.cmd_control_mode().params[1] == 20
    assert a.cmd_hold().name == "LAND"
    assert ArduPilot().for_position_source("local").cmd_hold().name == "LOITER"
    p = PX4().for_position_source("gps")
    assert p.cmd_hold().name == "AUTO.LAND" and p.arm_before_mode is False
    assert PX4().for_position_source("global").cmd_hold().name == "AUTO.LOITER"


def test_gps_config_is_validated():
    cfg = from_dict({"position": {"source": "gps"}, "gps": {"latency_s": 0.15, "max_h_acc_m": 2.0}})
    assert cfg.gps.latency_s == 0.15 and cfg.position.source == "gps"
    with pytest.raises(ConfigError, match="gps.position_gain"):
        from_dict({"gps": {"position_gain": 0.0}})
    with pytest.raises(ConfigError, match="gps.bogus"):
        from_dict({"gps": {"bogus": 1}})
    with pytest.raises(ConfigError, match="position.source"):
        from_dict({"position": {"source": "rtk"}})


def test_pressure_altitude_is_isa():
    assert G.pressure_altitude(1013.25) == pytest.approx(0.0, abs=1e-6)
    # ISA: 1 hPa is about 8.3 m near sea level, 954.6 hPa at 500 m
    assert G.pressure_altitude(954.61) == pytest.approx(500.0, abs=1.0)
    assert G.pressure_altitude(1012.25) - G.pressure_altitude(1013.25) == pytest.approx(8.3, abs=0.1)


def test_between_fixes_hold_keeps_the_last_fix():
    src, t = _source(between_fixes="hold", position_gain=1.0)
    src.on_imu(t + 0.004, (0.0, 0.0, -G.GRAVITY), 488.0, None)
    src.on_fix(_fix(t + 0.004, 0.8, 0.0, 2.0, 0.0))
    for k in range(2, 25):
        src.on_imu(t + 0.004 * k, (3.0, 0.0, -G.GRAVITY), 488.0, (1.0, 0.0, 0.0, 0.0))
    s = src.sample(t + 0.1)
    assert s.p[0] == pytest.approx(0.8, abs=0.01) and s.v[0] == pytest.approx(2.0, abs=0.01)


def test_the_autopilots_stamp_places_the_fix_and_a_repeat_is_skipped():
    src, t = _source()
    f = _fix(t + 0.1)
    stamped = G.GpsFix(**{**f.__dict__, "t_stamp": t + 0.1 - 0.117})
    assert src.measured_at(stamped) == pytest.approx(t + 0.1 - 0.117)       # ArduCopter SITL's age
    src.cfg = G.GpsConfig(latency_s=0.04)
    assert src.measured_at(stamped) == pytest.approx(t + 0.1 - 0.157)       # + the receiver's own
    other_clock = G.GpsFix(**{**f.__dict__, "t_stamp": 1.7e9})              # UNIX time: not this clock
    assert src.measured_at(other_clock) == pytest.approx(t + 0.1 - 0.04)
    assert src.counters["stamp_implausible"] == 1
    src.on_imu(t + 0.1, (0.0, 0.0, -G.GRAVITY), 488.0, None)
    src.on_fix(stamped)
    n = src.counters["used"]
    again = G.GpsFix(**{**stamped.__dict__, "t": t + 0.2})                  # the same fix, sent again
    src.on_fix(again)
    assert src.counters["used"] == n and src.counters["repeated"] == 1


def test_abs_pressure_in_pascals_is_read_as_hpa():
    assert G.pressure_hpa(95595.0) == pytest.approx(955.95)       # PX4 SIH sends Pa
    assert G.pressure_hpa(955.98) == pytest.approx(955.98)        # ArduPilot and MAVLink: hPa
    h = [G.pressure_altitude(G.pressure_hpa(p)) for p in (95595.0, 95583.0)]
    assert h[1] - h[0] == pytest.approx(1.0, abs=0.05)            # 12 Pa is about 1 m there


def test_a_barometer_that_disagrees_with_the_gps_height_is_seen():
    src, t = _source()
    for k in range(1, 101):                 # 10 s; the barometer reads 3 m higher than the GPS
        for j in range(25):
            src.on_imu(t + (k - 1) * 0.1 + j * 0.004, (0.0, 0.0, -G.GRAVITY), 491.0)
        src.on_fix(_fix(t + k * 0.1))
    assert src.alt_disagreement == pytest.approx(-3.0, abs=0.5)
    assert abs(src.alt_disagreement) > src.ALT_CHECK_WARN_M


# ---------------------------------------------------------------------- closed loop (campaign plant)
@pytest.mark.parametrize("vehicle,bound", [("iris", 0.2), ("px4-sih", 0.2), ("arducopter", 0.05)])
def test_the_product_holds_on_the_raw_gps_of_each_preset(vehicle, bound):
    """The product's per-sample path fed by this source on the campaign plant (sitl_stub.closed_loop
    position_source "gps": the preset's receiver as measured on its real stack), from 3.6 m off:
    the true error's median over the last 15 s of 30 s."""
    from bench.gps_campaign import fly
    p50, p99, crashed = fly(vehicle, G.GpsConfig(), __import__("vtol_offboard.gains", fromlist=["Gains"]).Gains(), seed=0)
    assert not crashed
    assert p50 < bound and p99 < 0.4, (p50, p99)


def test_holding_the_last_fix_loses_the_iris_the_prediction_is_what_flies():
    """Why ``between_fixes = "predict"``: the iris's receiver (10 Hz, 150 ms late) with the last
    fix held, or carried on with its own velocity, never holds; the prediction does (above)."""
    from bench.gps_campaign import fly
    from vtol_offboard.gains import Gains
    for mode in ("hold", "velocity"):
        p50, _, crashed = fly("iris", G.GpsConfig(between_fixes=mode), Gains(), seed=0)
        assert crashed or p50 > 2.0, (mode, p50)


def test_without_the_acceleration_bias_arducopters_late_5_hz_receiver_drifts_off():
    """Why ``accel_bias_tau_s``: between ArduCopter SITL's 5 Hz fixes (155 ms late) v - v_hat
    sees an attitude error only in pulses, and the attitude drifts off with the gains at their
    floor; the bias keeps the error in the prediction between fixes (above: it holds).  Flown
    with the far schedule (26u) off: since 2026-12-22 its larger kp, kv beyond 3 m also catch
    this drift (p50 0.09 m without the bias, seed 0), which is a rescue, not the mechanism the
    bias is for (without both: p50 25 m)."""
    from bench.gps_campaign import fly
    from vtol_offboard.gains import Gains
    p50, _, crashed = fly("arducopter", G.GpsConfig(accel_bias_tau_s=0.0), Gains(kp_far=0.0, kv_far=0.0), seed=0)
    assert crashed or p50 > 1.0, p50


def test_with_the_raw_gps_every_failsafe_lands_whatever_failsafe_action_says():
    from vtol_offboard.safety import Action, SafetyMonitor
    hold = from_dict({"failsafe": {"action": "hold"}})
    assert SafetyMonitor.from_config(hold).action is Action.HOLD
    gps = from_dict({"failsafe": {"action": "hold"}, "position": {"source": "gps"}})
    assert SafetyMonitor.from_config(gps).action is Action.LAND
