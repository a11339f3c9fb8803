"""MAVLink 2 signing on the companion link (key from ``[signing] key_file``).

Unit level (vtol_offboard.link.Link on loopback): unsigned and wrongly signed messages are
dropped before anything reads them and counted apart; a spoofed autopilot heartbeat cannot
bind a signed link; a forged packet with a far-future timestamp does not block the genuine
stream (pymavlink records the timestamp before verifying; the link verifies first).
End to end: sitl_stub ``--signing-key`` and the daemon share a key and fly; the daemon signs
everything it sends; forged / unsigned GCS setpoints forwarded by the autopilot are ignored
and counted, a correctly signed one is obeyed.
"""
from __future__ import annotations

import os
import signal
import socket

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from bench import reliability  # noqa: E402
from sitl_stub import injector  # noqa: E402
from vtol_offboard.link import Link  # noqa: E402

KEY = bytes(range(32))
WRONG = bytes(range(100, 132))


def _sock():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _packer(sysid, compid, key=None, timestamp=None):
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = injector.signing_timestamp() if timestamp is None else timestamp
    return mav


HB = mavlink.MAVLink_heartbeat_message(2, 12, 1, 3 << 16, 3, 3)


@pytest.fixture
def signed_link():
    link = Link("udpin:127.0.0.1:0", signing_key=KEY)
    port = link.conn.port.getsockname()[1]
    yield link, ("127.0.0.1", port)
    link.close()


def _read_all(link, expect_datagrams):
    out = []
    for _ in range(50):
        out += link.read()
        s = link.stats
        if s["in"] + s["unsigned"] + s["bad_signature"] + s["bad_data"] + s["stranger_datagrams"] >= expect_datagrams:
            break
    return out


def test_unsigned_or_wrongly_signed_never_bind_a_signed_link(signed_link):
    link, addr = signed_link
    spoof = _sock()
    spoof.sendto(HB.pack(_packer(1, 1)), addr)                  # unsigned "autopilot"
    spoof.sendto(HB.pack(_packer(1, 1, WRONG)), addr)           # signed with another key
    got = _read_all(link, 2)
    assert got == [] and link.stats["unsigned"] == 1 and link.stats["bad_signature"] == 1
    genuine = _sock()
    genuine.sendto(HB.pack(_packer(1, 1, KEY)), addr)
    got = _read_all(link, 3)
    assert [m.get_type() for m, _ in got] == ["HEARTBEAT"] and got[0][1] == genuine.getsockname()
    spoof.close()
    genuine.close()


def test_the_same_spoof_binds_an_unsigned_link():
    """Why signing matters: without it the first autopilot heartbeat wins (trust on first use)."""
    link = Link("udpin:127.0.0.1:0")
    try:
        spoof = _sock()
        spoof.sendto(HB.pack(_packer(1, 1)), ("127.0.0.1", link.conn.port.getsockname()[1]))
        got = _read_all(link, 1)
        assert [m.get_type() for m, _ in got] == ["HEARTBEAT"]
        spoof.close()
    finally:
        link.close()


def test_forged_future_timestamp_does_not_block_the_genuine_stream(signed_link):
    link, addr = signed_link
    peer = _sock()
    now = injector.signing_timestamp()
    sp = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 191, 1, 0b110111111000, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0)
    peer.sendto(sp.pack(_packer(255, 190, WRONG, timestamp=now + 10 ** 12)), addr)   # forged, far future
    peer.sendto(sp.pack(_packer(255, 190, KEY, timestamp=now)), addr)               # genuine
    got = _read_all(link, 2)
    assert link.stats["bad_signature"] == 1
    assert [m.get_type() for m, _ in got] == ["SET_POSITION_TARGET_LOCAL_NED"]
    # a replay of the genuine packet (same timestamp) is refused
    peer.sendto(sp.pack(_packer(255, 190, KEY, timestamp=now)), addr)
    assert _read_all(link, 3) == [] and link.stats["bad_signature"] == 2
    peer.close()


def test_daemon_signs_what_it_sends(signed_link):
    link, addr = signed_link
    peer = _sock()
    peer.sendto(HB.pack(_packer(1, 1, KEY)), addr)
    (m, a), = _read_all(link, 1)
    link.bind(a, 1, 1)
    assert link.heartbeat() and link.attitude_target(0, (0.0, 0.0, 0.0), 0.0)
    parser = mavlink.MAVLink(None)
    parser.signing.secret_key = KEY          # no allow_unsigned callback: unsigned would be BAD_DATA
    msgs = []
    peer.settimeout(2)
    for _ in range(2):
        msgs += parser.parse_buffer(peer.recv(65536)) or []
    assert [x.get_type() for x in msgs] == ["HEARTBEAT", "SET_ATTITUDE_TARGET"]
    assert all(x.get_header().incompat_flags & 1 for x in msgs)
    peer.close()


@pytest.mark.e2e
@pytest.mark.timeout(150)
def test_signed_flight_ignores_and_counts_forgeries_and_obeys_a_signed_setpoint(tmp_path):
    sched = []
    ts0 = injector.signing_timestamp()
    n = 40
    for i in range(n):
        for kind, dg in injector.signed_setpoints(KEY, WRONG, seed=i, target=(3.0, 4.0, -6.0), timestamp=ts0 + i):
            if kind != "signed":
                sched.append((12.0 + 0.02 * i, kind, dg))
    # then one genuine GCS setpoint: N 1.5, E 0, D -3 (inside the fence)
    (_, good), = [x for x in injector.signed_setpoints(KEY, WRONG, target=(1.5, 0.0, -3.0), timestamp=ts0 + 10 * n)
                  if x[0] == "signed"]
    sched.append((14.0, "signed", good))
    # a GCS target is held until stopped: SIGTERM at t = 28 s hands the vehicle to the autopilot's hold
    with reliability.Rig(str(tmp_path), ("--target", "0,0,-3", "--hold", "6"), seed=3, key=KEY,
                         signed_injection=sched) as rig:
        assert rig.proxy.at(28.0).wait(90), rig.output()[-2000:]
        rig.signal(signal.SIGTERM)
        code = rig.wait(30)
        rig.proxy.at(rig.proxy.truth.sim_t + 1.0).wait(10)
        rig.stop()
        t = rig.proxy.truth
        s = rig.summary()
        out = rig.output()
    assert code == 0, out[-3000:]
    link = s["link"]
    assert link["unsigned"] >= n and link["bad_signature"] >= n, link     # ignored and counted
    assert t.injected["unsigned"] == n and t.injected["wrongly_signed"] == n
    assert t.daemon_messages > 3000 and t.daemon_unsigned == 0 and t.daemon_unparsed == 0   # all signed
    assert t.nonfinite == [] and t.wrong_target == []
    # the forged target (3, 4, -6) was never flown; the signed one (1.5, 0, -3) was
    assert 1.2 < t.max_x < 2.0, t.max_x
    assert t.armed_ever and t.mode == (4, 3), t.modes_seen     # AUTO.LOITER after the SIGTERM
