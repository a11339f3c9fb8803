"""A faster ``Writer.add_message`` for the mcap Python library (1.x), with a safe fallback.

``mcap.writer.Writer.add_message`` builds a ``Message`` record through five small writes and a
seek-back per message (about 4 us); at a few thousand messages a second per stream that is the
recorder's largest cost.  ``fast_add_message(writer)`` returns a function with the same effect
(statistics, chunk message index, chunk boundaries) that packs the record header with one
``struct`` call into the writer's current chunk.  It relies on the writer's private state, so
it first proves itself: it writes a few messages both ways into scratch writers and compares
the bytes.  If anything differs, or the library changed shape, the public method is returned.
"""
from __future__ import annotations

import io
import struct

_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel_id, sequence, log, publish
_OPCODE_MESSAGE = 0x05


def _make_fast(writer):
    cb = writer._Writer__chunk_builder
    stats = writer._Writer__statistics
    chunk_size = writer._Writer__chunk_size
    finalize = writer._Writer__maybe_finalize_chunk
    from mcap.records import MessageIndex

    indices = cb.message_indices
    counts = stats.channel_message_counts
    pack = _HEADER.pack

    def add_message(channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        if stats.message_count == 0:
            stats.message_start_time = log_time
        elif log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        counts[channel_id] += 1
        stats.message_count += 1
        if cb.num_messages == 0:
            cb.message_start_time = log_time
        elif log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        index = indices.get(channel_id)
        if index is None:
            index = indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        buf = cb.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(pack(_OPCODE_MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time))
        buf.write(data)
        if buf.tell() > chunk_size:
            finalize()

    def add_record(channel_id: int, t: int, pub: int, data) -> None:
        """``add_message(channel_id, t, data, pub, n)``, n = the channel's count after it (1, 2, ...)."""
        n = counts[channel_id] + 1
        counts[channel_id] = n
        if stats.message_count:
            if t < stats.message_start_time:
                stats.message_start_time = t
        else:
            stats.message_start_time = t
        if t > stats.message_end_time:
            stats.message_end_time = t
        stats.message_count += 1
        if cb.num_messages:
            if t < cb.message_start_time:
                cb.message_start_time = t
        else:
            cb.message_start_time = t
        if t > cb.message_end_time:
            cb.message_end_time = t
        cb.num_messages += 1
        buf = cb.record_writer._buffer
        index = indices.get(channel_id)
        if index is None:
            index = indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((t, buf.tell()))
        buf.write(pack(_OPCODE_MESSAGE, 22 + len(data), channel_id, n & 0xFFFFFFFF, t, pub))
        buf.write(data)
        if buf.tell() > chunk_size:
            finalize()

    add_message.add_record = add_record
    return add_message


def _public_add_record(writer):
    seq: dict = {}
    add = writer.add_message

    def add_record(channel_id: int, t: int, pub: int, data) -> None:
        n = seq[channel_id] = seq.get(channel_id, 0) + 1
        add(channel_id, t, data, pub, n & 0xFFFFFFFF)

    return add_record


def _self_test() -> bool:
    from mcap.writer import CompressionType, Writer

    def write(fast: bool, records: bool) -> bytes:
        f = io.BytesIO()
        w = Writer(f, chunk_size=200, compression=CompressionType.NONE)
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        a = w.register_channel("/a", "json", sid)
        b = w.register_channel("/b", "json", sid)
        if records:
            rec = _make_fast(w).add_record if fast else _public_add_record(w)
            for i, (cid, t) in enumerate([(b, 60), (a, 10), (a, 70), (b, 5), (b, 90)] * 5):
                rec(cid, t + i, t + 2 * i + 3, b'{"j":%d}' % i)
        else:
            add = _make_fast(w) if fast else w.add_message
            for i, (cid, t) in enumerate([(a, 50), (b, 10), (a, 70), (b, 5), (a, 90)] * 5):
                add(cid, t + i, b'{"i":%d}' % i, t + i + 1, i)
        w.finish()
        return f.getvalue()

    return all(write(False, r) == write(True, r) for r in (False, True))


_OK: bool | None = None


def fast_add_record(writer):
    """``add_record(channel_id, log_time, publish_time, data)``: a message with the channel's own
    sequence number 1, 2, ...; the fast path when it proved itself, else the public
    ``add_message``."""
    add = fast_add_message(writer)
    return getattr(add, "add_record", None) or _public_add_record(writer)


def fast_add_message(writer):
    """``writer.add_message`` or an equivalent faster function (see the module docstring)."""
    global _OK
    try:
        if _OK is None:
            _OK = _self_test()
        if _OK:
            return _make_fast(writer)
    except Exception:  # noqa: BLE001 - any change in the library: use the public API
        _OK = False
    return writer.add_message
