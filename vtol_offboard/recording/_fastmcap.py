"""A faster message path for the mcap Python library's ``Writer`` (1.x), with a safe fallback.

``mcap.writer.Writer.add_message`` builds a ``Message`` record through five small writes and a
seek-back per message, updates the statistics and the chunk's bookkeeping per message, and
writes each chunk's message index with two small writes per entry; at 200,000 records a second
that is most of the recorder process's time after the JSON.  ``fast_mcap(writer)`` returns an
object with the same effect on the file: ``add(channel_id, log_time, publish_time, data)``
(sequence = the channel's count, 1, 2, ...; ``add_pair`` for two at once) queues the message
in a flat list; the list goes into the writer's current chunk in one write (one ``struct``
call per record header) when the chunk is full, before a schema or channel is registered,
and at ``flush`` / ``finish``, with the statistics and the message index updated in bulk (the
index packed by one ``struct`` call).

It relies on the writer's private state, so it first proves itself: it writes the same
sequence (registrations mid-chunk, metadata, flushes, chunk boundaries) both ways into scratch
writers and compares the bytes.  If anything differs, or the library changed shape, the
public API is used.
"""
from __future__ import annotations

import io
import struct

_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel_id, sequence, log, publish
_OPCODE_MESSAGE = 0x05
_OPCODE_MESSAGE_INDEX = 0x07
_RECORD = 31                        # bytes of a Message record before its data


def _packed_index_class():
    from mcap.records import MessageIndex

    class PackedIndex(MessageIndex):
        """A MessageIndex whose ``records`` is flat (t0, offset0, t1, offset1, ...), written in
        one ``struct`` call."""

        def write(self, stream):
            flat = self.records
            n = len(flat)
            stream.write(struct.pack(f"<BQHI{n}Q", _OPCODE_MESSAGE_INDEX, 6 + 8 * n, self.channel_id,
                                     8 * n, *flat))

    return PackedIndex


class _Buffered:
    """The fast path (see the module docstring)."""

    def __init__(self, writer):
        self.w = writer
        self._cb = writer._Writer__chunk_builder
        self._stats = writer._Writer__statistics
        self._chunk_size = writer._Writer__chunk_size
        self._finalize = writer._Writer__finalize_chunk
        self._counts = self._stats.channel_message_counts
        self._index_cls = _packed_index_class()
        self._msgs: list = []      # channel, log_time, publish_time, data, ... (flat) since the last push
        self.add, self.add_pair = self._make_add()

    def _make_add(self):
        msgs = self._msgs
        extend = msgs.extend
        cb = self._cb
        chunk_size = self._chunk_size
        room = chunk_size - cb.record_writer.count

        def cut() -> None:
            nonlocal room
            self._push()
            self._finalize()
            room = chunk_size - cb.record_writer.count

        def add(channel_id: int, t: int, pub: int, data) -> None:
            nonlocal room
            extend((channel_id, t, pub, data))
            room -= _RECORD + len(data)
            if room < 0:                       # the public path's "count > chunk_size"
                cut()

        def add_pair(first: int, second: int, t: int, pub: int, data1, data2) -> None:
            """Two messages with the same times (a packet and its JSON): ``add`` twice, in one call."""
            nonlocal room
            room -= _RECORD + len(data1)
            if room < 0:
                extend((first, t, pub, data1))
                cut()
                add(second, t, pub, data2)
                return
            extend((first, t, pub, data1, second, t, pub, data2))
            room -= _RECORD + len(data2)
            if room < 0:
                cut()

        def reset_room() -> None:
            nonlocal room
            room = chunk_size - cb.record_writer.count - self._pending_bytes()

        self._reset_room = reset_room
        return add, add_pair

    def _pending_bytes(self) -> int:
        return sum(_RECORD + len(data) for data in self._msgs[3::4])

    def _push(self) -> None:
        """The buffered messages into the writer's chunk builder, statistics and index."""
        msgs = self._msgs
        if not msgs:
            return
        cb, stats, counts = self._cb, self._stats, self._counts
        buf = cb.record_writer._buffer
        off = buf.tell()
        index: dict = {}
        parts = []
        put = parts.append
        pack = _HEADER.pack
        it = iter(msgs)
        for cid, t, pub, data in zip(it, it, it, it):
            n = counts[cid] + 1
            counts[cid] = n
            flat = index.get(cid)
            if flat is None:
                flat = index[cid] = []
            flat += (t, off)
            put(pack(_OPCODE_MESSAGE, 22 + len(data), cid, n & 0xFFFFFFFF, t, pub))
            put(data)
            off += _RECORD + len(data)
        times = msgs[1::4]
        lo, hi = min(times), max(times)
        count = len(times)
        indices = cb.message_indices
        for cid, flat in index.items():
            old = indices.get(cid)
            if old is None:
                indices[cid] = self._index_cls(channel_id=cid, records=flat)
            else:
                old.records += flat
        buf.write(b"".join(parts))
        if stats.message_count == 0 or lo < stats.message_start_time:
            stats.message_start_time = lo
        if hi > stats.message_end_time:
            stats.message_end_time = hi
        stats.message_count += count
        if cb.num_messages == 0 or lo < cb.message_start_time:
            cb.message_start_time = lo
        if hi > cb.message_end_time:
            cb.message_end_time = hi
        cb.num_messages += count
        msgs.clear()

    def register_schema(self, **kw) -> int:
        self._push()               # the messages before it stay before it
        sid = self.w.register_schema(**kw)
        self._reset_room()
        return sid

    def register_channel(self, **kw) -> int:
        self._push()
        cid = self.w.register_channel(**kw)
        self._reset_room()
        return cid

    def add_metadata(self, name: str, data: dict) -> None:
        self.w.add_metadata(name, data)   # to the stream, outside the chunk: as the public path

    def flush(self) -> None:
        self._push()
        self.w.flush()
        self._reset_room()

    def finish(self) -> None:
        self._push()
        self.w.finish()


class _Public:
    """The same interface on the public API."""

    def __init__(self, writer):
        self.w = writer
        self._seq: dict = {}
        self.register_schema = writer.register_schema
        self.register_channel = writer.register_channel
        self.add_metadata = writer.add_metadata
        self.flush = writer.flush
        self.finish = writer.finish

    def add(self, channel_id: int, t: int, pub: int, data) -> None:
        n = self._seq[channel_id] = self._seq.get(channel_id, 0) + 1
        self.w.add_message(channel_id, t, data, pub, n & 0xFFFFFFFF)

    def add_pair(self, first: int, second: int, t: int, pub: int, data1, data2) -> None:
        self.add(first, t, pub, data1)
        self.add(second, t, pub, data2)


def _self_test() -> bool:
    from mcap.writer import CompressionType, Writer

    def write(fast: bool) -> bytes:
        f = io.BytesIO()
        w = Writer(f, chunk_size=300, compression=CompressionType.NONE)
        w.start()
        m = _Buffered(w) if fast else _Public(w)
        sid = m.register_schema(name="s", encoding="jsonschema", data=b"{}")
        a = m.register_channel(topic="/a", message_encoding="json", schema_id=sid)
        b = None
        for i, (ch, t) in enumerate([(0, 60), (0, 10), (1, 70), (1, 5), (0, 90)] * 12):
            if i == 7:
                b = m.register_channel(topic="/b", message_encoding="json", schema_id=sid)
            if i == 23:
                m.add_metadata("m", {"k": str(i)})
            if i == 31:
                m.flush()
            cid = b if (ch and b is not None) else a
            if i % 3 == 0 and b is not None:
                m.add_pair(a, b, t + i, t + 2 * i + 3, b"raw%d" % i, b'{"p":%d}' % i)
            else:
                m.add(cid, t + i, t + 2 * i + 3, b'{"j":%d}' % i)
        m.finish()
        return f.getvalue()

    return write(False) == write(True)


_OK: bool | None = None


def fast_mcap(writer):
    """The fast path over ``writer`` when it proved itself, else the public API (same interface:
    add, register_schema, register_channel, add_metadata, flush, finish)."""
    global _OK
    try:
        if _OK is None:
            _OK = _self_test()
        if _OK:
            return _Buffered(writer)
    except Exception:  # noqa: BLE001 - any change in the library: use the public API
        _OK = False
    return _Public(writer)
