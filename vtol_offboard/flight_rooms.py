"""The flight's rooms: every pure part of one flight, built from the configuration, in one place
the shell and the handlers (``intake``) reach them through.

Owns:

- building the rooms from the configuration: the control step (the law and its thrust map),
  the geofence and the safety monitor, the raw GPS source (``position.source = "gps"``: the
  safety monitor then lands), the home selector and its watch, the stream negotiation, the
  vehicle clock and the vehicle inputs, the settling meter (at the target: within the waypoint
  tolerance);
- r1 and where it came from (the configuration's ``magfield.vector``, or the World Magnetic
  Model at the home, ``resolve_r1``, for a date the caller gives);
- what the first autopilot heartbeat creates (``bind``): the dialect, the sequencer, the
  autopilot mission (``--mission autopilot``), the sequencer's wait for the home;
- the list of streams to ask for (``streams.stream_list`` for this dialect and configuration).

Pure: no I/O and no clock; times and dates are arguments.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from . import config as config_mod
from .autopilot import dialect_for
from .autopilot.sequence import Sequencer
from .config import Config
from .control_step import ControlStep
from .gps_position import GpsBaroPosition
from .home import HomeSelector
from .home_watch import HomeWatch
from .reference import Geofence
from .safety import SafetyMonitor
from .settling import SettlingMeter
from .streams import StreamNegotiation, stream_list
from .vehicle_clock import VehicleClock
from .vehicle_inputs import VehicleInputs
from .velocity import ComplementaryVelocity, VelocityBlendConfig


@dataclass
class FlightRooms:
    cfg: Config
    waypoints: list = field(default_factory=list)
    land: bool = True
    dry_run: bool = False
    mission_source: str | None = None   # "autopilot": downloaded before arming (mission_protocol.py)
    seq: Sequencer | None = None        # from the first autopilot heartbeat on (bind)
    dialect: object = None
    mission: object = None              # mission_protocol.AutopilotMission
    armed_warned: bool = False          # "already armed" said

    def __post_init__(self):
        cfg = self.cfg
        self.step = ControlStep(cfg.gains, config_mod.thrust_prior(cfg.thrust),
                                max_body_rate=cfg.limits.max_body_rate, learn_thrust=cfg.thrust.learn,
                                estimator_cfg=config_mod.estimator_config(cfg.thrust),
                                takeoff_cfg=cfg.takeoff, prior_source="the configuration",
                                a_ref_max=cfg.limits.max_feedforward_accel, disturbance_cfg=config_mod.disturbance_config(cfg),
                                ff_tilt_max_deg=cfg.limits.max_feedforward_tilt_deg)
        self.fence = Geofence.from_config(cfg.geofence)
        self.safety = SafetyMonitor.from_config(cfg, self.fence)
        # position.source = "gps": the raw GPS and the barometer, no autopilot estimate anywhere
        # (gps_position.py; the safety monitor then lands, SafetyMonitor.from_config)
        self.gps = None
        if cfg.position.source == "gps":
            self.gps = GpsBaroPosition(cfg.gps, on_ground=lambda: self.seq is None or not self.seq.armed)
        mf = cfg.magfield
        self.r1 = tuple(mf.vector) if mf.vector else None
        self.r1_source = "configuration (magfield.vector)" if mf.vector else None
        # the home (r1 from the WMM there; the NED origin of position.source = "global"): home.py
        self.home_sel = HomeSelector.configured(mf.home_lat_deg, mf.home_lon_deg, mf.home_alt_m, mf.home_wait_s) \
            if mf.home_lat_deg is not None else HomeSelector(mf.home_wait_s)
        self.home = HomeWatch.needs(magfield_vector=mf.vector, position_source=cfg.position.source,
                                    mission_source=self.mission_source, raw_gps=self.gps is not None)
        self.streams = StreamNegotiation()   # SET_MESSAGE_INTERVAL acks, retries, the rate check
        self.clock = VehicleClock(lockstep=cfg.link.lockstep)   # every stamp on one vehicle clock
        self.inputs = VehicleInputs(self.clock, ComplementaryVelocity(VelocityBlendConfig(
            omega=cfg.position.velocity_blend_rad_s, c_dead=cfg.position.velocity_blend_deadband_m_s)))
        self.settling = SettlingMeter(band_min=cfg.reference.arrive_radius_m)

    def resolve_r1(self, when) -> tuple:
        """r1 from the World Magnetic Model at the decided home on ``when`` (a UTC datetime)."""
        from .magfield import r1_ned
        return r1_ned(*self.home_sel.home.geo, when)

    def r1_from_configured_home(self, when) -> None:
        """At the start: r1 from the World Magnetic Model at a configured home, when none is given."""
        home = self.home_sel.home
        if home is not None and self.r1 is None:
            self.r1 = self.resolve_r1(when)
            self.r1_source = f"World Magnetic Model at {home.where}"

    def bind(self, autopilot: int, now: float) -> None:
        """The first autopilot heartbeat (MAV_AUTOPILOT ``autopilot``): the dialect and the flight."""
        if self.seq is not None:
            return
        cfg = self.cfg
        self.dialect = dialect_for(autopilot).for_position_source(cfg.position.source)
        self.seq = Sequencer(self.dialect, cfg, self.waypoints, land=self.land, dry_run=self.dry_run,
                             accel_budget=config_mod.planner_accel_budget(cfg))
        if self.mission_source == "autopilot":
            from .mission_protocol import AutopilotMission
            self.mission = AutopilotMission(skip_home=self.dialect.name == "ardupilot", fence=self.fence,
                                            takeoff_alt_m=cfg.reference.takeoff_altitude_m)
            self.seq.mission_wait = self.mission.wait_text
        if self.home.why and not self.home_sel.decided:
            self.seq.extra_wait = self.home_sel.waiting(self.home.why, now)

    def stream_list(self) -> list:
        st = self.cfg.streams
        return stream_list(self.dialect.stream_requests(st.imu_hz, st.position_hz), heartbeat_hz=st.heartbeat_hz,
                           truth=(self.dialect.truth_message, st.truth_hz), mission=self.mission is not None,
                           gps_hz=self.cfg.gps.stream_hz if self.gps is not None else None)

    def rate_rows(self) -> tuple:
        """(name, measured Hz, requested Hz) of the IMU and the position streams (the rate check)."""
        st, i = self.cfg.streams, self.inputs
        pos = ("GPS_RAW_INT", self.cfg.gps.stream_hz) if self.gps is not None else ("position", st.position_hz)
        return (("HIGHRES_IMU", i.imu_rate.rate, st.imu_hz), (pos[0], i.pos_rate.rate, pos[1]))

    def start_controller(self) -> None:
        """A new controller for the flight (the sequencer asks: ``reset_controller``): the thrust
        prior the sequencer found (a hover parameter) when it differs, the law at r1."""
        if self.r1 is None:     # the sequencer holds WAIT_ESTIMATE until the home is known
            raise RuntimeError("r1 unknown: no valid home yet (this is a bug: the flight must not have started)")
        seq = self.seq
        if seq is not None and seq.hover_prior is not None and seq.hover_source != self.step.estimator.prior_source:
            self.step.set_prior(config_mod.thrust_prior(self.cfg.thrust, seq.hover_prior), seq.hover_source)
        self.step.start_controller(self.r1, self.inputs.v or (0.0, 0.0, 0.0))

    def mission_decided(self, out) -> None:
        """The autopilot mission's decision (``MissionOut``): a plan to fly, or a refusal (exit 4)."""
        if out.plan is not None:
            self.seq.set_waypoints(out.plan.waypoints, land=out.plan.land)
        if out.error:
            self.seq.refuse(4, out.error)
