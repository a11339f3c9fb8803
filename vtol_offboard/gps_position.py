"""Position and velocity from the raw GPS and the barometer: ``[position] source = "gps"``.

The paper's law needs the IMU and a GPS, nothing else.  This room turns what the receiver and
the barometer say (GPS_RAW_INT; HIGHRES_IMU's ``pressure_alt`` and accelerometer) into the
p, v in local NED the law flies on, with no input from the autopilot's estimator: no
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, HOME_POSITION, ATTITUDE or ESTIMATOR_STATUS.
Pure: samples and vehicle-clock times (s) in, a ``PositionSample`` out; no clock, no I/O.

* **The fix gates the source** (``GpsConfig``): fix type >= ``min_fix_type`` (3D), horizontal
  accuracy ``h_acc`` <= ``max_h_acc_m`` (HDOP x 1 m where the receiver reports no h_acc),
  satellites >= ``min_satellites``.  A fix that fails is not used, and says why (``why``).
* **The origin** is the receiver's own: the mean of the valid fixes over ``origin_s`` on the
  ground (``origin_fixes`` at least); the barometer's reference is its mean over the same
  samples.  Their horizontal scatter (RMS distance from the mean) is the receiver's noise as
  measured on the spot: ``scatter_m`` (the hold tolerance grows to it, as it does to PX4's
  stated accuracy for an estimate).
* **Horizontal, between fixes and over the latency** (5-10 Hz fixes, 0.1-0.2 s late, against
  a 250 Hz law whose v_hat (36) has a bandwidth k1 = 15 rad/s: a held, late velocity loses
  it: bench/gps_campaign.py): the state is predicted at every IMU sample with a = g e3 + R_d^T b2, the very
  acceleration v_hat integrates, using the law's own desired attitude R_d (no attitude is
  estimated: where R differs from R_d, the fixes say so through v - v_hat, as in the paper).
  Each fix is placed at its measurement time (``measured_at``: GPS_RAW_INT's own stamp on the
  autopilot's clock where it is plausible, else its arrival, less ``latency_s``, the receiver's
  own delay; measured against the simulators' truth in docs/gps.md: PX4 SIH 0 ms, ArduCopter
  SITL 155 ms, of which its stamp shows 117) and compared with the prediction kept
  for that time; the innovation corrects the position by ``position_gain`` (white receiver
  noise is averaged over about 1/gain fixes) and the velocity wholly, carried forward to now.
* **A repeat** (ArduPilot sends each 5 Hz fix twice when asked for 10 Hz: same stamp, same
  position) is not a new measurement: skipped, counted.
* **A jump**: a fix farther than ``jump_m`` from where the velocity carried the anchor is
  refused (counted); ``jump_fixes`` refused in a row is a jump (``jump`` > 0: the position-jump
  failsafe reads it).  Constant-velocity prediction over 0.1-0.2 s errs by centimetres, so a
  metre is many sigmas of any healthy receiver.
* **Vertical**: a third-order complementary filter on down position, down velocity and an
  acceleration bias: predicted with the vertical acceleration the accelerometer's *magnitude*
  gives without any attitude (|b2| = |a - g e3|, so a_d = g - |b2| while the horizontal
  acceleration is small against g; the bias state takes up the rest), corrected by the
  barometer, poles at ``-baro_crossover_rad_s`` (triple).  GPS_RAW_INT has no vertical speed;
  a differentiated barometer alone would put its noise straight into kv.

Frames and units: NED metres about the origin (north, east, down), m/s; latitude and longitude
in degrees, altitudes in metres AMSL (GPS) or the ISA pressure altitude of HIGHRES_IMU's raw
``abs_pressure`` (not ``pressure_alt``: ArduPilot's jumps by the field elevation when its EKF
sets an origin); only differences from the origin's reference are used.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass

GRAVITY = 9.80665
UNKNOWN_U16 = 65535


@dataclass(frozen=True)
class GpsConfig:
    """``[gps]``: the gate, the origin, the filters (module docstring)."""

    min_fix_type: int = 3           # 3D fix or better
    max_h_acc_m: float = 3.0        # m: a fix stating worse is not used
    min_satellites: int = 6
    timestamp: str = "autopilot"    # a fix's time: "autopilot" (GPS_RAW_INT time_usec, on the clock of
                                    # HIGHRES_IMU: ArduCopter SITL's is 117 ms old on arrival, PX4
                                    # SIH's 3 ms), else its arrival; an implausible stamp falls back
    latency_s: float = 0.0          # s, the receiver's own delay before that time (docs/gps.md)
    origin_s: float = 2.0           # s of valid fixes averaged on the ground for the origin
    origin_fixes: int = 5           # and at least this many
    position_gain: float = 0.3      # alpha of the horizontal filter, per fix (1 = the raw fix)
    velocity_gain: float = 1.0      # per fix, towards the fix's Doppler velocity
    jump_m: float = 1.0             # m: a fix this far from the prediction is refused
    jump_fixes: int = 2             # refused in a row: a jump (the position-jump failsafe)
    baro_crossover_rad_s: float = 2.0
    stream_hz: float = 10.0         # GPS_RAW_INT rate asked for
    accel_bias_tau_s: float = 2.0   # s: the prediction's acceleration bias takes up each fix's velocity
                                    # innovation / this (slow: a fast one fights the law's own attitude
                                    # loop with the receiver's delay; 0: no bias)
    between_fixes: str = "predict"  # "predict" (module docstring), "velocity" (carried on with the
                                    # fix's velocity, latency too) or "hold" (the last fix as it is):
                                    # the latter two are kept to measure what the prediction buys


@dataclass(frozen=True)
class GpsFix:
    """One GPS_RAW_INT, decoded.  ``t`` is its arrival on the vehicle clock (s); ``vel_ne`` is
    None where the receiver states no course or speed; ``h_acc_m`` None where it states none."""

    t: float
    fix_type: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ne: tuple | None
    satellites: int
    h_acc_m: float | None
    hdop: float | None
    t_stamp: float | None = None     # GPS_RAW_INT time_usec (s) on the autopilot's clock


def decode_gps_raw(t: float, fix_type, lat_e7, lon_e7, alt_mm, eph, vel_cm_s, cog_cdeg,
                   satellites, h_acc_mm=0, time_usec=None) -> GpsFix:
    """GPS_RAW_INT's integers -> ``GpsFix``.  eph is HDOP x 100 (UINT16_MAX: unknown); vel
    the ground speed in cm/s and cog the course over ground in centidegrees from north
    (UINT16_MAX: unknown; a receiver at rest may state no course: then v = 0 if the speed is
    below 0.1 m/s); h_acc (GPS_RAW_INT extension) in mm, 0 where absent."""
    vel = None
    if int(vel_cm_s) != UNKNOWN_U16:
        speed = int(vel_cm_s) * 0.01
        if int(cog_cdeg) != UNKNOWN_U16:
            c = math.radians(int(cog_cdeg) * 0.01)
            vel = (speed * math.cos(c), speed * math.sin(c))
        elif speed < 0.1:
            vel = (0.0, 0.0)
    hdop = None if int(eph) == UNKNOWN_U16 else int(eph) * 0.01
    h_acc = int(h_acc_mm) * 1e-3 if h_acc_mm and int(h_acc_mm) > 0 else None
    return GpsFix(float(t), int(fix_type), int(lat_e7) * 1e-7, int(lon_e7) * 1e-7, int(alt_mm) * 1e-3,
                  vel, int(satellites) if int(satellites) != 255 else 0, h_acc, hdop,
                  None if not time_usec else int(time_usec) * 1e-6)


def fix_problem(fix: GpsFix, cfg: GpsConfig) -> str:
    """Why this fix cannot be flown on ("" when it can)."""
    from .home import fix_name

    if fix.fix_type < cfg.min_fix_type:
        return f"{fix_name(fix.fix_type)} (fix type {fix.fix_type} < {cfg.min_fix_type})"
    if fix.lat_deg == 0.0 and fix.lon_deg == 0.0:
        return "position at 0, 0"
    acc = fix.h_acc_m if fix.h_acc_m is not None else fix.hdop
    if acc is None:
        return "no horizontal accuracy (h_acc) or HDOP stated"
    if acc > cfg.max_h_acc_m:
        what = "h_acc" if fix.h_acc_m is not None else "HDOP"
        return f"{what} {acc:.1f} m > gps.max_h_acc_m {cfg.max_h_acc_m:g}"
    if fix.satellites < cfg.min_satellites:
        return f"{fix.satellites} satellites < {cfg.min_satellites}"
    if fix.vel_ne is None:
        return "no ground speed or course"
    return ""


@dataclass(frozen=True)
class PositionSample:
    """What the law flies on at time ``t``: p, v in NED (m, m/s)."""

    t: float
    p: tuple
    v: tuple


class VerticalFilter:
    """Down position, down velocity and acceleration bias from the barometer and |b2| (module
    docstring).  ``predict(dt, acc)`` at every IMU sample, ``correct(z_baro)`` at every fresh
    barometer sample.  Continuous-time poles at ``-omega`` (triple): gains 3 w, 3 w^2, w^3."""

    def __init__(self, omega: float = 2.0, g: float = GRAVITY):
        self.omega = float(omega)
        self.g = float(g)
        self.z = None
        self.w = 0.0
        self.b = 0.0
        self._dt_acc = 0.0      # time integrated since the last correction

    def reset(self, z0: float) -> None:
        self.z, self.w, self.b, self._dt_acc = float(z0), 0.0, 0.0, 0.0

    @staticmethod
    def down_acceleration(acc, g: float = GRAVITY) -> float:
        """a_d = g - |b2|: the vertical acceleration (NED, down positive) of a vehicle whose
        horizontal acceleration is small against g, from the specific force's magnitude alone."""
        return g - math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])

    def predict(self, dt: float, acc) -> None:
        if self.z is None or not dt > 0.0:
            return
        a = self.down_acceleration(acc, self.g) - self.b
        self.z += self.w * dt + 0.5 * a * dt * dt
        self.w += a * dt
        self._dt_acc += dt

    def correct(self, z_meas: float, dt: float | None = None) -> None:
        if self.z is None:
            self.reset(z_meas)
            return
        h = self._dt_acc if dt is None else dt
        h = min(max(h, 1e-3), 0.2)
        self._dt_acc = 0.0
        w = self.omega
        e = z_meas - self.z
        self.z += 3.0 * w * h * e
        self.w += 3.0 * w * w * h * e
        self.b -= w * w * w * h * e


def pressure_hpa(abs_pressure: float) -> float:
    """HIGHRES_IMU abs_pressure in hPa, as MAVLink specifies: PX4 SIH sends pascals (95595 at
    488 m, docs/gps.md).  Air pressure in hPa is below 1100 anywhere a multirotor flies and in Pa
    above 10000, so the unit is told by the value."""
    p = float(abs_pressure)
    return p * 0.01 if p > 2000.0 else p


def pressure_altitude(p_hpa: float) -> float:
    """ISA pressure altitude (m) of a static pressure (hPa): 44330.77 (1 - (p / 1013.25)^0.190263).
    Only differences are used (the origin's reference), so the sea-level pressure cancels."""
    return 44330.77 * (1.0 - (float(p_hpa) / 1013.25) ** 0.190263)


def ned_of(lat_deg: float, lon_deg: float, alt_m: float, origin: tuple) -> tuple:
    """Geodetic -> local NED about ``origin`` (lat, lon deg, alt m), with pymap3d."""
    import pymap3d

    n, e, d = pymap3d.geodetic2ned(lat_deg, lon_deg, alt_m, origin[0], origin[1], origin[2])
    return (float(n), float(e), float(d))


def inertial_acceleration(q_d, b2, g: float = GRAVITY) -> tuple:
    """a = g e3 + R_d^T b2 (eq. 12 solved for v_dot with the law's *desired* attitude for R):
    the acceleration the law's own adaptive state v_hat integrates (eq. 36), NED m/s^2.
    q_d = (eta, q1, q2, q3) inertial to body (eq. 3: R x = x + 2 S(q)^2 x - 2 eta S(q) x, so
    R^T x flips the sign of the eta term); b2 the specific force, FRD m/s^2."""
    eta, qx, qy, qz = q_d
    bx, by, bz = b2
    cx, cy, cz = qy * bz - qz * by, qz * bx - qx * bz, qx * by - qy * bx          # q x b
    ccx, ccy, ccz = qy * cz - qz * cy, qz * cx - qx * cz, qx * cy - qy * cx       # q x (q x b)
    return (bx + 2.0 * ccx + 2.0 * eta * cx, by + 2.0 * ccy + 2.0 * eta * cy,
            bz + 2.0 * ccz + 2.0 * eta * cz + g)


class GpsBaroPosition:
    """The whole source: feed ``on_fix`` (each GPS_RAW_INT), ``on_imu`` (each HIGHRES_IMU:
    accelerometer, ``baro_alt`` when its pressure field is fresh, and the attitude the law last
    asked for), then ``sample(t)``.  ``ready``: the origin is decided; ``why`` says what is
    missing or wrong; ``last_fix_t`` / ``last_baro_t`` feed the position watchdog.

    Horizontal prediction between fixes and over the receiver's latency: the horizontal part
    of ``inertial_acceleration`` with the law's last q_d (what v_hat (36) integrates; zero
    while no command is flown, |a| capped at ``MAX_PREDICT_ACCEL``).  A fix measured at
    t_m = arrival - latency is compared with the prediction *at t_m* (kept for ``HISTORY_S``):
    the innovation corrects the position by ``position_gain`` and the velocity wholly (Doppler
    velocity is the receiver's best output), carried forward to now.  So v_tilde = v - v_hat in
    (35) sees the receiver's velocity against the law's own past prediction, not a stale fix
    against a fresh v_hat."""

    HISTORY_S = 1.0
    MAX_ACCEL_BIAS = 5.0
    MAX_PREDICT_ACCEL = 2.0 * GRAVITY

    def __init__(self, cfg: GpsConfig | None = None, *, on_ground=lambda: True):
        self.cfg = cfg or GpsConfig()
        self.on_ground = on_ground       # the origin is only taken while this says so
        self.vertical = VerticalFilter(self.cfg.baro_crossover_rad_s)
        self.origin = None               # (lat, lon, alt) of the NED origin
        self.baro_ref = None             # the barometer altitude at the origin
        self.scatter_m = None            # RMS horizontal distance of the origin fixes from their mean
        self.origin_n = 0
        self._origin_fixes = []          # (t, lat, lon, alt)
        self._origin_baro = []
        self._h = None                   # [t, pn, pe, vn, ve]: the horizontal state now
        self.accel_bias = (0.0, 0.0)     # m/s^2 N, E: what R_d^T b2 misses (the attitude error's share)
        self._hist = collections.deque()  # [t, pn, pe, vn, ve] of past samples (mutable: corrected)
        self.last_fix_t = None           # arrival time of the last fix used
        self._last_t_m = None            # measurement time of the last fix used
        self._predicting = False         # the last IMU sample was predicted with the law's q_d
        self.last_baro_t = None
        self.last_imu_t = None
        self.why = "no GPS_RAW_INT yet"
        self.refused_in_row = 0
        self.jump = 0.0                  # m: the refused fix's distance, once jump_fixes in a row
        self.counters = {"fixes": 0, "used": 0, "invalid": 0, "refused_jump": 0, "repeated": 0,
                         "stamp_implausible": 0}
        self.latency = None              # s: arrival - measurement time of the last fix used
        self.last_fix: GpsFix | None = None
        self.innovation = (0.0, 0.0, 0.0, 0.0)   # the last used fix's (dpn, dpe, dvn, dve)
        # barometer height minus GPS height, low-passed over ALT_CHECK_TAU_S: the GPS's 0.5 m
        # altitude noise is too coarse to fly on, but it sees a barometer that drifts or is
        # read in the wrong unit (the service warns beyond ALT_CHECK_WARN_M)
        self.alt_disagreement = 0.0

    # ------------------------------------------------------------------ inputs
    ALT_CHECK_TAU_S = 5.0
    ALT_CHECK_WARN_M = 2.0
    STAMP_WINDOW_S = (-0.05, 1.0)    # a stamp this far from the arrival (s) is on another clock

    def measured_at(self, fix: GpsFix) -> float:
        """The fix's measurement time on the IMU clock: its autopilot stamp where plausible
        (``timestamp = "autopilot"``), else its arrival; less ``latency_s``."""
        t = fix.t
        if self.cfg.timestamp == "autopilot" and fix.t_stamp is not None:
            age = fix.t - fix.t_stamp
            if self.STAMP_WINDOW_S[0] <= age <= self.STAMP_WINDOW_S[1]:
                t = min(fix.t_stamp, fix.t)
            else:
                self.counters["stamp_implausible"] += 1
        return t - self.cfg.latency_s

    def on_fix(self, fix: GpsFix) -> None:
        cfg = self.cfg
        last = self.last_fix
        if (last is not None and fix.t_stamp is not None and fix.t_stamp == last.t_stamp
                and fix.lat_deg == last.lat_deg and fix.lon_deg == last.lon_deg):
            self.counters["repeated"] += 1      # ArduPilot sends each 5 Hz fix twice at 10 Hz
            return
        self.counters["fixes"] += 1
        self.last_fix = fix
        problem = fix_problem(fix, cfg)
        if problem:
            self.counters["invalid"] += 1
            self.why = f"GPS: {problem}"
            if self.origin is None:
                self._origin_fixes.clear()
                self._origin_baro.clear()
            return
        if self.origin is None:
            self._collect_origin(fix)
            return
        t_m = self.measured_at(fix) if cfg.between_fixes != "hold" else fix.t
        self.latency = fix.t - t_m
        n, e, _ = ned_of(fix.lat_deg, fix.lon_deg, fix.alt_m, self.origin)
        vn, ve = fix.vel_ne
        past = self._at(t_m)
        dt_m = t_m - past[0]            # > 0 only when t_m is newer than the state (no IMU since)
        qn, qe = past[1] + past[3] * dt_m, past[2] + past[4] * dt_m
        dn, de = n - qn, e - qe
        dist = math.hypot(dn, de)
        if cfg.jump_m > 0.0 and dist > cfg.jump_m:
            self.counters["refused_jump"] += 1
            self.refused_in_row += 1
            if self.refused_in_row >= cfg.jump_fixes:
                self.jump = dist
            self.why = f"GPS: fix {dist:.1f} m from where the prediction carried the position"
            return
        if self.vertical.z is not None:
            down_gps = -(fix.alt_m - self.origin[2])
            prev_t = self.last_fix_t if self.last_fix_t is not None else fix.t
            a = min(1.0, max(fix.t - prev_t, 0.0) / self.ALT_CHECK_TAU_S)
            self.alt_disagreement += a * ((self.vertical.z - down_gps) - self.alt_disagreement)
        k = cfg.position_gain
        kv = cfg.velocity_gain
        cpn, cpe, cvn, cve = k * dn, k * de, kv * (vn - past[3]), kv * (ve - past[4])
        self.innovation = (dn, de, cvn, cve)
        # the acceleration the prediction missed since the last fix: the attitude error's
        # signature (R - R_d) that v - v_hat (35) must keep seeing between fixes, not only at them
        ban = bae = 0.0
        if (cfg.accel_bias_tau_s > 0.0 and cfg.between_fixes == "predict" and self._last_t_m is not None
                and self._predicting):
            ban, bae = cvn / cfg.accel_bias_tau_s, cve / cfg.accel_bias_tau_s
            bn, be = self.accel_bias[0] + ban, self.accel_bias[1] + bae
            nb = math.hypot(bn, be)
            if nb > self.MAX_ACCEL_BIAS:
                bn, be = bn * self.MAX_ACCEL_BIAS / nb, be * self.MAX_ACCEL_BIAS / nb
            ban, bae = bn - self.accel_bias[0], be - self.accel_bias[1]
            self.accel_bias = (bn, be)
        self._last_t_m = t_m
        for h in self._hist:
            if h[0] >= t_m:
                a = h[0] - t_m
                h[1] += cpn + cvn * a + 0.5 * ban * a * a
                h[2] += cpe + cve * a + 0.5 * bae * a * a
                h[3] += cvn + ban * a
                h[4] += cve + bae * a
        self.refused_in_row = 0
        self.jump = 0.0
        self.counters["used"] += 1
        self.last_fix_t = fix.t
        self.why = ""

    def _at(self, t: float) -> list:
        """The horizontal state kept at the newest time <= t (the oldest kept if none)."""
        best = None
        for h in reversed(self._hist):
            if h[0] <= t:
                best = h
                break
        if best is None:
            best = self._hist[0] if self._hist else self._h
        return best

    def on_imu(self, t: float, acc, baro_alt: float | None = None, q_d=None) -> None:
        """One HIGHRES_IMU: its time (vehicle clock, s), specific force (FRD, m/s^2), the
        barometer altitude (m, up) when fresh in this sample, and the law's last desired
        attitude q_d (None while no command is flown)."""
        dt = None if self.last_imu_t is None else t - self.last_imu_t
        if dt is not None:
            if 0.0 < dt < 0.1:
                self.vertical.predict(dt, acc)
            elif dt >= 0.1 and self.vertical.z is not None and baro_alt is not None and self.baro_ref is not None:
                self.vertical.reset(-(baro_alt - self.baro_ref))   # a gap: restart on the barometer
        self.last_imu_t = t
        h = self._h
        if h is not None and t > h[0]:
            dt_h = t - h[0]
            an = ae = 0.0
            mode = self.cfg.between_fixes
            if mode == "hold":
                dt_h = 0.0          # the last fix as it is, until the next
            self._predicting = q_d is not None and mode == "predict"
            if not self._predicting:
                self.accel_bias = (0.0, 0.0)   # nothing to bias: on the ground, the ramp, idle
            if q_d is not None and dt_h < 0.1 and mode == "predict":
                an, ae, _ = inertial_acceleration(q_d, acc)
                an += self.accel_bias[0]
                ae += self.accel_bias[1]
                na = math.hypot(an, ae)
                if na > self.MAX_PREDICT_ACCEL:
                    an, ae = an * self.MAX_PREDICT_ACCEL / na, ae * self.MAX_PREDICT_ACCEL / na
            self._h = h = [t, h[1] + h[3] * dt_h + 0.5 * an * dt_h * dt_h,
                           h[2] + h[4] * dt_h + 0.5 * ae * dt_h * dt_h, h[3] + an * dt_h, h[4] + ae * dt_h]
            self._hist.append(h)
            while self._hist and self._hist[0][0] < t - self.HISTORY_S:
                self._hist.popleft()
        if baro_alt is None or not math.isfinite(baro_alt):
            return
        self.last_baro_t = t
        if self.origin is None:
            self._origin_baro.append(float(baro_alt))
            return
        self.vertical.correct(-(float(baro_alt) - self.baro_ref))

    def _collect_origin(self, fix: GpsFix) -> None:
        if not self.on_ground():
            self.why = "GPS: the origin is taken on the ground only"
            return
        self._origin_fixes.append((fix.t, fix.lat_deg, fix.lon_deg, fix.alt_m))
        span = fix.t - self._origin_fixes[0][0]
        n = len(self._origin_fixes)
        if span < self.cfg.origin_s or n < self.cfg.origin_fixes or not self._origin_baro:
            self.why = (f"GPS: averaging the origin on the ground ({n} fixes over {span:.1f} s of "
                        f"{self.cfg.origin_s:g} s)")
            return
        lat = sum(f[1] for f in self._origin_fixes) / n
        lon = sum(f[2] for f in self._origin_fixes) / n
        alt = sum(f[3] for f in self._origin_fixes) / n
        self.origin = (lat, lon, alt)
        self.baro_ref = sum(self._origin_baro) / len(self._origin_baro)
        d2 = []
        for _, la, lo, al in self._origin_fixes:
            n_, e_, _ = ned_of(la, lo, al, self.origin)
            d2.append(n_ * n_ + e_ * e_)
        self.scatter_m = math.sqrt(sum(d2) / len(d2))
        self.origin_n = n
        self.vertical.reset(0.0)
        self._h = [fix.t, 0.0, 0.0, fix.vel_ne[0], fix.vel_ne[1]]
        self._hist.clear()
        self._hist.append(self._h)
        self.last_fix_t = fix.t
        self.why = ""

    def set_origin(self, origin: tuple, t: float, p0: tuple, v0: tuple, baro_alt: float,
                   scatter_m: float = 0.0) -> None:
        """Start in the air about a known origin (the campaigns, which start airborne; a daemon
        takes its origin on the ground, ``_collect_origin``): position ``p0`` and velocity ``v0``
        (NED) at ``t``, the barometer reading ``baro_alt`` there."""
        self.origin = tuple(float(c) for c in origin)
        self.baro_ref = float(baro_alt) + float(p0[2])    # so that -(baro - ref) = p0 down
        self.scatter_m = float(scatter_m)
        self.vertical.reset(float(p0[2]))
        self.vertical.w = float(v0[2])
        self._h = [float(t), float(p0[0]), float(p0[1]), float(v0[0]), float(v0[1])]
        self._hist.clear()
        self._hist.append(self._h)
        self.last_fix_t = self.last_baro_t = self.last_imu_t = float(t)
        self.why = ""

    # ------------------------------------------------------------------ outputs
    @property
    def ready(self) -> bool:
        return self.origin is not None and self._h is not None and self.vertical.z is not None

    def sample(self, t: float) -> PositionSample | None:
        """p, v at vehicle time ``t``: the horizontal state (carried on with its velocity past
        its last IMU sample), the vertical filter (down); None before the origin."""
        if not self.ready:
            return None
        ta, pn, pe, vn, ve = self._h
        h = t - ta if t > ta and self.cfg.between_fixes != "hold" else 0.0
        return PositionSample(t, (pn + vn * h, pe + ve * h, self.vertical.z), (vn, ve, self.vertical.w))

    def last_time(self) -> float | None:
        """The older of the last fix used and the last barometer sample (the watchdog's input)."""
        if self.last_fix_t is None or self.last_baro_t is None:
            return None
        return min(self.last_fix_t, self.last_baro_t)

    def origin_text(self) -> str:
        if self.origin is None:
            return ""
        lat, lon, alt = self.origin
        f = self.last_fix
        fixname = ""
        if f is not None:
            from .home import fix_name
            fixname = f", {fix_name(f.fix_type)}, {f.satellites} satellites"
        return (f"mean of {self.origin_n} fixes at {lat:.6f}, {lon:.6f}, {alt:.1f} m{fixname}; "
                f"scatter {self.scatter_m:.2f} m")
