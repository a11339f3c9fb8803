"""Gaps in a real stack's HIGHRES_IMU and LOCAL_POSITION_NED streams, for the failsafe thresholds.

    python -m bench.stream_gaps px4 --seconds 180            # PX4 SIH, instance 0
    python -m bench.stream_gaps arducopter --seconds 180 --instance 3 --load 1 --json out.json

Starts the stack with ``bench/real_stacks.py`` (its own instance, folder and process group),
asks for the daemon's default rates (``streams.imu_hz`` 250 Hz, ``streams.position_hz`` 50 Hz,
MAV_CMD_SET_MESSAGE_INTERVAL), waits until both streams flow (ArduCopter starts
LOCAL_POSITION_NED only once its estimator has an origin, ~20 s), then records every sample for
``--seconds``.  ``--load N`` runs N CPU-bound processes beside it for the whole measurement
(the machine is shared; a loaded one is what the daemon meets).

Two clocks per sample, reported separately:
- **vehicle**: the sample's own timestamp (HIGHRES_IMU time_usec, LOCAL_POSITION_NED
  time_boot_ms): what the stack produced;
- **arrival**: ``time.monotonic()`` when this process parsed it: what the daemon's watchdog
  sees in real time (``service.py`` ``now()`` advances the vehicle clock with the wall clock
  between messages, so a late arrival ages the last sample like a missing one).
Only HIGHRES_IMU samples with fresh accelerometer fields count (``fields_updated`` bits 0-2, as
the daemon's ``_on_imu``).  The statistics (rate, dt p50/p99/p99.9/max, the number of gaps over
each candidate threshold) are pure functions of the time arrays (``gap_stats``,
``exceedances``), tested without a stack in ``tests/test_bench_real_metrics.py``.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

ACC_BITS = 0x7
IMU_HZ, POSITION_HZ = 250.0, 50.0   # vtol_offboard/config.py StreamConfig defaults
THRESHOLDS_S = (0.02, 0.03, 0.05, 0.08, 0.1, 0.15, 0.2, 0.3, 0.5)


# ------------------------------------------------------------------ pure
def gap_stats(t_s) -> dict:
    """Rate and interval percentiles of one stream's sample times (s, in order of arrival).

    Intervals are consecutive differences; a negative or zero one (a repeated or reordered
    sample) is kept in ``nonpositive`` and left out of the percentiles."""
    t = np.asarray(t_s, dtype=float)
    if len(t) < 2:
        return {"count": int(len(t)), "duration_s": 0.0, "rate_hz": None, "p50_ms": None,
                "p99_ms": None, "p99_9_ms": None, "max_ms": None, "nonpositive": 0}
    d = np.diff(t)
    pos = d[d > 0]
    dur = float(t[-1] - t[0])
    pct = (lambda q: float(np.percentile(pos, q)) * 1e3) if pos.size else (lambda q: None)
    return {"count": int(len(t)), "duration_s": dur, "rate_hz": (len(t) - 1) / dur if dur > 0 else None,
            "p50_ms": pct(50), "p99_ms": pct(99), "p99_9_ms": pct(99.9),
            "max_ms": float(pos.max()) * 1e3 if pos.size else None, "nonpositive": int(np.sum(d <= 0))}


def exceedances(t_s, thresholds=THRESHOLDS_S) -> dict:
    """For each threshold (s): how many intervals exceed it (a watchdog at that timeout would
    have fired that many times)."""
    t = np.asarray(t_s, dtype=float)
    d = np.diff(t) if len(t) > 1 else np.zeros(0)
    return {f"{th:g}": int(np.sum(d > th)) for th in thresholds}


def summarise(samples: dict) -> dict:
    """``samples``: stream -> {"vehicle": [s...], "arrival": [s...]} -> stats per stream and clock."""
    out = {}
    for name, clocks in samples.items():
        out[name] = {clock: {**gap_stats(t), "over": exceedances(t)} for clock, t in clocks.items()}
    return out


def markdown(kind: str, res: dict, meta: dict) -> str:
    rows = ["| stack | stream | clock | rate [Hz] | dt p50 [ms] | p99 | p99.9 | max | gaps > 50 ms | > 100 ms | > 300 ms |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    f = lambda x, fmt="{:.1f}": "-" if x is None else fmt.format(x)  # noqa: E731
    for stream, clocks in res.items():
        for clock, s in clocks.items():
            rows.append(f"| {kind} | {stream} | {clock} | {f(s['rate_hz'])} | {f(s['p50_ms'], '{:.2f}')} | "
                        f"{f(s['p99_ms'])} | {f(s['p99_9_ms'])} | {f(s['max_ms'])} | {s['over']['0.05']} | "
                        f"{s['over']['0.1']} | {s['over']['0.3']} |")
    head = (f"{kind}: {meta['seconds']:.0f} s measured after both streams flowed, "
            f"{meta['load']} CPU-bound process(es) beside it, requested {IMU_HZ:.0f} Hz / {POSITION_HZ:.0f} Hz; "
            f"MAVLink packets lost (sequence): {meta.get('lost', '?')} of {meta.get('received', '?')}")
    return head + "\n\n" + "\n".join(rows) + "\n"


# ------------------------------------------------------------------ shell
def _progress(text: str) -> None:
    print(f"[stream_gaps] {text}", file=sys.stderr, flush=True)


def _start_load(n: int) -> list:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
            for _ in range(n)]


def _stop_load(procs) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        p.wait(5)


def _connect(url: str):
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    return mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="common",
                                      autoreconnect=False)


def measure(kind: str, seconds: float, *, instance: int = 0, load: int = 1,
            flow_timeout_s: float = 120.0) -> tuple[dict, dict]:
    """Start ``kind``, measure, stop; (summary, meta)."""
    from pymavlink.dialects.v20 import common as mavlink

    from bench.real_stacks import RealStack

    _progress(f"starting {kind} instance {instance}")
    st = RealStack.start(kind, instance=instance)
    loaders = []
    try:
        conn = _connect(st.url)
        hb = conn.wait_heartbeat(timeout=30)
        if hb is None:
            raise RuntimeError(f"no heartbeat from {kind} at {st.url} within 30 s")
        tsys, tcomp = hb.get_srcSystem(), hb.get_srcComponent()

        def ask():
            for mid, hz in ((mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, IMU_HZ),
                            (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, POSITION_HZ)):
                conn.mav.command_long_send(tsys, tcomp, 511, 0, mid, 1e6 / hz, 0, 0, 0, 0, 0)
            conn.mav.heartbeat_send(18, 8, 0, 0, 4)

        loaders = _start_load(load)
        _progress(f"heartbeat from {tsys}/{tcomp}; {load} CPU-bound loader(s) started; "
                  f"waiting for both streams (up to {flow_timeout_s:.0f} s)")
        types = ["HIGHRES_IMU", "LOCAL_POSITION_NED"]
        seen = set()
        w0 = time.monotonic()
        last_ask = -1e9
        while seen != set(types):
            now = time.monotonic()
            if now - w0 > flow_timeout_s:
                raise RuntimeError(f"{kind}: streams {sorted(set(types) - seen)} did not start "
                                   f"within {flow_timeout_s:.0f} s; stack log tail:\n{st.log_tail()}")
            if now - last_ask > 1.0:
                ask()
                last_ask = now
            m = conn.recv_match(type=types, blocking=True, timeout=0.2)
            if m is not None:
                seen.add(m.get_type())
        _progress(f"both streams flow after {time.monotonic() - w0:.0f} s; measuring {seconds:.0f} s")
        ask()
        samples = {"HIGHRES_IMU": {"vehicle": [], "arrival": []},
                   "LOCAL_POSITION_NED": {"vehicle": [], "arrival": []}}
        lost0, count0 = conn.mav_loss, conn.mav_count
        t0 = time.monotonic()
        next_note, next_hb = t0 + 15.0, t0 + 1.0
        while True:
            m = conn.recv_match(type=types, blocking=True, timeout=0.2)
            now = time.monotonic()
            if now - t0 >= seconds:
                break
            if now >= next_hb:
                conn.mav.heartbeat_send(18, 8, 0, 0, 4)
                next_hb = now + 1.0
            if now >= next_note:
                n = len(samples["HIGHRES_IMU"]["arrival"])
                _progress(f"{now - t0:.0f}/{seconds:.0f} s: {n} IMU samples "
                          f"({n / (now - t0):.0f} Hz), {len(samples['LOCAL_POSITION_NED']['arrival'])} positions")
                next_note = now + 15.0
            if m is None:
                continue
            typ = m.get_type()
            if typ == "HIGHRES_IMU":
                if not m.fields_updated & ACC_BITS:
                    continue
                samples[typ]["vehicle"].append(m.time_usec * 1e-6)
            else:
                samples[typ]["vehicle"].append(m.time_boot_ms * 1e-3)
            samples[typ]["arrival"].append(now)
        meta = {"kind": kind, "seconds": seconds, "load": load, "instance": instance,
                "lost": conn.mav_loss - lost0, "received": conn.mav_count - count0,
                "cpu_count": os.cpu_count(), "loadavg": os.getloadavg()}
        conn.close()
    finally:
        _stop_load(loaders)
        st.stop()
    return summarise(samples), meta


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.stream_gaps", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kind", choices=("px4", "arducopter"))
    p.add_argument("--seconds", type=float, default=180.0, help="how long to record (default 180)")
    p.add_argument("--instance", type=int, default=0, help="stack instance (ports); default 0")
    p.add_argument("--load", type=int, default=1, help="CPU-bound processes beside it (default 1)")
    p.add_argument("--json", metavar="FILE", help="also write the statistics as JSON")
    a = p.parse_args(argv)
    from bench.real_stacks import unavailable_reason

    why = unavailable_reason(a.kind)
    if why:
        print(f"stream_gaps: {why}", file=sys.stderr)
        return 2
    res, meta = measure(a.kind, a.seconds, instance=a.instance, load=a.load)
    print(markdown(a.kind, res, meta))
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"meta": meta, "streams": res}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
