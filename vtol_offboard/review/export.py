"""CSV export of chosen topics of a log: one file per topic, one row per message.

Columns: ``t_s`` (seconds since the log's start), ``log_time_ns``, ``publish_time_ns``, then
the message's fields in first-seen order, vectors flattened as ``name[0]``, ``name[1]``, ...
and nested objects as ``a.b``.  null (a non-finite value in the recording) is an empty cell.
Raw (non-JSON) channels get one ``hex`` column.
"""
from __future__ import annotations

import csv
import os


def _flatten(prefix: str, value, out: dict) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else k, v, out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _flatten(f"{prefix}[{i}]", v, out)
    else:
        out[prefix] = "" if value is None else value


def topic_rows(log, topic: str) -> tuple[list[str], list[dict]]:
    log.require(topic)
    t0 = log.t0_ns
    rows, columns, seen = [], ["t_s", "log_time_ns", "publish_time_ns"], set()
    for lt, pt, msg in zip(log.times[topic], log.publish_times[topic], log.messages[topic]):
        row = {"t_s": f"{(int(lt) - t0) * 1e-9:.9f}", "log_time_ns": int(lt), "publish_time_ns": int(pt)}
        if isinstance(msg, (bytes, bytearray)):
            row["hex"] = bytes(msg).hex()
        else:
            _flatten("", msg, row)
        for k in row:
            if k not in seen:
                seen.add(k)
                if k not in columns:
                    columns.append(k)
        rows.append(row)
    return columns, rows


def safe_name(topic: str) -> str:
    return topic.strip("/").replace("/", "__") or "root"


def export_csv(log, topics: list[str], out_dir: str) -> list[str]:
    """Write ``<out_dir>/<topic with / as __>.csv`` for each topic; returns the paths."""
    for topic in topics:
        log.require(topic)  # fail before writing anything
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for topic in topics:
        columns, rows = topic_rows(log, topic)
        path = os.path.join(out_dir, safe_name(topic) + ".csv")
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=columns, restval="")
            w.writeheader()
            w.writerows(rows)
        paths.append(path)
    return paths
