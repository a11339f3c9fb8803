"""The recorder process: ring -> ``McapWriter``, until the producer says CLOSE or disappears.

``python -m vtol_offboard.recording.process '<options JSON>'`` with the ring's descriptor
inherited (``recorder.FlightRecorder`` starts it; a fresh interpreter, i.e. the ``spawn``
start method without multiprocessing: nothing of the caller's ``__main__`` or state is
re-imported, and no resource tracker is involved).  This module owns the process's life:

- it polls the ring every ``POLL_S`` (5 ms) and applies every record, in order;
- it closes a chunk at least every ``flush_interval`` s, so a SIGKILL of this process (or of
  both) loses at most that much: ``recover`` rebuilds the rest, as for the in-process recorder;
- it publishes its counters (written, flushed, errors, synced) in the ring's header;
- it ignores SIGINT and SIGTERM: Ctrl-C reaches the whole process group and systemd's stop
  the whole cgroup, and the daemon must be the one that decides when the log ends (its stop
  drains the ring and sends CLOSE);
- when the producer vanishes without CLOSE (SIGKILL, OOM), it reads what is in the ring and
  finishes the file (with a note in the "recorder" metadata): the file is complete.
"""
from __future__ import annotations

import json
import os
import pickle
import signal
import sys
import time
from dataclasses import dataclass

from .ring import Consumer, RingMemory, Slot

POLL_S = 0.005            # the producer pumps every 10 ms: polling faster only costs CPU


@dataclass(frozen=True)
class Options:
    fd: int
    path: str
    tlog_path: str | None
    parent_pid: int
    flush_interval: float = 0.5
    chunk_size: int = 1024 * 1024
    compression: str = "zstd"

    def to_json(self) -> str:
        return json.dumps(self.__dict__)

    @classmethod
    def from_json(cls, text: str) -> "Options":
        return cls(**json.loads(text))


def run(opts: Options) -> int:
    from .writer import McapWriter

    mem = RingMemory.attach(opts.fd)
    ring = Consumer(mem)
    writer = McapWriter(opts.path, opts.tlog_path, chunk_size=opts.chunk_size, compression=opts.compression)
    ring.publish(Slot.READY, 1)
    last_flush = time.monotonic()
    note = ""
    frames = 0
    while True:
        ring.poll()               # note the head ...
        time.sleep(POLL_S)        # ... and let every store before it settle (ring.py docstring)
        gone = os.getppid() != opts.parent_pid
        batch = ring.read(limit=mem.capacity if gone else 1 << 22)
        for frame in batch:
            frames += 1
            try:
                records = pickle.loads(frame)
            except Exception as exc:  # noqa: BLE001 - a bad frame is counted, the log goes on
                writer.errors += 1
                writer.last_error = f"frame: {type(exc).__name__}: {exc}"
                continue
            writer.apply_all(records)
        ring.release_read()
        now = time.monotonic()
        if now - last_flush >= opts.flush_interval:
            writer.flush()
            last_flush = now
        _publish(ring, writer, frames)
        if writer.closed_by_producer:
            break
        if gone and not batch:   # the producer died without CLOSE, and its last frames are in
            note = "the daemon vanished without closing the log; finished by the recorder process"
            break
    writer.finish(note)
    _publish(ring, writer, frames)
    ring.set_last_error(writer.last_error or "")
    ring.publish(Slot.DONE, 1)
    return 0


def _publish(ring: Consumer, writer, frames: int) -> None:
    ring.publish(Slot.WRITTEN, writer.written)
    ring.publish(Slot.FLUSHED, writer.flushed)
    ring.publish(Slot.ERRORS, writer.errors)
    ring.publish(Slot.SYNCED, writer.synced)
    ring.publish(Slot.FRAMES, frames)
    if writer.last_error:
        ring.set_last_error(writer.last_error)


def main(argv=None) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    argv = sys.argv[1:] if argv is None else argv
    return run(Options.from_json(argv[0]))


if __name__ == "__main__":
    sys.exit(main())
