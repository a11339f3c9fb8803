"""The daemon's shell: the link's socket, the asyncio tasks, the signals and the console.  The
program's state is in pure rooms (``flight_rooms.FlightRooms`` holds them; ``intake`` says what
each message means); a room returns ``effects``, which the shell carries out (``_perform``):
it says, sends and records, and it reads the clocks.

Control path (``_on_readable`` -> ``_on_imu``): the link's fd is registered with
``loop.add_reader``; every fresh HIGHRES_IMU sample runs one controller step with the latest
position/velocity and sends SET_ATTITUDE_TARGET at once, with ``time_boot_ms`` set to the IMU
sample's time (for latency pairing).  Nothing on this path waits: the recorder has a bounded
queue of its own and console lines go to a deque printed by another task.  The watchdog clock
``now()`` is the vehicle clock (vehicle_clock.py); link loss is on the wall clock.  In lockstep
the supervision runs on the IMU path, before the setpoint, on a grid of vehicle time.  The
recorder gets both clocks for every item: the wall clock (the MCAP publish_time) and the
vehicle clock (the log_time, ``recording.clock``).
"""
from __future__ import annotations

import asyncio
import datetime
import signal
import time
import traceback

from . import dispatch, flight_metadata, flight_summary, intake
from . import safety as safety_mod
from .autopilot.sequence import Phase
from .config import Config, load_signing_key
from .console import Console
from .flight_rooms import FlightRooms
from .link import Link
from .mission_protocol import encode_send
from .null_recorder import NullRecorder, make_recorder  # noqa: F401 - NullRecorder: tests use it
from .safety import Reason
from .status_line import StatusPacing, snapshot_of, status_line
from .vehicle_clock import SupervisionGrid
from .vehicle_inputs import step_record

SEVERITY_LEVEL = {0: "fatal", 1: "fatal", 2: "error", 3: "error", 4: "warning", 5: "info", 6: "info", 7: "debug"}
EXIT_INTERNAL_ERROR = 70   # EX_SOFTWARE: a bug; the log and the console have the traceback's place
SUPERVISE_PERIOD_S = 0.01  # the supervision's period (wall; vehicle time in lockstep)


def _via(room, *names):
    """Properties reading and setting ``names`` on the room ``room`` (the console and tests use them)."""
    return [property(lambda self, n=n: getattr(getattr(self, room), n),
                     lambda self, x, n=n: setattr(getattr(self, room), n, x)) for n in names]


class Daemon:
    def __init__(self, cfg: Config, url: str, waypoints, *, land=True, dry_run=False,
                 log_dir="logs", console: Console | None = None, recorder=None,
                 status_period_s=1.0, mission_source: str | None = None):
        self.cfg, self.url, self.log_dir = cfg, url, log_dir
        self.rooms = FlightRooms(cfg, list(waypoints), land, dry_run, mission_source)   # the pure state
        self.console = console or Console()
        self._recorder_arg = recorder
        self.status_period_s = status_period_s
        self.monotonic = time.monotonic   # the wall clock now() advances with (a test's own clock)
        self._superseded = False        # this IMU sample has a newer one in the same read
        self._capture = None            # sent messages held back for one control_step record
        self._imu_recorded = False
        self._step_api = False
        self.exit_code = None
        self._stop = None
        self.summary = {}
        self.link: Link | None = None
        self._grid = SupervisionGrid(SUPERVISE_PERIOD_S)   # lockstep: supervised on the vehicle clock
        self._supervise_errors = 0

    (seq, dialect, mission, step, gps, safety, fence, r1, r1_source, home_sel, home, streams, clock, inputs,
     settling, waypoints, land, dry_run, mission_source) = _via(
        "rooms", "seq", "dialect", "mission", "step", "gps", "safety", "fence", "r1", "r1_source", "home_sel",
        "home", "streams", "clock", "inputs", "settling", "waypoints", "land", "dry_run", "mission_source")
    (p, v, v_est, counters, last_imu_t, last_pos_t, last_hb_wall, failsafe_reaction, failsafe_t, watchdog_max_age,
     last_thrust, last_cmd, imu_rate, pos_rate, autopilot_yaw) = _via(
        "inputs", "p", "v", "v_est", "counters", "last_imu_t", "last_pos_t", "last_hb_wall", "failsafe_reaction",
        "failsafe_t", "watchdog_max_age", "last_thrust", "last_cmd", "imu_rate", "pos_rate", "autopilot_yaw")
    home_geo = property(lambda self: None if self.home_sel.home is None else self.home_sel.home.geo,
                        doc="(lat deg, lon deg, alt m) of the decided home, None before")
    b1 = property(lambda self: self.step.b1, doc="the latest fresh magnetometer sample (FRD)")
    last_imu_us = property(lambda self: self.step.last_us, doc="time_usec of the last IMU sample")
    steps = property(lambda self: self.step.steps, doc="control steps run")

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
        self.rooms.r1_from_configured_home(datetime.datetime.now(datetime.timezone.utc))
        self._meta = flight_metadata.initial(cfg, self.url, self.waypoints, land=self.land, dry_run=self.dry_run,
                                             settling=self.settling, home=self.home_sel.home, r1=self.r1,
                                             r1_source=self.r1_source)
        self.rec = self._recorder_arg or make_recorder(self.log_dir, self._meta)
        self.link.on_sent = self._on_sent
        self._step_api = callable(getattr(self.rec, "control_step", None))
        where = self.url
        if self.link.udp_server:
            host, port = self.link.conn.port.getsockname()[:2]
            where = f"{self.url} (bound {host}:{port})"
        for text in flight_metadata.startup_lines(cfg, where, getattr(self.rec, "path", None), self.r1, self.r1_source):
            self._say(6, text)
        loop.add_reader(self.link.fileno(), self._on_readable)
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.request_stop, sig)
            except (ValueError, RuntimeError, NotImplementedError):
                pass
        tasks = [asyncio.create_task(t()) for t in (self._heartbeat_task, self._supervisor_task, self._console_task)]
        started = time.monotonic()
        try:
            while not self._stop.is_set():
                try:
                    await asyncio.wait_for(self._stop.wait(), 0.2)
                except asyncio.TimeoutError:
                    pass
                if self.seq is None and time.monotonic() - started > cfg.link.connect_timeout_s:
                    self._say(3, f"no autopilot heartbeat on {self.url} within {cfg.link.connect_timeout_s:.0f} s")
                    self.exit_code = 5
                    break
        finally:
            for undo in [lambda: loop.remove_reader(self.link.fileno())] + [
                    lambda s=s: loop.remove_signal_handler(s) for s in (signal.SIGINT, signal.SIGTERM)]:
                try:
                    undo()
                except Exception:  # noqa: BLE001
                    pass
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            self._finish_summary()
            try:
                self.rec.metadata("summary", flight_summary.for_log(self.summary))
            except Exception:  # noqa: BLE001 - the summary in the log is a nicety; never fail the exit
                pass
            self.console.flush()
            self.rec.close()
            self.link.close()
        return self.exit_code if self.exit_code is not None else 1

    def _on_sent(self, m):   # the link's hook: every message it sends
        if self._capture is not None:
            self._capture.append(m)     # recorded with its control step (FlightRecorder.control_step)
        else:
            self.rec.mavlink_out(m, time.time_ns(), self._vnow())

    def request_stop(self, sig=None):
        name = {signal.SIGINT: "Ctrl-C", signal.SIGTERM: "SIGTERM"}.get(sig, "stop")
        if self.seq is None or self.seq.phase in (Phase.STOPPING, Phase.FAILSAFE):
            unseen = self.seq is None
            self._say(5 if unseen else 4, f"{name}: stopping (no autopilot seen)" if unseen
                      else f"{name} again: leaving now")
            self.exit_code = 130 if sig == signal.SIGINT or not unseen else 0
            self._stop.set()
            return
        self.seq.request_stop(self.now(), f"{name} received")
        self._tick()

    # ---------------------------------------------------------------- console / GCS
    def _say(self, severity, text, gcs=False):
        self.console.put(text)
        self.rec.event(SEVERITY_LEVEL.get(severity, "info"), text, time.time_ns(), self._vnow()) \
            if hasattr(self, "rec") else None
        if gcs and self.link is not None and self.link.bound:
            self.link.statustext(severity, text)

    def _perform(self, out):
        """Carry out a room's effects (effects.py), in order."""
        for kind, *args in out:
            {"say": self._say, "home_known": self._home_known, "check_safety": self._check_safety,
             "tick": self._tick, "mission": self._mission_out}[kind](*args)

    def _tick(self):
        self._apply(self.seq.tick(self.now()))

    async def _console_task(self):
        pacing = StatusPacing(self.status_period_s, time.monotonic())
        while True:
            await asyncio.sleep(0.05)
            self.console.flush()
            if pacing.due(time.monotonic()) and self.seq is not None \
                    and self.seq.phase is not Phase.WAIT_HEARTBEAT and not self.seq.finished:
                line = self.status_line()
                if pacing.new(line):   # nothing moves (link lost, vehicle silent): say it once
                    self.console.put(line)

    def status_line(self) -> str:
        """One line for the operator (status_line.py says what it shows)."""
        return status_line(snapshot_of(self.rooms, self.now(), getattr(self.rec, "dropped", 0)))

    # ---------------------------------------------------------------- periodic
    async def _heartbeat_task(self):
        period = 1.0 / self.cfg.link.heartbeat_hz
        while True:
            if self.link.bound:
                self.link.heartbeat()
            await asyncio.sleep(period)

    async def _supervisor_task(self):
        while not self._stop.is_set():
            await asyncio.sleep(SUPERVISE_PERIOD_S)
            if self._grid.wall_stands_by(time.monotonic()):
                continue    # lockstep: the IMU path supervises on the vehicle clock
            self._supervise_guarded(drain=True)

    def _supervise_guarded(self, drain: bool):
        try:
            self._supervise(drain)
            self._supervise_errors = 0
        except Exception as exc:  # noqa: BLE001 - report, fail safe, never hang silently
            self._supervise_errors += 1
            where = traceback.extract_tb(exc.__traceback__)[-1]
            self._say(2, f"internal error: {exc!r} at {where.filename.rsplit('/', 1)[-1]}:{where.lineno}")
            if self.seq is not None and self.seq.commanding:
                self.seq.failsafe(self.now(), safety_mod.Decision(Reason.NON_FINITE, self.safety.action,
                                                                  f"internal error {exc!r}"))
                try:
                    self._tick()   # the hold/land command goes out
                except Exception:  # noqa: BLE001
                    pass
            if self._supervise_errors >= 3 or self.seq is None or not self.seq.commanding:
                # nothing sensible is left to supervise: end, with the error as the reason
                self.exit_code = EXIT_INTERNAL_ERROR
                self._stop.set()

    def _supervise(self, drain: bool = True):
        if self.seq is None:
            return
        if drain:   # what waits on the link is read before a watchdog judges it: after a stall the timer
            self._drain_link()  # can run before the reader (docs/failsafes.md, "Stream gaps on the real stacks")
        self._check_safety()
        self._request_streams()
        if self.dialect is not None and self.link.bound and self.home.request_due(self.home_sel, time.monotonic()):
            c = self.dialect.cmd_request_message(242)     # HOME_POSITION (home_watch.py)
            self.link.command_long(c.command, c.params)
        self._perform(self.home.progress(self.home_sel, self.seq, self.now()))
        self._mission_tick()
        self._tick()
        for sev, text, gcs in self.streams.rate_check(self.now(), self.rooms.rate_rows(), self.cfg.streams.rate_tolerance):
            self._say(sev, text, gcs=gcs)
        if self.seq.finished and not self._stop.is_set():
            self.exit_code = self.seq.exit_code
            self._stop.set()

    def _drain_link(self):
        """Process what is already readable on the link (never blocks; a read takes at most
        1000 messages, so a long backlog takes a few); False when nothing was waiting."""
        n = 0
        while n < 5 and self.link.readable_now():
            n += 1
            self._on_readable()
        if n:
            self.counters["supervisor_drains"] += 1
        return n > 0

    def _request_streams(self):
        if self.dialect is None or not self.link.bound:
            return
        send, warning = self.streams.due(self.rooms.stream_list(), time.monotonic())
        if warning:
            self._say(4, warning, gcs=True)
        for mid, hz in send:
            c = self.dialect.cmd_interval(mid, hz)
            self.link.command_long(c.command, c.params)

    def _check_safety(self):
        d, now = intake.check_safety(self.rooms, self.monotonic(), time.monotonic())
        if d is not None:
            if d.action is safety_mod.Action.RECONNECT:
                self.link.reopen()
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
        self.rooms.start_controller()
        self._record_r1()

    def _record_r1(self, force=False):
        """The r1 used, its source and the home into the log's metadata (flight_metadata.py)."""
        started = getattr(self.rec, "started", None)
        full = flight_metadata.with_r1(self._meta, self.r1, self.r1_source, force=force, started=started)
        if full is not None:
            if started is not None:
                full["versions"] = flight_metadata.versions()
            self.rec.metadata("vtol-offboard", full)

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
        last_imu = max((i for i, (m, _a) in enumerate(msgs) if m.get_type() == "HIGHRES_IMU"), default=-1)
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
        typ = msg.get_type()
        if not self.link.bound:
            if typ != "HEARTBEAT" or not dispatch.is_autopilot(msg, self.cfg.link.target_system,
                                                               self.cfg.link.target_component):
                self.counters["ignored_before_bind"] += 1
                return
            self._bind(msg, addr)
        if not self.link.accept(msg):
            return
        if typ == "HIGHRES_IMU":
            if self.cfg.link.lockstep and not self._superseded and self.step.last_us is not None \
                    and self._grid.due(self.now(), time.monotonic()):
                # before the setpoint: its commands reach the simulator ahead of the step they
                # wait on, so their answers come before the next sample, in every run
                self._supervise_guarded(drain=False)
            self._imu_recorded = False
            try:
                self._on_imu(msg, t_ns)
            finally:
                if not self._imu_recorded:
                    self.rec.mavlink_in(msg, t_ns, self._vnow())
            return
        self.rec.mavlink_in(msg, t_ns, self._vnow())
        name = dispatch.route(typ, position_source=self.cfg.position.source, raw_gps=self.gps is not None,
                              home_needed=bool(self.home.why), mission=self.mission is not None)
        if name is not None:
            self._perform(intake.HANDLERS[name](self.rooms, msg, self.monotonic(), time.monotonic(), self.link))

    def _on_global(self, msg):
        self._perform(intake.global_position(self.rooms, msg, self.monotonic(), time.monotonic(), None))

    def _bind(self, msg, addr):
        self.link.bind(addr, msg.get_srcSystem(), msg.get_srcComponent())
        self.inputs.last_hb_wall = time.monotonic()
        self.rooms.bind(msg.autopilot, self.now())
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
        # the vehicle stands on its home before take-off; the global source's frame is about it
        local = (0.0, 0.0, 0.0) if self.cfg.position.source == "global" else self.p
        self._mission_out(m.tick(time.monotonic(), self.home_geo, local, vt=self.now()))
        s.mission_wait = m.wait_text
        self._mission_out(m.progress(time.monotonic(), s.phase.value, s.tracker))

    def _mission_out(self, out):
        """Send, say and decide what the mission side asks (``mission_protocol.MissionOut``)."""
        for x in out.sends:
            self.link.send(encode_send(self.link.mav, self.link.target_system, self.link.target_component, x))
        for sev, text, gcs in out.notes:
            self._say(sev, text, gcs=gcs)
        self.rooms.mission_decided(out)
        if out.plan is not None:
            self._meta["waypoints"] = [w.__dict__ for w in self.seq.waypoints]

    def _home_known(self):
        self._perform(intake.home_known(self.rooms, datetime.datetime.now(datetime.timezone.utc)))
        if hasattr(self, "_meta"):
            self._meta["home"] = self.home_sel.home.as_dict()
            self._record_r1(force=True)

    # ---------------------------------------------------------------- the control path
    def _on_imu(self, msg, t_ns):
        """The shell around ``intake.imu`` (decode, step: pure): send, record."""
        rooms = self.rooms
        out, r, imu = intake.imu(rooms, msg, self.monotonic())
        self._perform(out)
        if r is None:
            return
        tus = imu.time_usec
        sent = []
        if self._superseded:
            rooms.inputs.counters["superseded_setpoints"] += 1
        else:
            self._capture = sent if (self._step_api and r.cmd is not None) else None
            try:
                self.link.attitude_target(tus // 1000, r.rates, r.thrust)
            finally:
                self._capture = None
        rooms.inputs.on_sent(r)
        if r.cmd is None:
            return
        t_out = time.time_ns()
        t_v = self._vnow()
        extra = step_record(rooms.inputs, rooms.step, rooms.seq, r, imu.acc, tus, (t_out - t_ns) * 1e-9)
        rooms.settling.update(t_v, extra["p"], extra["target"], extra["phase"])   # what /controller/state records
        if self._step_api:
            # one enqueue for the IMU sample, the setpoint and the controller state
            self.rec.control_step(msg, sent[0] if sent else None, r.cmd, extra, t_ns, t_out, t_v)
            self._imu_recorded = True
        else:
            extra["cmd"] = r.cmd
            self.rec.controller_state(extra, t_ns, t_v)

    def _finish_summary(self):
        self.summary = flight_summary.summary(flight_summary.parts_of(
            self.rooms, self.exit_code, self.clock.duration(self.monotonic()), link_stats=self.link.stats if self.link
            else {}, log=getattr(self.rec, "path", None), recorder_dropped=getattr(self.rec, "dropped", 0)))
        line = flight_summary.end_line(self.seq, self.exit_code)
        if line is not None:
            self.console.put(line)


def run_daemon(cfg, url, waypoints, **kwargs) -> tuple[int, dict]:
    d = Daemon(cfg, url, waypoints, **kwargs)
    code = asyncio.run(d.run())
    return code, d.summary
