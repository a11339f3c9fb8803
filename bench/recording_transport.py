"""The recorder's hand-over, two ways: what one frame costs the control side.

``python -m bench.recording_transport``: frames of 100, 900 and 4000 bytes, 20,000 each,
written 0.2 ms apart into (a) the shared-memory ring of ``vtol_offboard/recording/ring.py``
and (b) a non-blocking pipe (1 MiB buffer, ``os.write``), a reader draining each in another
process.  Prints the median and p99 of the write call.  This is the measurement behind the
choice of the ring (ring.py's docstring).
"""
from __future__ import annotations

import fcntl
import os
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_F_SETPIPE_SZ = 1031

_PIPE_READER = "import os, sys\nfd = int(sys.argv[1])\nwhile os.read(fd, 1 << 20):\n    pass\n"
_RING_READER = """
import os, sys, time
from vtol_offboard.recording.ring import Consumer, RingMemory
ring = Consumer(RingMemory.attach(int(sys.argv[1])))
idle = 0
while idle < 500:
    moved = ring.poll()
    time.sleep(0.002)
    if ring.read():
        ring.release_read()
    idle = 0 if moved else idle + 1
"""


def _reader(code: str, fd: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code, str(fd)], pass_fds=(fd,), cwd=ROOT,
                            env=dict(os.environ, PYTHONPATH=ROOT))


def _timed(write, frame: bytes, n: int) -> tuple[float, float, int]:
    clock = time.perf_counter_ns
    lat, refused = [], 0
    for _ in range(n):
        t0 = clock()
        ok = write(frame)
        lat.append(clock() - t0)
        refused += not ok
        until = time.perf_counter() + 0.0002
        while time.perf_counter() < until:
            pass
    lat.sort()
    return statistics.median(lat), lat[int(0.99 * n)], refused


def pipe(frame: bytes, n: int) -> tuple[float, float, int]:
    r, w = os.pipe()
    try:
        fcntl.fcntl(w, _F_SETPIPE_SZ, 1 << 20)
    except OSError:
        pass
    os.set_blocking(w, False)
    proc = _reader(_PIPE_READER, r)
    os.close(r)
    time.sleep(0.5)

    def write(data) -> bool:
        try:
            os.write(w, data)
            return True
        except BlockingIOError:
            return False

    try:
        return _timed(write, frame, n)
    finally:
        os.close(w)
        proc.wait(30)


def ring(frame: bytes, n: int) -> tuple[float, float, int]:
    from vtol_offboard.recording.ring import Producer, RingMemory

    mem = RingMemory.create(16 << 20)
    prod = Producer(mem)
    proc = _reader(_RING_READER, mem.fd)
    time.sleep(0.5)
    try:
        return _timed(prod.write, frame, n)
    finally:
        proc.wait(30)
        prod.release()
        mem.close()


def main() -> None:
    for size in (100, 900, 4000):
        frame = os.urandom(size)
        for name, fn in (("ring", ring), ("pipe", pipe)):
            med, p99, refused = fn(frame, 20_000)
            print(f"{name:4s} {size:5d} B: median {med:6.0f} ns, p99 {p99:6.0f} ns, refused {refused}", flush=True)


if __name__ == "__main__":
    main()
