"""Recording throughput and what the recorder costs the control path.

- Throughput: decoded HIGHRES_IMU messages pushed into ``FlightRecorder.mavlink_in`` as fast as
  possible, timed until they are all on disk (``sync``).  Each MAVLink message becomes two MCAP
  records (the JSON channel and the raw packet channel) plus a tlog record.  Goal: 100,000
  MAVLink messages/s.
- Caller side: the cost of one enqueue (``mavlink_in``) while the writer thread is busy
  writing, and a control step (``ObserverFreeController.update``, ~8 us) with its one recorder
  call ``control_step`` (IMU in, command out, controller state in one item), or with the three
  older calls, paced at 1 kHz (faster than the 250 Hz IMU) so the writer thread runs between
  steps as it does in flight.  Goal: the recorder costs at most 10 % of ``update()``, measured
  as the ratio of the call's median to update()'s median in the same run.
"""
from __future__ import annotations

import statistics
import tempfile
import time

GOAL_THROUGHPUT = 100_000
GOAL_OVERHEAD = 0.10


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


def throughput(n: int, msgs) -> tuple[float, float, float]:
    from vtol_offboard.recording import FlightRecorder

    with tempfile.TemporaryDirectory() as d:
        rec = FlightRecorder(d, queue_size=n + 10)
        k = len(msgs)
        t0 = time.perf_counter()
        for i in range(n):
            rec.mavlink_in(msgs[i % k], 1_700_000_000_000_000_000 + i * 4_000_000, i * 0.004)
        t_enq = time.perf_counter() - t0
        rec.sync(120)
        dt = time.perf_counter() - t0
        records = rec.written
        rec.close()
    return n / dt, records / dt, t_enq / n * 1e9


def control_overhead(steps: int, msgs) -> dict:
    """Paced control steps: bare ``update()``, + ``control_step`` (one call), + the three calls.

    The variants are interleaved in rounds (this machine is shared: a neighbour's burst hits
    all of them alike) and each round gets a fresh controller and recorder."""
    from pymavlink.dialects.v20 import common

    from vtol_offboard.controller import ObserverFreeController
    from vtol_offboard.recording import FlightRecorder

    out_mav = common.MAVLink(None, 1, 191)
    cmd_msgs = []
    for i in range(200):
        m = out_mav.set_attitude_target_encode(i, 1, 1, 128, [1, 0, 0, 0], 0.01, 0.02, 0.0, 0.5)
        m.pack(out_mav)
        cmd_msgs.append(m)
    clock = time.perf_counter_ns
    res: dict = {"dropped": 0}
    with tempfile.TemporaryDirectory() as d:
        for _round in range(3):
            for label in ("without", "step", "three"):
                ctrl = ObserverFreeController()
                rec = FlightRecorder(d) if label != "without" else None
                lat, enq = [], []
                p, v, b1, b2, r = (0.1, 0.2, -5.0), (0.0, 0.1, 0.0), (0.2, 0.0, 0.45), (0.0, 0.0, -9.8), (0.0, 0.0, -5.0)
                next_t = time.perf_counter()
                for i in range(steps):
                    t_ns = 1_700_000_000_000_000_000 + i * 4_000_000
                    vt = i * 0.004   # the vehicle time, as the daemon passes it (log_time)
                    t0 = clock()
                    cmd = ctrl.update(0.004, p, v, b1, b2, r)
                    t1 = clock()
                    if label == "step":
                        rec.control_step(msgs[i % len(msgs)], cmd_msgs[i % 200], cmd,
                                         {"p": p, "v": v, "p_ref": r, "thrust": 0.5, "sat_thrust": False,
                                          "latency": 1e-4}, t_ns, None, vt)
                    elif label == "three":
                        rec.mavlink_in(msgs[i % len(msgs)], t_ns, vt)
                        rec.mavlink_out(cmd_msgs[i % 200], t_ns, vt)
                        rec.controller_state({"cmd": cmd, "p": p, "v": v, "p_ref": r, "thrust": 0.5,
                                              "sat_thrust": False, "latency": 1e-4}, t_ns, vt)
                    t2 = clock()
                    lat.append((t2 - t0) / 1e3)
                    enq.append((t2 - t1) / 1e3)
                    next_t += 0.001
                    while time.perf_counter() < next_t:
                        pass  # paced like the IMU; busy-wait so the writer competes for the GIL
                if rec is not None:
                    rec.close()
                    res["dropped"] += rec.dropped
                res.setdefault(label, []).append((statistics.median(lat), _p99(lat),
                                                  statistics.median(enq), _p99(enq)))
    return res


def _p99(x) -> float:
    x = sorted(x)
    return x[min(len(x) - 1, int(0.99 * len(x)))]


def run(quick: bool = False) -> str:
    n = 30_000 if quick else 200_000
    steps = 1000 if quick else 5000
    msgs = _messages(2000)
    runs = [throughput(n, msgs) for _ in range(1 if quick else 3)]
    mav_rate = statistics.median(r[0] for r in runs)
    rec_rate = statistics.median(r[1] for r in runs)
    enq_ns = statistics.median(r[2] for r in runs)
    ov = control_overhead(steps, msgs)
    med = {k: [statistics.median(x[i] for x in ov[k]) for i in range(4)] for k in ("without", "step", "three")}
    wo, st, th = med["without"], med["step"], med["three"]
    # overhead = the recorder call's own median cost / the median update() in the same rounds
    # (the difference of two noisy step medians is less stable than the call timed alone)
    overhead = st[2] / wo[0]
    overhead3 = th[2] / wo[0]
    v1 = "met" if mav_rate >= GOAL_THROUGHPUT else "MISSED"
    v2 = "met" if overhead <= GOAL_OVERHEAD else "MISSED"
    return f"""## Recording

`FlightRecorder` (bounded deque -> writer thread -> MCAP with zstd chunks + tlog), decoded
HIGHRES_IMU messages; each becomes a JSON record, a raw-packet record and a tlog record.
{n} messages x {len(runs)} runs; control path: {steps} steps paced at 1 kHz per variant, 3 interleaved rounds.
Command: `python -m bench recording`.

| figure | value | goal |
|---|---|---|
| throughput, MAVLink messages/s (to disk, `sync`) | {mav_rate:,.0f} | {GOAL_THROUGHPUT:,} (**{v1}**) |
| throughput, MCAP records/s | {rec_rate:,.0f} | – |
| enqueue (`mavlink_in`), back to back while the writer runs | {enq_ns:.0f} ns/call | – |
| `ObserverFreeController.update()` alone, median / p99 | {wo[0]:.2f} / {wo[1]:.2f} µs | – |
| `control_step(imu, out, cmd, fields, t)` call, median / p99 | {st[2]:.2f} / {st[3]:.2f} µs | – |
| **overhead: `control_step` / `update()`** (medians, same run) | **{100 * overhead:.1f} %** | ≤ 10 % (**{v2}**) |
| update() + control_step, median / p99 | {st[0]:.2f} / {st[1]:.2f} µs | – |
| the 3 calls (`mavlink_in`, `mavlink_out`, `controller_state`), median / p99 | {th[2]:.2f} / {th[3]:.2f} µs ({100 * overhead3:.1f} % of update) | – |
| update() + the 3 calls, median / p99 | {th[0]:.2f} / {th[1]:.2f} µs | – |
| messages dropped by the queue | {ov.get('dropped', 0)} | 0 |

The caller only appends a tuple to a deque; serialisation (JSON, schemas, derived Foxglove
messages) happens in the writer thread.  The writer thread shares the GIL: its batches yield
between them, but a control step that lands mid-batch can wait for the interpreter's switch
interval, which shows in p99, not in the median.
"""


if __name__ == "__main__":
    import sys

    print(run(quick="--quick" in sys.argv))
