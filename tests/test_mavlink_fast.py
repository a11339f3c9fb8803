"""vtol_offboard.mavlink_fast against pymavlink itself (issue 21 item 1).

The fast path must be invisible: for any datagram, ``FastParser.parse`` returns what
``mav.parse_buffer`` returns from a fresh state, attribute for attribute (fields, header,
``_msgbuf``, ``_crc``...), BAD_DATA included, with pymavlink's receive counters moved alike;
``AttitudeTargetPacker`` gives pymavlink's bytes and message.  Random values (hypothesis) for
every fast-path message, zero-truncated payloads, corrupted CRCs, concatenated and damaged
datagrams; the Link's send and read paths end to end on loopback.
"""
from __future__ import annotations

import math
import os
import random
import socket
import struct
import sys

import pytest
from hypothesis import given, settings, strategies as st

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import all as mavlink  # noqa: E402

from vtol_offboard import mavlink_fast as fast  # noqa: E402
from vtol_offboard.link import Link  # noqa: E402

CLASSES = {cls.msgname: cls for cls in mavlink.mavlink_map.values()}
HOT = [CLASSES[n] for n in fast.HOT_MESSAGES]

_INT_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
               "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1), "uint64_t": (0, 2**64 - 1),
               "int64_t": (-2**63, 2**63 - 1)}


def random_values(cls, rng: random.Random) -> list:
    """Values for every field; about a third of them zero so that payloads get truncated, and
    floats include NaN, infinities and denormals."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))

    def one(c_type):
        if rng.random() < 0.3:
            return 0.0 if c_type in ("float", "double") else 0
        if c_type in ("float", "double"):
            v = rng.choice([rng.uniform(-1e6, 1e6), rng.gauss(0, 1), math.nan, math.inf, -math.inf, 1e-40, -0.0])
            return struct.unpack("<f", struct.pack("<f", v))[0] if c_type == "float" else v
        lo, hi = _INT_RANGES[c_type]
        return rng.randint(lo, hi)

    vals = []
    for name, c_type in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[name]
        if c_type == "char":
            k = rng.randint(0, max(n, 1))
            vals.append(bytes(rng.randint(32, 126) for _ in range(k)) if k else b"")
        elif n:
            vals.append([one(c_type) for _ in range(n)])
        else:
            vals.append(one(c_type))
    return vals


def packer(rng, sysid=None, compid=None):
    mav = mavlink.MAVLink(None, srcSystem=sysid if sysid is not None else rng.randint(0, 255),
                          srcComponent=compid if compid is not None else rng.randint(0, 255))
    mav.seq = rng.randint(0, 255)
    return mav


def frame(cls, rng, **kw) -> bytes:
    return cls(*random_values(cls, rng)).pack(packer(rng, **kw))


def reference(data: bytes, mod=mavlink):
    """pymavlink's parse of one datagram from a fresh parser, and its counters."""
    mav = mod.MAVLink(None)
    mav.robust_parsing = True
    msgs = mav.parse_buffer(data) or []
    return msgs, (mav.total_packets_received, mav.total_bytes_received, mav.total_receive_errors)


def parsed(data: bytes, parser=None):
    if parser is None:
        mav = mavlink.MAVLink(None)
        mav.robust_parsing = True
        parser = fast.FastParser(mav)
    mav = parser.mav
    msgs = parser.parse(data)
    return msgs, (mav.total_packets_received, mav.total_bytes_received, mav.total_receive_errors)


def assert_same(got, want):
    assert len(got) == len(want), (got, want)
    for a, b in zip(got, want):
        assert type(a) is type(b)
        assert fast._same(a, b), (vars(a), vars(b))
        # what the consumers call
        assert a.get_type() == b.get_type() and a.get_srcSystem() == b.get_srcSystem()
        assert a.get_srcComponent() == b.get_srcComponent() and a.get_seq() == b.get_seq()
        assert a.get_msgbuf() == b.get_msgbuf() and type(a.get_msgbuf()) is type(b.get_msgbuf())
        assert str(a.to_dict()) == str(b.to_dict())      # str: NaN == NaN
        assert a.get_msgId() == b.get_msgId() and a.get_crc() == b.get_crc()


def test_every_hot_message_has_a_proven_decoder():
    p = fast.FastParser(mavlink.MAVLink(None))
    assert p.disproved == []
    assert sorted(p.decoders) == sorted(cls.id for cls in HOT)


def test_the_decoder_is_right_for_every_message_of_the_dialect():
    """Not only the hot ones: every class's decoder that proves itself reproduces pymavlink's
    decode (arrays, char[] strings, extensions), so adding a message to HOT_MESSAGES is safe;
    the few that do not (an __init__ converting its fields) would go to pymavlink."""
    rng = random.Random(21)
    refused = []
    for cls in CLASSES.values():
        try:
            dec = fast._Decoder(cls)
        except Exception:  # noqa: BLE001
            dec = None
        if dec is None or not fast.FastParser._proves(mavlink, cls, dec):
            refused.append(cls.msgname)
            continue
        for _ in range(3):
            buf = frame(cls, rng)
            want = mavlink.MAVLink(None).decode(bytearray(buf))
            got = dec.message(buf, fast.HEADER_V2.unpack_from(buf), want.get_crc())
            assert fast._same(got, want), cls.msgname
    # the refused are the classes whose __init__ turns char[] into str (keeping ``_<name>_raw``)
    assert all(any(hasattr(CLASSES[n](*fast.sample_values(CLASSES[n], 1)), f"_{f}_raw")
                   for f in CLASSES[n].fieldnames) for n in refused), refused
    assert not set(refused) & set(fast.HOT_MESSAGES)


@pytest.mark.parametrize("cls", HOT, ids=lambda c: c.msgname)
def test_random_fields_decode_as_pymavlink_decodes_them(cls):
    rng = random.Random(cls.id)
    p = fast.FastParser(mavlink.MAVLink(None))
    for _ in range(200):
        data = frame(cls, rng)
        got, gc = parsed(data, p)
        want, _ = reference(data)
        assert_same(got, want)
    assert p.stats["fast"] == 200 and p.stats["pymavlink"] == 0


@pytest.mark.parametrize("cls", HOT, ids=lambda c: c.msgname)
def test_all_zero_payload_truncated_to_one_byte(cls):
    data = cls(*fast.sample_values(cls, 0)).pack(mavlink.MAVLink(None, 1, 1))
    assert data[1] == 1
    assert_same(parsed(data)[0], reference(data)[0])


def test_a_payload_longer_than_the_class_knows_is_cut_as_pymavlink_cuts_it():
    """A newer dialect's extension fields (longer payload, same CRC_EXTRA) on an older class."""
    cls = CLASSES["HIGHRES_IMU"]
    mav = mavlink.MAVLink(None, 1, 1)
    body = cls(*random_values(cls, random.Random(3))).unpacker.pack(*([1] + [0.5] * 13 + [7, 2])) + b"\x09\x08"
    buf = bytearray(struct.pack("<BBBBBBBHB", 0xFD, len(body), 0, 0, 9, 1, 1, cls.id, 0)) + body
    crc = mavlink.x25crc(buf[1:])
    crc.accumulate(bytes((cls.crc_extra,)))
    data = bytes(buf + struct.pack("<H", crc.crc))
    want = reference(data)
    assert want[0][0].get_type() == "HIGHRES_IMU"
    assert_same(parsed(data)[0], want[0])
    del mav


@pytest.mark.parametrize("byte", [-1, -2, 1, 5, 12])
def test_a_corrupted_byte_is_rejected_and_counted_as_pymavlink_does(byte):
    cls = CLASSES["HIGHRES_IMU"]
    data = bytearray(frame(cls, random.Random(byte)))
    data[byte] ^= 0x40
    got, gc = parsed(bytes(data))
    want, wc = reference(bytes(data))
    assert_same(got, want)
    assert gc == wc
    if byte in (-1, -2, 12):
        assert [m.get_type() for m in got] == ["BAD_DATA"] and "CRC" in got[0].reason


def test_concatenated_mixed_and_damaged_datagrams_match_pymavlink():
    """Hot, cold, signed (no key: pymavlink accepts them) and v1 frames, garbage before,
    between and after, and a truncated tail, in random arrangements."""
    rng = random.Random(2121)
    signer = mavlink.MAVLink(None, 1, 1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 10**9
    cold = [CLASSES[n] for n in ("STATUSTEXT", "COMMAND_ACK", "PARAM_VALUE", "MISSION_COUNT")]
    p = fast.FastParser(mavlink.MAVLink(None))
    p.mav.robust_parsing = True
    for trial in range(400):
        parts = []
        for _ in range(rng.randint(1, 6)):
            r = rng.random()
            cls = rng.choice(HOT if r < 0.6 else cold)
            if r < 0.75:
                parts.append(frame(cls, rng))
            elif r < 0.82:
                parts.append(cls(*random_values(cls, rng)).pack(signer))
            elif r < 0.87:
                v1 = mavlink.MAVLink(None, 1, 1)
                parts.append(CLASSES["HEARTBEAT"](2, 12, 1, 0, 3, 3).pack(v1, force_mavlink1=True))
            elif r < 0.93:
                parts.append(bytes(rng.randint(0, 255) for _ in range(rng.randint(1, 20))))
            else:
                f = frame(cls, rng)
                parts.append(f[:rng.randint(1, len(f) - 1)])
        data = bytearray(b"".join(parts))
        if trial % 3 == 0 and data:
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        mav = mavlink.MAVLink(None)
        mav.robust_parsing = True
        before = (p.mav.total_packets_received, p.mav.total_bytes_received, p.mav.total_receive_errors)
        got = p.parse(bytes(data))
        want = mav.parse_buffer(bytes(data)) or []
        assert_same(got, want)
        after = (p.mav.total_packets_received, p.mav.total_bytes_received, p.mav.total_receive_errors)
        assert tuple(a - b for a, b in zip(after, before)) == (
            mav.total_packets_received, mav.total_bytes_received, mav.total_receive_errors)
    assert p.stats["fast"] > 500 and p.stats["pymavlink"] > 100


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=120), st.integers(0, 3))
def test_any_bytes_after_a_good_frame_parse_as_pymavlink_parses_them(tail, n):
    data = frame(CLASSES["HIGHRES_IMU"], random.Random(n)) * n + tail
    assert_same(parsed(data)[0], reference(data)[0])


def test_with_a_signing_key_every_frame_goes_to_pymavlink():
    mav = mavlink.MAVLink(None)
    mav.signing.secret_key = bytes(32)
    mav.robust_parsing = True
    p = fast.FastParser(mav)
    data = frame(CLASSES["HIGHRES_IMU"], random.Random(1))
    p.parse(data)
    assert p.stats == {"fast": 0, "pymavlink": 1}


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255), st.integers(0, 2**32 - 1),
       st.lists(st.floats(width=32, allow_nan=True), min_size=4, max_size=4), st.integers(0, 255))
def test_the_attitude_target_packer_gives_pymavlink_bytes(seq, ts, tc, tb, floats, mask):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    mav.seq = seq
    pk = fast.AttitudeTargetPacker(mav)
    assert pk.ok
    args = (tb, ts, tc, mask, [1.0, 0.0, 0.0, 0.0], *floats)
    m, buf = pk.pack(*args)
    ref = mavlink.MAVLink_set_attitude_target_message(*args)
    assert ref.pack(mav) == buf
    assert fast._same(m, ref) if not any(math.isnan(x) for x in floats) else bytes(m.get_msgbuf()) == buf
    assert mav.seq == seq       # like pack(): the sender advances it


def test_the_packer_steps_aside_when_signing():
    mav = mavlink.MAVLink(None, 1, 191)
    mav.signing.secret_key = bytes(32)
    mav.signing.sign_outgoing = True
    assert fast.AttitudeTargetPacker(mav).pack(0, 1, 1, 128, [1.0, 0, 0, 0], 0.0, 0.0, 0.0, 0.5) is None


def test_crc_without_fastcrc_is_pymavlink_x25():
    rng = random.Random(5)
    for _ in range(300):
        data = bytes(rng.randint(0, 255) for _ in range(rng.randint(0, 300)))
        init = rng.randint(0, 0xFFFF)
        ref = mavlink._x25crc_slow()
        ref.crc = init
        ref.accumulate(data)
        assert fast._crc_hqx(data, init) == ref.crc == fast.x25(data, init)


# ---------------------------------------------------------------------- through the Link


@pytest.fixture
def bound_link():
    link = Link("udpin:127.0.0.1:0")
    port = link.conn.port.getsockname()[1]
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind(("127.0.0.1", 0))
    ap.settimeout(2.0)
    link.bind(ap.getsockname(), 1, 1)
    yield link, ap, ("127.0.0.1", port)
    ap.close()
    link.close()


def dialect(link):
    """The link's pymavlink module: mavutil's dialect when it was opened (another test of the
    session may have switched mavutil to ``common``)."""
    return sys.modules[type(link.mav).__module__]


def test_link_sends_pymavlink_bytes_and_counts_as_pymavlink(bound_link):
    link, ap, _ = bound_link
    ref = dialect(link).MAVLink(None, srcSystem=link.system_id, srcComponent=link.component_id)
    sent = []
    link.on_sent = sent.append
    for k in range(300):
        rates, thrust = (0.01 * k, -0.2, 1e-7 * k), 0.5 + 1e-3 * k
        assert link.attitude_target(123456 + 4 * k, rates, thrust)
        got = ap.recv(1000)
        want = ref.set_attitude_target_encode(123456 + 4 * k, 1, 1, 128, [1.0, 0.0, 0.0, 0.0],
                                              *rates, thrust)
        assert got == want.pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert fast._same(sent[-1], want)
    assert link.mav.seq == 300 % 256 and link.mav.total_packets_sent == 300
    assert link.stats["out"] == 300
    # and a message sent the ordinary way continues the same sequence
    link.heartbeat()
    assert ap.recv(1000)[4] == 300 % 256


def test_link_refuses_non_finite_setpoints_before_packing(bound_link):
    link, ap, _ = bound_link
    assert not link.attitude_target(1, (0.0, math.nan, 0.0), 0.5)
    assert not link.attitude_target(1, (0.0, 0.0, 0.0), math.inf)
    assert link.stats["blocked_nonfinite"] == 2 and link.mav.seq == 0
    link.unbind()
    assert not link.attitude_target(1, (0.0, 0.0, 0.0), 0.5)
    assert link.stats["out"] == 0


def test_link_reads_fast_and_counts_a_bad_crc_as_before(bound_link):
    link, ap, addr = bound_link
    rng = random.Random(8)
    imu = frame(CLASSES["HIGHRES_IMU"], rng, sysid=1, compid=1)
    bad = bytearray(imu)
    bad[-1] ^= 0xFF
    ap.sendto(imu + frame(CLASSES["LOCAL_POSITION_NED"], rng, sysid=1, compid=1), addr)
    ap.sendto(bytes(bad), addr)
    ap.sendto(frame(CLASSES["STATUSTEXT"], rng, sysid=1, compid=1), addr)
    got = []
    for _ in range(100):
        got += link.read()
        if len(got) >= 3 and link.stats["bad_data"]:
            break
    assert [m.get_type() for m, _ in got] == ["HIGHRES_IMU", "LOCAL_POSITION_NED", "STATUSTEXT"]
    assert link.stats["bad_data"] == 1 and link.stats["in"] == 3
    assert_same([got[0][0]], reference(imu, dialect(link))[0])
    assert link._parser.stats["fast"] == 2


@pytest.mark.parametrize("name", ["common", "ardupilotmega", "all"])
def test_every_hot_message_of_a_dialect_is_proven(name):
    """mavutil's dialect is ``all`` unless something chose another (``common`` in some tests)."""
    mod = __import__(f"pymavlink.dialects.v20.{name}", fromlist=["MAVLink"])
    p = fast.FastParser(mod.MAVLink(None))
    assert p.disproved == [] and len(p.decoders) >= 20
    assert fast.AttitudeTargetPacker(mod.MAVLink(None, 1, 191)).ok
