"""The recorder process and its ring: framing, drops, SIGTERM drain, either process killed."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import ardupilotmega, common

from vtol_offboard.recording import FlightRecorder, recover
from vtol_offboard.recording.recover import is_complete
from vtol_offboard.recording.ring import Consumer, Producer, RingMemory, Slot
from vtol_offboard.recording.schemas import encode_mavlink, mavlink_field_specs, raw_encoder

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
T0 = 1_700_000_000_000_000_000


def _read(path):
    with open(path, "rb") as f:
        r = make_reader(f)
        msgs = [(c.topic, m) for _, c, m in r.iter_messages(log_time_order=False)]
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    return msgs, meta


def _ring(capacity=4096):
    mem = RingMemory.create(capacity)
    return mem, Producer(mem), Consumer(RingMemory.attach(os.dup(mem.fd)))


# ---- the ring ----------------------------------------------------------------------------------

def test_ring_round_trip_in_order_across_the_end():
    mem, prod, cons = _ring(4096)
    sent, got = [], []
    for i in range(2000):                      # ~60 times round the ring, frames split at the end
        frame = os.urandom(1 + (i * 37) % 300)
        assert prod.write(frame)
        sent.append(frame)
        if i % 7 == 0:
            cons.poll()
            got += cons.read()
            cons.release_read()
    cons.poll()
    got += cons.read()
    cons.release_read()
    assert got == sent
    assert prod.head == cons.tail == prod.word(Slot.TAIL) == prod.word(Slot.HEAD)


def test_ring_full_refuses_whole_frames_and_frees_after_a_read():
    mem, prod, cons = _ring(4096)
    n = 0
    while prod.write(b"x" * 96):
        n += 1
    assert n == 4096 // 100 and prod.free() == 96   # 4-byte length + 96: whole frames only
    cons.poll()
    assert len(cons.read()) >= n               # read, but not yet released: still full
    assert not prod.write(b"z" * 96)
    cons.release_read()
    assert prod.write(b"z" * 96)
    assert not prod.write(b"w" * 2000)         # larger than a quarter of the ring: never


def test_ring_consumer_reads_only_up_to_the_head_it_noted():
    mem, prod, cons = _ring(4096)
    prod.write(b"a")
    cons.poll()
    prod.write(b"b")                           # after the poll: left for the next read
    assert cons.read() == [b"a"]
    cons.poll()
    assert cons.read() == [b"b"]


# ---- raw packet -> JSON, without pymavlink's decode --------------------------------------------

@pytest.mark.parametrize("module", [common, ardupilotmega], ids=["common", "ardupilotmega"])
def test_raw_encoder_writes_the_bytes_of_decode_then_encode(module):
    import random

    rnd = random.Random(3)
    mav, parser = module.MAVLink(None, 1, 1), module.MAVLink(None)
    covered = 0
    for cls in module.mavlink_map.values():
        enc = raw_encoder(cls)
        if enc is None:
            assert any(c == "char" for _, c, _ in mavlink_field_specs(cls)), cls.msgname
            continue
        for trial in range(3):
            args = []
            for _, c_type, n in mavlink_field_specs(cls):
                def one():
                    if c_type in ("float", "double"):
                        return rnd.choice([0.0, 1.5, -2.25e-3, 123456.789, float("nan")])
                    return rnd.choice([0, 1, 7, 100])
                args.append([one() for _ in range(n)] if n else one())
            buf = bytes(cls(*args).pack(mav))
            mav.seq = (mav.seq + 1) % 256
            msg = parser.decode(bytearray(buf))
            got = enc(buf)
            if got is None:                     # a NaN: the general path writes null
                assert "null" in encode_mavlink(msg).decode()
            else:
                assert got == encode_mavlink(msg), cls.msgname
        covered += 1
    assert covered > 100


# ---- the recorder process ----------------------------------------------------------------------

def _imu(mav, parser, i):
    m = mav.highres_imu_encode(i, 0.1, 0.2, -9.8, 0, 0, 0, 0.2, 0, 0.45, 1013, 0, 0, 20, 511)
    buf = m.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return parser.decode(bytearray(buf))


def test_the_recorder_is_a_separate_process_and_close_ends_it(tmp_path):
    rec = FlightRecorder(tmp_path)
    assert rec.recorder_pid != os.getpid() and rec.recorder_alive()
    mav, parser = common.MAVLink(None, 1, 1), common.MAVLink(None)
    for i in range(500):
        rec.mavlink_in(_imu(mav, parser, i), T0 + i)
    rec.close()
    assert not rec.recorder_alive()
    assert is_complete(rec.path) and rec.written == 1000 and rec.flushed == 1000
    msgs, meta = _read(rec.path)
    assert meta["recorder"]["written"] == "1000" and meta["recorder"]["last_error"] == ""


_CHILD = textwrap.dedent("""
    import signal, sys, time
    from pymavlink.dialects.v20 import common
    from vtol_offboard.recording import FlightRecorder
    mav, parser = common.MAVLink(None, 1, 1), common.MAVLink(None)
    rec = FlightRecorder(sys.argv[1], flush_interval=0.1)
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))   # as the daemon: stop, then close
    print(rec.path, rec.recorder_pid, flush=True)
    i = 0
    while not stop:
        m = mav.highres_imu_encode(i, 0.1, 0.2, -9.8, 0, 0, 0, 0.2, 0, 0.45, 1013, 0, 0, 20, 511)
        buf = m.pack(mav); mav.seq = (mav.seq + 1) % 256
        rec.mavlink_in(parser.decode(bytearray(buf)), 1_700_000_000_000_000_000 + i * 4_000_000)
        i += 1
        if i % 100 == 0:
            time.sleep(0.002)
            rec.pump()
            print(i, flush=True)      # all up to here is in the ring
    rec.close()
    print("end", i, rec.dropped, flush=True)
""")


def _start_child(tmp_path, **kw):
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(tmp_path)], stdout=subprocess.PIPE,
                            text=True, cwd=ROOT, **kw)
    path, _ = proc.stdout.readline().split()
    return proc, path


def test_sigterm_to_the_whole_group_drains_everything_into_a_complete_file(tmp_path):
    """systemd's stop sends SIGTERM to every process of the unit: the recorder process ignores
    it, the daemon's stop drains the ring, and every message sent is in the file."""
    proc, path = _start_child(tmp_path, start_new_session=True)
    time.sleep(2.0)
    os.killpg(proc.pid, signal.SIGTERM)
    out, _ = proc.communicate(30)
    _, sent, dropped = out.splitlines()[-1].split()
    sent, dropped = int(sent), int(dropped)
    assert proc.returncode == 0 and sent > 1000 and dropped == 0
    assert is_complete(path)
    msgs, meta = _read(path)
    imus = [m for t, m in msgs if t == "/mavlink/in/HIGHRES_IMU"]
    assert len(imus) == sent and len([1 for t, _ in msgs if t == "/mavlink/raw/in"]) == sent
    assert meta["recorder"]["dropped"] == "0"


def test_the_daemon_killed_alone_leaves_the_recorder_to_finish_the_file(tmp_path):
    proc, path = _start_child(tmp_path)
    sent = 0
    while sent < 5000:
        sent = int(proc.stdout.readline())
    os.kill(proc.pid, signal.SIGKILL)            # the daemon only (an OOM kill, say)
    proc.wait(10)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and not is_complete(path):
        time.sleep(0.05)
    assert is_complete(path), "the recorder process did not finish the file"
    msgs, meta = _read(path)
    n = len([1 for t, _ in msgs if t == "/mavlink/in/HIGHRES_IMU"])
    assert n >= sent                               # everything pumped before the kill is there
    assert "vanished" in meta["recorder"]["last_error"]


def test_the_recorder_process_killed_leaves_a_recoverable_file_and_the_caller_flies_on(tmp_path):
    mav, parser = common.MAVLink(None, 1, 1), common.MAVLink(None)
    rec = FlightRecorder(tmp_path, flush_interval=0.1, ring_bytes=1 << 16)
    i = 0
    deadline = time.monotonic() + 30
    while rec.flushed < 4000 and time.monotonic() < deadline:
        rec.mavlink_in(_imu(mav, parser, i), T0 + i * 4_000_000)
        i += 1
        if i % 100 == 0:
            rec.pump()
            time.sleep(0.002)
    flushed = rec.flushed
    assert flushed >= 4000
    os.kill(rec.recorder_pid, signal.SIGKILL)
    time.sleep(0.2)
    assert not rec.recorder_alive()
    worst = worst_pump = 0.0
    for k in range(3000):                          # the ring fills; every call still returns at once
        msg = _imu(mav, parser, i + k)
        t = time.perf_counter()
        rec.mavlink_in(msg, T0)
        worst = max(worst, time.perf_counter() - t)
        if k % 100 == 0:
            t = time.perf_counter()
            rec.pump()                             # drops what finds no room: no waiting
            worst_pump = max(worst_pump, time.perf_counter() - t)
    rec.pump()
    # waiting for the dead process would take seconds; the bounds leave room for a loaded machine
    assert worst < 0.05 and worst_pump < 0.25 and rec.dropped > 0, (worst, worst_pump)
    t = time.monotonic()
    rec.close(timeout=5)
    assert time.monotonic() - t < 6
    assert "recorder process" in (rec.last_error or "")
    assert not is_complete(rec.path)
    rep = recover(rec.path)
    assert not rep.had_summary and rep.messages >= flushed, rep.describe()
    msgs, _ = _read(rep.output)
    assert len([1 for t, _ in msgs if t == "/mavlink/in/HIGHRES_IMU"]) >= flushed // 2


def test_sync_and_stats_come_from_the_recorder_process(tmp_path):
    mav, parser = common.MAVLink(None, 1, 1), common.MAVLink(None)
    rec = FlightRecorder(tmp_path)
    for i in range(10):
        rec.mavlink_in(_imu(mav, parser, i), T0 + i)
    rec.metadata("params", {"A": 1, "B": "x"})
    assert rec.sync(20)
    s = rec.stats()
    assert s["written"] == s["flushed"] == 20 and s["dropped"] == 0 and s["recorder_alive"]
    rec.close()
    _, meta = _read(rec.path)
    assert meta["params"] == {"A": "1", "B": "x"}
    assert json.loads(meta["vtol-offboard"]["versions"])["python"]


def test_control_step_keeps_its_keywords_and_defaults(tmp_path):
    mav, parser = common.MAVLink(None, 1, 1), common.MAVLink(None)
    rec = FlightRecorder(tmp_path)
    rec.control_step(_imu(mav, parser, 1), None, None, {"p": (0.0, 0.0, -1.0)}, vehicle_s=5.0, t_ns=T0)
    before = time.time_ns()
    rec.control_step(_imu(mav, parser, 2), None, None, None)        # t_ns omitted: the pump's time
    rec.close()
    msgs, _ = _read(rec.path)
    states = [m for t, m in msgs if t == "/controller/state"]
    assert len(states) == 2 and states[0].publish_time == T0 and states[1].publish_time >= before
    assert json.loads(states[0].data) == {"p": [0.0, 0.0, -1.0]}
    assert len([1 for t, _ in msgs if t == "/mavlink/in/HIGHRES_IMU"]) == 2


def test_in_an_asyncio_loop_a_timer_pumps_between_callbacks(tmp_path):
    """The daemon's case: no pump thread; the loop's timer hands the items over every 10 ms."""
    import asyncio
    import threading

    mav, parser = common.MAVLink(None, 1, 1), common.MAVLink(None)

    async def fly():
        rec = FlightRecorder(tmp_path)
        assert rec._pumper is None
        for i in range(100):
            rec.mavlink_in(_imu(mav, parser, i), T0 + i)
        assert rec.queued >= 100                     # nothing handed over inside the callback
        deadline = time.monotonic() + 20
        while rec.written < 200 and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        written = rec.written
        rec.close()
        return written

    threads = threading.active_count()
    assert asyncio.run(fly()) == 200
    assert threading.active_count() == threads


def test_a_class_first_seen_in_a_dropped_frame_is_announced_again(tmp_path):
    mav, parser = common.MAVLink(None, 1, 1), common.MAVLink(None)
    rec = FlightRecorder(tmp_path, ring_bytes=8192)
    assert rec.sync(30)
    os.kill(rec.recorder_pid, signal.SIGSTOP)
    try:
        for i in range(400):                      # the first HIGHRES_IMU frames: most dropped
            rec.mavlink_in(_imu(mav, parser, i), T0 + i)
            if i % 20 == 19:
                rec.pump()
    finally:
        os.kill(rec.recorder_pid, signal.SIGCONT)
    assert rec.dropped > 0
    for i in range(400, 450):
        rec.mavlink_in(_imu(mav, parser, i), T0 + i)
    rec.close()
    # the count after close: the pump thread may still drop frames between SIGCONT and the
    # recorder process reading again (on a loaded machine it did: 32 more in one suite run)
    dropped = rec.dropped
    msgs, meta = _read(rec.path)
    assert len([1 for t, _ in msgs if t == "/mavlink/in/HIGHRES_IMU"]) == 450 - dropped
    assert meta["recorder"]["errors"] == "0"
