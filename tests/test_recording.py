"""FlightRecorder: schemas, write-then-read, NaN, Foxglove schemas, tlog, never blocking, recovery."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import ardupilotmega, common

from vtol_offboard.recording import FlightRecorder, recover
from vtol_offboard.recording import foxglove as fx
from vtol_offboard.recording.schemas import encode_json, encode_mavlink, mavlink_schema

T0 = 1_700_000_000_000_000_000


def _strict_loads(data: bytes):
    def bad(token):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(data, parse_constant=bad)


def _received(mav, parser, msg):
    """A message as a receiver gets it: packed by the sender, decoded from the bytes."""
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return parser.decode(bytearray(buf))


@pytest.fixture
def link():
    return common.MAVLink(None, srcSystem=1, srcComponent=1), common.MAVLink(None)


def _sample_messages(mav, parser):
    nan = float("nan")
    return [
        _received(mav, parser, mav.heartbeat_encode(2, 12, 128 | 29, 6 << 16, 4)),
        _received(mav, parser, mav.highres_imu_encode(123456, 0.1, -0.2, -9.81, 0.01, 0.02, 0.03,
                                                      0.2, 0.01, 0.45, 1013.25, nan, nan, 25.0, 0x1FF)),
        _received(mav, parser, mav.local_position_ned_encode(1000, 1.5, -2.25, -5.0, 0.1, 0.2, -0.3)),
        _received(mav, parser, mav.attitude_quaternion_encode(1000, 0.9659258, 0.258819, 0.0, 0.0,
                                                              0.1, 0.2, 0.3, [0, 0, 0, 0])),
        _received(mav, parser, mav.statustext_encode(2, b"Failsafe: position lost")),
        _received(mav, parser, mav.global_position_int_encode(1000, 473977000, 85455000, 488000,
                                                              5000, 10, -20, 30, 9000)),
        _received(mav, parser, mav.hil_state_quaternion_encode(123456, [1.0, 0.0, 0.0, 0.0], 0, 0, 0,
                                                               473977000, 85455000, 488000, 0, 0, 0,
                                                               0, 0, 0, 0, 0)),
    ]


# ---- schemas -----------------------------------------------------------------------------------

@pytest.mark.parametrize("module", [common, ardupilotmega], ids=["common", "ardupilotmega"])
def test_every_message_type_has_a_valid_generated_schema(module):
    for cls in module.mavlink_map.values():
        schema = mavlink_schema(cls)
        jsonschema.Draft202012Validator.check_schema(schema)
        assert set(schema["properties"]) == {"mavpackettype", *cls.fieldnames}
    s = mavlink_schema(common.MAVLink_highres_imu_message)["properties"]
    assert "[m/s/s]" in s["xacc"]["description"] and s["time_usec"]["type"] == "integer"
    q = mavlink_schema(common.MAVLink_set_attitude_target_message)["properties"]["q"]
    assert q["minItems"] == q["maxItems"] == 4
    t = mavlink_schema(common.MAVLink_statustext_message)["properties"]["text"]
    assert t == {"type": "string", "maxLength": 50, "description": t["description"]}
    assert "MAV_TYPE_QUADROTOR" in mavlink_schema(common.MAVLink_heartbeat_message)["properties"]["type"]["description"]


def test_fast_encoder_equals_generic_encoding_for_every_common_type(link):
    """encode_mavlink gives the values of to_dict for decoded messages of every type."""
    import random

    mav, parser = link
    rnd = random.Random(1)
    for cls in common.mavlink_map.values():
        from vtol_offboard.recording.schemas import mavlink_field_specs

        args = []
        for name, c_type, n in mavlink_field_specs(cls):
            def one():
                if c_type in ("float", "double"):
                    return rnd.choice([0.0, 1.5, -2.25e-3, float("nan"), float("inf")])
                if c_type == "char":
                    return None
                return rnd.randint(0, 100)
            if c_type == "char":
                args.append(b"abc"[: max(n, 1)])
            elif n:
                args.append([one() for _ in range(n)])
            else:
                args.append(one())
        msg = _received(mav, parser, cls(*args))
        fast = _strict_loads(encode_mavlink(msg))
        ref = msg.to_dict()
        assert fast.keys() == ref.keys()
        for k, v in ref.items():
            values = v if isinstance(v, list) else [v]
            got = fast[k] if isinstance(fast[k], list) else [fast[k]]
            for a, b in zip(got, values):
                if isinstance(b, float):
                    assert (a is None and not math.isfinite(b)) or np.float32(a) == np.float32(b), (cls.msgname, k)
                else:
                    assert a == b, (cls.msgname, k)
        jsonschema.validate(fast, mavlink_schema(cls))


def test_non_finite_floats_are_null_and_the_json_stays_strict():
    data = encode_json({"a": float("nan"), "b": [1.0, float("inf")], "c": "NaN is text", "d": -math.inf})
    assert _strict_loads(data) == {"a": None, "b": [1.0, None], "c": "NaN is text", "d": None}


# ---- Foxglove well-known schemas: what the published jsonschema files say ----------------------
# (condensed from foxglove/schemas, schemas/jsonschema/{PoseInFrame,FrameTransform,LocationFix,Log}.json)

_TIME = ("object", {"sec": "integer", "nsec": "integer"})
_V3 = ("foxglove.Vector3", {"x": "number", "y": "number", "z": "number"})
_Q = ("foxglove.Quaternion", {"x": "number", "y": "number", "z": "number", "w": "number"})
PUBLISHED = {
    "foxglove.PoseInFrame": {"timestamp": _TIME, "frame_id": "string",
                             "pose": ("foxglove.Pose", {"position": _V3, "orientation": _Q})},
    "foxglove.FrameTransform": {"timestamp": _TIME, "parent_frame_id": "string",
                                "child_frame_id": "string", "translation": _V3, "rotation": _Q},
    "foxglove.LocationFix": {"timestamp": _TIME, "frame_id": "string", "latitude": "number",
                             "longitude": "number", "altitude": "number",
                             "position_covariance": ("array", 9),
                             "position_covariance_type": ("enum", ["UNKNOWN", "APPROXIMATED",
                                                                   "DIAGONAL_KNOWN", "KNOWN"])},
    "foxglove.Log": {"timestamp": _TIME,
                     "level": ("enum", ["UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"]),
                     "message": "string", "name": "string", "file": "string", "line": "integer"},
}


def _shape(prop):
    if "oneOf" in prop:
        return ("enum", [o["title"] for o in prop["oneOf"] if o["const"] == prop["oneOf"].index(o)])
    if prop.get("type") == "array":
        assert prop["minItems"] == prop["maxItems"]
        return ("array", prop["minItems"])
    if prop.get("type") == "object":
        title = prop.get("title")
        inner = {k: _shape(v) for k, v in prop["properties"].items()}
        return ("object" if title == "time" else title, inner)
    return prop["type"]


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_foxglove_schemas_match_the_published_ones(name):
    schema = fx.SCHEMAS[name]()
    jsonschema.Draft7Validator.check_schema(schema)
    assert schema["title"] == name and schema["type"] == "object"
    assert {k: _shape(v) for k, v in schema["properties"].items()} == PUBLISHED[name]
    assert schema["properties"]["timestamp"]["properties"]["nsec"]["maximum"] == 999999999


def test_world_to_ned_transform_maps_north_east_down_to_enu():
    w, x, y, z = fx.WORLD_TO_NED_WXYZ
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(r @ [1.0, 2.0, 3.0], [2.0, 1.0, -3.0], atol=1e-12)  # N,E,D -> E,N,U


# ---- write, then read --------------------------------------------------------------------------

def _read_all(path):
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        out = [(s, c, m) for s, c, m in r.iter_messages(log_time_order=False)]
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    return summary, out, meta


def test_write_then_read_same_values_valid_schemas_and_both_times(tmp_path, link):
    mav, parser = link
    msgs = _sample_messages(mav, parser)
    out_cmd = common.MAVLink(None, 1, 191).set_attitude_target_encode(5, 1, 1, 128, [1, 0, 0, 0], 0.1, -0.2, 0.3, 0.55)
    out_cmd.pack(common.MAVLink(None, 1, 191))
    from vtol_offboard.controller import ObserverFreeController

    cmd = ObserverFreeController().update(0.004, (0, 0, -4), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -9.8), (1, 0, -5))
    rec = FlightRecorder(tmp_path, metadata={"gains": {"kp": 2.0}, "config": "x = 1"})
    for i, m in enumerate(msgs):
        rec.mavlink_in(m, T0 + i * 1000)
    rec.mavlink_out(out_cmd, T0 + 10_000)
    out_text = common.MAVLink(None, 1, 191).statustext_encode(4, b"position stale")
    out_text.pack(common.MAVLink(None, 1, 191))
    rec.mavlink_out(out_text, T0 + 30_001)               # the daemon's event, as sent to the GCS
    rec.controller_state({"cmd": cmd, "p": (0, 0, -4), "v": (0, 0, 0), "thrust": 0.5, "sat_thrust": False,
                          "latency": 7e-5, "imu_time_usec": 123456, "bad": float("nan")}, T0 + 20_000)
    rec.event("warning", "position stale", T0 + 30_000)
    rec.close()
    rec.close()  # idempotent
    summary, records, meta = _read_all(rec.path)
    assert summary is not None and summary.statistics.message_count == len(records)
    topics = {c.topic for _, c, _ in records}
    for t in ("/mavlink/in/HIGHRES_IMU", "/mavlink/out/SET_ATTITUDE_TARGET", "/mavlink/raw/in",
              "/mavlink/raw/out", "/controller/state", "/log", "/vehicle/pose", "/tf", "/vehicle/fix"):
        assert t in topics, t
    validators = {}
    by_topic = {}
    for schema, channel, message in records:
        assert schema is not None, f"{channel.topic} has no schema"
        assert message.log_time > 0 and message.publish_time > 0
        by_topic.setdefault(channel.topic, []).append(message)
        if channel.message_encoding == "json":
            assert schema.encoding == "jsonschema"
            v = validators.setdefault(schema.id, jsonschema.Draft202012Validator(json.loads(schema.data)))
            v.validate(_strict_loads(message.data))
        else:
            assert channel.message_encoding == "mavlink" and channel.topic.startswith("/mavlink/raw/")
    # same values, as float32 (the wire type)
    got = _strict_loads(by_topic["/mavlink/in/HIGHRES_IMU"][0].data)
    ref = msgs[1].to_dict()
    for k, v in ref.items():
        if isinstance(v, float) and not math.isfinite(v):
            assert got[k] is None
        elif isinstance(v, float):
            assert np.float32(got[k]) == np.float32(v), k
        else:
            assert got[k] == v, k
    assert [bytes(m.data) for m in by_topic["/mavlink/raw/in"]] == [bytes(m.get_msgbuf()) for m in msgs]
    state = _strict_loads(by_topic["/controller/state"][0].data)
    # floats in /controller/state carry 9 significant digits (float32-exact, compact)
    assert state["u_t"] == pytest.approx(cmd.thrust, rel=1e-8) and state["bad"] is None
    assert state["omega"] == pytest.approx(cmd.body_rate, rel=1e-8, abs=1e-12)
    assert state["p_ref"] == pytest.approx([1, 0, -5]) and state["eta_e"] == pytest.approx(cmd.q_d[0])
    logs = [_strict_loads(m.data) for m in by_topic["/log"]]
    assert sorted((lg["level"], lg["message"], lg["name"]) for lg in logs) == [
        (3, "position stale", "vtol-offboard"), (5, "Failsafe: position lost", "autopilot")]   # each once
    assert "/mavlink/out/STATUSTEXT" in by_topic
    assert json.loads(meta["vtol-offboard"]["gains"]) == {"kp": 2.0}
    assert "pymavlink" in json.loads(meta["vtol-offboard"]["versions"])
    assert meta["vehicle"]["autopilot_name"] == "MAV_AUTOPILOT_PX4" and meta["vehicle"]["sysid"] == "1"
    assert meta["recorder"]["dropped"] == "0"


def test_log_clock_anchors_the_vehicle_clock_at_its_first_sample_and_never_goes_back():
    from vtol_offboard.recording.clock import LogClock

    c = LogClock()
    # before any vehicle time: the wall clock (here stepping back 5 ms, as NTP may: clamped)
    assert [c.log_ns(w, None) for w in (T0, T0 + 10_000_000, T0 + 5_000_000)] == [T0, T0 + 10_000_000, T0 + 10_000_000]
    assert c.clamped == 1
    # the first vehicle time fixes the anchor at its wall time; then only the vehicle clock counts,
    # whatever the wall clock does (a lockstep flight: 1 s simulated in 0.1 s of wall time)
    assert c.log_ns(T0 + 20_000_000, 100.0) == T0 + 20_000_000
    assert c.anchor_ns == T0 + 20_000_000 and c.anchor_vehicle_s == 100.0
    assert c.log_ns(T0 + 30_000_000, 100.5) == T0 + 20_000_000 + 500_000_000
    assert c.log_ns(T0 + 120_000_000, 101.0) == T0 + 1_020_000_000
    # an item without a vehicle time after the anchor: "now" as the vehicle clock last said
    assert c.log_ns(T0 + 130_000_000, None) == T0 + 1_020_000_000
    # real-time jitter: a vehicle time below the last log_time is raised to it, then it goes on
    assert c.log_ns(T0 + 140_000_000, 100.998) == T0 + 1_020_000_000
    assert c.log_ns(T0 + 150_000_000, 101.004) == T0 + 1_024_000_000
    assert c.clamped == 2
    assert c.log_ns(T0, float("nan")) == T0 + 1_024_000_000      # a broken time is no time


def test_log_time_follows_the_vehicle_times_and_publish_time_the_wall_times(tmp_path, link):
    """The daemon's calls, lockstep-like: the wall clock runs 10x faster than the vehicle's."""
    from vtol_offboard.controller import ObserverFreeController

    mav, parser = link
    hb, imu = _sample_messages(mav, parser)[:2]
    cc = common.MAVLink(None, 1, 191)
    cmd = ObserverFreeController().update(0.004, (0, 0, -4), (0, 0, 0), (0.2, 0, 0.45), (0, 0, -9.8), (1, 0, -5))
    rec = FlightRecorder(tmp_path, name="clock")
    rec.mavlink_in(hb, T0)                                 # the first heartbeat: no vehicle time yet
    rec.event("info", "link bound", T0 + 1_000_000)
    vt0, wall0 = 42.0, T0 + 2_000_000
    for k in range(50):                                    # 250 Hz on the vehicle, 2500 Hz on the wall
        vt, wall = vt0 + k * 0.004, wall0 + k * 400_000
        out = cc.set_attitude_target_encode(k, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.5)
        out.pack(cc)
        rec.control_step(imu, out, cmd, {"p": (0, 0, -4), "phase": "mission"}, wall, wall + 50_000, vt)
        if k % 5 == 0:
            rec.mavlink_in(hb, wall + 100_000, vt)
    rec.phase("land", wall0 + 20_000_000, vt0 + 0.2)
    rec.close()
    _, records, meta = _read_all(rec.path)
    by = {}
    for _, ch, m in records:
        by.setdefault(ch.topic, []).append(m)
    anchor = wall0                                          # the wall time of the first vehicle-timed item
    state = by["/controller/state"]
    assert [m.log_time for m in state] == [anchor + k * 4_000_000 for k in range(50)]
    assert [m.publish_time for m in state] == [wall0 + k * 400_000 for k in range(50)]
    imus = by["/mavlink/in/HIGHRES_IMU"]
    assert [m.log_time for m in imus] == [m.log_time for m in state]
    outs = by["/mavlink/out/SET_ATTITUDE_TARGET"]
    assert [m.log_time for m in outs] == [m.log_time for m in state]                 # sent in the step
    assert [m.publish_time for m in outs] == [wall0 + k * 400_000 + 50_000 for k in range(50)]
    hbs = by["/mavlink/in/HEARTBEAT"]
    assert (hbs[0].log_time, hbs[0].publish_time) == (T0, T0)                   # before the anchor: wall
    assert [m.log_time for m in hbs[1:]] == [anchor + k * 4_000_000 for k in range(0, 50, 5)]
    logs = {json.loads(m.data)["message"]: m for m in by["/log"]}
    assert logs["link bound"].log_time == T0 + 1_000_000
    assert logs["phase: land"].log_time == anchor + 200_000_000
    assert logs["phase: land"].publish_time == wall0 + 20_000_000
    # the Foxglove timestamp inside the message is the log_time too (Foxglove plays by it)
    st = json.loads(logs["phase: land"].data)["timestamp"]
    assert st["sec"] * 10 ** 9 + st["nsec"] == anchor + 200_000_000
    # file order is log_time order: what players and review.replay rely on
    lt = [m.log_time for _, _, m in records]
    assert lt == sorted(lt)
    assert meta["recorder"]["log_time"] == "vehicle clock"
    assert int(meta["recorder"]["log_time_anchor_ns"]) == anchor
    assert float(meta["recorder"]["log_time_anchor_vehicle_s"]) == vt0
    # the tlog's timestamps are the log_time as well
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(rec.tlog_path, dialect="common")
    stamps = []
    while (m := conn.recv_match(type="HIGHRES_IMU")) is not None:
        stamps.append(m._timestamp)
    assert stamps[-1] - stamps[0] == pytest.approx(49 * 0.004, abs=1e-6)


def test_tlog_round_trips_through_pymavlink(tmp_path, link):
    from pymavlink import mavutil

    mav, parser = link
    msgs = _sample_messages(mav, parser)
    rec = FlightRecorder(tmp_path)
    for i, m in enumerate(msgs):
        rec.mavlink_in(m, T0 + i * 1_000_000)
    rec.close()
    conn = mavutil.mavlink_connection(rec.tlog_path, dialect="common")
    back = []
    while (m := conn.recv_match()) is not None:
        back.append(m)
    assert [m.get_type() for m in back] == [m.get_type() for m in msgs]
    for a, b in zip(back, msgs):
        assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert back[0]._timestamp == pytest.approx(T0 * 1e-9, abs=1e-6)
    assert back[-1]._timestamp - back[0]._timestamp == pytest.approx(0.001 * (len(msgs) - 1), abs=1e-6)


def test_never_blocks_drops_and_counts(tmp_path, link):
    mav, parser = link
    msg = _sample_messages(mav, parser)[1]
    rec = FlightRecorder(tmp_path, queue_size=50, ring_bytes=8192)
    assert rec.sync(30)
    os.kill(rec.recorder_pid, signal.SIGSTOP)   # a recorder process stuck on a slow disk
    try:
        worst = worst_pump = 0.0
        for i in range(1000):
            t = time.perf_counter()
            rec.mavlink_in(msg, T0 + i)
            worst = max(worst, time.perf_counter() - t)
            if i % 25 == 0:
                t = time.perf_counter()
                rec.pump()                       # as the loop's timer does: full ring, no waiting
                worst_pump = max(worst_pump, time.perf_counter() - t)
        rec.pump()
        # the bounds catch waiting for the stopped process (that would be seconds), not the
        # scheduling of a loaded machine (a 6 ms call was seen with a neighbour on both cores)
        assert worst < 0.05 and worst_pump < 0.25, (worst, worst_pump)
        # the ring (8 KiB) takes a few hundred messages, the rest is dropped and counted
        assert 500 <= rec.dropped < 1000, rec.dropped
    finally:
        os.kill(rec.recorder_pid, signal.SIGCONT)
    dropped = rec.dropped
    rec.close()
    rec.mavlink_in(msg, T0)  # after close: dropped, never an error
    assert rec.dropped == dropped + 1
    summary, records, meta = _read_all(rec.path)
    assert int(meta["recorder"]["dropped"]) == dropped
    assert len([1 for _, c, _ in records if c.topic == "/mavlink/in/HIGHRES_IMU"]) == 1000 - dropped


def test_flushes_a_chunk_at_least_once_a_second(tmp_path, link):
    mav, parser = link
    msg = _sample_messages(mav, parser)[1]
    rec = FlightRecorder(tmp_path, flush_interval=0.2)
    for i in range(100):
        rec.mavlink_in(msg, T0 + i)
    # the recorder process's start (a fresh interpreter) is not what is measured: first wait
    # until it has the 200 records (JSON + raw) in its MCAP, then time its flush timer (0.2 s)
    deadline = time.monotonic() + 30.0
    while rec.written < 200 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert rec.written == 200, rec.stats()
    written_at = time.monotonic()
    while rec.flushed < 200 and time.monotonic() < written_at + 5.0:
        time.sleep(0.005)
    flushed_after = time.monotonic() - written_at
    assert rec.flushed == rec.written == 200, rec.stats()
    assert flushed_after <= 1.0, f"on disk {flushed_after:.2f} s after it was written (flush interval 0.2 s)"
    rep = recover(rec.path, str(tmp_path / "copy.mcap"))  # readable while still open
    assert rep.messages == 200 and not rep.had_summary
    rec.close()
    with pytest.raises(ValueError):
        FlightRecorder(tmp_path, flush_interval=2.0)


_CHILD = textwrap.dedent("""
    import sys, time
    from pymavlink.dialects.v20 import common
    from vtol_offboard.recording import FlightRecorder
    mav, parser = common.MAVLink(None, 1, 1), common.MAVLink(None)
    rec = FlightRecorder(sys.argv[1], flush_interval=0.1)
    print(rec.path, flush=True)
    last = -1
    i = 0
    while True:
        m = mav.highres_imu_encode(i, 0.1, 0.2, -9.8, 0, 0, 0, 0.2, 0, 0.45, 1013, 0, 0, 20, 511)
        buf = m.pack(mav); mav.seq = (mav.seq + 1) % 256
        rec.mavlink_in(parser.decode(bytearray(buf)), 1_700_000_000_000_000_000 + i * 4_000_000)
        rec.controller_state({"u_t": 9.8, "latency": 1e-4, "i": i}, 1_700_000_000_000_000_000 + i * 4_000_000)
        i += 1
        if i % 200 == 0:
            time.sleep(0.01)
        if rec.flushed != last:
            last = rec.flushed
            print(last, flush=True)
""")


def test_sigkill_mid_recording_then_recover_keeps_99_percent(tmp_path):
    """The daemon and its recorder process killed together (systemd's SIGKILL of the unit's
    cgroup, a power cut): the file has no summary, ``recover`` keeps the flushed chunks.  (The
    daemon killed alone: tests/test_recording_process.py, the recorder finishes the file.)"""
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(tmp_path)], stdout=subprocess.PIPE,
                            text=True, cwd=os.path.dirname(os.path.dirname(__file__)),
                            start_new_session=True)
    try:
        path = proc.stdout.readline().strip()
        flushed = 0
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            flushed = int(line)
            if flushed >= 20000:
                break
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(10)
    assert flushed >= 20000, "the child did not record enough before the deadline"
    from vtol_offboard.recording.recover import is_complete
    from vtol_offboard.review import FlightLog, LogError

    assert not is_complete(path)  # no summary: it really was cut short
    with pytest.raises(LogError, match="--recover"):
        FlightLog.open(path)
    rep = recover(path)
    assert not rep.had_summary
    assert rep.messages >= 0.99 * flushed, rep.describe()
    summary, records, _ = _read_all(rep.output)
    assert summary is not None and summary.statistics.message_count == rep.messages
    from vtol_offboard.commands import review

    class A:
        logs = [path]
        recover = True
        output = str(tmp_path / "cli.mcap")

    assert review.main(A) == 0
