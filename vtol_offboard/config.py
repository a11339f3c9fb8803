"""The daemon's configuration: a TOML file, validated, with errors that name the key and the rule.

Every key has a default, so an empty file (or no file) is a valid configuration; see
``examples/vtol-offboard.toml`` for all of them with comments.  ``load(path)`` reads and
validates; ``from_dict(d)`` validates an already parsed table.  A problem raises
``ConfigError`` whose message is ``<file>: <section.key>: <rule> (got <value>)``, and
``check(path)`` returns the list of all problems found (for ``vtol-offboard config check``).

Pure: no I/O except reading the file (and the signing key file, which is checked to exist).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields, replace

from .gains import GRAVITY, Gains
from .takeoff import TakeoffConfig   # the [takeoff] section is the ramp's own dataclass
from .gps_position import GpsConfig   # the [gps] section: the raw-GPS source's gate and filters
from .disturbance import DisturbanceConfig   # the [disturbance] section: drag and wind fed forward


class ConfigError(ValueError):
    """A configuration value breaks a rule; ``.key`` is the dotted key, ``.rule`` the rule."""

    def __init__(self, key: str, rule: str, value=None, source: str = ""):
        self.key, self.rule, self.value, self.source = key, rule, value, source
        where = f"{source}: " if source else ""
        got = "" if value is None else f" (got {value!r})"
        super().__init__(f"{where}{key}: {rule}{got}")


@dataclass(frozen=True)
class LinkConfig:
    system_id: int = 1            # our MAVLink system id (same vehicle as the autopilot)
    component_id: int = 191       # MAV_COMP_ID_ONBOARD_COMPUTER
    heartbeat_hz: float = 1.0
    heartbeat_timeout_s: float = 3.0   # no autopilot heartbeat this long (wall clock): link lost
    connect_timeout_s: float = 30.0    # give up waiting for the first heartbeat
    lockstep: bool = False        # the autopilot's clock is simulated: watchdogs use vehicle time
    target_system: int = 1        # the autopilot's system id (0: the first autopilot heard)
    target_component: int = 0     # 0: the component of that heartbeat
    gcs_system_ids: tuple = (255,)  # systems whose SET_POSITION_TARGET_LOCAL_NED we accept


@dataclass(frozen=True)
class StreamConfig:
    imu_hz: float = 250.0
    position_hz: float = 50.0
    rate_tolerance: float = 0.8   # warn when a stream arrives slower than this fraction
    heartbeat_hz: float = 10.0    # autopilot HEARTBEAT rate asked for (mode changes seen sooner;
                                  # PX4 keeps 1 Hz, ArduPilot and sitl_stub honour it)
    truth_hz: float = 0.0         # simulator ground truth to record (PX4 SIH: HIL_STATE_QUATERNION, ArduPilot SITL: SIM_STATE); 0: off


@dataclass(frozen=True)
class PositionConfig:
    source: str = "local"         # "local" (LOCAL_POSITION_NED), "global" (GLOBAL_POSITION_INT), both
                                  # the autopilot's estimate; or "gps": GPS_RAW_INT and the barometer,
                                  # no estimator at all ([gps], vtol_offboard/gps_position.py)
    # the velocity the law damps on is the estimate's, corrected at low frequency to the
    # derivative of the estimate's own position (vtol_offboard/velocity.py): rad/s of the
    # crossover; 0 = the estimate's velocity as it is (the paper's measurement)
    velocity_blend_rad_s: float = 3.0
    velocity_blend_deadband_m_s: float = 0.1    # per axis: a smaller disagreement is left alone


@dataclass(frozen=True)
class GeofenceConfig:
    enabled: bool = True
    north: tuple = (-50.0, 50.0)  # m, min/max of the local NED x
    east: tuple = (-50.0, 50.0)
    down: tuple = (-30.0, 1.0)    # m; -30 = 30 m above home
    margin_m: float = 2.0         # breach = outside the fence by more than this


@dataclass(frozen=True)
class MagConfig:
    vector: tuple | None = None   # r1 NED (any unit); None: the WMM at home
    home_lat_deg: float | None = None   # None: from the autopilot (HOME_POSITION, else a valid GLOBAL_POSITION_INT)
    home_lon_deg: float | None = None
    home_alt_m: float = 0.0
    home_wait_s: float = 3.0      # wait this long for HOME_POSITION, once only the home is missing and the
                                  # GPS has a 3D fix, before taking the home from GLOBAL_POSITION_INT (home.py)


@dataclass(frozen=True)
class ReferenceConfig:
    max_speed: float = 3.0        # m/s, horizontal cruise of the trajectory (--speed, a waypoint's speed)
    max_vertical_speed: float = 1.0
    max_accel: float = 2.5        # m/s^2, of the trajectory (fed forward to the law; issue 19: kept, README)
    max_jerk: float = 5.0         # m/s^3, of the jerk-limited trajectory
    arrive_radius_m: float = 0.2  # a waypoint's hold counts within this distance of the estimate
                                  # (restarts beyond twice it), or within accuracy_factor x the
                                  # position accuracy the autopilot reports, if that is larger
    accuracy_factor: float = 1.5  # x PX4's ESTIMATOR_STATUS pos_horiz_accuracy (PX4 SIH: 0.29 m,
                                  # its own controller holds p50 0.48 m): a tolerance the estimate
                                  # can meet; 0: the radius alone
    waypoint_timeout_s: float = 30.0   # after the reference reached a waypoint, the hold must be
                                       # done within its hold time + this; else the mission goes on (or lands)
                                       # with a warning, and the exit code says so
    takeoff_altitude_m: float = 5.0
    land_speed: float = 0.5       # m/s, descent speed of the landing reference
    # the heading reference (--yaw, a waypoint's yaw; vtol_offboard/heading.py): it turns at
    # most this fast and accelerates its turn at most this much, so the attitude the law steers
    # to moves smoothly
    yaw_rate_max_deg_s: float = 45.0
    yaw_accel_max_deg_s2: float = 90.0
    # the autopilot's yaw-rate loop lag [s]: the law steers to the heading reference lagged by
    # this, its rate fed forward unlagged (heading.YawLoopLag, docs/tracking.md (Y5)); 0: no
    # lag.  Measured (delay + lag of the gyro's yaw rate behind the commanded): PX4 SIH 0.4 s,
    # ArduCopter SITL 0.2 s, sitl_stub's iris 0.16-0.18 s (BENCHMARKS.md)
    yaw_lag_s: float = 0.0
    yaw_travel_min_speed: float = 1.0   # m/s: yaw = "travel" faces the reference's horizontal
                                        # velocity when faster than this; slower, the heading holds


@dataclass(frozen=True)
class FailsafeConfig:
    # from the real stacks' streams on a loaded 2-core machine (docs/failsafes.md): arrival gaps
    # up to 213 ms on healthy stacks; a dead stream is still caught well before PX4's own
    # offboard-loss failsafe (COM_OF_LOSS_T 1 s) and ArduPilot's GUID_TIMEOUT (3 s)
    imu_timeout_s: float = 0.3
    position_timeout_s: float = 0.5
    action: str = "hold"          # "hold" (AUTO.LOITER / LOITER) or "land"
    reenter_offboard: bool = False
    max_setpoint_errors: int = 5  # consecutive rejected samples (InvalidMeasurement) tolerated
    position_jump_m: float = 1.0  # position moving unlike its velocity by this much: failsafe (0: off)


@dataclass(frozen=True)
class SequenceConfig:
    idle_setpoints_s: float = 1.0
    command_timeout_s: float = 1.0
    command_retries: int = 5
    arm_retry_s: float = 2.5
    estimate_timeout_s: float = 120.0   # waiting for a position estimate (ArduPilot: tens of s)
    touchdown_s: float = 0.5
    param_timeout_s: float = 3.0        # waiting for the autopilot's hover parameters


@dataclass(frozen=True)
class SigningConfig:
    key_file: str | None = None   # 32-byte key (raw, or 64 hex characters); None: unsigned
    allow_unsigned: bool = False  # with a key: accept unsigned messages anyway


@dataclass(frozen=True)
class ThrustConfig:
    hover_thrust: float = 0.5     # the fallback prior: used when the autopilot does not say
    model: str = "linear"         # "linear" | "quadratic" | "expo" (ArduPilot's curve shape)
    expo: float = 0.0             # e of the "expo" curve (0..1)
    prior: str = "autopilot"      # "autopilot": MPC_THR_HOVER / MOT_THST_HOVER read at start,
                                  # this file as the fallback; "config": hover_thrust as it is
    learn: bool = True            # learn the map in flight from the accelerometer
    rotor_tau_s: float = 0.04     # command -> thrust lag the learning assumes
    rate_limit: float = 0.4       # most relative change of the map per second
    hover_min: float = 0.05       # the learned hover throttle stays inside these
    hover_max: float = 0.95




@dataclass(frozen=True)
class LimitsConfig:
    max_body_rate: float = 6.0    # rad/s, each axis of the commanded body rate is clipped
    max_feedforward_accel: float = 10.0  # m/s^2: the most the law feeds forward, |a_r + a_delta|
                                         # (the trajectory's acceleration and the disturbance's,
                                         # docs/tracking.md); it bounds the thrust above (28')
    max_feedforward_tilt_deg: float = 40.0   # deg: the feedforward's horizontal part is kept to
                                         # (g - a_r3) tan(this), the tilt it alone may ask; the
                                         # planner keeps its legs within g tan(this) and says so


@dataclass(frozen=True)
class Config:
    gains: Gains = field(default_factory=Gains)
    thrust: ThrustConfig = field(default_factory=ThrustConfig)
    takeoff: TakeoffConfig = field(default_factory=TakeoffConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    streams: StreamConfig = field(default_factory=StreamConfig)
    position: PositionConfig = field(default_factory=PositionConfig)
    geofence: GeofenceConfig = field(default_factory=GeofenceConfig)
    magfield: MagConfig = field(default_factory=MagConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    sequence: SequenceConfig = field(default_factory=SequenceConfig)
    signing: SigningConfig = field(default_factory=SigningConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    gps: GpsConfig = field(default_factory=GpsConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)

    def with_(self, **sections) -> "Config":
        """A copy with whole sections replaced or keys updated: ``with_(link={'lockstep': True})``."""
        out = {}
        for name, value in sections.items():
            cur = getattr(self, name)
            out[name] = replace(cur, **value) if isinstance(value, dict) else value
        return replace(self, **out)


_SECTIONS = {
    "gains": Gains, "thrust": ThrustConfig, "takeoff": TakeoffConfig, "link": LinkConfig, "streams": StreamConfig,
    "position": PositionConfig, "geofence": GeofenceConfig, "magfield": MagConfig,
    "reference": ReferenceConfig, "failsafe": FailsafeConfig, "sequence": SequenceConfig,
    "signing": SigningConfig, "limits": LimitsConfig, "gps": GpsConfig, "disturbance": DisturbanceConfig,
}


def _num(key, v, *, lo=None, hi=None, lo_open=False, integer=False, optional=False):
    if v is None and optional:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(key, "must be a number", v)
    if integer and not isinstance(v, int):
        raise ConfigError(key, "must be an integer", v)
    if not math.isfinite(v):
        raise ConfigError(key, "must be finite", v)
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ConfigError(key, f"must be {'>' if lo_open else '>='} {lo}", v)
    if hi is not None and v > hi:
        raise ConfigError(key, f"must be <= {hi}", v)
    return v


def _bool(key, v):
    if not isinstance(v, bool):
        raise ConfigError(key, "must be true or false", v)
    return v


def _choice(key, v, options):
    if v not in options:
        raise ConfigError(key, f"must be one of {', '.join(map(repr, options))}", v)
    return v


def _range(key, v):
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ConfigError(key, "must be a [min, max] pair of numbers", v)
    a, b = (_num(key, x) for x in v)
    if not a < b:
        raise ConfigError(key, "min must be below max", v)
    return (float(a), float(b))


def _validate_section(name: str, cls, table: dict, source: str):
    if not isinstance(table, dict):
        raise ConfigError(name, "must be a table ([" + name + "])", table, source)
    known = {f.name: f for f in fields(cls)}
    for k in table:
        if k not in known:
            raise ConfigError(f"{name}.{k}", f"unknown key (known: {', '.join(known)})", None, source)
    values = {}
    for k, v in table.items():
        key = f"{name}.{k}"
        try:
            values[k] = _check_value(name, k, key, v)
        except ConfigError as exc:
            raise ConfigError(exc.key, exc.rule, exc.value, source) from None
    try:
        obj = cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(name, str(exc), None, source) from None
    return obj


def _check_value(section, k, key, v):
    s = section
    if s == "gains":
        if k in Gains._NON_NEGATIVE:     # the gains that may be 0 (Gains.validate says the same)
            return float(_num(key, v, lo=0.0))
        if k == "ki_window_m":
            return float(_num(key, v, lo=0.0, lo_open=True))
        if k == "gamma2_floor":
            return float(_num(key, v, lo=0.0, lo_open=True, hi=1.0))
        return float(_num(key, v, lo=0.0, lo_open=True))
    if s == "thrust":
        if k in ("hover_thrust", "hover_min", "hover_max"):
            v = _num(key, v, lo=0.0, lo_open=True)
            if not v < 1.0:
                raise ConfigError(key, "must be < 1 (normalised throttle that hovers)", v)
            return float(v)
        if k == "expo":
            return float(_num(key, v, lo=0.0, hi=1.0))
        if k == "prior":
            return _choice(key, v, ("autopilot", "config"))
        if k == "learn":
            return _bool(key, v)
        if k in ("rotor_tau_s", "rate_limit"):
            return float(_num(key, v, lo=0.0, lo_open=True, hi=10.0))
        return _choice(key, v, ("linear", "quadratic", "expo"))
    if s == "takeoff":
        if k in ("start_fraction", "fast_fraction", "max_thrust"):
            return float(_num(key, v, lo=0.0, lo_open=True, hi=1.0))
        return float(_num(key, v, lo=0.0, lo_open=True))
    if s == "link":
        if k in ("system_id",):
            return _num(key, v, lo=1, hi=255, integer=True)
        if k in ("component_id",):
            return _num(key, v, lo=1, hi=255, integer=True)
        if k in ("target_system", "target_component"):
            return _num(key, v, lo=0, hi=255, integer=True)
        if k == "lockstep":
            return _bool(key, v)
        if k == "gcs_system_ids":
            if not isinstance(v, list):
                raise ConfigError(key, "must be a list of system ids (1..255)", v)
            return tuple(_num(key, x, lo=1, hi=255, integer=True) for x in v)
        return float(_num(key, v, lo=0.0, lo_open=True))
    if s == "streams":
        if k == "rate_tolerance":
            return float(_num(key, v, lo=0.0, lo_open=True, hi=1.0))
        if k in ("heartbeat_hz", "truth_hz"):
            return float(_num(key, v, lo=0.0, hi=1000.0))
        return float(_num(key, v, lo=1.0, hi=1000.0))
    if s == "position":
        if k == "velocity_blend_rad_s":
            return float(_num(key, v, lo=0.0, hi=50.0))
        if k == "velocity_blend_deadband_m_s":
            return float(_num(key, v, lo=0.0, hi=5.0))
        return _choice(key, v, ("local", "global", "gps"))
    if s == "geofence":
        if k == "enabled":
            return _bool(key, v)
        if k == "margin_m":
            return float(_num(key, v, lo=0.0))
        return _range(key, v)
    if s == "magfield":
        if k == "vector":
            if not isinstance(v, (list, tuple)) or len(v) != 3:
                raise ConfigError(key, "must be a list of three numbers (north, east, down)", v)
            vec = tuple(float(_num(key, x)) for x in v)
            if math.hypot(*vec) == 0.0:
                raise ConfigError(key, "must not be the zero vector", v)
            return vec
        if k == "home_lat_deg":
            return float(_num(key, v, lo=-90.0, hi=90.0))
        if k == "home_lon_deg":
            return float(_num(key, v, lo=-180.0, hi=180.0))
        if k == "home_wait_s":
            return float(_num(key, v, lo=0.0, hi=600.0))
        return float(_num(key, v))
    if s == "reference":
        if k == "accuracy_factor":
            return float(_num(key, v, lo=0.0, hi=10.0))
        if k == "yaw_rate_max_deg_s":
            return float(_num(key, v, lo=0.0, lo_open=True, hi=360.0))
        if k == "yaw_accel_max_deg_s2":
            return float(_num(key, v, lo=0.0, lo_open=True, hi=1440.0))
        if k == "yaw_travel_min_speed":
            return float(_num(key, v, lo=0.0, lo_open=True, hi=15.0))
        if k == "yaw_lag_s":
            return float(_num(key, v, lo=0.0, hi=2.0))
        return float(_num(key, v, lo=0.0, lo_open=True))
    if s == "failsafe":
        if k == "action":
            return _choice(key, v, ("hold", "land"))
        if k == "reenter_offboard":
            return _bool(key, v)
        if k == "max_setpoint_errors":
            return _num(key, v, lo=0, integer=True)
        if k == "position_jump_m":
            return float(_num(key, v, lo=0.0, hi=100.0))
        return float(_num(key, v, lo=0.0, lo_open=True, hi=10.0))
    if s == "sequence":
        if k == "command_retries":
            return _num(key, v, lo=0, hi=100, integer=True)
        return float(_num(key, v, lo=0.0, lo_open=True))
    if s == "limits":
        if k == "max_feedforward_tilt_deg":
            v = _num(key, v, lo=0.0, lo_open=True)
            if not v < 80.0:
                raise ConfigError(key, "must be < 80 degrees", v)
            return float(v)
        return float(_num(key, v, lo=0.0, lo_open=True, hi=20.0))
    if s == "disturbance":
        if k in ("enabled", "learn_push"):
            return _bool(key, v)
        if k in ("lag_s", "drag_max", "bias_max"):
            return float(_num(key, v, lo=0.0, hi=60.0))
        return float(_num(key, v, lo=0.0, lo_open=True, hi=60.0))
    if s == "gps":
        if k == "min_fix_type":
            return _num(key, v, lo=2, hi=8, integer=True)
        if k == "min_satellites":
            return _num(key, v, lo=0, hi=64, integer=True)
        if k in ("origin_fixes", "jump_fixes"):
            return _num(key, v, lo=1, hi=1000, integer=True)
        if k == "accel_bias_tau_s":
            return float(_num(key, v, lo=0.0, hi=100.0))
        if k in ("position_gain", "velocity_gain"):
            return float(_num(key, v, lo=0.0, lo_open=True, hi=1.0))
        if k in ("latency_s", "jump_m"):
            return float(_num(key, v, lo=0.0, hi=5.0 if k == "latency_s" else 100.0))
        if k == "origin_s":
            return float(_num(key, v, lo=0.0, hi=120.0))
        if k == "stream_hz":
            return float(_num(key, v, lo=1.0, hi=50.0))
        if k == "timestamp":
            return _choice(key, v, ("autopilot", "arrival"))
        if k == "between_fixes":
            return _choice(key, v, ("predict", "velocity", "hold"))
        return float(_num(key, v, lo=0.0, lo_open=True, hi=100.0))
    if s == "signing":
        if k == "allow_unsigned":
            return _bool(key, v)
        if not isinstance(v, str) or not v:
            raise ConfigError(key, "must be a file name (string)", v)
        return v
    raise ConfigError(key, "unknown key", v)  # pragma: no cover


def disturbance_config(cfg: Config) -> DisturbanceConfig:
    """The [disturbance] section as flown: off with ``position.source = "gps"``.  There the
    velocity it learns from is the GPS's own (5-10 Hz, 0.1-0.2 s late), and on ArduCopter SITL in
    GUIDED_NOGPS the drag fed forward put the vehicle 0.7 m ahead of a decelerating reference
    and it lost control at the end of the leg (2 flights of 2; the same flight without it: held,
    exit 0).  With the autopilot's estimate it is on."""
    d = cfg.disturbance
    return replace(d, enabled=False) if cfg.position.source == "gps" and d.enabled else d


def planner_accel_budget(cfg: Config) -> float:
    """The |a_ref| the planner keeps its legs within, m/s^2: the feedforward's bound and the
    horizontal acceleration the tilt limit gives level flight, g tan(max_feedforward_tilt_deg)."""
    lim = cfg.limits
    return min(lim.max_feedforward_accel, GRAVITY * math.tan(math.radians(lim.max_feedforward_tilt_deg)))


def from_dict(d: dict, source: str = "", base_dir: str | None = None) -> Config:
    """Validate a parsed TOML table; raise ``ConfigError`` on the first problem."""
    if not isinstance(d, dict):
        raise ConfigError("<root>", "must be a table", d, source)
    for k in d:
        if k not in _SECTIONS:
            raise ConfigError(k, f"unknown section (known: {', '.join(_SECTIONS)})", None, source)
    sections = {name: _validate_section(name, _SECTIONS[name], d[name], source)
                for name in d}
    cfg = Config(**sections)
    # cross-key rules
    try:
        cfg.gains.validate(GRAVITY)
    except ValueError as exc:
        raise ConfigError("gains", str(exc), None, source) from None
    from .reference import MAX_CRUISE_SPEED
    if cfg.reference.max_speed > MAX_CRUISE_SPEED:
        raise ConfigError("reference.max_speed", f"must be <= {MAX_CRUISE_SPEED:g} m/s", cfg.reference.max_speed, source)
    if cfg.geofence.enabled and cfg.geofence.down[0] > -cfg.reference.takeoff_altitude_m:
        raise ConfigError("geofence.down", "the take-off altitude (reference.takeoff_altitude_m) "
                          "must be inside the fence", cfg.geofence.down, source)
    if cfg.signing.key_file:
        path = cfg.signing.key_file
        if base_dir and not os.path.isabs(path):
            path = os.path.join(base_dir, path)
        try:
            load_signing_key(path)
        except (OSError, ValueError) as exc:
            raise ConfigError("signing.key_file", str(exc), cfg.signing.key_file, source) from None
        cfg = replace(cfg, signing=replace(cfg.signing, key_file=path))
    th = cfg.thrust
    if not th.hover_min < th.hover_max:
        raise ConfigError("thrust.hover_min", "must be below thrust.hover_max", th.hover_min, source)
    if not th.hover_min <= th.hover_thrust <= th.hover_max:
        raise ConfigError("thrust.hover_thrust", "must be inside [hover_min, hover_max]", th.hover_thrust, source)
    if (cfg.magfield.home_lat_deg is None) != (cfg.magfield.home_lon_deg is None):
        raise ConfigError("magfield.home_lat_deg", "home_lat_deg and home_lon_deg go together",
                          None, source)
    return cfg


def load_signing_key(path: str) -> bytes:
    """A MAVLink 2 signing key: a file with 32 raw bytes or 64 hex characters."""
    with open(path, "rb") as f:
        data = f.read()
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise ValueError("signing key file must hold 32 raw bytes or 64 hex characters")


def load(path: str | None) -> Config:
    """Read and validate a TOML configuration file; ``None`` gives the defaults."""
    if path is None:
        return Config()
    import tomllib

    try:
        with open(path, "rb") as f:
            d = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError("<file>", "configuration file not found", path, path) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("<file>", f"not valid TOML: {exc}", None, path) from None
    return from_dict(d, source=path, base_dir=os.path.dirname(os.path.abspath(path)))


def check(path: str) -> list[str]:
    """All problems of a file as messages (empty when valid)."""
    try:
        load(path)
    except ConfigError as exc:
        return [str(exc)]
    return []


def thrust_prior(th: "ThrustConfig", hover: float | None = None):
    """The ``ThrustModel`` the configuration describes (``hover`` replaces its hover_thrust)."""
    from .thrust import ThrustModel

    h = th.hover_thrust if hover is None else hover
    return ThrustModel(h, model=th.model, expo=th.expo if th.model == "expo" else None)


def estimator_config(th: "ThrustConfig"):
    """``thrust_estimator.ThrustEstimatorConfig`` from the ``[thrust]`` keys."""
    from .thrust_estimator import ThrustEstimatorConfig

    return ThrustEstimatorConfig(rotor_tau_s=th.rotor_tau_s, rate_limit=th.rate_limit,
                                 hover_min=th.hover_min, hover_max=th.hover_max)

