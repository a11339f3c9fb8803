"""A single-producer / single-consumer byte ring in shared memory: the recorder's hand-over.

The control process (producer) writes length-prefixed frames; the recorder process (consumer)
reads them.  This module owns the memory layout and the framing, nothing else (no pickling, no
MCAP).  The memory is a ``memfd`` (an anonymous file: nothing in /dev/shm to leak when either
process is killed), mapped by both; the child inherits the descriptor.

Layout (native 8-byte words at the start, then the data area of ``capacity`` bytes)::

    word 0  head      bytes ever written (producer only)
    word 8  tail      bytes ever consumed (consumer only)
    words 16..        counters the consumer publishes for the producer (``Slot``)
    HEADER_BYTES ..   last_error text of the consumer (``ERROR_BYTES``, NUL-padded UTF-8)
    DATA ..           the ring: frames = u32 length + payload, split across the end if needed

Why this and not a pipe: the control side's cost of one frame, the reader in another process
(``python -m bench.recording_transport``; BENCHMARKS.md, Recording): 3.1 us (ring) against
45 us (``os.write`` on a non-blocking pipe, which also wakes the reader) for 100 B frames and
2.0 against 25 us at 4 KB on a loaded machine; 0.8 against 3.4 us, 1.3 against 27 us in a
quieter prototype run.  The pipe would give the wake-up and the ordering for free; here the
consumer polls (``Consumer.poll`` every few ms) and the ordering is handled as below.

Memory ordering.  Each word is written with one aligned native store (``memoryview.cast("Q")``)
so it never tears.  The producer writes a frame's bytes, then the head; on a weakly ordered CPU
(ARM companion computers) nothing in Python orders those two stores for another core, so the
consumer only reads up to a head it observed *one poll earlier* (``Consumer.read``): by then,
after a sleep (a syscall, a context switch), every store before that head is visible.  The
consumer publishes the tail only after it has copied the frames out, and the producer's check
of free space reads a tail that can only be stale (smaller): conservative, never overwriting.
"""
from __future__ import annotations

import mmap
import os
import struct
from dataclasses import dataclass
from enum import IntEnum

HEADER_BYTES = 256
ERROR_BYTES = 256
DATA = HEADER_BYTES + ERROR_BYTES
_LEN = struct.Struct("<I")
MAX_FRAME_FRACTION = 4        # a frame larger than capacity / 4 is refused (it could starve the ring)


class Slot(IntEnum):
    """Word indices of the header (word = 8 bytes)."""

    HEAD = 0
    TAIL = 1
    WRITTEN = 2      # MCAP messages added by the recorder process
    FLUSHED = 3      # of those, in complete chunks on disk
    ERRORS = 4
    SYNCED = 5       # the last sync sequence number the recorder process has flushed
    READY = 6        # 1 once the recorder process has opened its files
    DONE = 7         # 1 once the file is finished (summary written)
    FRAMES = 8       # frames consumed


@dataclass(frozen=True)
class RingMemory:
    """The mapping and its descriptor (the descriptor is what a child inherits)."""

    fd: int
    capacity: int
    mm: mmap.mmap

    @classmethod
    def create(cls, capacity: int) -> "RingMemory":
        if capacity < 4096:
            raise ValueError(f"ring capacity must be at least 4096 bytes, got {capacity}")
        size = DATA + capacity
        try:
            fd = os.memfd_create("vtol-offboard-recorder", 0)
        except (AttributeError, OSError):   # not Linux: an unlinked temporary file
            import tempfile

            f = tempfile.TemporaryFile()
            fd = os.dup(f.fileno())
            f.close()
        os.ftruncate(fd, size)
        return cls(fd, capacity, _map(fd, size))

    @classmethod
    def attach(cls, fd: int) -> "RingMemory":
        size = os.fstat(fd).st_size
        return cls(fd, size - DATA, _map(fd, size))

    def close(self) -> None:
        try:
            self.mm.close()
        except BufferError:   # a memoryview still alive (interpreter exit): the OS unmaps it
            pass
        try:
            os.close(self.fd)
        except OSError:
            pass


def _map(fd: int, size: int) -> mmap.mmap:
    # MAP_POPULATE: every page is faulted in now, not on the control path the first time a
    # frame reaches it (a shmem page fault measured a few us; the first lap of the ring is
    # ~20 s of flight)
    flags = mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0)
    return mmap.mmap(fd, size, flags=flags)


class _Ends:
    """What both ends share: the word view of the header and the data view."""

    def __init__(self, mem: RingMemory):
        self.mem = mem
        self.words = memoryview(mem.mm)[:HEADER_BYTES].cast("Q")
        self.data = memoryview(mem.mm)[DATA:DATA + mem.capacity]
        self.capacity = mem.capacity

    def word(self, slot: Slot) -> int:
        return self.words[slot]

    def last_error(self) -> str:
        raw = bytes(self.mem.mm[HEADER_BYTES:DATA])
        return raw.split(b"\0", 1)[0].decode(errors="replace")

    def release(self) -> None:
        self.words.release()
        self.data.release()


class Producer(_Ends):
    """The control side: ``write(payload) -> bool`` (False: no room, nothing written)."""

    def __init__(self, mem: RingMemory):
        super().__init__(mem)
        self.head = self.words[Slot.HEAD]
        self.max_frame = mem.capacity // MAX_FRAME_FRACTION

    def free(self) -> int:
        return self.capacity - (self.head - self.words[Slot.TAIL])

    def write(self, payload) -> bool:
        n = len(payload) + 4
        head = self.head
        cap = self.capacity
        if n > self.max_frame or n > cap - (head - self.words[Slot.TAIL]):
            return False
        pos = head % cap
        data = self.data
        if pos + n <= cap:   # the common case: one piece
            _LEN.pack_into(data, pos, n - 4)
            data[pos + 4:pos + n] = payload
        else:                # across the end: two pieces (the length prefix may be split too)
            frame = _LEN.pack(n - 4) + bytes(payload)
            first = cap - pos
            data[pos:cap] = frame[:first]
            data[:n - first] = frame[first:]
        self.head = head + n
        self.words[Slot.HEAD] = self.head   # after the bytes: see the module docstring
        return True


class Consumer(_Ends):
    """The recorder side: ``poll()`` notes the head, ``read()`` returns the frames before it."""

    def __init__(self, mem: RingMemory):
        super().__init__(mem)
        self.tail = self.words[Slot.TAIL]
        self.seen_head = self.tail

    def poll(self) -> bool:
        """Note the producer's head (read up to it on the next ``read``); True when it moved."""
        h = self.words[Slot.HEAD]
        moved = h != self.seen_head
        if 0 <= h - self.tail <= self.capacity:   # a torn or corrupt head is ignored
            self.seen_head = h
        return moved

    def pending(self) -> int:
        return self.seen_head - self.tail

    def read(self, limit: int = 1 << 22) -> list[bytes]:
        """The frames between the tail and the head noted by the last ``poll`` (at most about
        ``limit`` bytes), copied out; the tail is published by ``release_read``."""
        out = []
        tail, end, cap, data = self.tail, self.seen_head, self.capacity, self.data
        stop = tail + limit
        while tail < end and tail < stop:
            pos = tail % cap
            if pos + 4 <= cap:
                (n,) = _LEN.unpack_from(data, pos)
            else:
                (n,) = _LEN.unpack(bytes(data[pos:cap]) + bytes(data[:4 - (cap - pos)]))
            start = (pos + 4) % cap
            if start + n <= cap:
                out.append(bytes(data[start:start + n]))
            else:
                first = cap - start
                out.append(bytes(data[start:cap]) + bytes(data[:n - first]))
            tail += n + 4
        self.tail = tail
        return out

    def release_read(self) -> None:
        """Give the bytes read so far back to the producer (after they were copied out)."""
        self.words[Slot.TAIL] = self.tail

    def publish(self, slot: Slot, value: int) -> None:
        self.words[slot] = value

    def set_last_error(self, text: str) -> None:
        raw = text.encode(errors="replace")[:ERROR_BYTES - 1]
        self.mem.mm[HEADER_BYTES:DATA] = raw + b"\0" * (ERROR_BYTES - len(raw))
