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

Where the work happens (``docs/interfaces.md``, Recorder; README, Recording):

- the caller (the control loop) appends ``(kind, t_ns, vehicle_s, objects...)`` to a bounded
  deque and returns: no lock, no syscall, no serialisation.  A full deque drops the item and
  counts it in ``dropped``; nothing ever waits;
- ``pump()`` packs what is pending into a frame (raw packet bytes, the ControlCommand's
  values, the fields dict: one ``pickle`` of plain tuples) and writes it into a shared-memory
  ring (``ring.py``); a full ring drops the frame's items and counts them.  It runs every
  ``PUMP_S`` (10 ms): inside a running asyncio loop (the daemon) from a loop timer, so between
  callbacks, never between an IMU sample and its setpoint; outside one from a small thread;
  and at ``sync`` / ``close``.  One pickle for a few steps costs less per step than one per
  step (the dict keys are written once per frame; ``bench/bench_recording.py``);
- the recorder process (``process.py``, a fresh interpreter) decodes, serialises (JSON,
  schemas, derived Foxglove messages), compresses and writes the MCAP and the tlog
  (``writer.McapWriter``) and closes a chunk at least every ``flush_interval`` seconds (default
  0.5 s), so a crash loses at most that much; ``vtol-offboard review --recover`` rebuilds the
  index of a file that lost its summary.  None of that shares the control process's GIL.

``close`` (the daemon's stop, SIGTERM included) drains the deque and the ring and waits for the
process to write the summary: nothing is lost.  A killed daemon leaves the process to finish
the file on its own; a killed recorder process leaves a file ``recover`` reads, and the daemon
flies on, counting drops.  The objects handed over (messages, the fields dict) must not be
mutated until the next ``pump`` (the end of the loop iteration).

Two times per item:

- ``t_ns``: the wall clock, ns since the Unix epoch (``time.time_ns()``), when the message was
  received / sent or the step ran.  Written as the MCAP **publish_time**.  Omitted, it is taken
  at the call.
- ``vehicle_s``: the vehicle's clock at that moment, in seconds (any origin, monotone; the
  daemon passes ``Daemon.now()``, the sensor clock aligned across streams: in lockstep the
  simulated clock), or None when the caller has no vehicle time yet.  The MCAP **log_time** is
  this clock as an epoch (``clock.LogClock``, applied by the recorder process in record order):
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

import asyncio
import atexit
import collections
import datetime as _dt
import json
import operator
import os
import pickle
import subprocess
import sys
import threading
import time
import weakref

from .process import Options
from .ring import Producer, RingMemory, Slot
from .writer import CLASS, CLOSE, CMD_FIELDS, EVENT, IN, META, OUT, STATE, STEP, SYNC, meta_str
from .writer import versions as _versions

PUMP_S = 0.01                   # the pump's period (the loop's timer, or a thread without a loop)
FRAME_ITEMS = 256               # items per frame at most (a frame stays far below the ring's size)
_cmd_values = operator.attrgetter(*(attr for _, attr in CMD_FIELDS))
_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _unique_path(log_dir: str, stem: str) -> str:
    path = os.path.join(log_dir, stem + ".mcap")
    i = 1
    while os.path.exists(path) or os.path.exists(path[:-5] + ".tlog"):
        path = os.path.join(log_dir, f"{stem}-{i}.mcap")
        i += 1
    return path


def cmd_values(cmd):
    """The ControlCommand's values in ``writer.CMD_FIELDS`` order (a plain tuple pickles fast);
    an object lacking some attribute gives the dict of those it has."""
    if cmd is None:
        return None
    try:
        return _cmd_values(cmd)
    except AttributeError:
        return {key: getattr(cmd, attr) for key, attr in CMD_FIELDS if hasattr(cmd, attr)}


class _Classes:
    """pymavlink class -> the small id the records carry (a CLASS record announces each)."""

    def __init__(self):
        self.ids: dict = {}

    def ref(self, msg, out: list):
        """``(class id, packet bytes)``, or ``(-1, msg)`` when the message has no bytes."""
        buf = msg.get_msgbuf()
        if not buf:
            return (-1, msg)
        cls = msg.__class__
        cid = self.ids.get(cls)
        if cid is None:
            cid = self.ids[cls] = len(self.ids)
            out.append((CLASS, 0, None, cid, cls.__module__, cls.__name__))
        return (cid, buf)


def _step_args(imu_msg, out_msg, cmd, extra_fields, t_ns=None, t_out_ns=None, vehicle_s=None) -> tuple:
    """``control_step``'s arguments in its positional shape (a call with keywords or defaults)."""
    return (imu_msg, out_msg, cmd, extra_fields, t_ns, t_out_ns, vehicle_s)


def pack_batch(items, classes: _Classes) -> tuple[bytes, int]:
    """The frame of some pending items: (pickled records, how many items they are)."""
    out: list = []
    append = out.append
    ref = classes.ref
    for item in items:
        if len(item) == 7:      # control_step's arguments (see there)
            imu, sent, cmd, extra, t, t_out, vs = item
            append((STEP, t or time.time_ns(), vs, None if imu is None else ref(imu, out),
                    None if sent is None else ref(sent, out), cmd_values(cmd), extra, t_out))
            continue
        kind = item[0]
        if kind == IN or kind == OUT:
            append((kind, item[1], item[2], ref(item[3], out)))
        elif kind == STATE:
            fields = item[3]
            cmd = fields.get("cmd")
            if cmd is not None:
                fields = {k: v for k, v in fields.items() if k != "cmd"}
            append((STATE, item[1], item[2], fields, cmd_values(cmd)))
        else:
            append(item)
    try:
        return pickle.dumps(out, 5), len(items)
    except Exception:  # noqa: BLE001 - something unpicklable in a dict: keep the rest
        return pickle.dumps([r for r in out if _picklable(r)], 5), len(items)


def _picklable(record) -> bool:
    try:
        pickle.dumps(record, 5)
        return True
    except Exception:  # noqa: BLE001
        return False


class FlightRecorder:
    """Records a flight to ``<log_dir>/flight-<UTC stamp>.mcap`` and ``.tlog``; see module doc.

    Keyword options: ``name`` (file stem instead of ``flight-<stamp>``), ``queue_size`` (items
    pending before a ``pump``, default 200 000), ``ring_bytes`` (the shared ring, default
    16 MiB: about 20 s of a 250 Hz flight if the recorder process stalls), ``flush_interval``
    (s, default 0.5), ``chunk_size`` (bytes, default 1 MiB), ``compression`` ("zstd", "lz4",
    "none"), ``tlog`` (write the .tlog, default True).
    """

    def __init__(self, log_dir, metadata: dict | None = None, *, name: str | None = None,
                 queue_size: int = 200_000, flush_interval: float = 0.5,
                 chunk_size: int = 1024 * 1024, compression: str = "zstd", tlog: bool = True,
                 ring_bytes: int = 16 * 1024 * 1024):
        if not flush_interval > 0 or flush_interval > 1.0:
            raise ValueError(f"flush_interval must be in (0, 1] s (a crash loses at most that), "
                             f"got {flush_interval!r}")
        if str(compression).lower() not in ("zstd", "lz4", "none"):
            raise ValueError(f"compression must be zstd, lz4 or none, got {compression!r}")
        log_dir = os.fspath(log_dir)
        os.makedirs(log_dir, exist_ok=True)
        self.started = _dt.datetime.now(_dt.timezone.utc)
        stem = name or "flight-" + self.started.strftime("%Y%m%d-%H%M%S")
        self.path = _unique_path(log_dir, stem)
        self.tlog_path = self.path[:-5] + ".tlog"
        open(self.path, "xb").close()          # reserved now: the next recorder picks another name
        if tlog:
            open(self.tlog_path, "ab").close()
        self.flush_interval = float(flush_interval)
        self.dropped = 0
        self._errors = 0
        self._last_error: str | None = None
        self._cap = int(queue_size)
        self._q: collections.deque = collections.deque()
        self._classes = _Classes()
        self._closing = False
        self._closed = False
        self._close_lock = threading.Lock()
        self._pump_lock = threading.Lock()
        self._sync_seq = 0
        try:
            self._loop = asyncio.get_running_loop()
        except RuntimeError:
            self._loop = None
        self._timer = None
        self._final: dict | None = None
        self._pumper: threading.Thread | None = None

        self._mem = RingMemory.create(int(ring_bytes))
        self._ring = Producer(self._mem)
        opts = Options(fd=self._mem.fd, path=self.path, tlog_path=self.tlog_path if tlog else None,
                       parent_pid=os.getpid(), flush_interval=self.flush_interval,
                       chunk_size=int(chunk_size), compression=str(compression).lower())
        self._proc = _spawn(opts)
        meta = {k: meta_str(v) for k, v in (metadata or {}).items()}
        meta.setdefault("versions", json.dumps(_versions()))
        meta["start_time_utc"] = self.started.isoformat()
        meta["nonfinite_floats"] = "null"
        self._q.append((META, 0, None, "vtol-offboard", meta))
        self.pump()
        ref = weakref.ref(self)
        atexit.register(lambda: ref() is not None and ref().close())
        if self._loop is not None:
            self._timer = self._loop.call_later(PUMP_S, self._tick)
        else:
            # no loop: a thread pumps what waits (every PUMP_S), as the loop's timer does
            self._pumper = threading.Thread(target=_pump_while_open, args=(ref,), name="recorder-pump",
                                            daemon=True)
            self._pumper.start()

    # ---- caller side: append and return ------------------------------------------------------

    def _tick(self) -> None:
        """The loop's periodic pump (every PUMP_S, between callbacks: after a setpoint went out)."""
        if self._closing:
            return
        try:
            self.pump()
        finally:   # an error in one pump must not end the pumping (nothing else would restart it)
            try:
                self._timer = self._loop.call_later(PUMP_S, self._tick)
            except RuntimeError:   # the loop is closing: close() pumps the rest
                self._timer = None

    def mavlink_in(self, msg, t_ns: int | None = None, vehicle_s: float | None = None) -> None:
        """A message received from the link (a pymavlink message; its raw bytes are kept)."""
        q = self._q
        if len(q) < self._cap:
            q.append((IN, time.time_ns() if t_ns is None else t_ns, vehicle_s, msg))
        else:
            self.dropped += 1

    def mavlink_out(self, msg, t_ns: int | None = None, vehicle_s: float | None = None) -> None:
        """A message sent on the link (pack it before, e.g. ``mav.send(msg)``, to keep its bytes)."""
        q = self._q
        if len(q) < self._cap:
            q.append((OUT, time.time_ns() if t_ns is None else t_ns, vehicle_s, msg))
        else:
            self.dropped += 1

    def controller_state(self, fields: dict, t_ns: int | None = None, vehicle_s: float | None = None) -> None:
        """One controller step.  Keys: see ``schemas.CONTROLLER_STATE_FIELDS``; a ControlCommand
        under key ``"cmd"`` is expanded (mu_d, u_t, omega, q_d, v_hat, v_tilde, beta, e_p, dt,
        e_v, zeta, mu_i), so the caller passes objects, not lists."""
        q = self._q
        if len(q) < self._cap:
            q.append((STATE, time.time_ns() if t_ns is None else t_ns, vehicle_s, fields))
        else:
            self.dropped += 1

    def control_step(self, *step, **kw) -> None:
        """``control_step(imu_msg, out_msg, cmd, extra_fields, t_ns=None, t_out_ns=None,
        vehicle_s=None)``: one control step in one call: the HIGHRES_IMU that drove it, the
        SET_ATTITUDE_TARGET that answered it and the controller's state, enqueued as one item.
        The recorder expands it into the same records those three calls write:
        ``/mavlink/in/HIGHRES_IMU``, ``/mavlink/out/SET_ATTITUDE_TARGET``, both raw channels,
        the tlog and ``/controller/state`` (``cmd`` a ControlCommand or None, expanded as in
        ``controller_state``; ``extra_fields`` the other keys).  ``imu_msg`` / ``out_msg`` may be
        None (already recorded, or nothing sent); don't pass a message here and also to
        ``mavlink_in`` / ``mavlink_out``, or it is recorded twice.  ``t_ns``: the step (and the
        IMU's reception) wall time (omitted: the time of the next pump); ``t_out_ns``: when the
        command was sent (default ``t_ns``), the setpoint's publish_time; ``vehicle_s``: the
        vehicle time of the step (the IMU sample's), the log_time of all three records.

        The hottest call of the recorder: the seven positional arguments are queued as the
        tuple Python built for them (the only 7-tuple in the queue; ``pack_batch`` knows it);
        anything else is put in that shape first."""
        q = self._q
        if len(q) < self._cap:
            q.append(step if len(step) == 7 and not kw else _step_args(*step, **kw))
        else:
            self.dropped += 1

    def event(self, level: str, text: str, t_ns: int | None = None, vehicle_s: float | None = None) -> None:
        """A daemon event to ``/log`` (foxglove.Log); level: debug, info, warning, error, fatal."""
        q = self._q
        if len(q) < self._cap:
            q.append((EVENT, time.time_ns() if t_ns is None else t_ns, vehicle_s, level, text))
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
        self._q.append((META, 0, None, name, {k: meta_str(v) for k, v in dict(data).items()}))

    # ---- the hand-over to the recorder process -----------------------------------------------

    def pump(self, wait_s: float = 0.0) -> None:
        """Pack everything pending into frames (``FRAME_ITEMS`` items each) and write them into
        the ring.  A full ring drops a frame (its items counted in ``dropped``), unless
        ``wait_s`` > 0 (``sync``, ``close``: never the control path), which waits that long for
        room."""
        with self._pump_lock:
            q = self._q
            deadline = time.monotonic() + wait_s
            take = FRAME_ITEMS
            while q:
                items = [q.popleft() for _ in range(min(len(q), take))]
                try:
                    frame, count = pack_batch(items, self._classes)
                except Exception as exc:  # noqa: BLE001 - the recording must never stop the caller
                    self._errors += 1
                    self._last_error = f"pack: {type(exc).__name__}: {exc}"
                    self.dropped += len(items)
                    continue
                if len(frame) + 4 > self._ring.max_frame and len(items) > 1:
                    # too large for the ring (a small ring, large items): halve the frame; the
                    # classes it announced are announced again with the half that is sent
                    take = max(1, len(items) // 2)
                    q.extendleft(reversed(items))
                    self._classes = _Classes()
                    continue
                if not self._write(frame, deadline):
                    self.dropped += count
                    # the frame may have announced classes: announce them all again
                    self._classes = _Classes()

    def _write(self, frame: bytes, deadline: float) -> bool:
        if self._ring.write(frame):
            return True
        while time.monotonic() < deadline and self._proc.poll() is None:
            time.sleep(0.002)
            if self._ring.write(frame):
                return True
        if self._proc.poll() is not None and not self._last_error:
            self._last_error = f"recorder process exited ({self._proc.returncode})"
        return False

    # ---- state -------------------------------------------------------------------------------

    def _word(self, slot: Slot) -> int:
        if self._final is not None:
            return self._final[slot]
        return self._ring.word(slot)

    @property
    def written(self) -> int:
        """Messages added to the MCAP by the recorder process."""
        return self._word(Slot.WRITTEN)

    @property
    def flushed(self) -> int:
        """Of those, messages in complete chunks on disk (they survive a SIGKILL)."""
        return self._word(Slot.FLUSHED)

    @property
    def errors(self) -> int:
        return self._errors + self._word(Slot.ERRORS)

    @property
    def last_error(self) -> str | None:
        if self._last_error:
            return self._last_error
        text = self._final.get("last_error") if self._final is not None else self._ring.last_error()
        return text or None

    @property
    def queued(self) -> int:
        """Items not yet in the recorder process's hands (pending here plus bytes in the ring > 0)."""
        return len(self._q) + (0 if self._closed else int(self._ring.head != self._ring.word(Slot.TAIL)))

    @property
    def recorder_pid(self) -> int:
        return self._proc.pid

    def recorder_alive(self) -> bool:
        return self._proc.poll() is None

    def stats(self) -> dict:
        return {"path": self.path, "written": self.written, "flushed": self.flushed,
                "dropped": self.dropped, "errors": self.errors, "queued": self.queued,
                "last_error": self.last_error, "recorder_alive": self.recorder_alive()}

    def sync(self, timeout: float = 10.0) -> bool:
        """Wait (never on a control path) until everything recorded so far is flushed to disk."""
        if self._closing:
            return self._closed and self._final is not None and self._final.get("done", 0) == 1
        self._sync_seq += 1
        seq = self._sync_seq
        deadline = time.monotonic() + timeout
        self._q.append((SYNC, 0, None, seq))
        self.pump(wait_s=timeout)
        while time.monotonic() < deadline:
            if self._ring.word(Slot.SYNCED) >= seq:
                return True
            if self._proc.poll() is not None:
                return False
            time.sleep(0.001)
        return False

    def close(self, timeout: float = 30.0) -> None:
        """Drain the queue and the ring, have the recorder process write the summary and exit;
        the file is complete afterwards.  Idempotent."""
        with self._close_lock:
            if self._closed:
                return
            self._closing = True
            if self._timer is not None:
                self._timer.cancel()
            deadline = time.monotonic() + timeout
            self.pump(wait_s=timeout)
            self._cap = 0          # every later call drops (and counts)
            self._q.append((CLOSE, 0, None, self.dropped))
            self.pump(wait_s=max(deadline - time.monotonic(), 0.1))
            try:
                self._proc.wait(max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:  # the recorder is stuck (disk?): it finishes alone
                self._last_error = "recorder process did not finish in time"
            if self._proc.returncode not in (None, 0) and not self._last_error:
                self._last_error = f"recorder process exited ({self._proc.returncode})"
            ring = self._ring
            self._final = {slot: ring.word(slot) for slot in Slot}
            self._final["last_error"] = ring.last_error()
            self._final["done"] = ring.word(Slot.DONE)
            ring.release()
            self._mem.close()
            self._closed = True

    def __enter__(self) -> "FlightRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _pump_while_open(ref) -> None:
    """The pump thread (no asyncio loop): holds only a weak reference, so it never keeps a
    forgotten recorder alive."""
    while True:
        time.sleep(PUMP_S)
        rec = ref()
        if rec is None or rec._closing:
            return
        if rec._q:
            try:
                rec.pump()
            except Exception as exc:  # noqa: BLE001 - keep pumping; the error is in stats()
                rec._errors += 1
                rec._last_error = f"pump: {type(exc).__name__}: {exc}"
        del rec


def _spawn(opts: Options) -> subprocess.Popen:
    """The recorder process: a fresh interpreter with the ring's descriptor (see process.py)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = _PACKAGE_ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    # -c, not -m: the package's __init__ imports process.py before runpy would run it
    return subprocess.Popen([sys.executable, "-c", "import sys; from vtol_offboard.recording.process import main; "
                             "sys.exit(main())", opts.to_json()],
                            pass_fds=(opts.fd,), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            env=env, close_fds=True)
