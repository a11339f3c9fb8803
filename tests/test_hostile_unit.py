"""Unit-level fuzz: injector datagrams straight into the daemon's message path, *from the
autopilot's own address* (the bound link lets them through to the parser and the controller).

A synchronous scripted PX4 (no threads, no event loop, no SITL) flies one ``service.Daemon`` to
take-off on a synthetic 250 Hz clock; then garbage from ``sitl_stub.injector.datagrams(seed,
as_autopilot=True)`` is interleaved with the genuine stream until the daemon fails safe or the
episode's budget is spent, and a new episode starts.  The daemon's own handlers are called the
way its event loop calls them (``_on_readable`` for a readable socket, ``_supervise`` on its
timer), so an exception escaping them is a crash of the real daemon.

Must hold: nothing escapes, no handler error counted, every datagram the daemon sent (read on
the scripted autopilot's socket) is finite and for the autopilot (or a broadcast HEARTBEAT /
STATUSTEXT), every SET_ATTITUDE_TARGET in 0..1 thrust and the rate limit, and an episode that
stops commanding has asked the autopilot to hold (or the "pilot" took over).
"""
from __future__ import annotations

import collections
import io
import math
import os
import socket
import threading

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl_stub import injector  # noqa: E402
from vtol_offboard.autopilot.px4 import custom_mode  # noqa: E402
from vtol_offboard.autopilot.sequence import Phase  # noqa: E402
from vtol_offboard.config import Config  # noqa: E402
from vtol_offboard.link import Link  # noqa: E402
from vtol_offboard.reference import Waypoint  # noqa: E402
from vtol_offboard.service import Console, Daemon, NullRecorder  # noqa: E402

R1 = (0.2153, 0.0138, 0.4334)
LOITER = custom_mode(4, 3)
BROADCAST_OK = {"HEARTBEAT", "STATUSTEXT"}


def nonfinite(msg) -> str:
    for name in msg.get_fieldnames():
        v = getattr(msg, name)
        for x in (v if isinstance(v, (list, tuple)) else (v,)):
            if isinstance(x, float) and not math.isfinite(x):
                return name
    return ""


class ScriptedPX4:
    """Just enough PX4 for the daemon's sequence: streams, heartbeat, arm, mode, acks."""

    def __init__(self, daemon_port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.addr = ("127.0.0.1", daemon_port)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser.robust_parsing = True
        self.t_us = 5_000_000
        self.k = 0
        self.armed = False
        self.mode = custom_mode(3)
        self.received = []          # every message the daemon sent us
        self.unparsed = 0

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def send_raw(self, data: bytes):
        if data:
            self.sock.sendto(data, self.addr)

    def heartbeat(self):
        self.send(mavlink.MAVLink_heartbeat_message(2, 12, 1 | (128 if self.armed else 0), self.mode, 4, 3))

    def streams(self):
        """One 4 ms tick: HIGHRES_IMU (level, at rest, or hovering), position every 5th, heartbeat every 25th."""
        self.k += 1
        self.t_us += 4000
        self.send(mavlink.MAVLink_highres_imu_message(self.t_us, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, *R1,
                                                      1013.0, 0.0, 0.0, 20.0, 0x1FF, 0))
        if self.k % 5 == 0:
            self.send(mavlink.MAVLink_local_position_ned_message(self.t_us // 1000, 0.0, 0.0, -0.0, 0, 0, 0))
        if self.k % 25 == 1:
            self.heartbeat()

    def answer(self):
        """Read what the daemon sent; act on commands as PX4 would."""
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return
            try:
                msgs = self.parser.parse_buffer(data) or ()
            except Exception:  # noqa: BLE001
                self.unparsed += 1
                continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.unparsed += 1
                    continue
                self.received.append(m)
                if m.get_type() == "COMMAND_LONG":
                    if m.command == 400:
                        self.armed = m.param1 == 1
                    elif m.command == 176:
                        self.mode = custom_mode(int(m.param2), int(m.param3))
                    self.send(mavlink.MAVLink_command_ack_message(m.command, 0, 0, 0, 255, 0))
                    self.heartbeat()

    def close(self):
        self.sock.close()


def make_daemon(cfg):
    """A Daemon wired as ``Daemon.run`` wires it, without its event loop."""
    d = Daemon(cfg, "udpin:127.0.0.1:0", [Waypoint(0, 0, -3, 100.0)], land=True, log_dir=None,
               console=Console(stream=io.StringIO()))
    d.link = Link(d.url, system_id=cfg.link.system_id, component_id=cfg.link.component_id,
                  gcs_system_ids=cfg.link.gcs_system_ids)
    d.rec = NullRecorder()
    d._meta = {}
    d._stop = threading.Event()     # is_set()/set(), as the asyncio.Event the loop uses
    return d


def step(d, ap):
    d._on_readable()
    d._supervise()
    ap.answer()


def episode(seed_stream, budget: int, per_tick: int):
    cfg = Config().with_(link={"lockstep": True}, magfield={"vector": R1})
    d = make_daemon(cfg)
    ap = ScriptedPX4(d.link.conn.port.getsockname()[1])
    try:
        for _ in range(3000):                       # to take-off on the synthetic clock (~ 3 s)
            ap.streams()
            step(d, ap)
            if d.seq is not None and d.seq.phase is Phase.LIFTOFF:
                # the scripted autopilot does not fly: skip its lift-off ramp (tests/test_takeoff.py)
                d.seq.on_liftoff(d.now(), d.p, d.v)
            if d.seq is not None and d.seq.phase is Phase.TAKEOFF and d.steps > 50:
                break
        assert d.seq is not None and d.seq.phase is Phase.TAKEOFF, d.console.q
        steps_before = d.steps
        kinds = collections.Counter()
        sent = 0
        while sent < budget and not d.seq.finished:
            ap.streams()
            for _ in range(per_tick):
                kind, data = next(seed_stream)
                kinds[kind] += 1
                sent += 1
                ap.send_raw(data)
            step(d, ap)
        for _ in range(50):                         # let a failsafe play out (hold asked, confirmed)
            ap.streams()
            step(d, ap)
        return d, ap, kinds, d.steps - steps_before
    finally:
        d.link.close()
        ap.close()


@pytest.mark.timeout(240)   # ~30 s of CPU; 120 s wall was exceeded beside six busy workers
def test_autopilot_garbage_never_crashes_the_daemon_nor_leaves_a_bad_command():
    stream = injector.datagrams(20261213, as_autopilot=True)
    total = collections.Counter()
    outcomes = collections.Counter()
    reasons = collections.Counter()
    controlled_on_garbage = 0
    sats = 0
    episodes = 0
    while sum(total.values()) < 1500:
        d, ap, kinds, steps = episode(stream, budget=600, per_tick=2)
        episodes += 1
        total.update(kinds)
        controlled_on_garbage += steps
        assert d.counters.get("dispatch_errors", 0) == 0, list(d.console.q)
        assert d.counters.get("read_errors", 0) == 0, list(d.console.q)
        assert ap.unparsed == 0
        for m in ap.received:
            typ = m.get_type()
            assert not nonfinite(m), (typ, nonfinite(m))
            if hasattr(m, "target_system"):
                assert (m.target_system, m.target_component) == (1, 1), m
            else:
                assert typ in BROADCAST_OK, m
            if typ == "SET_ATTITUDE_TARGET":
                sats += 1
                assert 0.0 <= m.thrust <= 1.0, m
                assert max(abs(m.body_roll_rate), abs(m.body_pitch_rate), abs(m.body_yaw_rate)) <= 6.0 + 1e-6, m
        phase = d.seq.phase
        outcomes[phase.value] += 1
        if d.seq.finished or phase in (Phase.FAILSAFE, Phase.STOPPING):
            # stopped commanding: the autopilot was asked to hold or land, or the garbage claimed
            # something the autopilot decides itself: a mode change (a pilot takeover: the pilot
            # has it) or a reboot (its clock restarted: nothing of ours is in charge any more)
            asked_hold = any(m.get_type() == "COMMAND_LONG" and m.command == 176
                             and (int(m.param2), int(m.param3)) in ((4, 3), (4, 6)) for m in ap.received)
            reason = (d.failsafe_reaction or ("",))[0]
            assert asked_hold or reason in ("takeover", "autopilot_reboot"), (phase, d.seq.reason, reason)
            reasons[reason] += 1
    assert set(total) == set(injector.KINDS), total      # every kind went in
    assert episodes >= 2 and sats > 1000
    assert controlled_on_garbage > 50, "the controller never ran while garbage came in"
    print(f"\n{episodes} episodes, {sum(total.values())} datagrams, outcomes {dict(outcomes)}, reasons {dict(reasons)}, "
          f"{controlled_on_garbage} controller steps under garbage")


EXTREMES = (3.4e38, -3.4e38, 1e-45, -1e-45, 1e4, -1e4, 0.0, 1e19)


@pytest.mark.timeout(60)
def test_mutated_autopilot_imu_through_the_controller_stays_finite_and_bounded():
    """Genuine HIGHRES_IMU samples (valid CRC, the autopilot's address, time moving on) with
    accelerometer / magnetometer fields replaced by finite extremes: the control law runs on
    them; every command stays finite, 0..1 thrust, within the rate limit; nothing escapes."""
    import random
    rng = random.Random(7)
    cfg = Config().with_(link={"lockstep": True}, magfield={"vector": R1})
    d = make_daemon(cfg)
    ap = ScriptedPX4(d.link.conn.port.getsockname()[1])
    mutated = 0
    try:
        for _ in range(3000):
            ap.streams()
            step(d, ap)
            if d.seq is not None and d.seq.phase is Phase.LIFTOFF:
                # the scripted autopilot does not fly: skip its lift-off ramp (tests/test_takeoff.py)
                d.seq.on_liftoff(d.now(), d.p, d.v)
            if d.seq is not None and d.seq.phase is Phase.TAKEOFF and d.steps > 50:
                break
        assert d.seq.phase is Phase.TAKEOFF
        n0 = d.steps
        for _ in range(1500):
            ap.k += 1
            ap.t_us += 4000
            acc = [0.0, 0.0, -9.80665]
            mag = list(R1)
            if rng.random() < 0.3:
                mutated += 1
                for v in (acc, mag):
                    for i in rng.sample(range(3), rng.randint(1, 3)):
                        v[i] = rng.choice(EXTREMES)
            ap.send(mavlink.MAVLink_highres_imu_message(ap.t_us, *acc, 0.0, 0.0, 0.0, *mag,
                                                        1013.0, 0.0, 0.0, 20.0, 0x1FF, 0))
            if ap.k % 5 == 0:
                ap.send(mavlink.MAVLink_local_position_ned_message(ap.t_us // 1000, 0, 0, 0, 0, 0, 0))
            if ap.k % 25 == 1:
                ap.heartbeat()
            step(d, ap)
            if d.seq.finished:
                break
        steps = d.steps - n0
    finally:
        d.link.close()
        ap.close()
    assert d.counters.get("dispatch_errors", 0) == 0, list(d.console.q)
    sats = [m for m in ap.received if m.get_type() == "SET_ATTITUDE_TARGET"]
    for m in ap.received:
        assert not nonfinite(m), m
    for m in sats:
        assert 0.0 <= m.thrust <= 1.0 and max(abs(m.body_roll_rate), abs(m.body_pitch_rate),
                                              abs(m.body_yaw_rate)) <= 6.0 + 1e-6, m
    assert mutated > 100 and steps > 100, (mutated, steps, d.seq.phase, d.seq.reason)
    print(f"\n{mutated} mutated samples, {steps} controller steps, phase {d.seq.phase.value} "
          f"({d.seq.reason}), counters {dict(d.counters)}")


def test_injector_is_seeded_and_covers_every_kind():
    a = injector.datagrams(5)
    b = injector.datagrams(5)
    first = [next(a) for _ in range(2000)]
    assert first == [next(b) for _ in range(2000)]
    assert {k for k, _ in first} == set(injector.KINDS)
    c = injector.datagrams(6)
    assert [next(c) for _ in range(50)] != first[:50]
    # as_autopilot: random and mutated messages carry the autopilot's ids
    for kind, data in (x for x in (next(injector.datagrams(9, as_autopilot=True, kinds=("random_message",)))
                                   for _ in range(1))):
        assert data[5:7] == bytes((1, 1)), data[:10]
