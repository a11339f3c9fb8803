"""Reading a recorded flight: one MCAP file into per-topic messages and numpy columns.

``FlightLog.open(path)`` reads everything once, in file (= arrival) order (JSON channels decoded, raw channels kept as
bytes); the review, the plots, the CSV export and the replay all work from it.

Times: ``t(topic)`` and ``duration_s`` are on the log_time, which the recorder puts on the
vehicle's clock (the simulated clock of a lockstep flight; docs/interfaces.md, Recorder), so
a lockstep flight and a real-time flight of the same mission read the same.  publish_time is
the wall clock (``publish_times``, ``wall_duration_s``).  ``order`` is each message's index in
the file, for merging topics in the order they were recorded.  Errors name the
problem: a missing file, a file that is not an MCAP, a recording cut short (with the command
that repairs it), a topic that is not in the log (with the ones that are).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np


class LogError(Exception):
    """A log cannot be read as asked; the message says why and what to do."""


@dataclass
class TopicInfo:
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema: dict | None
    count: int = 0


@dataclass
class FlightLog:
    path: str
    topics: dict[str, TopicInfo]
    times: dict[str, np.ndarray]           # log_time in ns, per topic
    publish_times: dict[str, np.ndarray]   # wall clock, ns
    messages: dict[str, list]              # decoded JSON dicts, or bytes for non-JSON channels
    metadata: dict[str, dict] = field(default_factory=dict)
    order: dict[str, np.ndarray] = field(default_factory=dict)  # index of each message in the file

    # ---- opening ------------------------------------------------------------------------------
    @classmethod
    def open(cls, path: str) -> "FlightLog":
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        from ..recording.recover import check_mcap, is_complete

        path = os.fspath(path)
        try:
            check_mcap(path)
        except FileNotFoundError as exc:
            raise LogError(str(exc)) from None
        except (ValueError, IsADirectoryError) as exc:
            raise LogError(str(exc)) from None
        if not is_complete(path):
            raise LogError(
                f"{path} has no summary: the recording was cut short (crash or kill). "
                f"Repair it with: vtol-offboard review --recover {path}")
        topics: dict[str, TopicInfo] = {}
        times: dict[str, list] = {}
        pubs: dict[str, list] = {}
        msgs: dict[str, list] = {}
        order: dict[str, list] = {}
        metadata: dict[str, dict] = {}
        try:
            with open(path, "rb") as f:
                reader = make_reader(f)
                summary = reader.get_summary()
                if summary is None:
                    raise LogError(
                        f"{path} has no summary: the recording was cut short (crash or kill). "
                        f"Repair it with: vtol-offboard review --recover {path}")
                n_read = 0
                for schema, channel, message in reader.iter_messages(log_time_order=False):
                    topic = channel.topic
                    info = topics.get(topic)
                    if info is None:
                        sch = None
                        if schema is not None and schema.encoding == "jsonschema":
                            try:
                                sch = json.loads(schema.data)
                            except ValueError:
                                sch = None
                        info = topics[topic] = TopicInfo(
                            topic, channel.message_encoding, schema.name if schema else "",
                            schema.encoding if schema else "", sch)
                        times[topic], pubs[topic], msgs[topic], order[topic] = [], [], [], []
                    order[topic].append(n_read)
                    n_read += 1
                    info.count += 1
                    times[topic].append(message.log_time)
                    pubs[topic].append(message.publish_time)
                    if channel.message_encoding == "json":
                        msgs[topic].append(json.loads(message.data))
                    else:
                        msgs[topic].append(bytes(message.data))
                for md in reader.iter_metadata():
                    metadata[md.name] = dict(md.metadata)
        except LogError:
            raise
        except (McapError, EOFError, ValueError, OSError) as exc:
            raise LogError(f"{path} could not be read ({type(exc).__name__}: {exc}); if the "
                           f"recording was cut short, try: vtol-offboard review --recover {path}") from None
        return cls(path, topics,
                   {k: np.asarray(v, dtype=np.int64) for k, v in times.items()},
                   {k: np.asarray(v, dtype=np.int64) for k, v in pubs.items()},
                   msgs, metadata, {k: np.asarray(v, dtype=np.int64) for k, v in order.items()})

    # ---- access -------------------------------------------------------------------------------
    @property
    def t0_ns(self) -> int:
        firsts = [t[0] for t in self.times.values() if len(t)]
        return int(min(firsts)) if firsts else 0

    @property
    def t_end_ns(self) -> int:
        lasts = [t[-1] for t in self.times.values() if len(t)]
        return int(max(lasts)) if lasts else 0

    @property
    def duration_s(self) -> float:
        """From the first to the last message, on the log_time (the vehicle clock)."""
        return (self.t_end_ns - self.t0_ns) * 1e-9

    @property
    def wall_duration_s(self) -> float:
        """From the first to the last message on the wall clock (publish_time): shorter than
        ``duration_s`` for a lockstep flight flown faster than real time."""
        firsts = [int(t.min()) for t in self.publish_times.values() if len(t)]
        lasts = [int(t.max()) for t in self.publish_times.values() if len(t)]
        return (max(lasts) - min(firsts)) * 1e-9 if firsts else 0.0

    def has(self, topic: str) -> bool:
        return topic in self.topics and self.topics[topic].count > 0

    def require(self, topic: str) -> None:
        if not self.has(topic):
            known = ", ".join(sorted(self.topics)) or "(none)"
            raise LogError(f"topic {topic!r} is not in {self.path}; topics in the log: {known}")

    def t(self, topic: str) -> np.ndarray:
        """Seconds since the start of the log, per message of ``topic``."""
        self.require(topic)
        return (self.times[topic] - self.t0_ns) * 1e-9

    def field(self, topic: str, name: str, width: int | None = None) -> np.ndarray:
        """One field of every message of a JSON topic, as floats (null / missing -> nan).

        Vector fields give an (n, width) array; ``width`` defaults to the first value's length.
        """
        self.require(topic)
        rows = self.messages[topic]
        if width is None:
            first = next((r.get(name) for r in rows if r.get(name) is not None), None)
            width = len(first) if isinstance(first, (list, tuple)) else 0
        if width == 0:
            return np.array([_num(r.get(name)) for r in rows], dtype=float)
        out = np.full((len(rows), width), np.nan)
        for i, r in enumerate(rows):
            v = r.get(name)
            if isinstance(v, (list, tuple)) and len(v) == width:
                out[i] = [_num(x) for x in v]
        return out

    def metadata_json(self, record: str, key: str, default=None):
        """A metadata value decoded from JSON when it is JSON, else the string."""
        value = self.metadata.get(record, {}).get(key)
        if value is None:
            return default
        try:
            return json.loads(value)
        except ValueError:
            return value


def _num(v) -> float:
    if v is None or isinstance(v, str):
        return float("nan")
    return float(v)
