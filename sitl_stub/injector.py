"""A hostile MAVLink injector: seeded random and mutated datagrams for a companion's port.

    python -m sitl_stub.injector --target 127.0.0.1:14540 --count 100000 --seed 1

It is what an untrusted link throws at a daemon: valid messages of every type with random
fields (NaN, Inf, huge floats included), bad CRCs, truncated packets, wrong length bytes,
unknown message ids, wrong target systems, heartbeats from stranger systems (one even claiming
to be system 1 from another address), sequence jumps, sensor timestamps going backwards, and
setpoints or commands that a GCS or a stranger might send.  ``datagrams(seed)`` is pure and
deterministic (the same seed gives the same bytes); ``main`` sends them over UDP at a bounded
rate to an address on this machine and says how many went out of each kind.

Signed variants (``signing_key``) produce MAVLink 2 packets signed with a key, so a signing test
can inject correctly signed, wrongly signed and unsigned setpoints side by side.
"""
from __future__ import annotations

import argparse
import collections
import os
import random
import socket
import struct
import sys
import time
from typing import Iterator

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

KINDS = (
    "random_message", "nan_inf_fields", "bad_crc", "truncated", "wrong_length", "unknown_msgid",
    "wrong_target", "stranger_heartbeat", "spoofed_autopilot_heartbeat", "sequence_jump",
    "imu_time_backwards", "gcs_setpoint", "stranger_command", "garbage",
)
_FLOAT_SPECIALS = (float("nan"), float("inf"), float("-inf"), 3.4e38, -3.4e38, 1e-45, 0.0, -0.0)
_INT_RANGES = {
    "uint8_t": (0, 0xFF), "int8_t": (-0x80, 0x7F), "char": (32, 126),
    "uint16_t": (0, 0xFFFF), "int16_t": (-0x8000, 0x7FFF),
    "uint32_t": (0, 0xFFFFFFFF), "int32_t": (-0x80000000, 0x7FFFFFFF),
    "uint64_t": (0, 0xFFFFFFFFFFFFFFFF), "int64_t": (-0x8000000000000000, 0x7FFFFFFFFFFFFFFF),
}
_MESSAGE_CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)


def _random_field(rng: random.Random, ftype: str, length: int, specials: bool):
    def one():
        if ftype in ("float", "double"):
            if specials and rng.random() < 0.5:
                return rng.choice(_FLOAT_SPECIALS)
            return rng.uniform(-1e4, 1e4)
        lo, hi = _INT_RANGES[ftype]
        return rng.randint(lo, hi)

    if ftype == "char":
        n = length or 1
        return bytes(rng.randint(32, 126) for _ in range(rng.randint(0, n)))
    if length:
        return [one() for _ in range(length)]
    return one()


def random_message(rng: random.Random, cls=None, specials: bool = False):
    """A message of ``cls`` (default: any type) with every field random."""
    cls = cls or rng.choice(_MESSAGE_CLASSES)
    values = [_random_field(rng, t, n, specials) for t, n in zip(cls.fieldtypes, cls.array_lengths)]
    # The constructor takes the fields in the declared order (fieldnames), like *_encode.
    return cls(*values)


def _packer(rng: random.Random, sysid: int, compid: int, key: bytes | None = None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = rng.randint(0, 255)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = 0
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1
    return mav


def _pack(msg, mav) -> bytes:
    try:
        return msg.pack(mav)
    except (struct.error, TypeError, ValueError, OverflowError):
        return b""


def datagrams(seed: int, *, autopilot: tuple[int, int] = (1, 1), own: tuple[int, int] = (1, 191),
              kinds: tuple[str, ...] = KINDS, as_autopilot: bool = False) -> Iterator[tuple[str, bytes]]:
    """Endless seeded stream of (kind, datagram) a hostile or confused link might carry.

    ``as_autopilot``: the random, NaN/Inf and mutated messages all carry the autopilot's system
    and component ids (garbage *from the autopilot itself*, e.g. a fuzz of the daemon's parser
    and control path through the address it is bound to); the other kinds keep their sources.
    """
    rng = random.Random(seed)
    stranger = _packer(rng, 42, 1)
    gcs = _packer(rng, 255, 190)
    spoof = _packer(rng, autopilot[0], autopilot[1])
    sources = (spoof,) if as_autopilot else (stranger, gcs, spoof)
    imu_t = 10_000_000_000
    while True:
        kind = rng.choice(kinds)
        if kind == "random_message":
            yield kind, _pack(random_message(rng), rng.choice(sources))
        elif kind == "nan_inf_fields":
            cls = rng.choice((mavlink.MAVLink_highres_imu_message, mavlink.MAVLink_local_position_ned_message,
                              mavlink.MAVLink_global_position_int_message, mavlink.MAVLink_command_long_message,
                              mavlink.MAVLink_set_position_target_local_ned_message, rng.choice(_MESSAGE_CLASSES)))
            yield kind, _pack(random_message(rng, cls, specials=True), rng.choice(sources))
        elif kind in ("bad_crc", "truncated", "wrong_length", "sequence_jump"):
            raw = bytearray(_pack(random_message(rng), rng.choice(sources)))
            if len(raw) < 12:
                continue
            if kind == "bad_crc":
                raw[-1] ^= 1 + rng.randrange(255)
            elif kind == "truncated":
                raw = raw[: rng.randrange(1, len(raw))]
            elif kind == "wrong_length":
                raw[1] = rng.randrange(256)
            else:
                raw[4] = rng.randrange(256)  # seq byte of MAVLink 2; the CRC now fails too
            yield kind, bytes(raw)
        elif kind == "unknown_msgid":
            raw = bytearray(_pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), stranger))
            msgid = rng.choice((40000, 50123, 0xFFFFFF))
            raw[7:10] = msgid.to_bytes(3, "little")
            yield kind, bytes(raw)
        elif kind == "wrong_target":
            msg = mavlink.MAVLink_command_long_message(rng.randint(2, 254), 0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                                       0, 0, 21196, 0, 0, 0, 0, 0)
            yield kind, _pack(msg, gcs)
        elif kind == "stranger_heartbeat":
            yield kind, _pack(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                                0x81, 6 << 16, 4, 3), stranger)
        elif kind == "spoofed_autopilot_heartbeat":
            # Claims to be the autopilot, disarmed in MANUAL: must not be believed from elsewhere.
            yield kind, _pack(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                                0x01, 1 << 16, 3, 3), spoof)
        elif kind == "imu_time_backwards":
            imu_t -= rng.randint(1, 10_000_000)
            yield kind, _pack(mavlink.MAVLink_highres_imu_message(imu_t, 0, 0, -9.8, 0, 0, 0, 0.2, 0, 0.45,
                                                                  1013, 0, 0, 20, 0x1FF, 0), spoof)
        elif kind == "gcs_setpoint":
            msg = mavlink.MAVLink_set_position_target_local_ned_message(
                0, own[0], own[1], mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000,
                rng.choice((1e9, float("nan"), rng.uniform(-500, 500))), rng.uniform(-500, 500),
                rng.uniform(-500, 50), 0, 0, 0, 0, 0, 0, 0, 0)
            yield kind, _pack(msg, gcs)
        elif kind == "stranger_command":
            cmd = rng.choice((mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE,
                              mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL))
            msg = mavlink.MAVLink_command_long_message(own[0], own[1], cmd, 0, 0, 0, 0, 0, 0, 0, 0)
            yield kind, _pack(msg, stranger)
        else:  # garbage
            yield kind, bytes(rng.randrange(256) for _ in range(rng.randint(1, 300)))


def signed_setpoints(key: bytes, wrong_key: bytes, own: tuple[int, int] = (1, 191), seed: int = 0,
                     target=(3.0, 4.0, -6.0), timestamp: int | None = None):
    """(kind, datagram) triples of one setpoint: correctly signed, wrongly signed, unsigned.

    ``timestamp``: the signature timestamp (10 us units since 2015-01-01, default: now).  A
    receiver rejects a timestamp that does not move forward per (link, system, component), and
    a new stream's first one more than a minute old, so a series needs rising, recent values."""
    if timestamp is None:
        timestamp = signing_timestamp()
    rng = random.Random(seed)
    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        0, own[0], own[1], mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, *target, 0, 0, 0, 0, 0, 0, 0, 0)
    out = []
    for kind, k in (("signed", key), ("wrongly_signed", wrong_key), ("unsigned", None)):
        mav = _packer(rng, 255, 190, k)
        if k is not None:
            mav.signing.timestamp = int(timestamp)
        out.append((kind, msg.pack(mav)))
    return out


def signing_timestamp(t: float | None = None) -> int:
    """MAVLink 2 signing timestamp (10 us units since 2015-01-01 UTC) of wall time t (default now)."""
    return int(((time.time() if t is None else t) - 1420070400) * 100_000)


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    host = host or "127.0.0.1"
    if not (host.startswith("127.") or host in ("localhost", "::1")):
        raise argparse.ArgumentTypeError(f"--target {text}: only loopback addresses are allowed")
    return host, int(port)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl_stub.injector", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--target", type=_address, default=("127.0.0.1", 14540),
                   help="loopback host:port to inject into (default 127.0.0.1:14540, the companion port)")
    p.add_argument("--count", type=int, default=10_000, help="datagrams to send (default 10000)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--rate", type=float, default=5000.0, help="datagrams per second at most (default 5000)")
    a = p.parse_args(argv)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    counts: collections.Counter = collections.Counter()
    gen = datagrams(a.seed)
    t0 = time.monotonic()
    for i in range(a.count):
        kind, data = next(gen)
        if data:
            try:
                sock.sendto(data, a.target)
            except OSError:
                counts["send_error"] += 1
        counts[kind] += 1
        if a.rate > 0:
            due = t0 + (i + 1) / a.rate
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # pacing a load generator on purpose, not a wait for an event
        if (i + 1) % 10_000 == 0:
            print(f"[injector] {i + 1}/{a.count} datagrams sent", file=sys.stderr, flush=True)
    print("[injector] sent: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
