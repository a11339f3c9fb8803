"""The simulated vehicle without any I/O: plant + sensors + flight-stack logic + faults.

`Simulation.tick()` advances one IMU period (1/imu_rate s, several 1 kHz plant steps) and
samples the sensors, exactly as a flight stack's main loop would see them. It is a pure
function of (seed, configuration, the sequence of inputs given between ticks): the link layer
(mavlink_io.py) decides *when* to call it (real time, N x real time or lockstep), which is why
the same seed gives the same trajectory at any speed.

Order inside one tick (so that a setpoint received before a tick acts on that tick):
  1. faults active at t are applied to plant (rotor efficiency: rotor loss, battery sag;
     wind) and sensors;
  2. the vehicle logic steps on the current estimate and gives the plant its command;
  3. the plant advances one IMU period;
  4. sensors are sampled: IMU, GPS (when a fix is released), estimate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import List, Optional, Tuple

from .faults import ActiveFaults, FaultSchedule, parse_fault
from .plant import Plant, PlantState, preset
from .presets import autopilot_of, sensor_preset
from .sensors import DEFAULT_R1_NED_GAUSS, GpsFix, ImuSample, SensorParams, SensorSuite
from .vehicle import Actuation, Px4Vehicle, VehicleInputs
from .wind import Gust, WindModel

# What --noiseless keeps of a sensor preset: its timing (rates, losses, hold), not its noise.
_TIMING_FIELDS = ("mag_rate_hz", "baro_rate_hz", "gps_rate_hz", "gps_delay_s", "estimate_rate_hz",
                  "imu_loss_p", "imu_loss_q", "imu_stall_rate_hz", "imu_stall_s", "imu_stall_max_s",
                  "mag_always_flagged",
                  # what the stack reports (not noise): GPS_RAW_INT fields, baro semantics, no-aid mode
                  "gps_eph", "gps_epv", "gps_hdop", "gps_vdop", "gps_vel_acc", "gps_satellites",
                  "gps_fix_type", "gps_noise_in_estimate", "estimate_h_accuracy", "baro_alt_offset_m", "baro_pressure_pa",
                  "baro_temperature_c", "baro_always_flagged", "no_aid_mode", "no_aid_invalid_after")

# PX4 SITL's default home (PX4_HOME_LAT/LON/ALT defaults in PX4's posix startup): Zurich.
DEFAULT_HOME = (47.397742, 8.545594, 488.0)


@dataclass
class SimConfig:
    """Everything that determines a run (with the inputs): same config + seed -> same run."""

    autopilot: str = "px4"            # "px4" | "ardupilot"; None: the vehicle preset's (presets.autopilot_of)
    vehicle: str = "iris"             # plant + sensor preset name (presets.py)
    home: Tuple[float, float, float] = DEFAULT_HOME  # lat deg, lon deg, alt m AMSL
    seed: int = 0
    imu_rate: int = 250               # Hz; must divide physics_rate
    physics_rate: int = 1000          # Hz
    hover_thrust: Optional[float] = None  # override the preset's hover thrust (MPC_THR_HOVER)
    faults: List[str] = field(default_factory=list)
    wind: Tuple[float, float, float] = (0.0, 0.0, 0.0)  # steady wind NED m/s
    turbulence: float = 0.0           # Dryden sigma m/s
    r1_ned_gauss: Optional[Tuple[float, float, float]] = None  # None: WMM at home, else default
    noiseless: bool = False
    ekf_origin_delay: Optional[float] = None  # ArduPilot: s until LOCAL_POSITION_NED (param)
    gps_fix_delay: Optional[float] = None     # ArduPilot: s until the GPS 3D fix (SIM_GPS_FIX)
    arm_ready_delay: Optional[float] = None   # ArduPilot: s until arming checks pass (param)
    mag_quirk: Optional[bool] = None          # ArduPilot: HIGHRES_IMU mag x1e3 quirk (param)
    # no horizontal position estimate from the start: EKF2_GPS_CTRL = 0 (PX4),
    # EK3_SRC1_POSXY = EK3_SRC1_VELXY = 0 (ArduPilot); GPS_RAW_INT and the baro keep coming
    no_position_estimate: bool = False


class FaultWind:
    """Wind seen by the plant: the configured model plus the wind_gust faults.

    A gust with a duration uses the (1 - cos) shape (peak at mid-gust); one without a
    duration is a step to a steady extra wind. The SIM_FLT_GUST parameter adds a steady one.
    """

    def __init__(self, base: Optional[WindModel], schedule: FaultSchedule):
        self.base = base
        self.params = schedule.params
        self.gusts = []
        self.steps = []
        for f in schedule.faults:
            if f.kind == "wind_gust":
                if f.duration is None:
                    self.steps.append((f.start, f.vec3()))
                else:
                    self.gusts.append(Gust(f.start, f.duration, f.vec3()))

    def velocity(self, t: float) -> tuple:
        wn, we, wd = self.base.velocity(t) if self.base is not None else (0.0, 0.0, 0.0)
        for g in self.gusts:
            a = g.velocity(t)
            wn += a[0]; we += a[1]; wd += a[2]
        for t0, a in self.steps:
            if t >= t0:
                wn += a[0]; we += a[1]; wd += a[2]
        if self.params is not None:
            wn += self.params.get("SIM_FLT_GUST", 0.0)
        return (wn, we, wd)


def _home_field(home) -> Tuple[float, float, float]:
    try:
        import datetime

        from vtol_offboard.magfield import r1_ned

        return tuple(r1_ned(home[0], home[1], home[2], datetime.date(2025, 7, 1)))
    except Exception:  # pragma: no cover - pygeomag missing: fall back to the Zurich value
        return DEFAULT_R1_NED_GAUSS


def make_vehicle(cfg: SimConfig, hover: float, reported_hover: Optional[float] = None):
    if cfg.autopilot == "ardupilot":
        from .ardupilot import ArduCopterVehicle

        v = ArduCopterVehicle(hover_thrust=hover, reported_hover=reported_hover)
        if cfg.ekf_origin_delay is not None:
            v.params.set("SIM_EKF_ORIGIN", cfg.ekf_origin_delay)
        if cfg.arm_ready_delay is not None:
            v.params.set("SIM_ARM_READY", cfg.arm_ready_delay)
        if cfg.gps_fix_delay is not None:
            v.params.set("SIM_GPS_FIX", cfg.gps_fix_delay)
        if cfg.mag_quirk is not None:
            v.params.set("SIM_MAG_QUIRK", 1 if cfg.mag_quirk else 0)
    elif cfg.autopilot == "px4":
        v = Px4Vehicle(hover_thrust=hover, reported_hover=reported_hover)
    else:
        raise ValueError(f"unknown autopilot {cfg.autopilot!r} (px4 | ardupilot)")
    if cfg.no_position_estimate:
        if cfg.autopilot == "ardupilot":
            v.params.set("EK3_SRC1_POSXY", 0)
            v.params.set("EK3_SRC1_VELXY", 0)
        else:
            v.params.set("EKF2_GPS_CTRL", 0)
    v.home_amsl = cfg.home[2]
    v.params.set("SIM_SEED", cfg.seed)
    v.params.set("SIM_IMU_RATE", cfg.imu_rate)
    return v


class Simulation:
    """One vehicle; call `tick()` once per IMU period. No sockets, no wall clock."""

    def __init__(self, cfg: SimConfig = SimConfig()):
        if cfg.physics_rate % cfg.imu_rate:
            raise ValueError(f"imu rate {cfg.imu_rate} Hz must divide the physics rate {cfg.physics_rate} Hz")
        if cfg.autopilot is None:
            cfg = replace(cfg, autopilot=autopilot_of(cfg.vehicle))
        self.cfg = cfg
        vp = preset(cfg.vehicle)
        if cfg.hover_thrust is not None:
            vp = vp.with_(hover_thrust=float(cfg.hover_thrust), thrust_curve=None, reported_hover_thrust=None)
        self.vehicle = make_vehicle(cfg, vp.hover_thrust, vp.reported_hover_thrust)
        self.params = self.vehicle.params
        self.schedule = FaultSchedule([parse_fault(f) for f in cfg.faults], self.params)
        base_wind = None
        if any(cfg.wind) or cfg.turbulence > 0:
            base_wind = WindModel(steady=cfg.wind, turbulence_sigma=cfg.turbulence, seed=cfg.seed)
        self.wind = FaultWind(base_wind, self.schedule)
        self.plant = Plant(params=vp, state=PlantState(), wind=self.wind, seed=cfg.seed,
                           dt=1.0 / cfg.physics_rate)
        sp = sensor_preset(cfg.vehicle)
        if cfg.noiseless:
            sp = SensorParams.noiseless(**{k: getattr(sp, k) for k in _TIMING_FIELDS})
        sp = sp.with_(imu_rate_hz=float(cfg.imu_rate), home_alt_m=float(cfg.home[2]))
        # what the estimator does without horizontal aiding is the personality's (docs/gps.md):
        # PX4's EKF2 holds its position, ArduPilot's EKF3 dead-reckons for 15 s, then has none
        if cfg.autopilot == "ardupilot":
            sp = sp.with_(no_aid_mode="drift",
                          no_aid_invalid_after=15.0 if sp.no_aid_invalid_after is None else sp.no_aid_invalid_after)
        else:
            sp = sp.with_(no_aid_mode="freeze")
        r1 = cfg.r1_ned_gauss or _home_field(cfg.home)
        self.r1 = tuple(r1)
        self.sensors = SensorSuite(params=sp, r1_ned_gauss=r1, seed=cfg.seed)
        self.steps_per_tick = cfg.physics_rate // cfg.imu_rate
        self.tick_s = 1.0 / cfg.imu_rate
        self.ticks = 0
        self.faults = ActiveFaults()
        self.imu: Optional[ImuSample] = None        # sample of the last tick (None: dropout)
        self.imu_fields_pending = 0                 # fields updated since last HIGHRES_IMU sent
        self.gps: Optional[GpsFix] = None           # newest fix (kept until the next one)
        self.gps_fresh = False                      # a fix was released this tick
        self.est_p = (0.0, 0.0, 0.0)
        self.est_v = (0.0, 0.0, 0.0)
        self.position_valid = True
        self.actuation = Actuation()
        self.battery_mah = 0.0
        self._geo = None
        self._faults_idle = False
        self.horizontal_aiding = self._aiding_param()
        self.lpos_published = True                  # LOCAL_POSITION_NED / GLOBAL_POSITION_INT sent
        if not self.horizontal_aiding:
            self.sensors.start_unaided()
        self._param_faults_on = self._param_faults()
        self.params.on_change(self._on_param)
        self._sample()

    def _on_param(self, name: str, value: float) -> None:
        self._param_faults_on = self._param_faults()
        if name in ("EKF2_GPS_CTRL", "EK3_SRC1_POSXY", "EK3_SRC1_VELXY"):
            self.horizontal_aiding = self._aiding_param()
            self.sensors.horizontal_aiding = self.horizontal_aiding

    def _aiding_param(self) -> bool:
        """Whether the stack's estimator fuses the GPS horizontally, from its own parameters
        (measured with both at 0 / EKF2_GPS_CTRL 0: docs/gps.md)."""
        p = self.params
        if self.cfg.autopilot == "ardupilot":
            return not (int(p.get("EK3_SRC1_POSXY", 3)) == 0 and int(p.get("EK3_SRC1_VELXY", 3)) == 0)
        return bool(int(p.get("EKF2_GPS_CTRL", 7)) & 5)

    # ----- time -------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulation time [s] since boot, from the tick count (exact, no float drift)."""
        return self.ticks * self.tick_s

    @property
    def time_usec(self) -> int:
        return (self.ticks * 1_000_000) // self.cfg.imu_rate

    @property
    def time_boot_ms(self) -> int:
        return (self.ticks * 1000) // self.cfg.imu_rate

    # ----- one tick -----------------------------------------------------------------------------
    def _apply_faults(self) -> None:
        if not self.schedule.faults and not self._param_faults_on:
            if self._faults_idle:
                return  # nothing scheduled, nothing set: skip the per-tick work (lockstep speed)
            self._faults_idle = True
            a = ActiveFaults()
        else:
            self._faults_idle = False
            a = self.schedule.active(self.t)
        self.faults = a
        s = self.sensors
        s.accel_bias_fault = a.acc_bias
        s.mag_disturbance = a.mag_offset
        s.imu_dropout = a.imu_dropped
        s.gps_lost = a.gps_lost
        s.gps_glitch = a.gps_offset
        s.gps_eph_fault = a.gps_eph
        s.gps_fix_fault = a.gps_fix
        eff = self.plant.rotor_efficiency
        for i in range(4):   # a battery sag (thrust_gain) scales every rotor, as a lower voltage does
            eff[i] = (1.0 - a.rotor_loss_pct.get(i, 0.0) / 100.0) * a.thrust_gain

    def _param_faults(self) -> bool:
        p = self.params
        return any(p.get(n, 0.0) for n in ("SIM_FLT_GPS_LOSS", "SIM_FLT_GPS_JUMP", "SIM_FLT_MAG_DIST",
                                           "SIM_FLT_IMU_DROP", "SIM_FLT_ACC_BIAS", "SIM_FLT_LOSS_PCT",
                                           "SIM_FLT_LAT_MS", "SIM_FLT_GUST", "SIM_FLT_ROTOR",
                                           "SIM_FLT_SAG", "SIM_FLT_GPS_EPH")) or p.get("SIM_FLT_GPS_FIX", -1) >= 0

    def inputs(self) -> VehicleInputs:
        pl = self.plant
        return VehicleInputs(t=self.t, p=self.est_p, v=self.est_v, quat=pl.quat, omega=pl.omega,
                             landed=pl.landed, on_ground=pl.on_ground,
                             position_valid=self.position_valid and self.horizontal_aiding,
                             imu_ok=not self.faults.imu_dropped, gps_ok=not self.faults.gps_lost,
                             horizontal_aiding=self.horizontal_aiding)

    def tick(self) -> None:
        self._apply_faults()
        act = self.vehicle.step(self.inputs())
        self.actuation = act
        self.plant.set_command(act.body_rate, act.thrust if act.armed else 0.0)
        self.plant.step_n(self.steps_per_tick)
        self.ticks += 1
        # Battery: 4S 5000 mAh; current ~ 1 A avionics + 30 A at full thrust.
        current = 1.0 + 30.0 * (act.thrust if act.armed else 0.0)
        self.battery_mah += current * self.tick_s / 3.6
        self._sample()

    def _sample(self) -> None:
        s = self.sensors
        self.imu = s.imu(self.plant)
        if self.imu is not None and self.faults.imu_nan:
            self.imu = replace(self.imu, acc=(math.nan,) + tuple(self.imu.acc[1:]))
        if self.imu is not None:
            self.imu_fields_pending |= self.imu.fields_updated
        elif s.imu_lost:                            # not sent (loss model): its bits carry over
            self.imu_fields_pending |= s.lost_fields
        fix = s.gps(self.plant)
        self.gps_fresh = fix is not None
        if fix is not None:
            self.gps = fix
        self.est_p, self.est_v = s.estimate(self.plant)
        self.position_valid = bool(s.position_valid)
        # PX4 without GPS fusion keeps publishing its held estimate (docs/gps.md); otherwise the
        # position messages stop when the estimate is invalid
        self.lpos_published = self.position_valid or (
            not self.horizontal_aiding and s.params.no_aid_mode == "freeze" and not self.faults.gps_lost)

    def run_for(self, seconds: float) -> None:
        """Advance `seconds` of simulation time (tests and the closed loop without network)."""
        for _ in range(int(round(seconds / self.tick_s))):
            self.tick()

    # ----- derived reports ------------------------------------------------------------------
    @property
    def current_a(self) -> float:
        a = self.actuation
        return 1.0 + 30.0 * (a.thrust if a.armed else 0.0)

    @property
    def battery_remaining(self) -> float:
        return max(0.0, 1.0 - self.battery_mah / 5000.0)

    @property
    def battery_voltage(self) -> float:
        # 4S LiPo: 16.8 V full, ~14.0 V empty, minus sag of 10 mOhm per cell pack-wide.
        return 14.0 + 2.8 * self.battery_remaining - 0.04 * self.current_a

    def geodetic(self, p) -> Tuple[float, float, float]:
        """NED about home -> (lat deg, lon deg, alt m AMSL) on WGS-84.

        Local curvature radii at home (meridian M, prime vertical N) with the second-order
        altitude drop of the tangent plane: agrees with pymap3d.ned2geodetic within 1 cm at
        200 m from home (0.2 m at 1 km; GPS noise is 0.2 m) (tests/test_sitl_sim.py) at a few per cent of its cost, which matters
        because several streams need it every tick in lockstep.
        """
        k = self._geo
        if k is None:
            lat0 = math.radians(self.cfg.home[0])
            a, e2 = 6378137.0, 6.69437999014e-3
            s2 = math.sin(lat0) ** 2
            n_rad = a / math.sqrt(1.0 - e2 * s2)
            m_rad = a * (1.0 - e2) / (1.0 - e2 * s2) ** 1.5
            h0 = self.cfg.home[2]
            k = self._geo = (m_rad + h0, (n_rad + h0) * math.cos(lat0), 0.5 / math.sqrt(m_rad * n_rad),
                             math.cos(lat0))
        n, e, d = p
        h = self.cfg.home
        # the point's own height above home scales the arcs (d up = -d)
        lat = h[0] + math.degrees(n / (k[0] - d))
        lon = h[1] + math.degrees(e / (k[1] - d * k[3]))
        alt = h[2] - d + (n * n + e * e) * k[2]
        return lat, lon, alt
