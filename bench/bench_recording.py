"""Recording throughput and what the recorder costs the control path.

The recorder is two halves (vtol_offboard/recording/recorder.py): the control process appends
each item to a deque (the *call*) and, after the loop's callback, packs what is pending into
one frame in a shared-memory ring (the *pump*); the recorder process does the rest.

- Throughput, recorder process: the writer loop alone (``McapWriter.apply_all`` on the
  unpickled frames, as ``process.run`` does, zstd chunks + tlog, to disk), decoded HIGHRES_IMU
  messages; each becomes a JSON record, a raw-packet record and a tlog record.  Goal:
  100,000 MAVLink messages/s.
- Throughput, end to end: the same messages through ``FlightRecorder.mavlink_in`` as fast as
  possible, timed until they are all on disk (``sync``): both processes, both cores.
- Control path: a control step (``ObserverFreeController.update``, ~8 us) with its one
  recorder call ``control_step`` (IMU in, command out, controller state in one item), or with
  the three older calls, paced at 1 kHz (faster than the 250 Hz IMU); after each step the
  bench calls ``pump()`` every 10 ms as the daemon's loop timer does, its CPU time measured
  apart (``thread_time``).  Goal: the call costs at most 5 % of ``update()`` (ratio of
  medians, same run).  The pump is reported beside it, and so is the total (call + pump,
  means): both run in the control process, the pump between callbacks.  The fields dict and
  the messages are built before the timed call (the service has them at hand whether it
  records or not); before the recorder process the bench built a dict inside the window.
- CPU of the control process per step at 250 Hz, paced by sleeping (``control_cpu``): all
  that recording costs the control process, GC and cold caches included.

``python -m bench.bench_recording --profile`` prints cProfile tables of the writer loop and
of the pump (the commands used to find what to optimise).  ``PYTHONPATH=<tree> python
bench/bench_recording.py --same-method`` measures another tree's recorder (the writer thread
of before, say) with this module's methods, for a before/after on one machine.
"""
from __future__ import annotations

import os
import pickle
import statistics
import sys
import tempfile
import time

GOAL_THROUGHPUT = 100_000
GOAL_OVERHEAD = 0.05
T0 = 1_700_000_000_000_000_000
PUMP_S = 0.01            # recorder.PUMP_S: the daemon's loop pumps that often


def _messages(n: int):
    from pymavlink.dialects.v20 import common

    mav, parser = common.MAVLink(None, 1, 1), common.MAVLink(None)
    out = []
    for i in range(n):
        m = mav.highres_imu_encode(i * 4000, 0.01 * i, 0.1, -9.8, 0.01, 0.02, 0.03, 0.2, 0.01, 0.45,
                                   1013.0, 0.0, 1.5, 20.0, 0x1FF)
        buf = m.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        out.append(parser.decode(bytearray(buf)))
    return out


def _frames(n: int, msgs) -> list[bytes]:
    """The frames the control side would write for ``n`` mavlink_in calls (64 items each)."""
    from vtol_offboard.recording.recorder import _Classes, pack_batch
    from vtol_offboard.recording.writer import IN

    classes, frames, k = _Classes(), [], len(msgs)
    for start in range(0, n, 64):
        items = [(IN, T0 + i * 4_000_000, i * 0.004, msgs[i % k]) for i in range(start, min(n, start + 64))]
        frames.append(pack_batch(items, classes)[0])
    return frames


def writer_throughput(n: int, msgs) -> tuple[float, float]:
    """(MAVLink messages/s, MCAP records/s) of the recorder process's loop, run here alone."""
    from vtol_offboard.recording.writer import McapWriter

    frames = _frames(n, msgs)
    with tempfile.TemporaryDirectory() as d:
        w = McapWriter(os.path.join(d, "x.mcap"), os.path.join(d, "x.tlog"))
        t0 = time.perf_counter()
        last = t0
        for f in frames:
            w.apply_all(pickle.loads(f))
            now = time.perf_counter()
            if now - last >= 0.5:
                w.flush()
                last = now
        w.finish()
        dt = time.perf_counter() - t0
    return n / dt, w.written / dt


def end_to_end(n: int, msgs) -> tuple[float, float, float]:
    """(MAVLink messages/s, MCAP records/s, ns per mavlink_in call) through FlightRecorder."""
    from vtol_offboard.recording import FlightRecorder

    with tempfile.TemporaryDirectory() as d:
        rec = _recorder(FlightRecorder, d, queue_size=n + 10, ring_bytes=96 << 20)
        rec.sync(60)                     # the recorder process is up (its start is not the figure)
        k = len(msgs)
        t0 = time.perf_counter()
        for i in range(n):
            rec.mavlink_in(msgs[i % k], T0 + i * 4_000_000, i * 0.004)
        t_enq = time.perf_counter() - t0
        rec.sync(120)
        dt = time.perf_counter() - t0
        records = rec.written
        dropped = rec.dropped
        rec.close()
    if dropped:
        raise RuntimeError(f"{dropped} messages dropped in the throughput run")
    return n / dt, records / dt, t_enq / n * 1e9


def _commands():
    from pymavlink.dialects.v20 import common

    out_mav = common.MAVLink(None, 1, 191)
    cmd_msgs = []
    for i in range(200):
        m = out_mav.set_attitude_target_encode(i, 1, 1, 128, [1, 0, 0, 0], 0.01, 0.02, 0.0, 0.5)
        m.pack(out_mav)
        cmd_msgs.append(m)
    return cmd_msgs


def _fields(p, v, r, i):
    # the daemon's keys (vehicle_inputs.step_record), values of the same types
    return {"p": p, "v": v, "v_est": v, "b1": (0.2, 0.0, 0.45), "b2": (0.0, 0.0, -9.8), "p_ref": r,
            "v_ref": (0.0, 0.0, 0.0), "a_ref": (0.0, 0.0, 0.0), "j_ref": (0.0, 0.0, 0.0), "target": r,
            "thrust": 0.5, "sat_thrust": False, "sat_rate": False, "imu_time_usec": i * 4000,
            "latency": 1e-4, "phase": "hold", "integrate": True, "hover_thrust": 0.5,
            "thrust_map_rel_std": 0.02}


def control_overhead(steps: int, msgs) -> dict:
    """Paced control steps: bare ``update()``, + ``control_step`` (one call), + the three calls;
    ``pump()`` every PUMP_S (timed apart).  The variants are interleaved in rounds (this
    machine is shared: a neighbour's burst hits all of them alike) and each round gets a fresh
    controller and recorder.  The recorders are made inside a running asyncio loop, as the
    daemon's: the loop's timer pumps (here the bench, which never yields), not a thread."""
    import asyncio

    async def in_a_loop():
        return _control_overhead(steps, msgs)

    return asyncio.run(in_a_loop())


def _control_overhead(steps: int, msgs) -> dict:
    from vtol_offboard.controller import ObserverFreeController
    from vtol_offboard.recording import FlightRecorder

    cmd_msgs = _commands()
    clock = time.perf_counter_ns
    res: dict = {"dropped": 0}
    with tempfile.TemporaryDirectory() as d:
        for _round in range(3):
            for label in ("without", "step", "three"):
                ctrl = ObserverFreeController()
                rec = FlightRecorder(d) if label != "without" else None
                pump = getattr(rec, "pump", None)   # None: the writer-thread recorder (--same-method)
                if rec is not None:
                    rec.sync(60)
                lat, enq, pumps = [], [], []
                p, v, b1, b2, r = (0.1, 0.2, -5.0), (0.0, 0.1, 0.0), (0.2, 0.0, 0.45), (0.0, 0.0, -9.8), (0.0, 0.0, -5.0)
                next_t = time.perf_counter()
                next_pump = next_t + PUMP_S
                for i in range(steps):
                    t_ns = T0 + i * 4_000_000
                    vt = i * 0.004   # the vehicle time, as the daemon passes it (log_time)
                    # the fields dict and the messages are the service's, at hand whether it
                    # records or not: not the call
                    f = _fields(p, v, r, i)
                    imu, sent = msgs[i % len(msgs)], cmd_msgs[i % 200]
                    t0 = clock()
                    cmd = ctrl.update(0.004, p, v, b1, b2, r)
                    t1 = clock()
                    if label == "step":
                        rec.control_step(imu, sent, cmd, f, t_ns, None, vt)
                    elif label == "three":
                        rec.mavlink_in(imu, t_ns, vt)
                        rec.mavlink_out(sent, t_ns, vt)
                        f["cmd"] = cmd
                        rec.controller_state(f, t_ns, vt)
                    t2 = clock()
                    if pump is not None and time.perf_counter() >= next_pump:
                        c0 = time.thread_time_ns()   # CPU: a pump preempted by a neighbour is not slower
                        pump()           # what the daemon's loop timer runs every PUMP_S
                        pumps.append((time.thread_time_ns() - c0) / 1e3)
                        next_pump += PUMP_S
                    lat.append((t2 - t0) / 1e3)
                    enq.append((t2 - t1) / 1e3)
                    next_t += 0.001
                    while time.perf_counter() < next_t:
                        pass  # paced like the IMU; busy-wait, so this core is the control loop's
                if rec is not None:
                    rec.close()
                    res["dropped"] += rec.dropped
                upd = [a - b for a, b in zip(lat, enq)]
                pumps = pumps or [0.0]
                res.setdefault(label, []).append((statistics.median(lat), _p99(lat),
                                                  statistics.median(enq), _p99(enq),
                                                  statistics.median(pumps), _p99(pumps),
                                                  statistics.fmean(upd), statistics.fmean(enq),
                                                  sum(pumps) / steps))
    return res


def _recorder(cls, d, **kw):
    """``cls(d, **kw)`` without the options ``cls`` does not take (another tree's recorder)."""
    import inspect

    params = inspect.signature(cls).parameters
    return cls(d, **{k: v for k, v in kw.items() if k in params})


def same_method(steps: int = 5000, n: int = 200_000) -> dict:
    """The figures this module can measure on any tree's recorder (PYTHONPATH=<tree>
    python bench/bench_recording.py --same-method): end-to-end throughput, the control_step
    call against update(), and the control process's CPU per step; medians of 3."""
    msgs = _messages(2000)
    e2e = [end_to_end(n, msgs) for _ in range(3)]
    ov = control_overhead(steps, msgs)
    cpu = control_cpu(2500, msgs)
    med = {k: [statistics.median(x[i] for x in ov[k]) for i in range(9)] for k in ("without", "step")}
    return {"messages_per_s": statistics.median(r[0] for r in e2e),
            "update_median_us": med["without"][0], "call_median_us": med["step"][2],
            "call_share": med["step"][2] / med["without"][0],
            "step_p99_us": med["step"][1], "without_p99_us": med["without"][1],
            "pump_per_step_us": med["step"][8],
            "cpu_per_step_us": statistics.median(a - b for a, b in zip(cpu["step"], cpu["without"])),
            "recorder_process_cpu_per_step_us": statistics.median(cpu["child"]) if cpu["child"] else None}


def _child_cpu_s(pid) -> float:
    """User + system CPU seconds of a live process (from /proc; 0 when not readable)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return 0.0


def control_cpu(steps: int, msgs, rounds: int = 3) -> dict:
    """CPU the recording costs the control process, per step: process CPU time (all its
    threads) of paced steps with ``control_step`` (and the pumps) minus the same without a
    recorder.  Paced by sleeping (a busy-wait would be CPU too), 250 Hz as the IMU; also the
    recorder process's own CPU per step.  Works with a recorder that has no ``pump`` (the
    in-process writer thread before the recorder process) for a before/after on one machine."""
    import asyncio

    from vtol_offboard.controller import ObserverFreeController
    from vtol_offboard.recording import FlightRecorder

    cmd_msgs = _commands()
    out: dict = {"without": [], "step": [], "child": []}

    async def in_a_loop():
        with tempfile.TemporaryDirectory() as d:
            for _round in range(rounds):
                for label in ("without", "step"):
                    ctrl = ObserverFreeController()
                    rec = FlightRecorder(d) if label == "step" else None
                    pump = getattr(rec, "pump", None)
                    if rec is not None:
                        rec.sync(60)
                    pid = getattr(rec, "recorder_pid", None)
                    child0 = _child_cpu_s(pid) if pid else 0.0
                    p, v, b1, b2, r = (0.1, 0.2, -5.0), (0.0, 0.1, 0.0), (0.2, 0.0, 0.45), (0.0, 0.0, -9.8), (0.0, 0.0, -5.0)
                    cpu0 = time.process_time()
                    next_t = time.perf_counter()
                    next_pump = next_t + PUMP_S
                    for i in range(steps):
                        f = _fields(p, v, r, i)
                        cmd = ctrl.update(0.004, p, v, b1, b2, r)
                        if rec is not None:
                            rec.control_step(msgs[i % len(msgs)], cmd_msgs[i % 200], cmd, f,
                                             T0 + i * 4_000_000, None, i * 0.004)
                            if pump is not None and time.perf_counter() >= next_pump:
                                pump()
                                next_pump += PUMP_S
                        next_t += 0.004
                        delay = next_t - time.perf_counter()
                        if delay > 0:
                            time.sleep(delay)
                    cpu = time.process_time() - cpu0
                    if rec is not None:
                        if pid:
                            out["child"].append((_child_cpu_s(pid) - child0) / steps * 1e6)
                        rec.close()
                    out[label].append(cpu / steps * 1e6)

    asyncio.run(in_a_loop())
    return out


def _p99(x) -> float:
    x = sorted(x)
    return x[min(len(x) - 1, int(0.99 * len(x)))]


def profile(n: int = 100_000) -> str:
    """cProfile of the writer loop (the recorder process's work) and of pump (the control side's)."""
    import cProfile
    import io
    import pstats

    from vtol_offboard.controller import ObserverFreeController
    from vtol_offboard.recording.recorder import _Classes, pack_batch
    from vtol_offboard.recording.writer import STEP, McapWriter

    msgs = _messages(2000)
    frames = _frames(n, msgs)
    out = io.StringIO()
    with tempfile.TemporaryDirectory() as d:
        w = McapWriter(os.path.join(d, "x.mcap"), os.path.join(d, "x.tlog"))
        prof = cProfile.Profile()
        prof.enable()
        for f in frames:
            w.apply_all(pickle.loads(f))
        w.finish()
        prof.disable()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(15)
    ctrl, cmd_msgs, classes = ObserverFreeController(), _commands(), _Classes()
    p, v, r = (0.1, 0.2, -5.0), (0.0, 0.1, 0.0), (0.0, 0.0, -5.0)
    items = [(STEP, T0 + i, i * 0.004, msgs[i % 2000], cmd_msgs[i % 200],
              ctrl.update(0.004, p, v, (0.2, 0.0, 0.45), (0.0, 0.0, -9.8), r), _fields(p, v, r, i), None)
             for i in range(20_000)]
    prof = cProfile.Profile()
    prof.enable()
    for it in items:
        pack_batch([it], classes)
    prof.disable()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(10)
    return out.getvalue()


def run(quick: bool = False) -> str:
    n = 30_000 if quick else 200_000
    steps = 1000 if quick else 5000
    msgs = _messages(2000)
    runs = 1 if quick else 3
    wr = [writer_throughput(n, msgs) for _ in range(runs)]
    e2e = [end_to_end(n, msgs) for _ in range(runs)]
    w_rate = statistics.median(r[0] for r in wr)
    w_rec = statistics.median(r[1] for r in wr)
    mav_rate = statistics.median(r[0] for r in e2e)
    rec_rate = statistics.median(r[1] for r in e2e)
    enq_ns = statistics.median(r[2] for r in e2e)
    ov = control_overhead(steps, msgs)
    cpu = control_cpu(500 if quick else 2500, msgs, rounds=1 if quick else 3)
    cpu_cost = statistics.median(a - b for a, b in zip(cpu["step"], cpu["without"]))
    cpu_child = statistics.median(cpu["child"]) if cpu["child"] else float("nan")
    med = {k: [statistics.median(x[i] for x in ov[k]) for i in range(9)] for k in ("without", "step", "three")}
    wo, st, th = med["without"], med["step"], med["three"]
    # overhead = the recorder call's own median cost / the median update() in the same rounds
    # (the difference of two noisy step medians is less stable than the call timed alone)
    overhead = st[2] / wo[0]
    overhead3 = th[2] / wo[0]
    pump_share = st[8] / wo[6]
    total = (st[7] + st[8]) / wo[6]
    total3 = (th[7] + th[8]) / wo[6]
    v1 = "met" if w_rate >= GOAL_THROUGHPUT else "MISSED"
    v1e = "met" if mav_rate >= GOAL_THROUGHPUT else "MISSED"
    v2 = "met" if overhead <= GOAL_OVERHEAD else "MISSED"
    v3 = "met" if total <= GOAL_OVERHEAD else "not met"
    return f"""## Recording

`FlightRecorder`: the control process appends to a deque and, every 10 ms, pumps what waits
into a shared-memory ring; a recorder process writes MCAP (zstd chunks) + tlog.
Decoded HIGHRES_IMU messages; each becomes a JSON record, a raw-packet record and a tlog record.
{n} messages x {runs} runs; control path: {steps} steps paced at 1 kHz per variant, 3 interleaved rounds.
Command: `python -m bench recording` (profile: `python -m bench.bench_recording --profile`).

| figure | value | goal |
|---|---|---|
| throughput, recorder process's writer loop alone, MAVLink messages/s | {w_rate:,.0f} | {GOAL_THROUGHPUT:,} (**{v1}**) |
| throughput, writer loop, MCAP records/s | {w_rec:,.0f} | – |
| throughput end to end (`mavlink_in` -> ring -> process -> disk, `sync`), MAVLink messages/s | {mav_rate:,.0f} | {GOAL_THROUGHPUT:,} ({v1e}) |
| throughput end to end, MCAP records/s | {rec_rate:,.0f} | – |
| `mavlink_in` (+ its share of the pumps), back to back | {enq_ns:.0f} ns/call | – |
| `ObserverFreeController.update()` alone, median / p99 | {wo[0]:.2f} / {wo[1]:.2f} µs | – |
| `control_step(imu, out, cmd, fields, t)` call, median / p99 | {st[2]:.2f} / {st[3]:.2f} µs | – |
| **overhead: `control_step` call / `update()`** (medians, same run) | **{100 * overhead:.1f} %** | ≤ 5 % (**{v2}**) |
| `pump()` every 10 ms (pack + ring write of ~10 steps), CPU per pump, median / p99 | {st[4]:.2f} / {st[5]:.2f} µs | – |
| the pumps' CPU per step (mean), share of update() (mean) | {st[8]:.2f} µs ({100 * pump_share:.0f} %) | – |
| all the recording costs the control process: (call + pump) / update(), means | {100 * total:.0f} % | ≤ 5 % ({v3}) |
| CPU of the control process for recording, per 250 Hz step (process time with minus without; `control_cpu`) | {cpu_cost:.0f} µs | – |
| CPU of the recorder process per step (polling included) | {cpu_child:.0f} µs | – |
| update() + control_step, median / p99 | {st[0]:.2f} / {st[1]:.2f} µs | – |
| the 3 calls (`mavlink_in`, `mavlink_out`, `controller_state`), median / p99 | {th[2]:.2f} / {th[3]:.2f} µs ({100 * overhead3:.1f} % of update; with their pump {100 * total3:.0f} %) | – |
| update() + the 3 calls, median / p99 | {th[0]:.2f} / {th[1]:.2f} µs | – |
| messages dropped | {ov.get('dropped', 0)} | 0 |

The call appends a tuple to a deque; the pump packs the step (raw packet bytes, the command's
values, the fields dict) with one `pickle` and copies it into the ring, after the setpoint
went out.  Serialisation (JSON, schemas, Foxglove messages, zstd) and the disk are the
recorder process's, on its own GIL.
"""


if __name__ == "__main__":
    if "--profile" in sys.argv:
        print(profile())
    elif "--same-method" in sys.argv:   # also on another tree's recorder (PYTHONPATH=<tree>)
        import json

        print(json.dumps(same_method(), indent=1))
    else:
        print(run(quick="--quick" in sys.argv))
