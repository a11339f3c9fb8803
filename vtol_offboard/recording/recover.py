"""Rebuild an indexed MCAP from a file cut short by a crash (SIGKILL, power loss).

A recording that was never closed has its data section but no summary (no chunk index, no
statistics), and possibly a half-written last chunk.  ``recover`` streams the file record by
record (``mcap.stream_reader.StreamReader``, which needs no index), keeps every complete chunk
whose CRC checks, and every schema, channel and metadata record, stops at the first damaged
record, and writes a new, complete file.  The recorder closes a chunk at least every
``flush_interval`` seconds, so the loss is at most that much of the flight.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class RecoveryReport:
    source: str
    output: str
    messages: int           # messages written to the output
    chunks: int             # complete chunks read
    damaged_chunks: int     # chunks skipped (bad CRC, undecodable)
    orphan_messages: int    # messages whose channel was never defined (lost with a chunk)
    had_summary: bool       # the source was complete already
    bytes_unread: int       # bytes at the end of the source that formed no complete record
    stop_reason: str

    def describe(self) -> str:
        state = "complete (had a summary)" if self.had_summary else "truncated (no summary)"
        text = (f"recovered {self.messages} messages from {self.chunks} complete chunks of "
                f"{self.source} ({state}) -> {self.output}")
        if self.damaged_chunks:
            text += f"; skipped {self.damaged_chunks} damaged chunks"
        if self.orphan_messages:
            text += f"; {self.orphan_messages} messages had no channel definition"
        if self.bytes_unread:
            text += f"; {self.bytes_unread} trailing bytes were an incomplete record ({self.stop_reason})"
        return text


def check_mcap(path: str) -> None:
    """Raise FileNotFoundError / ValueError with a clear message when ``path`` is not an MCAP."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"no such file: {path}")
    if os.path.isdir(path):
        raise IsADirectoryError(f"{path} is a directory, not an MCAP file")
    with open(path, "rb") as f:
        head = f.read(8)
    if head != MCAP_MAGIC:
        raise ValueError(f"{path} is not an MCAP file (it does not start with the MCAP magic bytes)")


def is_complete(path: str) -> bool:
    """True when the file ends with the MCAP magic, i.e. its writer finished it (summary, footer)."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() < 2 * len(MCAP_MAGIC):
            return False
        f.seek(-len(MCAP_MAGIC), os.SEEK_END)
        return f.read() == MCAP_MAGIC


def recover(path: str, output: str | None = None) -> RecoveryReport:
    """Write ``output`` (default ``<stem>.recovered.mcap``) from every complete chunk of ``path``."""
    from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    from mcap.writer import Writer

    path = os.fspath(path)
    check_mcap(path)
    if output is None:
        stem = path[:-5] if path.endswith(".mcap") else path
        output = stem + ".recovered.mcap"
    if os.path.abspath(output) == os.path.abspath(path):
        raise ValueError("the recovered file must not overwrite its source")

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    items: list = []   # Message and Metadata records, in file order
    chunks = damaged = 0
    had_summary = False
    stop_reason = "end of file"
    size = os.path.getsize(path)
    consumed = 0
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=False, record_size_limit=1 << 31)
        it = reader.records
        while True:
            try:
                record = next(it)
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001 - truncation shows up as many error types
                stop_reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                break
            consumed = f.tell()
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception:  # noqa: BLE001
                    damaged += 1
                    continue
                chunks += 1
                for r in inner:
                    if isinstance(r, Schema):
                        schemas[r.id] = r
                    elif isinstance(r, Channel):
                        channels[r.id] = r
                    elif isinstance(r, Message):
                        items.append(r)
            elif isinstance(r := record, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                channels[r.id] = r
            elif isinstance(r, Message):
                items.append(r)
            elif isinstance(r, Metadata):
                items.append(r)
            elif isinstance(r, Footer):
                had_summary = True
                consumed = size
                break

    orphans = 0
    kept = 0
    tmp = output + ".part"
    with open(tmp, "wb") as out:
        w = Writer(out)
        w.start(profile="", library="vtol-offboard recover")
        schema_map: dict[int, int] = {0: 0}
        channel_map: dict[int, int] = {}
        for sid, s in sorted(schemas.items()):
            schema_map[sid] = w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        for cid, c in sorted(channels.items()):
            if c.schema_id not in schema_map:
                continue
            channel_map[cid] = w.register_channel(topic=c.topic, message_encoding=c.message_encoding,
                                                  schema_id=schema_map[c.schema_id],
                                                  metadata=dict(c.metadata))
        for r in items:
            if isinstance(r, Metadata):
                w.add_metadata(r.name, dict(r.metadata))
                continue
            new = channel_map.get(r.channel_id)
            if new is None:
                orphans += 1
                continue
            w.add_message(channel_id=new, log_time=r.log_time, data=r.data,
                          publish_time=r.publish_time, sequence=r.sequence)
            kept += 1
        report = RecoveryReport(path, output, kept, chunks, damaged, orphans, had_summary,
                                max(size - consumed, 0), stop_reason)
        w.add_metadata("recovery", {"source": os.path.basename(path), "messages": str(kept),
                                    "chunks": str(chunks), "damaged_chunks": str(damaged),
                                    "orphan_messages": str(orphans),
                                    "bytes_unread": str(report.bytes_unread)})
        w.finish()
    os.replace(tmp, output)
    return report
