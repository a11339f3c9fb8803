"""The daemon: wires the link, the autopilot dialect, the safety monitor, the sequencer, the
controller and the recorder in one asyncio loop (the imperative shell around pure parts).

Control path (``_on_readable`` -> ``_on_imu``): the link's fd is registered with
``loop.add_reader``; every fresh HIGHRES_IMU sample runs one controller step with the latest
position/velocity and sends SET_ATTITUDE_TARGET at once, with ``time_boot_ms`` set to the IMU
sample's time (for latency pairing).  dt comes from ``time_usec``; a gap or a backward jump
restarts the sample clock and is logged.  Nothing on this path waits: the recorder has a
bounded queue of its own and console lines go to a deque printed by another task.

The watchdog clock ``now()`` is the vehicle's sensor clock (aligned across streams); when the
link is real time (``link.lockstep = false``) it also advances with the wall clock between
messages, so a silent stream is noticed; in lockstep only the simulated clock counts, so a
slow machine never trips a watchdog.  Link loss is on the wall clock (no heartbeat for
``link.heartbeat_timeout_s``).

The recorder gets both clocks for every item: the wall clock (``time.time_ns()``, the MCAP
publish_time) and the vehicle clock ``now()`` (None before the first vehicle sample), from
which it makes the log_time (``recording.clock``): a lockstep flight's log plays at the
simulated pace.  Each control step also feeds ``settling.SettlingMeter`` with what it records,
so the end-of-flight summary's settling times and final error are the ones ``review`` computes
from the log.
"""
from __future__ import annotations

import asyncio
import collections
import dataclasses
import math
import select
import signal
import sys
import time

from . import safety as safety_mod
from .autopilot import dialect_for
from .autopilot.sequence import Phase, Sequencer
from .config import Config, load_signing_key
from . import config as config_mod
from .control_step import ControlStep, ImuReading
from .heading import heading_deg
from .gps_position import GpsBaroPosition, decode_gps_raw, pressure_altitude, pressure_hpa
from .home import Home, HomeSelector
from .link import Link, RateMeter
from .reference import Geofence
from .safety import PositionConsistency, Reason, SafetyInputs, SafetyMonitor
from .settling import SettlingMeter
from .settling import summary as settling_summary
from .takeoff import LiftoffState
from .streams import StreamNegotiation
from .vehicle_clock import VehicleClock
from .velocity import ComplementaryVelocity, VelocityBlendConfig

SEVERITY_LEVEL = {0: "fatal", 1: "fatal", 2: "error", 3: "error", 4: "warning", 5: "info", 6: "info", 7: "debug"}
ACC_BITS, MAG_BITS = 0x7, 0x1C0
ABS_PRESSURE_BIT, PRESSURE_ALT_BIT = 0x200, 0x800
EXIT_INTERNAL_ERROR = 70   # EX_SOFTWARE: a bug; the log and the console have the traceback's place


class NullRecorder:
    path = None
    dropped = 0

    def mavlink_in(self, msg, t_ns=None, vehicle_s=None): pass
    def mavlink_out(self, msg, t_ns=None, vehicle_s=None): pass
    def controller_state(self, fields, t_ns=None, vehicle_s=None): pass
    def event(self, level, text, t_ns=None, vehicle_s=None): pass
    def phase(self, name, t_ns=None, vehicle_s=None): pass
    def metadata(self, name, data): pass
    def close(self, timeout=30.0): pass


def make_recorder(log_dir, metadata):
    if log_dir is None:
        return NullRecorder()
    try:
        from .recording import FlightRecorder
    except ImportError:  # pragma: no cover - the recorder is part of the package
        return NullRecorder()
    return FlightRecorder(log_dir, metadata=metadata)


class Console:
    """Lines for the operator; ``put`` never blocks, a task prints them."""

    def __init__(self, stream=None, prefix="vtol-offboard"):
        self.q = collections.deque(maxlen=1000)
        self.stream = stream or sys.stdout
        self.prefix = prefix

    def put(self, text):
        self.q.append(text)

    def flush(self):
        while self.q:
            try:
                print(f"[{self.prefix}] {self.q.popleft()}", file=self.stream, flush=True)
            except Exception:  # noqa: BLE001 - a closed terminal must not stop the flight
                self.q.clear()


class Daemon:
    def __init__(self, cfg: Config, url: str, waypoints, *, land=True, dry_run=False,
                 log_dir="logs", console: Console | None = None, recorder=None,
                 status_period_s=1.0, mission_source: str | None = None):
        self.cfg = cfg
        self.url = url
        self.waypoints = list(waypoints)
        self.mission_source = mission_source   # "autopilot": downloaded before arming (mission_protocol.py)
        self.mission = None
        self.land = land
        self.dry_run = dry_run
        self.log_dir = log_dir
        self.console = console or Console()
        self._recorder_arg = recorder
        self.status_period_s = status_period_s
        self.step = ControlStep(cfg.gains, config_mod.thrust_prior(cfg.thrust),
                                max_body_rate=cfg.limits.max_body_rate, learn_thrust=cfg.thrust.learn,
                                estimator_cfg=config_mod.estimator_config(cfg.thrust),
                                takeoff_cfg=cfg.takeoff, prior_source="the configuration",
                                a_ref_max=cfg.limits.max_feedforward_accel, disturbance_cfg=cfg.disturbance,
                                ff_tilt_max_deg=cfg.limits.max_feedforward_tilt_deg)
        self.fence = Geofence.from_config(cfg.geofence)
        self.safety = SafetyMonitor.from_config(cfg, self.fence)
        # position.source = "gps": the raw GPS and the barometer, no autopilot estimate anywhere
        # (gps_position.py; the safety monitor then lands, SafetyMonitor.from_config)
        self.gps = None
        if cfg.position.source == "gps":
            self.gps = GpsBaroPosition(cfg.gps, on_ground=lambda: self.seq is None or not self.seq.armed)
        self.seq: Sequencer | None = None
        self.dialect = None
        mf = cfg.magfield
        self.r1 = tuple(mf.vector) if mf.vector else None
        self.r1_source = "configuration (magfield.vector)" if mf.vector else None
        # the home (r1 from the WMM there; the NED origin of position.source = "global"): home.py
        self.home_sel = HomeSelector.configured(mf.home_lat_deg, mf.home_lon_deg, mf.home_alt_m, mf.home_wait_s) \
            if mf.home_lat_deg is not None else HomeSelector(mf.home_wait_s)
        self._home_req_wall = None      # wall time of the last HOME_POSITION request
        # measurements
        self.p = None
        self.v = None
        self.last_imu_t = None
        self.last_pos_t = None
        self.last_hb_wall = None
        self.non_finite = ""
        self.bad_samples = 0
        self.counters = collections.Counter()
        self.imu_rate = RateMeter()
        self.pos_rate = RateMeter()
        self.streams = StreamNegotiation()   # SET_MESSAGE_INTERVAL acks, retries, the rate check
        # clocks
        self.monotonic = time.monotonic   # the wall clock now() advances with (a test's own clock)
        self.clock = VehicleClock(lockstep=cfg.link.lockstep)   # every stamp on one vehicle clock
        self._failsafe_t = None
        self.failsafe_reaction = None   # (reason, vehicle-time delay from the last good sample)
        self.failsafe_t = None          # vehicle time when the first failsafe fired
        self.watchdog_max_age = {"imu": 0.0, "position": 0.0}   # s, while commanding
        self.pos_check = PositionConsistency()
        self.v_est = None   # the estimate's own velocity; self.v is what the law flies on
        self.vel_blend = ComplementaryVelocity(VelocityBlendConfig(
            omega=cfg.position.velocity_blend_rad_s, c_dead=cfg.position.velocity_blend_deadband_m_s))
        self.rebooted = False
        self._superseded = False        # this IMU sample has a newer one in the same read
        self._capture = None            # sent messages held back for one control_step record
        self._imu_recorded = False
        self._step_api = False
        # fed with every recorded control step; at the target: within the waypoint tolerance
        self.settling = SettlingMeter(band_min=cfg.reference.arrive_radius_m)
        self.last_cmd = None
        self.last_thrust = 0.0
        self.autopilot_yaw = None       # rad, the autopilot's ATTITUDE(_QUATERNION) heading (console)
        self.exit_code = None
        self._stop = None
        self.summary = {}
        self.link: Link | None = None

    home_geo = property(lambda self: None if self.home_sel.home is None else self.home_sel.home.geo,
                        doc="(lat deg, lon deg, alt m) of the decided home, None before")
    # the per-sample state lives in the control step; these read it for the console and tests
    b1 = property(lambda self: self.step.b1, doc="the latest fresh magnetometer sample (FRD)")
    last_imu_us = property(lambda self: self.step.last_us, doc="time_usec of the last IMU sample")
    steps = property(lambda self: self.step.steps, doc="control steps run")

    # ---------------------------------------------------------------- clocks (vehicle_clock.py)
    def now(self) -> float:
        return self.clock.now(self.monotonic())

    def _vnow(self):
        """The vehicle clock for the recorder and the settling meter, never stepping back."""
        return self.clock.monotone_now(self.monotonic())

    # ---------------------------------------------------------------- main
    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        cfg = self.cfg
        key = load_signing_key(cfg.signing.key_file) if cfg.signing.key_file else None
        self.link = Link(self.url, system_id=cfg.link.system_id, component_id=cfg.link.component_id,
                         signing_key=key, allow_unsigned=cfg.signing.allow_unsigned,
                         gcs_system_ids=cfg.link.gcs_system_ids)
        self._meta = {
            "config": repr(cfg), "url": self.url, "waypoints": [w.__dict__ for w in self.waypoints],
            "land": self.land, "dry_run": self.dry_run, "gains": dict(cfg.gains.__dict__),
            "settling": {"band_frac": self.settling.band_frac, "band_min_m": self.settling.band_min},
            "position_source": cfg.position.source}
        home = self.home_sel.home            # the configured home, if any
        if home is not None and self.r1 is None:
            self.r1 = self._resolve_r1()
            self.r1_source = f"World Magnetic Model at {home.where}"
        if home is not None:
            self._meta["home"] = home.as_dict()
        if self.r1 is not None:
            self._meta["r1"] = list(self.r1)
            self._meta["r1_source"] = self.r1_source
        self.rec = self._recorder_arg or make_recorder(self.log_dir, self._meta)
        self.link.on_sent = self._on_sent
        self._step_api = callable(getattr(self.rec, "control_step", None))
        where = self.url
        if self.link.udp_server:
            host, port = self.link.conn.port.getsockname()[:2]
            where = f"{self.url} (bound {host}:{port})"
        self._say(6, f"listening on {where} as system {cfg.link.system_id} component "
                     f"{cfg.link.component_id}; waiting for the autopilot heartbeat")
        if getattr(self.rec, "path", None):
            self._say(6, f"recording to {self.rec.path}")
        self._say(6, f"position source: {self._position_source_text()}"
                     + ("; failsafe and hand-over: land (the autopilot may have no position to hold)"
                        if self.gps is not None else ""))
        if self.r1 is not None:
            self._say(6, f"r1 from the {self.r1_source}: N {self.r1[0]:.4f} E {self.r1[1]:.4f} D {self.r1[2]:.4f}")
        loop.add_reader(self.link.fileno(), self._on_readable)
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.request_stop, sig)
            except (ValueError, RuntimeError, NotImplementedError):
                pass
        tasks = [asyncio.create_task(self._heartbeat_task()),
                 asyncio.create_task(self._supervisor_task()),
                 asyncio.create_task(self._console_task())]
        started = time.monotonic()
        try:
            while not self._stop.is_set():
                try:
                    await asyncio.wait_for(self._stop.wait(), 0.2)
                except asyncio.TimeoutError:
                    pass
                if self.seq is None and time.monotonic() - started > cfg.link.connect_timeout_s:
                    self._say(3, f"no autopilot heartbeat on {self.url} within "
                                 f"{cfg.link.connect_timeout_s:.0f} s")
                    self.exit_code = 5
                    break
        finally:
            try:
                loop.remove_reader(self.link.fileno())
            except Exception:  # noqa: BLE001
                pass
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    loop.remove_signal_handler(sig)
                except Exception:  # noqa: BLE001
                    pass
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            self._finish_summary()
            self._record_summary()
            self.console.flush()
            self.rec.close()
            self.link.close()
        return self.exit_code if self.exit_code is not None else 1

    def _on_sent(self, m):
        if self._capture is not None:
            self._capture.append(m)     # recorded with its control step (FlightRecorder.control_step)
        else:
            self.rec.mavlink_out(m, time.time_ns(), self._vnow())

    def request_stop(self, sig=None):
        name = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}.get(sig, "stop")
        if self.seq is None:
            self._say(5, f"{name}: stopping (no autopilot seen)")
            self.exit_code = 130 if sig == signal.SIGINT else 0
            self._stop.set()
            return
        if self.seq.phase in (Phase.STOPPING, Phase.FAILSAFE):
            self._say(4, f"{name} again: leaving now")
            self.exit_code = 130
            self._stop.set()
            return
        self.seq.request_stop(self.now(), f"{name} received")
        self._apply(self.seq.tick(self.now()))

    # ---------------------------------------------------------------- console / GCS
    def _say(self, severity, text, gcs=False):
        self.console.put(text)
        self.rec.event(SEVERITY_LEVEL.get(severity, "info"), text, time.time_ns(), self._vnow()) \
            if hasattr(self, "rec") else None
        if gcs and self.link is not None and self.link.bound:
            self.link.statustext(severity, text)

    async def _console_task(self):
        last_status = time.monotonic()
        last_line = None
        while True:
            await asyncio.sleep(0.05)
            self.console.flush()
            if time.monotonic() - last_status >= self.status_period_s:
                last_status = time.monotonic()
                if self.seq is not None and self.seq.phase not in (Phase.WAIT_HEARTBEAT,) \
                        and not self.seq.finished:
                    line = self.status_line()
                    # nothing moves (link lost, vehicle silent): say it once, not every period
                    key = line.split(" imu=")[0]
                    if key != last_line:
                        last_line = key
                        self.console.put(line)

    def status_line(self) -> str:
        """One line for the operator: ``ref`` is the shaped reference p_ref the law tracks,
        ``e_ref`` = |p - ref| (the tracking error), ``e_goal`` = |p - goal| (the distance still to
        go to the target; large during a transit, by design); ``hdg`` the autopilot's heading
        (ATTITUDE / ATTITUDE_QUATERNION; n/a before one arrives), ``ref`` the heading reference
        the law steers to and ``goal`` where it turns to, compass degrees (0 north, 90 east)."""
        s = self.seq
        p = self.p or (math.nan,) * 3
        ref = tuple(s.planner.p) if s else (math.nan,) * 3
        e_ref = math.dist(p, ref) if (s and self.p) else math.nan
        e_goal = math.dist(p, s.goal) if (s and self.p) else math.nan
        ir = self.imu_rate.rate
        pr = self.pos_rate.rate
        ay = self.autopilot_yaw
        hdg = f"{heading_deg(ay):5.1f}" if ay is not None and math.isfinite(ay) else "  n/a"
        chi, chi_goal = (heading_deg(s.heading.chi), heading_deg(s.heading_goal)) if s else (math.nan, math.nan)
        return (f"{s.phase.value:<14} t={self.now():7.2f}s pos N{p[0]:6.2f} E{p[1]:6.2f} D{p[2]:6.2f} "
                f"ref N{ref[0]:6.2f} E{ref[1]:6.2f} D{ref[2]:6.2f} e_ref={e_ref:4.2f} e_goal={e_goal:5.2f}m "
                f"hdg={hdg} (ref {chi:5.1f} goal {chi_goal:5.1f}) deg "
                f"thr={self.last_thrust:.2f} imu={ir or 0:.0f}Hz pos={pr or 0:.0f}Hz "
                f"sat={self.step.saturations} rec_drop={getattr(self.rec, 'dropped', 0)}")

    # ---------------------------------------------------------------- periodic
    async def _heartbeat_task(self):
        period = 1.0 / self.cfg.link.heartbeat_hz
        while True:
            if self.link.bound:
                self.link.heartbeat()
            await asyncio.sleep(period)

    async def _supervisor_task(self):
        errors = 0
        while True:
            await asyncio.sleep(0.01)
            try:
                self._supervise()
                errors = 0
            except Exception as exc:  # noqa: BLE001 - report, fail safe, never hang silently
                errors += 1
                import traceback
                where = traceback.extract_tb(exc.__traceback__)[-1]
                self._say(2, f"internal error: {exc!r} at {where.filename.rsplit('/', 1)[-1]}:{where.lineno}")
                if self.seq is not None and self.seq.commanding:
                    self.seq.failsafe(self.now(), safety_mod.Decision(Reason.NON_FINITE, self.safety.action,
                                                                      f"internal error {exc!r}"))
                    try:
                        self._apply(self.seq.tick(self.now()))   # the hold/land command goes out
                    except Exception:  # noqa: BLE001
                        pass
                if errors >= 3 or self.seq is None or not self.seq.commanding:
                    # nothing sensible is left to supervise: end, with the error as the reason
                    self.exit_code = EXIT_INTERNAL_ERROR
                    self._stop.set()
                    return

    def _supervise(self):
        if self.seq is None:
            return
        # What is already waiting on the link is read before any watchdog judges it: after a
        # stall of this process the timer can run before the reader, with fresh samples
        # unread in the socket (docs/failsafes.md, "Stream gaps on the real stacks").
        self._drain_link()
        self._check_safety()
        self._request_streams()
        self._request_home()
        self._home_progress()
        self._mission_tick()
        self._apply(self.seq.tick(self.now()))
        self._check_rates()
        if self.seq.finished and not self._stop.is_set():
            self.exit_code = self.seq.exit_code
            self._stop.set()

    def _drain_link(self):
        """Process what is already readable on the link (never blocks; a read takes at most
        1000 messages, so a long backlog takes a few); False when nothing was waiting."""
        drained = False
        for _ in range(5):
            try:
                if not select.select([self.link.fileno()], [], [], 0)[0]:
                    break
            except (OSError, ValueError):
                break
            drained = True
            self._on_readable()
        if drained:
            self.counters["supervisor_drains"] += 1
        return drained

    def _stream_list(self):
        """(message id, Hz) to request: the dialect's streams, the autopilot HEARTBEAT rate and,
        for evaluation against a simulator, its ground truth (``Dialect.truth_message``: PX4
        SIH's HIL_STATE_QUATERNION, ArduPilot SITL's SIM_STATE)."""
        st = self.cfg.streams
        reqs = list(self.dialect.stream_requests(st.imu_hz, st.position_hz))
        if self.gps is not None:   # the fixes are the position: as fast as the receiver gives them
            reqs = [(mid, self.cfg.gps.stream_hz if mid == 24 else hz) for mid, hz in reqs]
        if st.heartbeat_hz > 0 and st.heartbeat_hz != 1.0:
            reqs.append((0, st.heartbeat_hz))
        if st.truth_hz > 0:
            reqs.append((self.dialect.truth_message, st.truth_hz))
        if self.mission is not None:
            reqs.append((42, 1.0))     # MISSION_CURRENT: a mission changed on the autopilot (MissionWatch)
        return reqs

    def _request_streams(self):
        if self.dialect is None or not self.link.bound:
            return
        send, warning = self.streams.due(self._stream_list(), time.monotonic())
        if warning:
            self._say(4, warning, gcs=True)
        for mid, hz in send:
            c = self.dialect.cmd_interval(mid, hz)
            self.link.command_long(c.command, c.params)

    def _check_rates(self):
        pos = ("GPS_RAW_INT", self.cfg.gps.stream_hz) if self.gps is not None else ("position", self.cfg.streams.position_hz)
        for sev, text, gcs in self.streams.rate_check(self.now(), (
                ("HIGHRES_IMU", self.imu_rate.rate, self.cfg.streams.imu_hz), (pos[0], self.pos_rate.rate, pos[1])),
                self.cfg.streams.rate_tolerance):
            self._say(sev, text, gcs=gcs)

    def _check_safety(self):
        s = self.seq
        if s is None or s.finished:
            return
        now = self.now()
        if s.commanding:   # the largest ages the watchdogs saw: the thresholds' margin, in the summary
            w = self.watchdog_max_age
            if self.last_imu_t is not None:
                w["imu"] = max(w["imu"], now - self.last_imu_t)
            if self.last_pos_t is not None:
                w["position"] = max(w["position"], now - self.last_pos_t)
        d = self.safety.check(SafetyInputs(
            now=now, commanding=s.commanding, last_imu=self.last_imu_t, last_position=self.last_pos_t,
            position=self.p, in_control_mode=s.in_control_mode, wall_now=time.monotonic(),
            last_heartbeat_wall=self.last_hb_wall if s.phase is not Phase.LINK_LOST else None,
            non_finite=self.non_finite, bad_samples=self.bad_samples,
            position_jump=self.pos_check.value if self.gps is None else self.gps.jump, rebooted=self.rebooted,
            position_why=self.gps.why if self.gps is not None else ""))
        if not d.ok:
            last_good = {Reason.IMU_STALE: self.last_imu_t, Reason.POSITION_STALE: self.last_pos_t}.get(d.reason)
            if self.failsafe_reaction is None:
                self.failsafe_reaction = (d.reason.value, None if last_good is None else now - last_good)
                self.failsafe_t = now
            self.seq.failsafe(now, d)
            if d.action is safety_mod.Action.RECONNECT:
                self.link.reopen()
                self.last_hb_wall = None
            self._apply(self.seq.tick(now))

    def _apply(self, out):
        for sev, text in out.notes:
            self._say(sev, text, gcs=True)
            if text.startswith("phase "):
                self.rec.phase(text[6:], time.time_ns(), self._vnow())
        for c in out.commands:
            if c.kind == "command":
                self.link.command_long(c.command, c.params)
            elif c.kind == "param_set":
                self.link.param_set(c.name, c.value, c.param_type)
            elif c.kind == "param_read":
                self.link.param_read(c.name)
        if out.reset_controller:
            self._make_controller()

    def _make_controller(self):
        if self.r1 is None:     # the sequencer holds WAIT_ESTIMATE until the home is known
            raise RuntimeError("r1 unknown: no valid home yet (this is a bug: the flight must not have started)")
        seq = self.seq
        if seq is not None and seq.hover_prior is not None and seq.hover_source != self.step.estimator.prior_source:
            self.step.set_prior(config_mod.thrust_prior(self.cfg.thrust, seq.hover_prior), seq.hover_source)
        self.step.start_controller(self.r1, self.v or (0.0, 0.0, 0.0))
        self._record_r1()

    def _record_r1(self, force=False):
        """Put the r1 actually used, where it came from ("r1_source") and the home into the
        log's "vtol-offboard" metadata (replay reads "gains" and "r1" there).  MCAP metadata is
        write-once per record and readers keep the last record of a name, so the record is
        written again, complete, with r1 added."""
        if self._meta.get("r1") == list(self.r1) and not force:
            return
        self._meta["r1"] = [float(x) for x in self.r1]
        self._meta["r1_source"] = self.r1_source
        full = dict(self._meta)
        started = getattr(self.rec, "started", None)
        if started is not None:
            full["start_time_utc"] = started.isoformat()
            full["nonfinite_floats"] = "null"
            try:
                from .recording.recorder import _versions
                full["versions"] = _versions()
            except Exception:  # noqa: BLE001 - the versions are a nicety
                pass
        self.rec.metadata("vtol-offboard", full)

    def _resolve_r1(self):
        from .magfield import r1_ned
        lat, lon, alt = self.home_sel.home.geo
        return r1_ned(lat, lon, alt, __import__("datetime").datetime.now(__import__("datetime").timezone.utc))

    # ---------------------------------------------------------------- input path
    def _on_readable(self):
        try:
            msgs = self.link.read()
        except Exception as exc:  # noqa: BLE001
            self.counters["read_errors"] += 1
            self._say(3, f"link read error: {exc!r}")
            return
        t_ns = time.time_ns()
        # Several IMU samples in one read (the machine was busy, or a burst): each one steps the
        # controller (dt from its own time_usec), but only the newest sample's setpoint is sent.
        # An older one is superseded before it could act; in lockstep, answering every queued
        # sample would keep the backlog (one tick per setpoint) and fly with its delay for ever.
        last_imu = -1
        for i, (msg, _addr) in enumerate(msgs):
            if msg.get_type() == "HIGHRES_IMU":
                last_imu = i
        for i, (msg, addr) in enumerate(msgs):
            self._superseded = i < last_imu
            try:
                self._dispatch(msg, addr, t_ns)
            except Exception as exc:  # noqa: BLE001 - one bad message must not kill the daemon
                self.counters["dispatch_errors"] += 1
                if self.counters["dispatch_errors"] < 10:
                    self._say(3, f"error handling {msg.get_type()}: {exc!r}")
        if self.seq is not None and msgs:
            self._check_safety()

    def _dispatch(self, msg, addr, t_ns):
        link = self.link
        typ = msg.get_type()
        if not link.bound:
            if typ != "HEARTBEAT" or not self._is_autopilot(msg):
                self.counters["ignored_before_bind"] += 1
                return
            self._bind(msg, addr)
        if not link.accept(msg):
            return
        if typ == "HIGHRES_IMU":
            self._imu_recorded = False
            try:
                self._on_imu(msg, t_ns)
            finally:
                if not self._imu_recorded:
                    self.rec.mavlink_in(msg, t_ns, self._vnow())
            return
        self.rec.mavlink_in(msg, t_ns, self._vnow())
        if typ == "LOCAL_POSITION_NED":
            if self.cfg.position.source == "local":
                self._on_position(msg.time_boot_ms * 1e-3, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
        elif self.gps is not None and typ in ("GLOBAL_POSITION_INT", "HOME_POSITION", "ESTIMATOR_STATUS",
                                              "EXTENDED_SYS_STATE"):
            return      # the autopilot's estimator: recorded, never used with the raw GPS
        elif typ == "GLOBAL_POSITION_INT":
            self._on_global(msg)
        elif typ == "HOME_POSITION" and self._home_why():
            late = self.home_sel.late
            if self.home_sel.on_home_position(self.now(), msg.latitude, msg.longitude, msg.altitude):
                self._home_known()
            elif self.home_sel.late is not None and late is None:
                h, lh = self.home_sel.home, self.home_sel.late
                import pymap3d
                n, e, d = pymap3d.geodetic2ned(*lh.geo, *h.geo)
                self._say(5, f"{lh.where} came after the home was taken from {h.source}: "
                             f"{math.hypot(n, e):.1f} m away horizontally; keeping the first")
            else:
                self._home_progress()
        elif typ == "GPS_RAW_INT":
            if self.gps is not None:
                self._on_gps_fix(msg)
                return
            self.home_sel.on_gps_raw(self.now(), msg.fix_type, msg.satellites_visible)
            self._home_progress()
        elif typ == "HEARTBEAT":
            if msg.get_srcComponent() != link.target_component:
                return
            self.last_hb_wall = time.monotonic()
            self.seq.on_heartbeat(self.now(), msg.base_mode, msg.custom_mode)
            if self.seq.commanding and not self.seq.in_control_mode:
                self._check_safety()   # pilot takeover: stop before the next IMU sample of this batch
            if self.seq.phase is Phase.WAIT_ESTIMATE and self.seq.armed and not self.dry_run \
                    and not getattr(self, "_armed_warned", False):
                self._armed_warned = True
                self._say(3, "the vehicle is already armed: not taking it over", gcs=True)
                self.seq._finish(Phase.ERROR, 6, "vehicle already armed at start")
        elif typ == "COMMAND_ACK":
            if msg.command == 511 and self._pending_interval_ack(msg):
                return
            if msg.command == 512:      # our HOME_POSITION requests (ArduPilot: accepted, sent once home is set)
                self.counters[f"home_request_result_{msg.result}"] += 1
                return
            self.seq.on_ack(self.now(), msg.command, msg.result)
        elif typ == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
            self.seq.on_param(name.rstrip("\x00"), msg.param_value)
        elif typ == "EXTENDED_SYS_STATE":
            self.seq.on_landed_state(msg.landed_state)
        elif typ == "ESTIMATOR_STATUS":
            self.seq.on_position_accuracy(msg.pos_horiz_accuracy)
        elif typ == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
            self.seq.on_statustext(text.rstrip("\x00"))
        elif typ == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_gcs_target(msg)
        elif typ.startswith("MISSION_") and self.mission is not None:
            ap = msg.get_srcSystem() == link.target_system and msg.get_srcComponent() == link.target_component
            self._mission_out(self.mission.on_message(
                time.monotonic(), msg, ap, f"system {msg.get_srcSystem()} component {msg.get_srcComponent()}"))
        elif typ == "ATTITUDE":          # the autopilot's heading, for the console only
            self.autopilot_yaw = msg.yaw
        elif typ == "ATTITUDE_QUATERNION":
            w, x, y, z = msg.q1, msg.q2, msg.q3, msg.q4
            self.autopilot_yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    def _pending_interval_ack(self, msg):
        text = self.streams.on_ack(self._stream_list(), msg.result)
        if text:
            self._say(4, text)
        return True

    def _is_autopilot(self, msg):
        cfg = self.cfg.link
        if cfg.target_system and msg.get_srcSystem() != cfg.target_system:
            return False
        if cfg.target_component and msg.get_srcComponent() != cfg.target_component:
            return False
        # an autopilot heartbeat: not a GCS (6), not an onboard controller (18), autopilot set
        return msg.type not in (6, 18, 26, 27) and msg.autopilot != 8

    def _bind(self, msg, addr):
        self.link.bind(addr, msg.get_srcSystem(), msg.get_srcComponent())
        self.last_hb_wall = time.monotonic()
        if self.seq is None:
            self.dialect = dialect_for(msg.autopilot).for_position_source(self.cfg.position.source)
            self.seq = Sequencer(self.dialect, self.cfg, self.waypoints, land=self.land, dry_run=self.dry_run,
                                 accel_budget=config_mod.planner_accel_budget(self.cfg))
            if self.mission_source == "autopilot":
                from .mission_protocol import AutopilotMission
                self.mission = AutopilotMission(skip_home=self.dialect.name == "ardupilot", fence=self.fence,
                                                takeoff_alt_m=self.cfg.reference.takeoff_altitude_m)
                self.seq.mission_wait = self.mission.wait_text
            if self._home_why() and not self.home_sel.decided:
                self.seq.extra_wait = self.home_sel.waiting(self._home_why(), self.now())
        self._say(6, f"autopilot heartbeat from system {msg.get_srcSystem()} component "
                     f"{msg.get_srcComponent()} at {addr or self.url}: dialect {self.dialect.name}; link bound")
        self.link.heartbeat()
        self.streams.restart()
        self._request_streams()

    # ---------------------------------------------------------------- --mission autopilot (mission_protocol.py)
    def _mission_tick(self):
        m, s = self.mission, self.seq
        if m is None or not self.link.bound:
            return
        home = None if self.home_sel.home is None else self.home_sel.home.geo
        # the vehicle stands on its home before take-off; the global source's frame is about it
        local = (0.0, 0.0, 0.0) if self.cfg.position.source == "global" else self.p
        self._mission_out(m.tick(time.monotonic(), home, local, vt=self.now()))
        s.mission_wait = m.wait_text
        self._mission_out(m.progress(time.monotonic(), s.phase.value, s.tracker))

    def _mission_out(self, out):
        """Send, say and decide what the mission side asks (``mission_protocol.MissionOut``)."""
        link, mav = self.link, self.link.mav
        ts, tc = link.target_system or 0, link.target_component or 0
        encode = {"request_list": lambda x: mav.mission_request_list_encode(ts, tc, 0),
                  "request_int": lambda x: mav.mission_request_int_encode(ts, tc, x.seq, 0),
                  "ack": lambda x: mav.mission_ack_encode(ts, tc, x.result, 0),
                  # broadcasts: the autopilot forwards them to the GCS
                  "current": lambda x: mav.mission_current_encode(x.seq, x.total, 3, 0),
                  "reached": lambda x: mav.mission_item_reached_encode(x.seq)}
        for x in out.sends:
            link.send(encode[x.kind](x))
        for sev, text, gcs in out.notes:
            self._say(sev, text, gcs=gcs)
        if out.plan is not None:
            self.seq.set_waypoints(out.plan.waypoints, land=out.plan.land)
            self._meta["waypoints"] = [w.__dict__ for w in self.seq.waypoints]
        if out.error:
            self.seq.refuse(4, out.error)

    def _on_gcs_target(self, msg):
        if msg.target_system != self.cfg.link.system_id or msg.target_component not in (0, self.cfg.link.component_id):
            return
        if msg.coordinate_frame != 1 or (msg.type_mask & 0x7):
            self.counters["gcs_target_ignored"] += 1
            return
        p = (msg.x, msg.y, msg.z)
        if not all(math.isfinite(x) for x in p):
            self.counters["gcs_target_nonfinite"] += 1
            return
        if not self.seq.set_goal(p):
            self._say(5, "GCS target ignored: not in the mission or hold phase")

    def _on_global(self, msg):
        self.home_sel.on_global(self.now(), msg.lat, msg.lon, msg.alt)
        self._home_progress()
        h = self.home_geo
        if self.cfg.position.source != "global" or h is None:
            return   # no NED origin before a valid home (home.py): no position, so no arming
        if msg.lat == 0 and msg.lon == 0:
            self.counters["global_position_at_0_0"] += 1
            return
        import pymap3d
        lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
        n, e, d = pymap3d.geodetic2ned(lat, lon, alt, h[0], h[1], h[2])
        self._on_position(msg.time_boot_ms * 1e-3, (n, e, d), (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01))

    # ---------------------------------------------------------------- home (home.py decides)
    def _home_why(self) -> str:
        """What the home is needed for ("" when the configuration gives everything)."""
        why = []
        if not self.cfg.magfield.vector:
            why.append("for the World Magnetic Model r1")
        if self.cfg.position.source == "global":
            why.append('for the NED origin of position.source = "global"')
        if self.mission_source == "autopilot":
            why.append("for the mission's geodetic positions")
        if self.gps is not None:
            return ""   # the raw GPS's own origin is the home (_on_gps_fix): nothing is asked
        return " and ".join(why)

    def _home_progress(self):
        """Let the selector decide the fallback (time passes) and keep the wait note current."""
        if self.home_sel.decided or not self._home_why():
            return
        s = self.seq
        ready = s is not None and s.imu_seen and (s.p is not None or self.cfg.position.source == "global")
        if self.home_sel.update(self.now(), ready):
            self._home_known()
        elif s is not None:
            s.extra_wait = self.home_sel.waiting(self._home_why(), self.now())

    def _request_home(self):
        """MAV_CMD_REQUEST_MESSAGE(HOME_POSITION) once a second until a home is decided: PX4
        answers at once (and streams it); ArduPilot accepts it but sends nothing before its home
        is set, then sends it by itself (docs/ardupilot.md)."""
        if self.home_sel.decided or not self._home_why() or self.dialect is None or not self.link.bound:
            return
        w = time.monotonic()
        if self._home_req_wall is not None and w - self._home_req_wall < 1.0:
            return
        self._home_req_wall = w
        c = self.dialect.cmd_request_message(242)
        self.link.command_long(c.command, c.params)

    def _home_known(self):
        h = self.home_sel.home
        if self.seq is not None and self.seq.extra_wait:
            self.seq.extra_wait = ""
        if self.r1 is None:
            self.r1 = self._resolve_r1()
            self.r1_source = f"World Magnetic Model at {h.where}"
            self._say(6, f"r1 from the {self.r1_source}: N {self.r1[0]:.4f} E {self.r1[1]:.4f} "
                         f"D {self.r1[2]:.4f} gauss", gcs=True)
        else:
            self._say(6, f"home from {h.where}; r1 from the {self.r1_source}", gcs=True)
        if hasattr(self, "_meta"):
            self._meta["home"] = h.as_dict()
            self._record_r1(force=True)

    # ---------------------------------------------------------------- the raw GPS (gps_position.py)
    def _on_gps_fix(self, msg):
        """One GPS_RAW_INT with position.source = "gps": placed on the IMU clock at its arrival
        (the source subtracts the receiver's latency), gated, and the origin taken from it."""
        if self.step.last_us is None:
            return      # no IMU clock yet to place it on
        t = self.step.last_us * 1e-6
        fix = decode_gps_raw(t, msg.fix_type, msg.lat, msg.lon, msg.alt, msg.eph, msg.vel, msg.cog,
                             msg.satellites_visible, getattr(msg, "h_acc", 0) or 0, msg.time_usec)
        had_origin = self.gps.origin is not None
        used_before = self.gps.counters["used"]
        self.gps.on_fix(fix)
        self.pos_rate.add(t)
        if self.gps.counters["used"] > used_before or (not had_origin and self.gps.origin is not None):
            self.last_pos_t = self.now()
        if not had_origin and self.gps.origin is not None:
            lat, lon, alt = self.gps.origin
            self.home_sel.home = self.home_sel.home or Home(lat, lon, alt, "GPS_RAW_INT", self.gps.origin_text())
            self._say(6, f"position source: GPS_RAW_INT and the barometer, no autopilot estimate; origin "
                         f"{self.gps.origin_text()}", gcs=True)
            self._home_known()
            if self.seq is not None and self.gps.scatter_m:
                self.seq.on_position_accuracy(self.gps.scatter_m)
        elif self.seq is not None and self.seq.phase is Phase.WAIT_ESTIMATE and self.gps.why:
            self.seq.extra_wait = self.gps.why
        if abs(self.gps.alt_disagreement) > self.gps.ALT_CHECK_WARN_M and not self.counters["baro_gps_warned"]:
            self.counters["baro_gps_warned"] += 1
            self._say(4, f"WARNING: the barometer's height and the GPS's disagree by "
                         f"{self.gps.alt_disagreement:+.1f} m (low-passed over "
                         f"{self.gps.ALT_CHECK_TAU_S:g} s): the height flown is the barometer's", gcs=True)
        if self.seq is not None and self.seq.commanding:
            self._check_safety()

    def _on_gps_imu(self, tus, acc, fu, msg):
        """The IMU sample's part of the raw-GPS source: accelerometer and barometer in, then the
        p, v the law flies on this sample (carried forward from the last fix)."""
        # the raw pressure, not pressure_alt: ArduPilot's pressure_alt jumps by the field
        # elevation (488 m on its SITL) once its EKF sets an origin, an estimator's doing
        baro = None
        if fu & ABS_PRESSURE_BIT and math.isfinite(msg.abs_pressure) and msg.abs_pressure > 0:
            baro = pressure_altitude(pressure_hpa(msg.abs_pressure))
        elif fu & PRESSURE_ALT_BIT and math.isfinite(msg.pressure_alt):
            baro = float(msg.pressure_alt)
        t = tus * 1e-6
        # the prediction integrates R_d^T b2 only in free flight: on the ground (or touching it)
        # b2 carries the ground's reaction, not an acceleration
        seq = self.seq
        flying = seq is not None and seq.setpoints == "control" and seq.airborne and self.step.contact_s == 0.0
        cmd = self.last_cmd if flying else None
        self.gps.on_imu(t, acc, baro, None if cmd is None else cmd.q_d)
        smp = self.gps.sample(t)
        if smp is None:
            return
        if self.seq is not None and self.seq.phase is Phase.WAIT_ESTIMATE and self.seq.extra_wait \
                and not self.gps.why:
            self.seq.extra_wait = ""
        self.p, self.v = smp.p, smp.v
        self.v_est = smp.v
        if self.seq is not None:
            self.seq.on_position(self.now(), smp.p, smp.v)

    def _on_position(self, t_s, p, v):
        if not all(math.isfinite(x) for x in (*p, *v)):
            if self.seq is not None and self.seq.commanding:
                self.non_finite = "position"
            self.counters["nonfinite_position"] += 1
            return
        t = self.clock.align("pos", t_s, self.monotonic())
        self.pos_rate.add(t_s)
        self.pos_check.update(t_s, p, v)
        self.v_est = v
        v = self.vel_blend.update(t_s, p, v)
        self.p, self.v = p, v
        self.last_pos_t = self.now()
        if self.seq is not None:
            self.seq.on_position(t, p, v)
            if self.seq.commanding:
                # the IMU watchdog at this sample's time, not at the end of its batch: a backlog
                # read at once would otherwise notice a dead IMU stream as late as the batch ends
                self._check_safety()

    def _on_imu(self, msg, t_ns):
        """The shell around ``ControlStep.sample``: decode, check, step, send, record."""
        fu = msg.fields_updated
        if not fu & ACC_BITS:
            return
        tus = int(msg.time_usec)
        acc = (msg.xacc, msg.yacc, msg.zacc)
        mag = (msg.xmag, msg.ymag, msg.zmag)
        if not all(math.isfinite(x) for x in acc) or (fu & MAG_BITS and not all(math.isfinite(x) for x in mag)):
            if self.seq.commanding:
                self.non_finite = "IMU"
            self.counters["nonfinite_imu"] += 1
            return
        seq = self.seq
        prev = self.step.last_us
        mode = seq.setpoints
        if self.gps is not None and (prev is None or tus > prev):
            self._on_gps_imu(tus, acc, fu, msg)
        r = self.step.sample(ImuReading(tus, acc, mag if fu & MAG_BITS else None), mode=mode,
                             p=self.p, v=self.v, reference=seq.step_reference,
                             airborne=seq.airborne, integrate=seq.integrating)
        kind = r.kind
        if kind in ("repeat", "reboot"):
            self.counters["imu_backwards"] += 1
            if self.counters["imu_backwards"] <= 5:
                self._say(4, f"IMU time_usec went backwards or repeated ({prev} -> {tus}): sample skipped")
            if kind == "reboot":   # the autopilot restarted: restart the vehicle clock too
                self.clock.forget("imu", "pos")
                self.pos_check.reset()
                self.vel_blend.reset()
                if seq.commanding:
                    self.rebooted = True
                    self._check_safety()
            return
        self.clock.align("imu", tus * 1e-6, self.monotonic())
        self.imu_rate.add(tus * 1e-6)
        self.streams.on_imu(self.now())
        self.last_imu_t = self.now()
        seq.on_imu(self.last_imu_t)
        seq.ground_contact_s = self.step.contact_s
        for sev, text in r.notes:
            self._say(sev, text, gcs=True)
        if kind == "gap":
            self.counters["imu_gaps"] += 1
            self._say(4, f"IMU gap of {r.dt * 1e3:.0f} ms: no step over it")
            return
        if kind == "rejected":
            self.bad_samples += 1
            self.counters["rejected_samples"] += 1
            if self.bad_samples <= 3:
                self._say(4, f"sample rejected: {r.error}")
            return
        if kind == "nonfinite_command":
            self.non_finite = "command"
            return
        if kind == "liftoff":
            self._liftoff_progress()
        if not r.send:
            return
        tb_ms = tus // 1000
        sent = []
        if self._superseded:
            self.counters["superseded_setpoints"] += 1
        else:
            self._capture = sent if (self._step_api and r.cmd is not None) else None
            try:
                self.link.attitude_target(tb_ms, r.rates, r.thrust)
            finally:
                self._capture = None
        self.last_thrust = r.thrust
        if r.cmd is None:
            return
        t_out = time.time_ns()
        self.bad_samples = 0
        cmd, ref = r.cmd, r.ref
        self.last_cmd = cmd
        est = self.step.estimator
        goal, phase, t_v = seq.goal, seq.phase.value, self._vnow()
        extra = {"p": self.p, "v": self.v, "v_est": self.v_est, "b1": self.step.b1, "b2": acc,
                 "p_ref": ref.p, "v_ref": ref.v, "a_ref": ref.a, "j_ref": ref.j, "target": goal, "thrust": r.thrust,
                 "chi_ref": ref.chi, "chi_dot_ref": ref.chi_dot, "heading_goal": seq.heading_goal,
                 "sat_thrust": r.sat_thrust, "sat_rate": r.sat_rate, "imu_time_usec": tus,
                 "latency": (t_out - t_ns) * 1e-9, "phase": phase, "integrate": r.integrated,
                 "hover_thrust": est.hover_thrust, "thrust_map_rel_std": est.rel_std,
                 "a_delta": r.a_delta, "drag_c": self.step.disturbance.c, "dist_b": self.step.disturbance.b}
        self.settling.update(t_v, self.p, goal, phase)   # what /controller/state records
        if self._step_api:
            # one enqueue for the IMU sample, the setpoint and the controller state
            self.rec.control_step(msg, sent[0] if sent else None, cmd, extra, t_ns, t_out, t_v)
            self._imu_recorded = True
        else:
            extra["cmd"] = cmd
            self.rec.controller_state(extra, t_ns, t_v)

    def _liftoff_progress(self):
        ramp = self.step.ramp
        if ramp is None or self.seq.phase is not Phase.LIFTOFF:
            return
        if ramp.state is LiftoffState.LIFTED:
            est = self.step.estimator
            self._say(6, f"lift-off seen at thrust {ramp.liftoff_thrust:.2f} after {ramp.t:.1f} s: "
                         f"hover about {est.hover_thrust:.2f} (prior {ramp.hover_prior:.2f})", gcs=True)
            self.seq.on_liftoff(self.now(), self.p, self.v)
            self._apply(self.seq.tick(self.now()))
        elif ramp.state is LiftoffState.FAILED:
            self.seq.on_liftoff_failed(self.now(), ramp.reason)
            self._apply(self.seq.tick(self.now()))

    # ---------------------------------------------------------------- end
    def _finish_summary(self):
        s = self.seq
        windows = self.settling.windows()
        settled = settling_summary(windows)   # the definition review uses (settling.py)
        self.summary = {
            "exit_code": self.exit_code,
            "phase": s.phase.value if s else "no autopilot",
            "reason": s.reason if s else "",
            "duration_s": self.clock.duration(self.monotonic()),
            "settle_times_s": settled["settle_times_s"],
            "final_position": self.p,
            "final_error_m": settled["final_error_m"],
            "targets": [dataclasses.asdict(w) for w in windows],
            "log": getattr(self.rec, "path", None),
            "steps": self.step.steps,
            "thrust_saturations": self.step.saturations,
            "rate_clips": self.step.rate_clips,
            "warnings": list(s.warnings) if s else [],
            "mission": None if self.mission is None else self.mission.summary(),
            "hold_radius_m": s.hold_radius if s else None,
            "hover_thrust": {"prior": self.step.estimator.prior.hover_thrust,
                             "prior_source": self.step.estimator.prior_source,
                             "learned": self.step.estimator.hover_thrust if self.cfg.thrust.learn else None,
                             "converged": self.step.estimator.converged},
            "disturbance": self.step.disturbance.summary(),
            "r1_source": self.r1_source,
            "position_source": self._position_source_text(),
            "failsafe_action": self.safety.action.value,   # "land" with position.source = "gps"
            "gps": None if self.gps is None else {
                "origin": self.gps.origin, "scatter_m": self.gps.scatter_m, "latency_s": self.gps.latency,
                "counters": dict(self.gps.counters), "why": self.gps.why,
                "baro_minus_gps_height_m": self.gps.alt_disagreement},
            "home": None if self.home_sel.home is None else self.home_sel.home.as_dict(),
            "failsafe": self.failsafe_reaction,
            "failsafe_t": self.failsafe_t,
            "watchdog_max_age_s": dict(self.watchdog_max_age),
            "link": dict(self.link.stats) if self.link else {},
            "counters": dict(self.counters),
            "recorder_dropped": getattr(self.rec, "dropped", 0),
        }
        if s is not None:
            msg = f"end: {s.phase.value}" + (f" ({s.reason})" if s.reason else "") + f", exit {self.exit_code}"
            self.console.put(msg)


    def _position_source_text(self) -> str:
        src = self.cfg.position.source
        return {"local": "LOCAL_POSITION_NED (the autopilot's estimate)",
                "global": "GLOBAL_POSITION_INT (the autopilot's estimate)",
                "gps": "GPS_RAW_INT and the barometer (no autopilot estimate)"}.get(src, src)

    def _record_summary(self):
        """The end-of-flight summary into the log (metadata "summary"), so a review can show
        (and tests check) that it computes the same settling and final error from the log."""
        keys = ("exit_code", "phase", "reason", "duration_s", "settle_times_s", "final_error_m",
                "steps", "recorder_dropped")
        try:
            self.rec.metadata("summary", {k: self.summary.get(k) for k in keys})
        except Exception:  # noqa: BLE001 - the summary in the log is a nicety; never fail the exit
            pass


def run_daemon(cfg, url, waypoints, **kwargs) -> tuple[int, dict]:
    d = Daemon(cfg, url, waypoints, **kwargs)
    code = asyncio.run(d.run())
    return code, d.summary
