"""``FlightRecorder``: every MAVLink message in and out and every controller step, to MCAP + tlog.

The contract (``docs/interfaces.md``, section Recorder)::

    rec = FlightRecorder(log_dir, metadata={...})   # <log_dir>/flight-<stamp>.mcap and .tlog
    rec.path                                        # the .mcap path
    rec.mavlink_in(msg, t_ns, vehicle_s) / rec.mavlink_out(msg, t_ns, vehicle_s)
                                                    # pymavlink messages, raw bytes kept
    rec.controller_state(fields: dict, t_ns, vehicle_s)
    rec.control_step(imu_msg, out_msg, cmd, extra_fields, t_ns, t_out_ns, vehicle_s)
    rec.event(level: str, text: str, t_ns, vehicle_s)   # foxglove.Log
    rec.dropped                                     # messages dropped by the bounded queue
    rec.close()                                     # idempotent; file complete afterwards

The caller side does one thing: append ``(kind, object, t_ns, vehicle_s)`` to a bounded deque (a
few hundred ns, no lock, no syscall).  A full queue drops the item and counts it in ``dropped``;
nothing ever waits.  A writer thread serialises (JSON, schemas, raw bytes, derived Foxglove
messages), writes the MCAP and the tlog, and closes a chunk at least every ``flush_interval``
seconds (default 0.5 s), so a crash loses at most that much; ``vtol-offboard review --recover``
rebuilds the index of a file that lost its summary.  The objects handed over (messages, the
fields dict) must not be mutated afterwards: they are read later, by the writer thread.

Two times per item:

- ``t_ns``: the wall clock, ns since the Unix epoch (``time.time_ns()``), when the message was
  received / sent or the step ran.  Written as the MCAP **publish_time**.  Omitted, it is taken
  at the call.
- ``vehicle_s``: the vehicle's clock at that moment, in seconds (any origin, monotone; the
  daemon passes ``Daemon.now()``, the sensor clock aligned across streams: in lockstep the
  simulated clock), or None when the caller has no vehicle time yet.  The MCAP **log_time** is
  this clock as an epoch (``clock.LogClock``, applied by the writer thread in record order):
  the wall time of the first item that carried a vehicle time, plus the vehicle seconds since
  that item.  Before that first vehicle time, log_time is the wall time; log_time never
  decreases.  A caller that never passes ``vehicle_s`` gets log_time = publish_time = ``t_ns``.
  So a lockstep flight plays (Foxglove, PlotJuggler, ``review``) at the vehicle's pace, not at
  the machine's; the tlog's timestamps and the Foxglove messages' own timestamps are the
  log_time too.  The vehicle's raw clocks stay in the message fields (time_usec, time_boot_ms).

Channels written (all JSON with a JSON Schema, except the raw ones):

    /mavlink/in/<NAME>, /mavlink/out/<NAME>   the message's fields (pymavlink ``to_dict``)
    /mavlink/raw/in, /mavlink/raw/out         packets as on the wire, message_encoding "mavlink"
    /controller/state                         one message per step (schemas.CONTROLLER_STATE_FIELDS)
    /vehicle/pose, /vehicle/reference         foxglove.PoseInFrame, frame "ned"
    /tf                                       foxglove.FrameTransform world->ned, ned->base_link
    /vehicle/fix, /vehicle/gps                foxglove.LocationFix (GLOBAL_POSITION_INT, GPS_RAW_INT)
    /log                                      foxglove.Log: STATUSTEXT both ways and ``event``s

Metadata records: "vtol-offboard" (the metadata given, plus versions and start time),
"vehicle" (identity from the autopilot's HEARTBEAT / AUTOPILOT_VERSION, when seen) and
"recorder" (message counts, drops, errors; written by ``close``).

Conventions the review relies on: ``event("info", "phase: takeoff", t)`` (or ``phase(name, t)``)
marks flight phases; events at level "error"/"fatal", or whose text names a failsafe, are listed
as failsafes.
"""
from __future__ import annotations

import atexit
import collections
import datetime as _dt
import json
import math
import os
import platform
import threading
import time
import weakref

from . import foxglove as fx
from ._fastmcap import fast_add_record
from .clock import LogClock
from .schemas import controller_state_schema, encode_json, encode_state, mavlink_encoder, mavlink_schema
from .tlog import TlogWriter

_IN, _OUT, _STATE, _EVENT, _META, _SYNC, _STEP = range(7)
_TIMED = (True, True, True, True, False, False, True)   # kinds that get a log_time
_DIRECTIONS = ("in", "out")
# received messages from which the writer derives more (Foxglove pose, fix, vehicle identity)
_DERIVED_IN = frozenset({"ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED", "HIL_STATE_QUATERNION",
                         "GLOBAL_POSITION_INT", "GPS_RAW_INT", "HEARTBEAT", "AUTOPILOT_VERSION"})
_CMD_FIELDS = (("mu_d", "mu_d"), ("u_t", "thrust"), ("omega", "body_rate"), ("q_d", "q_d"),
               ("v_hat", "v_hat"), ("v_tilde", "v_tilde"), ("beta", "beta"), ("e_p", "e_p"), ("dt", "dt"),
               ("e_v", "e_v"), ("zeta", "zeta"), ("mu_i", "mu_i"))
_NON_VEHICLE_TYPES = {6, 18, 26, 27}  # GCS, ONBOARD_CONTROLLER, GIMBAL, ADSB
_MAV_AUTOPILOT_INVALID = 8


def _versions() -> dict:
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("vtol_offboard", "pymavlink", "mcap", "numpy"):
        try:
            from importlib.metadata import version

            dist = {"vtol_offboard": "vtol-offboard"}.get(name, name)
            out[name] = version(dist)
        except Exception:  # noqa: BLE001 - a missing version is not worth failing a flight
            out[name] = "unknown"
    return out


def _meta_str(value) -> str:
    """A metadata value: MCAP metadata maps str -> str, so anything else is JSON-encoded."""
    return value if isinstance(value, str) else encode_json(value).decode()


def _unique_path(log_dir: str, stem: str) -> str:
    path = os.path.join(log_dir, stem + ".mcap")
    i = 1
    while os.path.exists(path) or os.path.exists(path[:-5] + ".tlog"):
        path = os.path.join(log_dir, f"{stem}-{i}.mcap")
        i += 1
    return path


def _euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


class FlightRecorder:
    """Records a flight to ``<log_dir>/flight-<UTC stamp>.mcap`` and ``.tlog``; see module doc.

    Keyword options: ``name`` (file stem instead of ``flight-<stamp>``), ``queue_size`` (items
    the bounded queue holds, default 200 000, i.e. seconds of a fast link), ``flush_interval``
    (s, default 0.5), ``chunk_size`` (bytes, default 1 MiB), ``compression`` ("zstd", "lz4",
    "none"), ``tlog`` (write the .tlog, default True).
    """

    def __init__(self, log_dir, metadata: dict | None = None, *, name: str | None = None,
                 queue_size: int = 200_000, flush_interval: float = 0.5,
                 chunk_size: int = 1024 * 1024, compression: str = "zstd", tlog: bool = True):
        from mcap.writer import CompressionType, Writer

        if not flush_interval > 0 or flush_interval > 1.0:
            raise ValueError(f"flush_interval must be in (0, 1] s (a crash loses at most that), "
                             f"got {flush_interval!r}")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}.get(str(compression).lower())
        if comp is None:
            raise ValueError(f"compression must be zstd, lz4 or none, got {compression!r}")
        log_dir = os.fspath(log_dir)
        os.makedirs(log_dir, exist_ok=True)
        self.started = _dt.datetime.now(_dt.timezone.utc)
        stem = name or "flight-" + self.started.strftime("%Y%m%d-%H%M%S")
        self.path = _unique_path(log_dir, stem)
        self.tlog_path = self.path[:-5] + ".tlog"
        self.flush_interval = float(flush_interval)
        self.dropped = 0
        self.errors = 0
        self.last_error: str | None = None
        self.written = 0          # messages added to the MCAP
        self.flushed = 0          # messages in complete chunks on disk (survive a SIGKILL)
        self._cap = int(queue_size)
        self._q: collections.deque = collections.deque()
        self._closing = False
        self._closed = False
        self._close_lock = threading.Lock()

        self._file = open(self.path, "wb")
        self._w = Writer(self._file, chunk_size=chunk_size, compression=comp)
        self._w.start(profile="", library="vtol-offboard recording (mcap python)")
        self._tlog = TlogWriter(self.tlog_path) if tlog else None
        meta = {k: _meta_str(v) for k, v in (metadata or {}).items()}
        meta.setdefault("versions", json.dumps(_versions()))
        meta["start_time_utc"] = self.started.isoformat()
        meta["nonfinite_floats"] = "null"
        self._w.add_metadata("vtol-offboard", meta)
        self._file.flush()
        self._add_record = fast_add_record(self._w)
        self._tlog_write = self._tlog.stamped_writer() if self._tlog is not None else None

        self._schemas: dict[str, int] = {}
        self._channels: dict = {}
        self._mav_cache: tuple[dict, dict] = ({}, {})   # per direction: class -> channels, encoder
        self._json_counts: collections.Counter = collections.Counter()  # cid -> messages
        self._att = (1.0, 0.0, 0.0, 0.0)
        self._truth_att: tuple | None = None
        self._last_ref_pose_ns = 0
        self._last_world_tf_ns = -10 ** 18
        self._vehicle: dict | None = None
        self._state_cid: int | None = None
        self.clock = LogClock()   # log_time from (wall, vehicle) times; the writer thread's only

        self._thread = threading.Thread(target=self._run, name="flight-recorder", daemon=True)
        self._thread.start()
        ref = weakref.ref(self)
        atexit.register(lambda: ref() is not None and ref().close())

    # ---- caller side: append and return ------------------------------------------------------

    def mavlink_in(self, msg, t_ns: int | None = None, vehicle_s: float | None = None) -> None:
        """A message received from the link (a pymavlink message; its raw bytes are kept)."""
        if len(self._q) < self._cap:
            self._q.append((_IN, msg, time.time_ns() if t_ns is None else t_ns, vehicle_s))
        else:
            self.dropped += 1

    def mavlink_out(self, msg, t_ns: int | None = None, vehicle_s: float | None = None) -> None:
        """A message sent on the link (pack it before, e.g. ``mav.send(msg)``, to keep its bytes)."""
        if len(self._q) < self._cap:
            self._q.append((_OUT, msg, time.time_ns() if t_ns is None else t_ns, vehicle_s))
        else:
            self.dropped += 1

    def controller_state(self, fields: dict, t_ns: int | None = None, vehicle_s: float | None = None) -> None:
        """One controller step.  Keys: see ``schemas.CONTROLLER_STATE_FIELDS``; a ControlCommand
        under key ``"cmd"`` is expanded by the writer thread (mu_d, u_t, omega, q_d, v_hat,
        v_tilde, beta, e_p, dt), so the caller passes objects, not lists."""
        if len(self._q) < self._cap:
            self._q.append((_STATE, fields, time.time_ns() if t_ns is None else t_ns, vehicle_s))
        else:
            self.dropped += 1

    def control_step(self, imu_msg, out_msg, cmd, extra_fields: dict | None, t_ns: int | None = None,
                     t_out_ns: int | None = None, vehicle_s: float | None = None) -> None:
        """One control step in one call: the HIGHRES_IMU that drove it, the SET_ATTITUDE_TARGET
        that answered it and the controller's state, enqueued as one item (about a third of
        ``mavlink_in`` + ``mavlink_out`` + ``controller_state``).  The writer expands it into
        the same records those three calls write: ``/mavlink/in/HIGHRES_IMU``,
        ``/mavlink/out/SET_ATTITUDE_TARGET``, both raw channels, the tlog and
        ``/controller/state`` (``cmd`` a ControlCommand or None, expanded as in
        ``controller_state``; ``extra_fields`` the other keys).  ``imu_msg`` / ``out_msg`` may be
        None (already recorded, or nothing sent); don't pass a message here and also to
        ``mavlink_in`` / ``mavlink_out``, or it is recorded twice.  ``t_ns``: the step (and the
        IMU's reception) wall time; ``t_out_ns``: when the command was sent (default ``t_ns``),
        the setpoint's publish_time; ``vehicle_s``: the vehicle time of the step (the IMU
        sample's), the log_time of all three records."""
        q = self._q
        if len(q) < self._cap:
            q.append((_STEP, (imu_msg, out_msg, cmd, extra_fields, t_out_ns), t_ns or time.time_ns(), vehicle_s))
        else:
            self.dropped += 1

    def event(self, level: str, text: str, t_ns: int | None = None, vehicle_s: float | None = None) -> None:
        """A daemon event to ``/log`` (foxglove.Log); level: debug, info, warning, error, fatal."""
        if len(self._q) < self._cap:
            self._q.append((_EVENT, (level, text), time.time_ns() if t_ns is None else t_ns, vehicle_s))
        else:
            self.dropped += 1

    def phase(self, name: str, t_ns: int | None = None, vehicle_s: float | None = None) -> None:
        """Mark the start of a flight phase (an info event ``"phase: <name>"``)."""
        self.event("info", f"phase: {name}", t_ns, vehicle_s)

    def metadata(self, name: str, data: dict) -> None:
        """Add a metadata record later in the flight (e.g. the vehicle's parameters)."""
        if self._closing:
            self.dropped += 1
            return
        self._q.append((_META, (name, dict(data)), 0, None))

    @property
    def queued(self) -> int:
        return len(self._q)

    def stats(self) -> dict:
        return {"path": self.path, "written": self.written, "flushed": self.flushed,
                "dropped": self.dropped, "errors": self.errors, "queued": len(self._q),
                "last_error": self.last_error}

    def sync(self, timeout: float = 10.0) -> bool:
        """Wait (never on a control path) until everything queued so far is flushed to disk."""
        if self._closing:
            return not self._thread.is_alive()
        done = threading.Event()
        self._q.append((_SYNC, done, 0, None))
        return done.wait(timeout)

    def close(self, timeout: float = 30.0) -> None:
        """Drain the queue, write the summary; the file is complete afterwards.  Idempotent."""
        with self._close_lock:
            if self._closed:
                return
            self._cap = 0          # every later call drops (and counts)
            self._closing = True
            self._thread.join(timeout)
            if self._thread.is_alive():  # the writer is stuck (disk?): finish what we can
                self.last_error = "writer thread did not finish in time"
            self._closed = True

    def __enter__(self) -> "FlightRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- writer thread -----------------------------------------------------------------------

    def _run(self) -> None:
        q = self._q
        popleft = q.popleft
        last_flush = time.monotonic()
        handlers = (self._on_in, self._on_out, self._on_state, self._on_event, self._on_meta,
                    self._on_sync, self._on_step)
        log_ns = self.clock.log_ns
        timed = _TIMED
        while True:
            n = 0
            try:
                while n < 256:  # short batches: the control thread waits for the GIL at most one
                    kind, obj, t_ns, vs = popleft()
                    try:
                        handlers[kind](obj, log_ns(t_ns, vs) if timed[kind] else 0, t_ns)
                    except Exception as exc:  # noqa: BLE001 - one bad message must not stop the log
                        self.errors += 1
                        self.last_error = f"{type(exc).__name__}: {exc}"
                    n += 1
            except IndexError:
                pass
            now = time.monotonic()
            if now - last_flush >= self.flush_interval:
                self._flush()
                last_flush = now
            if n == 0:
                if self._closing and not q:
                    break
                # idle: the flush above (every flush_interval) bounds what a crash loses; a
                # flush per burst would close a tiny chunk per control step
                time.sleep(0.002)
            else:
                time.sleep(0)  # let the control thread have the GIL between batches
        self._finish()

    def _flush(self) -> None:
        try:
            self._w.flush()
            if self._tlog is not None:
                self._tlog.flush()
            self.flushed = self.written
        except Exception as exc:  # noqa: BLE001
            self.errors += 1
            self.last_error = f"flush: {type(exc).__name__}: {exc}"

    def _finish(self) -> None:
        try:
            topics = {cid: topic for topic, cid in self._channels.items()}
            counts = {topics[cid]: n for cid, n in self._json_counts.items()}
            stats = {"written": str(self.written), "dropped": str(self.dropped),
                     "errors": str(self.errors), "last_error": self.last_error or "",
                     "stream_counts": json.dumps(counts),
                     # log_time: the vehicle clock from this wall time on (clock.LogClock)
                     "log_time": "vehicle clock" if self.clock.anchor_ns is not None else "wall clock",
                     "log_time_anchor_ns": str(self.clock.anchor_ns or ""),
                     "log_time_anchor_vehicle_s": "" if self.clock.anchor_vehicle_s is None
                     else repr(self.clock.anchor_vehicle_s),
                     "log_time_clamped": str(self.clock.clamped)}
            self._w.add_metadata("recorder", stats)
            self._w.finish()
            self.flushed = self.written
        except Exception as exc:  # noqa: BLE001
            self.errors += 1
            self.last_error = f"finish: {type(exc).__name__}: {exc}"
        finally:
            try:
                self._file.close()
            finally:
                if self._tlog is not None:
                    self._tlog.close()

    def _schema_id(self, name: str, make) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            encoding, data = make()
            sid = self._w.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = sid
        return sid

    def _channel(self, topic: str, schema_name: str, make_schema, encoding: str = "json",
                 metadata: dict | None = None) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schema_id(schema_name, make_schema)
            cid = self._w.register_channel(topic=topic, message_encoding=encoding, schema_id=sid,
                                           metadata=metadata or {})
            self._channels[topic] = cid
        return cid

    def _add(self, cid: int, data: bytes, t_ns: int, pub: int) -> None:
        self._add_record(cid, t_ns, pub, data)
        self.written += 1

    def _json_channel(self, topic: str, schema_name: str, schema_fn) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._channel(topic, schema_name,
                                lambda: ("jsonschema", json.dumps(schema_fn()).encode()))
        return cid

    def _mav_entry(self, msg, d: int) -> tuple:
        """(raw channel, JSON channel or 0, encoder, name) for one class in one direction."""
        direction = _DIRECTIONS[d]
        cls = type(msg)
        name = msg.get_type()
        raw_topic = "/mavlink/raw/" + direction
        raw_cid = self._channels.get(raw_topic)
        if raw_cid is None:
            module = cls.__module__.rsplit(".", 1)[-1]
            raw_cid = self._channel(raw_topic, f"mavlink.{module}",
                                    lambda: ("mavlink", module.encode()), encoding="mavlink",
                                    metadata={"format": "one MAVLink v1/v2 packet per message, as "
                                                        "on the wire", "dialect": module})
        cid, enc = 0, None
        if not (name == "BAD_DATA" or name.startswith("UNKNOWN_")):
            topic = f"/mavlink/{direction}/{name}"
            cid = self._channels.get(topic)
            if cid is None:
                cid = self._channel(topic, f"mavlink.{name}",
                                    lambda: ("jsonschema", json.dumps(mavlink_schema(cls)).encode()),
                                    metadata={"msgid": str(cls.id), "direction": direction,
                                              "dialect": cls.__module__.rsplit(".", 1)[-1],
                                              "nonfinite_floats": "null"})
            enc = mavlink_encoder(cls)
        special = name if (name == "STATUSTEXT" or (d == 0 and name in _DERIVED_IN)) else None
        entry = self._mav_cache[d][cls] = (raw_cid, cid, enc, special)
        return entry

    def _mavlink(self, msg, t_ns: int, pub: int, d: int):
        """Raw + tlog + JSON records of one message (log_time ``t_ns``, publish_time ``pub``);
        returns its name when more derives from it."""
        entry = self._mav_cache[d].get(msg.__class__)
        if entry is None:
            entry = self._mav_entry(msg, d)
        raw_cid, cid, enc, special = entry
        buf = msg.get_msgbuf()
        if buf:
            self._add_record(raw_cid, t_ns, pub, buf)
            if self._tlog_write is not None:
                self._tlog_write(t_ns // 1000, buf)
            self.written += 1
        if cid:
            self._add_record(cid, t_ns, pub, enc(msg))
            self._json_counts[cid] += 1
            self.written += 1
        if special == "STATUSTEXT" and d == 0:
            # the autopilot's words become /log entries; the daemon's own STATUSTEXTs are already
            # there whole, as the events they carry (``event``), and in /mavlink/out/STATUSTEXT as
            # sent (in 50-character chunks): a /log copy of each chunk only said everything twice
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            self._log(t_ns, pub, fx.severity_level(msg.severity), text.rstrip("\x00"), "autopilot")
        return special

    def _log(self, t_ns: int, pub: int, level, text: str, name: str) -> None:
        cid = self._json_channel("/log", "foxglove.Log", fx.log_schema)
        self._add(cid, encode_json(fx.log_message(t_ns, level, text, name=name)), t_ns, pub)

    def _on_in(self, msg, t_ns: int, pub: int) -> None:
        name = self._mavlink(msg, t_ns, pub, 0)
        if name is None:
            return
        if name == "ATTITUDE_QUATERNION":
            self._att = (msg.q1, msg.q2, msg.q3, msg.q4)
        elif name == "ATTITUDE":
            self._att = _euler_to_quat(msg.roll, msg.pitch, msg.yaw)
        elif name == "LOCAL_POSITION_NED":
            p = (msg.x, msg.y, msg.z)
            cid = self._json_channel("/vehicle/pose", "foxglove.PoseInFrame", fx.pose_in_frame_schema)
            self._add(cid, encode_json(fx.pose_in_frame(t_ns, p, self._att)), t_ns, pub)
            self._tf(t_ns, pub, p, self._att)
        elif name == "HIL_STATE_QUATERNION":
            self._truth_att = tuple(msg.attitude_quaternion)
        elif name == "GLOBAL_POSITION_INT":
            cid = self._json_channel("/vehicle/fix", "foxglove.LocationFix", fx.location_fix_schema)
            self._add(cid, encode_json(fx.location_fix(t_ns, msg.lat * 1e-7, msg.lon * 1e-7,
                                                       msg.alt * 1e-3, frame_id="vehicle")), t_ns, pub)
        elif name == "GPS_RAW_INT":
            h = getattr(msg, "h_acc", 0) or 0
            v = getattr(msg, "v_acc", 0) or 0
            cid = self._json_channel("/vehicle/gps", "foxglove.LocationFix", fx.location_fix_schema)
            self._add(cid, encode_json(fx.location_fix(
                t_ns, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                h * 1e-3 if h else None, v * 1e-3 if v else None)), t_ns, pub)
        elif name == "HEARTBEAT" and self._vehicle is None:
            if msg.autopilot != _MAV_AUTOPILOT_INVALID and msg.type not in _NON_VEHICLE_TYPES:
                self._vehicle = {"sysid": str(msg.get_srcSystem()), "compid": str(msg.get_srcComponent()),
                                 "type": str(msg.type), "autopilot": str(msg.autopilot),
                                 "mavlink_version": str(msg.mavlink_version)}
                try:
                    from pymavlink import mavutil

                    self._vehicle["type_name"] = mavutil.mavlink.enums["MAV_TYPE"][msg.type].name
                    self._vehicle["autopilot_name"] = mavutil.mavlink.enums["MAV_AUTOPILOT"][msg.autopilot].name
                except Exception:  # noqa: BLE001
                    pass
                self._w.add_metadata("vehicle", self._vehicle)
        elif name == "AUTOPILOT_VERSION":
            d = {k: str(v) for k, v in msg.to_dict().items() if k != "mavpackettype"}
            self._w.add_metadata("autopilot_version", d)

    def _tf(self, t_ns: int, pub: int, p, att) -> None:
        cid = self._json_channel("/tf", "foxglove.FrameTransform", fx.frame_transform_schema)
        if t_ns - self._last_world_tf_ns >= 1_000_000_000:
            self._last_world_tf_ns = t_ns
            self._add(cid, encode_json(fx.frame_transform(t_ns, "world", "ned", (0, 0, 0),
                                                          fx.WORLD_TO_NED_WXYZ)), t_ns, pub)
        self._add(cid, encode_json(fx.frame_transform(t_ns, "ned", "base_link", p, att)), t_ns, pub)

    def _on_out(self, msg, t_ns: int, pub: int) -> None:
        self._mavlink(msg, t_ns, pub, 1)

    def _on_step(self, obj, t_ns: int, pub: int) -> None:
        imu, out, cmd, extra, t_out = obj
        if imu is not None:
            self._on_in(imu, t_ns, pub)
        if out is not None:   # sent in the same step: the step's log_time, its own send time
            self._mavlink(out, t_ns, pub if t_out is None else t_out, 1)
        self._state(dict(extra) if extra else {}, cmd, t_ns, pub)

    def _on_state(self, fields: dict, t_ns: int, pub: int) -> None:
        d = dict(fields)
        self._state(d, d.pop("cmd", None), t_ns, pub)

    def _state(self, d: dict, cmd, t_ns: int, pub: int) -> None:
        if cmd is not None:
            for key, attr in _CMD_FIELDS:
                if key not in d:
                    d[key] = getattr(cmd, attr)
        if "p_ref" not in d and "p" in d and "e_p" in d:
            d["p_ref"] = [a - b for a, b in zip(d["p"], d["e_p"])]
        if "eta_e" not in d and self._truth_att is not None and "q_d" in d:
            w, x, y, z = self._truth_att
            wd, xd, yd, zd = d["q_d"]
            d["eta_e"] = w * wd + x * xd + y * yd + z * zd
        cid = self._state_cid
        if cid is None:
            cid = self._state_cid = self._json_channel("/controller/state", "vtol_offboard.ControllerState",
                                                       controller_state_schema)
        self._add(cid, encode_state(d), t_ns, pub)
        if "p_ref" in d and t_ns - self._last_ref_pose_ns >= 50_000_000:
            self._last_ref_pose_ns = t_ns
            cid = self._json_channel("/vehicle/reference", "foxglove.PoseInFrame",
                                     fx.pose_in_frame_schema)
            self._add(cid, encode_json(fx.pose_in_frame(t_ns, d["p_ref"], d.get("q_d", (1, 0, 0, 0)))),
                      t_ns, pub)

    def _on_event(self, obj, t_ns: int, pub: int) -> None:
        level, text = obj
        self._log(t_ns, pub, level, text, "vtol-offboard")

    def _on_sync(self, done, t_ns: int, pub: int) -> None:
        self._flush()
        done.set()

    def _on_meta(self, obj, t_ns: int, pub: int) -> None:
        name, data = obj
        self._w.add_metadata(name, {k: _meta_str(v) for k, v in data.items()})
