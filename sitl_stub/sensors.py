"""Sensors read from the plant on one simulation clock: IMU, magnetometer, barometer, GPS, and
the flight stack's position estimate; with the fault hooks the SITL schedules.

``SensorSuite(params=SensorParams(), r1_ned_gauss=(bn, be, bd), seed=0)``; then, as often as
the SITL wants samples (typically every HIGHRES_IMU period):

* ``imu(plant) -> ImuSample | None``: accelerometer = true specific force (the paper's b2) +
  bias + white noise; gyro = true body rate + bias + white noise; magnetometer = R_mav^T r1
  (the paper's b1 = R r1) + bias + disturbance + white noise, refreshed at ``mag_rate_hz`` only
  (between refreshes the last value is repeated and its ``fields_updated`` bits are clear);
  barometer (pressure altitude, absolute pressure, temperature) at ``baro_rate_hz``.
  ``fields_updated`` (HIGHRES_IMU): bits 0-2 acc, 3-5 gyro, 6-8 mag, 9 abs pressure,
  10 diff pressure (never: no airspeed sensor), 11 pressure altitude, 12 temperature.
* ``gps(plant) -> GpsFix | None``: fixes sampled at ``gps_rate_hz`` (the first call at or after
  each sample time; call at least that often), with position noise (white, or Gauss-Markov with
  ``gps_pos_noise_tau``; per axis N, E and D) and white velocity noise, released ``gps_delay_s``
  later through a delay line on simulation time.  Returns the newest fix released since the
  previous ``gps()`` call, else None.  ``GpsFix.time_usec`` is the measurement time; the fix
  carries what GPS_RAW_INT reports (fix type, satellites, accuracies, HDOP/VDOP, vel_acc).  The
  real stacks' numbers are in presets.py (docs/gps.md).
* ``estimate(plant) -> (p, v)``: LOCAL_POSITION_NED as a flight stack's EKF gives it: current
  (the EKF predicts over the GPS delay with the IMU, so the estimate is not delayed), equal to the
  truth plus an error that follows the newest released GPS error through a continuous first-order
  low-pass with ``estimate_time_constant`` (so fix noise is smoothed, the estimate does not step
  when a fix arrives, and a GPS glitch appears as a smooth ramp); optional per-call white noise
  (``estimate_pos_noise``, ``estimate_vel_noise``, off by default: see SensorParams).
  ``position_valid`` says whether a fix arrived within ``no_aid_timeout`` (PX4 EKF2_NOAID_TOUT).

Noise densities are continuous-time (per sqrt(Hz)); a sample taken dt after the previous one gets
white noise sigma = density / sqrt(dt) and its bias evolves as Gazebo's first-order Gauss-Markov
process: b <- exp(-dt/tau) b + sigma_rw sqrt(tau/2 (1 - exp(-2 dt/tau))) N(0,1).

Faults (plain attributes, effect from the next sample on):
* ``accel_bias_fault = (bx, by, bz)`` m/s^2, FRD, added to the accelerometer (a bias step).
* ``mag_disturbance = (bx, by, bz)`` gauss, FRD, added to the magnetometer (e.g. motor currents).
* ``imu_dropout = True``: ``imu()`` returns None (no HIGHRES_IMU).
* ``gps_lost = True``: no GPS sampled or released (queued fixes are dropped); the estimate dead-
  reckons: its velocity error grows by ``dead_reckoning_accel`` (m/s^2, seeded direction) and the
  position error integrates it; ``position_valid`` turns False after ``no_aid_timeout``.
  When GPS returns the error converges back with ``estimate_time_constant``.
* ``gps_glitch = (dn, de, dd)`` m, NED, added to every fix sampled while set (a jump of N m:
  ``glitch_gps(north=N)``); the estimate follows it smoothly.
* ``gps_eph_fault = E`` m: fixes report eph = h_acc = E (HDOP, v_acc scaled alike) and carry an
  extra white error of horizontal rms E (vertical std v_acc); the estimate follows it.
* ``gps_fix_fault = F``: fixes report fix_type F; below 3 the estimate ignores them (dead
  reckoning as for a loss, ``position_valid`` False after ``no_aid_timeout``), fixes keep coming.
* ``horizontal_aiding = False`` (EKF2_GPS_CTRL = 0, EK3_SRC1_POSXY = EK3_SRC1_VELXY = 0): fixes
  keep coming, the estimate stops using them: ``no_aid_mode`` "freeze" holds its horizontal
  position (PX4's constant-position mode) until the vehicle has been airborne, then lets it
  wander (``no_aid_wander_*``, measured on PX4 SIH), "drift" dead-reckons it (ArduPilot); ``position_valid`` turns
  False after ``no_aid_invalid_after`` (or ``no_aid_timeout``).

Randomness: one stream of standard normals per sensor (``_Normals``: a numpy PCG64 generator
seeded from the sensor's name and ``seed``, drawn in blocks of a few thousand and handed out as
plain floats: ~20x cheaper per value than ``random.gauss``, which was the largest cost of a
lockstep tick), so the IMU noise does not depend on how often the GPS is polled.  Same seed, same
samples.  No global state, no wall clock.
"""
from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

# HIGHRES_IMU fields_updated bits
ACC_BITS = 0b111
GYRO_BITS = 0b111 << 3
MAG_BITS = 0b111 << 6
ABS_PRESSURE_BIT = 1 << 9
DIFF_PRESSURE_BIT = 1 << 10
PRESSURE_ALT_BIT = 1 << 11
TEMPERATURE_BIT = 1 << 12
BARO_BITS = ABS_PRESSURE_BIT | PRESSURE_ALT_BIT | TEMPERATURE_BIT

# Earth field at PX4's default SITL home (47.397742 N, 8.545594 E, 488 m), WMM for 2025.5,
# from vtol_offboard.magfield.r1_ned: gauss, NED.
DEFAULT_R1_NED_GAUSS = (0.2152, 0.0131, 0.4327)


@dataclass(frozen=True)
class SensorParams:
    """Noise and timing of the simulated sensors.

    IMU and magnetometer values: PX4/PX4-SITL_gazebo-classic models/iris/iris.sdf.jinja
    (libgazebo_imu_plugin, libgazebo_magnetometer_plugin).  The Gazebo turn-on biases
    (gyro 0.0087 rad/s, accel 0.196 m/s^2) are drawn once per flight there; on a real vehicle
    PX4's sensor calibration removes them before flight, and HIGHRES_IMU carries calibrated data,
    so they default to 0 here: set them to model an uncalibrated IMU.
    GPS and estimate values are estimates for a u-blox M8/M9-class receiver and PX4's EKF2
    (no single model file gives them); they are marked so below.
    """

    # IMU (gazebo_imu_plugin in iris.sdf.jinja); the noise densities may be (x, y, z) tuples
    gyro_noise_density: float = 0.00018665        # rad/s/sqrt(Hz)
    gyro_random_walk: float = 3.8785e-05          # rad/s^2/sqrt(Hz)
    gyro_bias_correlation_time: float = 1000.0    # s
    gyro_turn_on_bias_sigma: float = 0.0          # rad/s (Gazebo: 0.0087)
    acc_noise_density: float = 0.00186            # m/s^2/sqrt(Hz)
    acc_random_walk: float = 0.006                # m/s^3/sqrt(Hz)
    acc_bias_correlation_time: float = 300.0      # s
    acc_turn_on_bias_sigma: float = 0.0           # m/s^2 (Gazebo: 0.196)
    imu_rate_hz: float = 250.0                    # nominal: used for the first sample's dt
    # Magnetometer (gazebo_magnetometer_plugin in iris.sdf.jinja)
    mag_rate_hz: float = 100.0                    # pubRate
    mag_noise_density: float = 0.0004             # gauss/sqrt(Hz)
    mag_random_walk: float = 6.4e-06              # gauss/s/sqrt(Hz)
    mag_bias_correlation_time: float = 600.0      # s
    # Barometer (gazebo_barometer_plugin pubRate 50; noise: estimate, MS5611-class ~0.1 m)
    baro_rate_hz: float = 50.0
    baro_alt_noise: float = 0.1                   # m
    home_alt_m: float = 488.0                     # AMSL of the NED origin (PX4 SITL default home)
    # GPS (estimates: u-blox M8/M9 class, 10 Hz, ~150 ms latency)
    gps_rate_hz: float = 10.0
    gps_delay_s: float = 0.15
    gps_pos_noise_xy: float = 0.2                 # m per fix, std per axis; or (north, east)
    gps_pos_noise_z: float = 0.35                 # m
    gps_vel_noise: float = 0.05                   # m/s, per axis; or (N, E, D)
    # correlation time [s] of the position noise (first-order Gauss-Markov with the std above);
    # 0: white, a new independent error per fix (both real stacks: docs/gps.md)
    gps_pos_noise_tau: float = 0.0
    gps_eph: float = 0.8                          # m, reported horizontal accuracy (GPS_RAW_INT h_acc)
    gps_epv: float = 1.2                          # m, reported vertical accuracy (v_acc)
    gps_satellites: int = 12
    gps_fix_type: int = 3                         # GPS_FIX_TYPE (3 = 3D, 6 = RTK fixed)
    # GPS_RAW_INT eph / epv fields are HDOP / VDOP x 100 on PX4 (and ArduPilot); None: the
    # accuracies above in cm (the stub's old convention)
    gps_hdop: Optional[float] = None
    gps_vdop: Optional[float] = None
    gps_vel_acc: Optional[float] = None           # m/s, GPS_RAW_INT vel_acc (None: not sent)
    # False: the GPS noise does not feed the position estimate's error (the stack presets model
    # the estimate's error on their own, estimate_wander_*, fitted to LOCAL_POSITION_NED)
    gps_noise_in_estimate: bool = True
    # Barometer as HIGHRES_IMU reports it
    baro_alt_offset_m: float = 0.0                # pressure_alt - true AMSL altitude at rest
    baro_pressure_pa: bool = False                # abs_pressure in Pa (PX4 does), not the hPa MAVLink says
    baro_temperature_c: Optional[float] = None    # constant temperature; None: ISA lapse
    baro_delay_s: float = 0.0                     # the reading is the altitude this long ago
    baro_always_flagged: bool = False             # bits 9-12 set in every sample (ArduPilot: fields_updated 8191)
    # the estimator without horizontal aiding (EKF2_GPS_CTRL = 0, EK3_SRC1_POSXY = 0):
    # "freeze": PX4's constant-position mode (LOCAL_POSITION_NED keeps its last horizontal
    # position, velocity without aiding); "drift": dead reckoning with dead_reckoning_accel
    no_aid_mode: str = "freeze"
    # "freeze" once airborne (PX4 SIH, EKF2_GPS_CTRL = 0, measured in a 50 s hop: docs/gps.md):
    # the held position starts to wander and never stops, landed or not: its rate of change is a
    # Gauss-Markov velocity (std per horizontal axis, correlation time); LOCAL_POSITION_NED's
    # velocity carries only a fraction of it (position and velocity disagree, as measured)
    no_aid_wander_vel_std: float = 2.0            # m/s ([rec] 1.7 N, 2.2 E)
    no_aid_wander_tau: float = 4.0                # s ([rec] 4.3, 3.7)
    no_aid_vel_fraction: float = 0.35             # [rec] velocity error std 0.4 / 0.9 m/s
    # ESTIMATOR_STATUS pos_horiz_accuracy [m] while aided; None: the stub sends no
    # ESTIMATOR_STATUS while aided (the idealised presets; the daemon sizes its hold on it)
    estimate_h_accuracy: Optional[float] = None
    # without horizontal aiding the position is declared invalid (LOCAL_POSITION_NED stops on
    # ArduPilot) this long after the last fused fix; None: no_aid_timeout
    no_aid_invalid_after: Optional[float] = None
    # Estimate (LOCAL_POSITION_NED; estimates of EKF2 behaviour)
    estimate_time_constant: float = 1.0           # s: how the estimate follows GPS errors
    # Extra white noise per estimate() call.  Off by default: an EKF's output is smooth (its
    # velocity is IMU-propagated), its errors are the slowly varying filtered GPS errors above.
    # A law that feeds v through a high-gain path (the observer-free law does) turns per-call
    # white noise into body-rate noise: 0.001 m/s at 250 Hz gave ~0.5 rad/s rms; set these to
    # stress-test that.
    estimate_pos_noise: float = 0.0               # m, white, per call (or per update, see estimate_rate_hz); or (N, E, D)
    estimate_vel_noise: float = 0.0               # m/s, likewise
    no_aid_timeout: float = 5.0                   # s (PX4 EKF2_NOAID_TOUT)
    dead_reckoning_accel: float = 0.1             # m/s^2 velocity-error growth without GPS
    # ---- what the real stacks showed (sitl_stub/data/real_*.json); defaults: off/ideal ----
    # Estimator wander: the velocity error is a first-order Gauss-Markov process (std per NED
    # axis, correlation time), the position error integrates it and leaks back with
    # estimate_wander_pos_tau (the GPS pulls it back): a consistent pair, as an EKF's errors are.
    estimate_wander_vel_std: tuple = (0.0, 0.0, 0.0)  # m/s, N, E, D
    estimate_wander_vel_tau: tuple = (2.0, 2.0, 2.0)  # s, N, E, D
    estimate_wander_pos_tau: tuple = (3.0, 3.0, 3.0)  # s, N, E, D
    estimate_wander_ground_scale: float = 1.0     # the wander's std while on the ground, as a fraction
    # > 0: the estimate's velocity also carries the integral of the accelerometer noise the IMU
    # samples carry (rotated to NED, leaking back with this time constant [s]), as an EKF output
    # predictor integrates the same IMU: the estimate's fast noise and the HIGHRES_IMU noise are
    # then one noise, as on PX4 SIH (LOCAL_POSITION_NED's 20 ms increments of 0.0024/0.0081/0.0067
    # m/s = sqrt(5) x 4 ms x the 0.27/0.90/0.74 m/s^2 per-sample accelerometer noise)
    estimate_imu_noise_tau: float = 0.0
    # lag-1 autocorrelation of the accelerometer and gyro noise (0: white).  PX4 SIH's is 0.42-0.53:
    # the noise is a moving average (MA(1)) of white noise, the densities above then give the
    # total std per sample as for white noise
    imu_noise_lag1: float = 0.0
    estimate_rate_hz: float = 0.0                 # > 0: the estimate changes only at this rate (held between)
    # HIGHRES_IMU samples the stack does not send: a two-state (Gilbert) model on the IMU
    # ticks, P(lost | previous sent) = imu_loss_p, P(lost | previous lost) = imu_loss_q; plus
    # stalls (the stream stops for imu_stall_s, exponentially distributed, at imu_stall_rate_hz
    # per second on average).  Lost samples are not sent; their fields_updated bits carry over.
    imu_loss_p: float = 0.0
    imu_loss_q: float = 0.0
    imu_stall_rate_hz: float = 0.0
    imu_stall_s: float = 0.0
    imu_stall_max_s: float = 0.5
    # ArduPilot: HIGHRES_IMU flags the magnetometer fresh in every sample, although its value
    # changes only at mag_rate_hz
    mag_always_flagged: bool = False
    # ArduPilot: the HIGHRES_IMU gyro is the filtered one its rate loop uses (INS_GYRO_FILTER),
    # measured 11 ms behind the simulator's true rate; PX4 sends the unfiltered one
    gyro_reports_filtered: bool = False
    # ArduPilot: the HIGHRES_IMU accelerometer is low-passed too (INS_ACCEL_FILTER, 2-pole), here
    # at the IMU sample rate (0: off)
    acc_lpf_hz: float = 0.0

    @classmethod
    def noiseless(cls, **changes) -> "SensorParams":
        """Every noise, bias walk and estimate error switched off (timing kept)."""
        zero = dict(gyro_noise_density=0.0, gyro_random_walk=0.0, acc_noise_density=0.0,
                    acc_random_walk=0.0, mag_noise_density=0.0, mag_random_walk=0.0,
                    baro_alt_noise=0.0, gps_pos_noise_xy=0.0, gps_pos_noise_z=0.0,
                    gps_vel_noise=0.0, estimate_pos_noise=0.0, estimate_vel_noise=0.0,
                    estimate_wander_vel_std=(0.0, 0.0, 0.0))
        zero.update(changes)
        return cls(**zero)

    def with_(self, **changes) -> "SensorParams":
        return replace(self, **changes)


@dataclass(frozen=True)
class ImuSample:
    """One HIGHRES_IMU worth of data (FRD body axes)."""

    time_usec: int
    acc: tuple          # m/s^2, specific force
    gyro: tuple         # rad/s
    mag: tuple          # gauss
    fields_updated: int
    abs_pressure: float = 0.0    # hPa
    diff_pressure: float = 0.0   # hPa (no airspeed sensor)
    pressure_alt: float = 0.0    # m AMSL
    temperature: float = 0.0     # degC


@dataclass(frozen=True)
class GpsFix:
    """A GPS fix in local NED about the home point (``geodetic`` converts)."""

    time_usec: int          # measurement time
    released_usec: int      # when the receiver delivered it (time_usec + delay)
    p: tuple                # NED m
    v: tuple                # NED m/s
    fix_type: int = 3       # GPS_FIX_TYPE_3D_FIX
    eph: float = 0.8        # m, horizontal accuracy (GPS_RAW_INT h_acc)
    epv: float = 1.2        # m, vertical accuracy (v_acc)
    satellites_visible: int = 12
    hdop: Optional[float] = None     # GPS_RAW_INT eph field / 100 (None: eph in cm)
    vdop: Optional[float] = None
    vel_acc: Optional[float] = None  # m/s

    def geodetic(self, lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple:
        """(lat deg, lon deg, alt m) of ``p`` about the home point (pymap3d, WGS-84)."""
        import pymap3d

        lat, lon, alt = pymap3d.ned2geodetic(self.p[0], self.p[1], self.p[2], lat0_deg, lon0_deg, alt0_m)
        return float(lat), float(lon), float(alt)


def _isa_pressure_hpa(alt_m: float) -> float:
    """ISA troposphere: p = 1013.25 (1 - 2.25577e-5 h)^5.25588 hPa."""
    return 1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588


_BLOCK = 3 * 1024  # normals drawn at once (a multiple of 3 and 6: the usual takes)


class _Normals:
    """A seeded stream of standard normal floats, drawn from numpy in blocks."""

    __slots__ = ("_gen", "_buf", "_i")

    def __init__(self, name: str):
        self._gen = np.random.Generator(np.random.PCG64(random.Random(name).getrandbits(128)))
        self._buf: list = []
        self._i = 0

    def take(self, k: int) -> list:
        """The next k values (a list)."""
        i = self._i
        j = i + k
        buf = self._buf
        if j > len(buf):
            buf = self._buf = self._gen.standard_normal(max(_BLOCK, k)).tolist()
            i, j = 0, k
        self._i = j
        return buf[i:j]

    def one(self) -> float:
        return self.take(1)[0]


class _GaussMarkov:
    """Gazebo's bias model (first-order Gauss-Markov), vectors of 3."""

    __slots__ = ("b", "sigma_rw", "tau", "_dt", "_phi", "_s")

    def __init__(self, sigma_rw: float, tau: float, b0):
        self.b = list(b0)
        self.sigma_rw = sigma_rw
        self.tau = tau
        self._dt = None
        self._phi = self._s = 0.0

    def step(self, dt: float, n) -> None:
        """Advance by dt with three standard normals n (consumed or not: the caller's choice)."""
        if self.sigma_rw <= 0.0 or dt <= 0.0:
            return
        if dt != self._dt:  # the IMU period is constant: compute the coefficients once
            phi = math.exp(-dt / self.tau)
            self._s = self.sigma_rw * math.sqrt(0.5 * self.tau * (1.0 - phi * phi))
            self._phi, self._dt = phi, dt
        phi, s = self._phi, self._s
        b = self.b
        b[0] = phi * b[0] + s * n[0]
        b[1] = phi * b[1] + s * n[1]
        b[2] = phi * b[2] + s * n[2]


def _fast_frozen(cls, **values):
    """An instance of a frozen dataclass without its __init__ (which sets each field through
    object.__setattr__: ~3 us for ImuSample); the same object, fields given by name, all of them."""
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    return obj


class SensorSuite:
    """IMU, magnetometer, barometer, GPS and position estimate of one vehicle (see module doc)."""

    def __init__(self, params: SensorParams = SensorParams(), r1_ned_gauss=DEFAULT_R1_NED_GAUSS,
                 seed: int = 0):
        self.params = params
        r1 = tuple(float(c) for c in r1_ned_gauss)
        if len(r1) != 3 or not all(math.isfinite(c) for c in r1):
            raise ValueError(f"r1_ned_gauss must be a finite 3-vector, got {r1_ned_gauss!r}")
        self.r1 = r1
        self.seed = seed
        # faults
        self.accel_bias_fault = (0.0, 0.0, 0.0)
        self.mag_disturbance = (0.0, 0.0, 0.0)
        self.imu_dropout = False
        self.gps_lost = False
        self.gps_glitch = (0.0, 0.0, 0.0)
        self.gps_eph_fault = 0.0       # m: reported accuracy and noise degraded to this (0: off)
        self.gps_fix_fault = None      # int: reported fix_type (< 3: the estimator ignores the GPS)
        # the estimator's horizontal aiding (False: EKF2_GPS_CTRL = 0 / EK3_SRC1_POSXY = 0):
        # GPS fixes keep coming, the estimate stops using them (params.no_aid_mode)
        self.horizontal_aiding = True
        self.reset()

    def reset(self):
        """Forget all sensor history (called automatically when the plant's time goes back)."""
        P = self.params
        s = self.seed
        self._rng_imu = _Normals(f"imu-{s}")
        self._rng_mag = _Normals(f"mag-{s}")
        self._rng_baro = _Normals(f"baro-{s}")
        self._rng_gps = _Normals(f"gps-{s}")
        self._rng_est = _Normals(f"est-{s}")
        self._rng_wander = _Normals(f"wander-{s}")
        self._rng_loss = random.Random(f"imu-loss-{s}")
        self._lost_prev = False
        self._stall_until = -math.inf
        self.imu_lost = False          # the last imu() call lost its sample (the loss model, not a fault)
        self._w_v = [0.0, 0.0, 0.0]    # estimator wander: velocity and position error
        self._w_p = [0.0, 0.0, 0.0]
        self._held_est = None
        self._next_est_t = -math.inf
        self._acc_lpf = None
        self._e_imu = [0.0, 0.0, 0.0]  # estimate velocity error from the integrated IMU noise
        self._imu_prev_n = [0.0] * 6   # the previous sample's white noise (imu_noise_lag1)
        rb = random.Random(f"bias-{s}")
        self._gyro_bias = _GaussMarkov(P.gyro_random_walk, P.gyro_bias_correlation_time,
                                       [rb.gauss(0.0, P.gyro_turn_on_bias_sigma) for _ in range(3)])
        self._acc_bias = _GaussMarkov(P.acc_random_walk, P.acc_bias_correlation_time,
                                      [rb.gauss(0.0, P.acc_turn_on_bias_sigma) for _ in range(3)])
        self._mag_bias = _GaussMarkov(P.mag_random_walk, P.mag_bias_correlation_time, [0.0, 0.0, 0.0])
        self._last_imu_t = None
        self._last_mag_t = None
        self._next_mag_t = -math.inf
        self._next_baro_t = -math.inf
        self._mag = (0.0, 0.0, 0.0)
        self._baro = (0.0, 0.0, 0.0)   # abs_pressure, pressure_alt, temperature
        self._z_hist: deque = deque()  # (t, true down) for baro_delay_s
        self._t_last = None            # last time the GPS/estimate clock advanced
        self._next_gps_t = -math.inf
        self._queue: deque = deque()   # (release_t, GpsFix, err_p, err_v)
        self._fresh_fix = None         # newest released fix not yet returned by gps()
        self._last_fix_release_t = 0.0 # warm start: as if GPS had been running before t = 0
        self._e_p = [0.0, 0.0, 0.0]    # estimate error (position, velocity)
        self._e_v = [0.0, 0.0, 0.0]
        self._target_p = (0.0, 0.0, 0.0)  # GPS error of the newest released fix
        self._target_v = (0.0, 0.0, 0.0)
        self._drift_dir = None
        self._gps_err = [0.0, 0.0, 0.0]  # Gauss-Markov GPS position error (gps_pos_noise_tau > 0)
        self._last_gps_sample_t = None
        self._frozen_h = None          # no_aid_mode "freeze": the held horizontal position
        self.noaid_airborne = False    # ... and whether it has been airborne since (then it wanders)
        self.noaid_airborne_t = 0.0
        self._noaid_u = [0.0, 0.0]     # the wander's velocity and position, N, E
        self._noaid_p = [0.0, 0.0]
        self._rng_noaid = _Normals(f"noaid-{self.seed}")
        self.position_valid = True

    # ---- helpers ---------------------------------------------------------------------------
    def start_unaided(self) -> None:
        """The estimator never had a fix fused (a stack started without horizontal aiding)."""
        self.horizontal_aiding = False
        self._last_fix_release_t = -math.inf
        self.position_valid = False

    def glitch_gps(self, north: float = 0.0, east: float = 0.0, down: float = 0.0):
        """GPS jump of (north, east, down) metres from now on (``gps_glitch``); zeros clear it."""
        self.gps_glitch = (float(north), float(east), float(down))

    def _check_time(self, t: float, last):
        if last is not None and t < last - 1e-12:
            self.reset()
            return True
        return False

    # ---- IMU -------------------------------------------------------------------------------
    def imu(self, plant) -> ImuSample | None:
        """Accelerometer, gyro, magnetometer and barometer now; None during an IMU dropout."""
        t = plant.t
        if self._check_time(t, self._last_imu_t):
            pass
        P = self.params
        dt = (t - self._last_imu_t) if self._last_imu_t is not None else 1.0 / P.imu_rate_hz
        if dt <= 0.0:
            dt = 1.0 / P.imu_rate_hz
        self._last_imu_t = t
        # 12 normals per sample, always (the same stream whatever the dropouts): gyro bias,
        # accelerometer bias, accelerometer noise, gyro noise
        n = self._rng_imu.take(12)
        if P.imu_noise_lag1 > 0.0:
            # MA(1): x_k = (e_k + th e_{k-1}) / sqrt(1 + th^2), th from r1 = th / (1 + th^2)
            r = min(P.imu_noise_lag1, 0.499)
            th = (1.0 - math.sqrt(1.0 - 4.0 * r * r)) / (2.0 * r)
            c = 1.0 / math.sqrt(1.0 + th * th)
            prev = self._imu_prev_n
            cur = n[6:12]
            n = n[:6] + [c * (e + th * q) for e, q in zip(cur, prev)]
            self._imu_prev_n = cur
        self._gyro_bias.step(dt, n)
        self._acc_bias.step(dt, n[3:6])
        if self.imu_dropout:
            self.imu_lost = False
            return None
        lost = self._loss(t, dt) if (P.imu_loss_p > 0.0 or P.imu_stall_rate_hz > 0.0) else False
        rdt = 1.0 / math.sqrt(dt)
        nd = P.acc_noise_density
        sax, say, saz = (nd[0] * rdt, nd[1] * rdt, nd[2] * rdt) if isinstance(nd, tuple) else (nd * rdt,) * 3
        nd = P.gyro_noise_density
        sgx, sgy, sgz = (nd[0] * rdt, nd[1] * rdt, nd[2] * rdt) if isinstance(nd, tuple) else (nd * rdt,) * 3
        fx, fy, fz = plant.specific_force
        if P.acc_lpf_hz > 0.0:
            fx, fy, fz = self._acc_filter(fx, fy, fz, dt)
        ba, bf = self._acc_bias.b, self.accel_bias_fault
        nax, nay, naz = sax * n[6], say * n[7], saz * n[8]
        acc = (fx + ba[0] + bf[0] + nax,
               fy + ba[1] + bf[1] + nay,
               fz + ba[2] + bf[2] + naz)
        if P.estimate_imu_noise_tau > 0.0:
            # the estimator integrates this noise too: NED velocity error += R_mav n dt, leaky
            w, x, y, z = plant.quat
            k = 1.0 - dt / P.estimate_imu_noise_tau
            e = self._e_imu
            e[0] = k * e[0] + dt * ((1 - 2 * (y * y + z * z)) * nax + 2 * (x * y - w * z) * nay + 2 * (x * z + w * y) * naz)
            e[1] = k * e[1] + dt * (2 * (x * y + w * z) * nax + (1 - 2 * (x * x + z * z)) * nay + 2 * (y * z - w * x) * naz)
            e[2] = k * e[2] + dt * (2 * (x * z - w * y) * nax + 2 * (y * z + w * x) * nay + (1 - 2 * (x * x + y * y)) * naz)
        wx, wy, wz = plant.omega_filtered if P.gyro_reports_filtered else plant.omega
        bg = self._gyro_bias.b
        gyro = (wx + bg[0] + sgx * n[9],
                wy + bg[1] + sgy * n[10],
                wz + bg[2] + sgz * n[11])
        fields = ACC_BITS | GYRO_BITS
        if t >= self._next_mag_t - 1e-9:
            self._mag = self._sample_mag(plant, t)
            self._next_mag_t = self._next_grid(t, P.mag_rate_hz)
            fields |= MAG_BITS
        elif P.mag_always_flagged:
            fields |= MAG_BITS
        if t >= self._next_baro_t - 1e-9:
            self._baro = self._sample_baro(plant)
            self._next_baro_t = self._next_grid(t, P.baro_rate_hz)
            fields |= BARO_BITS
        if P.baro_always_flagged:
            fields |= BARO_BITS | DIFF_PRESSURE_BIT
        self.imu_lost = lost
        if lost:
            self.lost_fields = fields
            return None
        return _fast_frozen(ImuSample, time_usec=int(round(t * 1e6)), acc=acc, gyro=gyro, mag=self._mag,
                            fields_updated=fields, abs_pressure=self._baro[0], diff_pressure=0.0,
                            pressure_alt=self._baro[1], temperature=self._baro[2])

    def _acc_filter(self, fx: float, fy: float, fz: float, dt: float) -> tuple:
        """2-pole Butterworth low-pass of the specific force at the sample rate (acc_lpf_hz)."""
        st = self._acc_lpf
        if st is None or st[0] != dt:
            from .plant import _butter2

            c = _butter2(self.params.acc_lpf_hz, dt)
            g = 1.0 + c[3] + c[4]
            st = self._acc_lpf = [dt, c, [fx / g, fx / g, fy / g, fy / g, fz / g, fz / g]]
        _, (b0, b1, b2, a1, a2), z = st
        out = []
        for i, x in enumerate((fx, fy, fz)):
            d1, d2 = z[2 * i], z[2 * i + 1]
            d0 = x - a1 * d1 - a2 * d2
            out.append(b0 * d0 + b1 * d1 + b2 * d2)
            z[2 * i], z[2 * i + 1] = d0, d1
        return tuple(out)

    def _loss(self, t: float, dt: float) -> bool:
        """The loss model for the sample at t (one uniform draw per stream per sample)."""
        P = self.params
        r = self._rng_loss
        u_loss, u_stall, u_len = r.random(), r.random(), r.random()
        if t < self._stall_until:
            return True
        if P.imu_stall_rate_hz > 0.0 and u_stall < P.imu_stall_rate_hz * dt:
            d = min(P.imu_stall_max_s, -P.imu_stall_s * math.log(max(u_len, 1e-12)))
            self._stall_until = t + d
            if d > 0.0:
                return True
        lost = u_loss < (P.imu_loss_q if self._lost_prev else P.imu_loss_p)
        self._lost_prev = lost
        return lost

    @staticmethod
    def _next_grid(t: float, rate: float) -> float:
        """The first multiple of 1/rate strictly after t (samples stay on a fixed time grid)."""
        period = 1.0 / rate
        return (math.floor(t / period + 1e-9) + 1) * period

    def _sample_mag(self, plant, t: float) -> tuple:
        P = self.params
        dt = (t - self._last_mag_t) if self._last_mag_t is not None else 1.0 / P.mag_rate_hz
        if dt <= 0.0:
            dt = 1.0 / P.mag_rate_hz
        self._last_mag_t = t
        n = self._rng_mag.take(6)
        self._mag_bias.step(dt, n)
        w, x, y, z = plant.quat
        rn, re, rd = self.r1
        # b1 = R_mav^T r1 (the paper's R r1)
        bx = (1 - 2 * (y * y + z * z)) * rn + 2 * (x * y + w * z) * re + 2 * (x * z - w * y) * rd
        by = 2 * (x * y - w * z) * rn + (1 - 2 * (x * x + z * z)) * re + 2 * (y * z + w * x) * rd
        bz = 2 * (x * z + w * y) * rn + 2 * (y * z - w * x) * re + (1 - 2 * (x * x + y * y)) * rd
        sm = P.mag_noise_density / math.sqrt(dt)
        bb, dist = self._mag_bias.b, self.mag_disturbance
        return (bx + bb[0] + dist[0] + sm * n[3],
                by + bb[1] + dist[1] + sm * n[4],
                bz + bb[2] + dist[2] + sm * n[5])

    def _sample_baro(self, plant) -> tuple:
        P = self.params
        z = plant.p[2]
        if P.baro_delay_s > 0.0:
            t, hist = plant.t, self._z_hist
            hist.append((t, z))
            while len(hist) > 2 and hist[1][0] <= t - P.baro_delay_s:
                hist.popleft()
            (t0, z0), (t1, z1) = hist[0], hist[1] if len(hist) > 1 else hist[0]
            tq = t - P.baro_delay_s
            z = z0 if t1 <= t0 or tq <= t0 else z0 + (z1 - z0) * min(1.0, (tq - t0) / (t1 - t0))
        alt = P.home_alt_m - z + P.baro_alt_offset_m + P.baro_alt_noise * self._rng_baro.one()
        temp_c = 15.0 - 0.0065 * alt if P.baro_temperature_c is None else P.baro_temperature_c  # ISA lapse rate
        pressure = _isa_pressure_hpa(alt)
        return (pressure * 100.0 if P.baro_pressure_pa else pressure, alt, temp_c)

    # ---- GPS and estimate ------------------------------------------------------------------
    def _estimate_ignores_gps(self) -> bool:
        """The estimator does not fuse the fixes: GPS lost, aiding off, or a fix type below 3D."""
        return (self.gps_lost or not self.horizontal_aiding
                or (self.gps_fix_fault is not None and self.gps_fix_fault < 3))

    def _advance(self, plant):
        """Sample, delay and release GPS fixes up to the plant's time; update the estimate error."""
        t = plant.t
        self._check_time(t, self._t_last)
        P = self.params
        dt = 0.0 if self._t_last is None else t - self._t_last
        self._t_last = t
        ignore = self._estimate_ignores_gps()
        if self.gps_lost:
            self._queue.clear()
            self._fresh_fix = None
            self._next_gps_t = self._next_grid(t, P.gps_rate_hz)
        else:
            if t >= self._next_gps_t - 1e-9:
                self._sample_gps(plant, t)
                self._next_gps_t = self._next_grid(t, P.gps_rate_hz)
            q = self._queue
            while q and q[0][0] <= t + 1e-9:
                _, fix, err_p, err_v = q.popleft()
                self._fresh_fix = fix
                if not ignore:
                    self._last_fix_release_t = t
                    self._target_p, self._target_v = err_p, err_v
        frozen = (not self.horizontal_aiding and P.no_aid_mode == "freeze" and not self.gps_lost
                  and not (self.gps_fix_fault is not None and self.gps_fix_fault < 3))
        if frozen:
            if not plant.on_ground and not self.noaid_airborne:
                self.noaid_airborne = True
                self.noaid_airborne_t = plant.t
            if self.noaid_airborne and dt > 0.0:
                nn = self._rng_noaid.take(2)
                phi = math.exp(-dt / P.no_aid_wander_tau)
                kq = P.no_aid_wander_vel_std * math.sqrt(max(0.0, 1.0 - phi * phi))
                u, q = self._noaid_u, self._noaid_p
                for i in range(2):
                    u[i] = phi * u[i] + kq * nn[i]
                    q[i] += u[i] * dt
        if ignore and not frozen:
            # dead reckoning: the velocity error grows (seeded direction), the position error
            # integrates it; without horizontal aiding only the horizontal part (baro: vertical)
            if self._drift_dir is None:
                d = self._rng_est.take(3)
                if not self.gps_lost:
                    d[2] = 0.0
                n = math.sqrt(sum(c * c for c in d)) or 1.0
                self._drift_dir = [c / n for c in d]
            if dt > 0.0:
                a = P.dead_reckoning_accel
                for i in range(3):
                    self._e_p[i] += self._e_v[i] * dt + 0.5 * a * self._drift_dir[i] * dt * dt
                    self._e_v[i] += a * self._drift_dir[i] * dt
        elif not ignore:
            self._drift_dir = None
            self._frozen_h = None
            self.noaid_airborne = False
            self._noaid_u = [0.0, 0.0]
            self._noaid_p = [0.0, 0.0]
            # the estimate error follows the newest GPS error continuously (first order, tau):
            # smooth between fixes, as an EKF output is
            if dt > 0.0:
                k = 1.0 - math.exp(-dt / P.estimate_time_constant)
                tp, tv = self._target_p, self._target_v
                for i in range(3):
                    self._e_p[i] += k * (tp[i] - self._e_p[i])
                    self._e_v[i] += k * (tv[i] - self._e_v[i])
        if dt > 0.0 and (P.estimate_wander_vel_std[0] > 0.0 or P.estimate_wander_vel_std[1] > 0.0
                         or P.estimate_wander_vel_std[2] > 0.0):
            nw = self._rng_wander.take(3)
            wv, wp = self._w_v, self._w_p
            # on the ground the stacks' estimators are much quieter (PX4 SIH: 0.02-0.045 m/s
            # velocity error before take-off against 0.15-0.31 m/s in the hold)
            g = P.estimate_wander_ground_scale if plant.on_ground else 1.0
            for i in range(3):
                phi = math.exp(-dt / P.estimate_wander_vel_tau[i])
                kq = math.sqrt(max(0.0, 1.0 - phi * phi))
                wv[i] = phi * wv[i] + g * P.estimate_wander_vel_std[i] * kq * nw[i]
                wp[i] += dt * wv[i] - (dt / P.estimate_wander_pos_tau[i]) * wp[i]
        limit = P.no_aid_timeout
        if not self.horizontal_aiding and P.no_aid_invalid_after is not None:
            limit = P.no_aid_invalid_after
        self.position_valid = (t - self._last_fix_release_t) <= limit

    def _sample_gps(self, plant, t: float):
        P = self.params
        n = self._rng_gps.take(6)
        gl = self.gps_glitch
        sx = P.gps_pos_noise_xy
        sn, se = (sx[0], sx[1]) if isinstance(sx, tuple) else (sx, sx)
        sz = P.gps_pos_noise_z
        if P.gps_pos_noise_tau > 0.0:
            # first-order Gauss-Markov with the same stationary std (a new fix moves the error a bit)
            dt = (t - self._last_gps_sample_t) if self._last_gps_sample_t is not None else math.inf
            phi = math.exp(-dt / P.gps_pos_noise_tau) if dt < math.inf else 0.0
            kq = math.sqrt(max(0.0, 1.0 - phi * phi))
            e = self._gps_err
            e[0] = phi * e[0] + kq * sn * n[0]
            e[1] = phi * e[1] + kq * se * n[1]
            e[2] = phi * e[2] + kq * sz * n[2]
            noise = (e[0], e[1], e[2])
        else:
            noise = (sn * n[0], se * n[1], sz * n[2])
        self._last_gps_sample_t = t
        sv = P.gps_vel_noise
        svn, sve, svd = sv if isinstance(sv, tuple) else (sv, sv, sv)
        nv = (svn * n[3], sve * n[4], svd * n[5])
        eph, epv, hdop, vdop = P.gps_eph, P.gps_epv, P.gps_hdop, P.gps_vdop
        extra = (0.0, 0.0, 0.0)
        if self.gps_eph_fault > 0.0:
            # degraded accuracy: the receiver says eph = VALUE and the fixes are that bad (an
            # extra white error of horizontal rms VALUE, vertical std VALUE x epv / eph)
            k = self.gps_eph_fault / max(eph, 1e-6)
            m = self._rng_gps.take(3)
            extra = (self.gps_eph_fault / math.sqrt(2.0) * m[0], self.gps_eph_fault / math.sqrt(2.0) * m[1],
                     epv * k * m[2])
            eph, epv = self.gps_eph_fault, epv * k
            hdop = None if hdop is None else hdop * k
            vdop = None if vdop is None else vdop * k
        meas_p = (noise[0] + extra[0] + gl[0], noise[1] + extra[1] + gl[1], noise[2] + extra[2] + gl[2])
        if P.gps_noise_in_estimate:
            err_p, err_v = meas_p, nv
        else:   # the estimate's own error model stands for the noise; glitches and faults still pull it
            err_p, err_v = (extra[0] + gl[0], extra[1] + gl[1], extra[2] + gl[2]), (0.0, 0.0, 0.0)
        p, v = plant.p, plant.v
        fix = GpsFix(time_usec=int(round(t * 1e6)),
                     released_usec=int(round((t + P.gps_delay_s) * 1e6)),
                     p=(p[0] + meas_p[0], p[1] + meas_p[1], p[2] + meas_p[2]),
                     v=(v[0] + nv[0], v[1] + nv[1], v[2] + nv[2]),
                     fix_type=P.gps_fix_type if self.gps_fix_fault is None else int(self.gps_fix_fault),
                     eph=eph, epv=epv, satellites_visible=P.gps_satellites,
                     hdop=hdop, vdop=vdop, vel_acc=P.gps_vel_acc)
        self._queue.append((t + P.gps_delay_s, fix, err_p, err_v))

    def gps(self, plant) -> GpsFix | None:
        """The newest fix released since the last call (None if none; always None while lost)."""
        self._advance(plant)
        fix, self._fresh_fix = self._fresh_fix, None
        return fix

    def estimate(self, plant) -> tuple:
        """(p, v) NED as LOCAL_POSITION_NED; check ``position_valid`` for validity.

        With ``estimate_rate_hz`` > 0 the value changes only at that rate (on a fixed grid of
        simulation time) and is repeated in between, as the real stacks' estimators publish.
        """
        self._advance(plant)
        P = self.params
        if P.estimate_rate_hz > 0.0:
            t = plant.t
            if self._held_est is not None and t < self._next_est_t - 1e-9:
                return self._held_est
            self._next_est_t = self._next_grid(t, P.estimate_rate_hz)
        sp, sv = P.estimate_pos_noise, P.estimate_vel_noise
        p, v = plant.p, plant.v
        if not self.horizontal_aiding and P.no_aid_mode == "freeze":
            # PX4's constant-position mode: the horizontal position stays where it was when the
            # aiding stopped; the horizontal velocity is the unaided estimate's error alone
            if self._frozen_h is None:
                held = self._held_est[0] if self._held_est is not None else p
                self._frozen_h = (held[0] - self._e_p[0] - self._w_p[0], held[1] - self._e_p[1] - self._w_p[1])
            fz, q, u, c = self._frozen_h, self._noaid_p, self._noaid_u, P.no_aid_vel_fraction
            p = (fz[0] + q[0], fz[1] + q[1], p[2])
            v = (c * u[0], c * u[1], v[2])
        ep, ev = self._e_p, self._e_v
        wp, wv = self._w_p, self._w_v
        if P.estimate_imu_noise_tau > 0.0:
            ei = self._e_imu
            wv = (wv[0] + ei[0], wv[1] + ei[1], wv[2] + ei[2])
        if sp == 0.0 and sv == 0.0:  # the default (an EKF output is smooth): no draw, no noise
            out = ((p[0] + ep[0] + wp[0], p[1] + ep[1] + wp[1], p[2] + ep[2] + wp[2]),
                   (v[0] + ev[0] + wv[0], v[1] + ev[1] + wv[1], v[2] + ev[2] + wv[2]))
        else:
            n = self._rng_est.take(6)
            spx, spy, spz = sp if isinstance(sp, tuple) else (sp, sp, sp)
            svx, svy, svz = sv if isinstance(sv, tuple) else (sv, sv, sv)
            out = ((p[0] + ep[0] + wp[0] + spx * n[0], p[1] + ep[1] + wp[1] + spy * n[1],
                    p[2] + ep[2] + wp[2] + spz * n[2]),
                   (v[0] + ev[0] + wv[0] + svx * n[3], v[1] + ev[1] + wv[1] + svy * n[4],
                    v[2] + ev[2] + wv[2] + svz * n[5]))
        self._held_est = out
        return out
