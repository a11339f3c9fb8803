"""The MAVLink link: pymavlink, non-blocking, bound to one autopilot.

- ``Link(url)`` opens any pymavlink URL (``udpin:127.0.0.1:14540``, ``udpout:..``, ``tcp:..``,
  ``/dev/ttyACM0,921600``) as system ``system_id``, component 191 (onboard computer), MAVLink 2.
- ``read()`` drains everything readable without blocking and returns the decoded messages;
  the service calls it from ``loop.add_reader(link.fileno(), ...)``.
- Identity: a pymavlink ``udpin`` link answers every address that has sent to it (its
  ``clients`` set), so a stranger writing to the port would receive our commands, and could
  feed us measurements.  Here the UDP server socket is read directly (``recvfrom``), and once
  the autopilot's heartbeat is seen the link is *bound* to that address: datagrams from any
  other address are dropped before parsing (counted), and we send only to the bound address.
  Messages from other systems (or other components than the autopilot's, except a GCS's
  setpoints) are dropped by ``accept()``.
- ``send(msg)`` refuses a message with a non-finite float field (counted, never packed).
- Signing: ``signing_key`` (32 bytes) signs everything we send and, unless ``allow_unsigned``,
  unsigned (``stats["unsigned"]``) or wrongly signed / replayed (``stats["bad_signature"]``)
  messages are dropped by the parser, before anything reads them.  pymavlink's own check
  records a stream's timestamp *before* it verifies the signature, so one forged packet with a
  far-future timestamp would make every genuine message of that (link, system, component)
  "old" from then on (a denial of service by a single unauthenticated datagram);
  ``_check_signature`` below verifies first and records only authentic timestamps.  With
  ``allow_unsigned`` pymavlink accepts a wrongly signed message like an unsigned one.
"""
from __future__ import annotations

import hashlib
import math
import os
import select
import socket
import struct
import time
import types

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from .mavlink_fast import AttitudeTargetPacker, FastParser  # noqa: E402

if getattr(mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "2.0") != "2.0":  # imported earlier as v1
    mavutil.set_dialect(mavutil.current_dialect)

mavlink = mavutil.mavlink

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
# what a GCS may send us through the autopilot: a live target; a mission upload or clear seen
# (the daemon only notices it: mission_protocol.MissionWatch)
GCS_TYPES = ("SET_POSITION_TARGET_LOCAL_NED", "MISSION_COUNT", "MISSION_CLEAR_ALL")


def _finite_fields(msg) -> str:
    """Name of the first non-finite float field of msg ('' when all are finite)."""
    for name in msg.get_fieldnames():
        v = getattr(msg, name, None)
        if isinstance(v, float):
            if not math.isfinite(v):
                return name
        elif isinstance(v, (list, tuple)):
            for x in v:
                if isinstance(x, float) and not math.isfinite(x):
                    return name
    return ""


def _signature_reason(bad) -> bool:
    return "signature" in str(getattr(bad, "reason", "")).lower()


_SIGN_TS = struct.Struct("<IH")


def _check_signature(mav, msgbuf, src_system, src_component) -> bool:
    """pymavlink's MAVLink.check_signature with the order fixed: the signature is verified
    before the stream's timestamp is recorded (a forged packet must change nothing)."""
    sig = mav.signing
    tlow, thigh = _SIGN_TS.unpack(bytes(msgbuf[-12:-6]))
    timestamp = tlow + (thigh << 32)
    stream_key = (msgbuf[-13], src_system, src_component)
    h = hashlib.new("sha256")
    h.update(sig.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    last = sig.stream_timestamps.get(stream_key)
    if last is not None:
        if timestamp <= last:
            return False          # replayed or out of order
    elif timestamp + 6000 * 1000 < sig.timestamp:
        return False              # a new stream more than a minute old: a replay
    sig.stream_timestamps[stream_key] = timestamp
    sig.timestamp = max(sig.timestamp, timestamp)
    return True


class Link:
    def __init__(self, url: str, *, system_id: int = 1, component_id: int = 191,
                 signing_key: bytes | None = None, allow_unsigned: bool = False,
                 gcs_system_ids=(255,)):
        self.url = url
        self.system_id = int(system_id)
        self.component_id = int(component_id)
        self.gcs_system_ids = tuple(gcs_system_ids)
        self._signing = (signing_key, allow_unsigned)
        self.peer = None            # bound UDP address
        self.target_system = None   # the autopilot's ids once bound
        self.target_component = None
        self.stats = {"in": 0, "out": 0, "stranger_datagrams": 0, "other_system": 0,
                      "bad_data": 0, "bad_signature": 0, "unsigned": 0, "blocked_nonfinite": 0,
                      "send_errors": 0}
        self.on_sent = None         # callback(msg) after each send (the recorder)
        self._open()

    def _open(self):
        self.conn = mavutil.mavlink_connection(self.url, source_system=self.system_id,
                                               source_component=self.component_id,
                                               autoreconnect=True)
        self.mav = self.conn.mav
        self.conn.robust_parsing = True
        self.mav.robust_parsing = True
        self.udp_server = isinstance(self.conn, mavutil.mavudp) and self.conn.udp_server
        if self.udp_server:
            self.conn.clients = set()
            self.conn.clients_last_alive = {}
        # the per-sample path (issue 21): pymavlink's own results, cheaper (mavlink_fast)
        self._parser = FastParser(self.mav)
        packer = AttitudeTargetPacker(self.mav)
        self._att_packer = packer if packer.ok else None
        key, allow_unsigned = self._signing
        if key:
            def _allow(mav, msgid):
                return bool(allow_unsigned)
            self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=_allow)
            self.mav.check_signature = types.MethodType(_check_signature, self.mav)

    def fileno(self) -> int:
        return self.conn.fd if getattr(self.conn, "fd", None) is not None else self.conn.port.fileno()

    def readable_now(self) -> bool:
        """True when a datagram waits on the socket (never blocks; False if it is closed)."""
        try:
            return bool(select.select([self.fileno()], [], [], 0)[0])
        except (OSError, ValueError):
            return False

    def close(self):
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001 - closing a dead link must not raise
            pass

    def reopen(self):
        """Link loss: unbind (UDP server) or re-open the connection (TCP, serial, udpout)."""
        self.unbind()
        if not self.udp_server:
            self.close()
            self._open()

    # ------------------------------------------------------------------ identity
    def bind(self, addr, system: int, component: int):
        self.target_system, self.target_component = int(system), int(component)
        if self.udp_server and addr is not None:
            self.peer = addr
            self.conn.clients = {addr}
            self.conn.clients_last_alive = {addr: time.time()}

    def unbind(self):
        self.peer = None
        self.target_system = self.target_component = None
        if self.udp_server:
            self.conn.clients = set()
            self.conn.clients_last_alive = {}

    @property
    def bound(self) -> bool:
        return self.target_system is not None

    def accept(self, msg) -> bool:
        """True for a message from the bound autopilot (any of its components' telemetry is
        dropped except the autopilot's) or one of ``GCS_TYPES`` from a GCS."""
        if self.target_system is None:
            return True
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src == self.target_system and comp == self.target_component:
            return True
        if src in self.gcs_system_ids and msg.get_type() in GCS_TYPES:
            return True
        self.stats["other_system"] += 1
        return False

    # ------------------------------------------------------------------ I/O
    def read(self) -> list:
        """Everything readable now, as (msg, addr) pairs; never blocks."""
        if self.udp_server:
            return self._read_udp()
        out = []
        for _ in range(1000):
            try:
                m = self.conn.recv_msg()
            except Exception:  # noqa: BLE001
                self.stats["bad_data"] += 1
                break
            if m is None:
                break
            out.append((m, None))
        good = []
        for m, addr in out:
            t = m.get_type()
            if t == "BAD_DATA":
                self.stats["bad_signature" if _signature_reason(m) else "bad_data"] += 1
                continue
            self.stats["in"] += 1
            good.append((m, addr))
        return good

    def _read_udp(self) -> list:
        """The UDP server's read: datagrams from the bound address only, each parsed alone."""
        out = []
        sock = self.conn.port
        parse = self._parser.parse
        stats = self.stats
        for _ in range(1000):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if self.peer is not None and addr != self.peer:
                stats["stranger_datagrams"] += 1
                continue
            # one datagram holds whole packets: never let a truncated one poison the next
            # (FastParser starts pymavlink's parser afresh for each datagram)
            try:
                msgs = parse(data)
            except Exception:  # noqa: BLE001 - a malformed datagram is dropped, counted
                stats["bad_data"] += 1
                continue
            for m in msgs:
                if m._type == "BAD_DATA":
                    if _signature_reason(m):
                        # unsigned (no signature flag) or wrongly signed: dropped, counted apart
                        signed = len(data) > 2 and data[0] == 0xFD and data[2] & 0x01
                        stats["bad_signature" if signed else "unsigned"] += 1
                    else:
                        stats["bad_data"] += 1
                    continue
                out.append((m, addr))
        stats["in"] += len(out)
        return out

    def send(self, msg) -> bool:
        """Pack and send msg to the bound autopilot; False (and nothing sent) when a float field
        is non-finite or the link is not bound yet (heartbeats excepted)."""
        bad = _finite_fields(msg)
        if bad:
            self.stats["blocked_nonfinite"] += 1
            return False
        if self.udp_server and self.peer is None:
            return False
        try:
            self.mav.send(msg)
        except (OSError, socket.error):
            self.stats["send_errors"] += 1
            return False
        except Exception:  # noqa: BLE001 - e.g. a struct error on an out-of-range integer
            self.stats["send_errors"] += 1
            return False
        return self._sent(msg)

    def _sent(self, msg) -> bool:
        self.stats["out"] += 1
        if self.on_sent is not None:
            self.on_sent(msg)
        return True

    def _send_packed(self, msg, buf: bytes) -> bool:
        """``mav.send(msg)`` for a message packed already (``mavlink_fast``): write, then the
        sequence number and pymavlink's counters as ``MAVLink.send`` advances them."""
        mav = self.mav
        try:
            if self.udp_server:
                # mavudp.write for a bound link (clients == {peer}) without its per-send
                # bookkeeping; like it, a UDP error is swallowed (the datagram is lost)
                try:
                    self.conn.port.sendto(buf, self.peer)
                except OSError:
                    pass
            else:
                mav.file.write(buf)
        except Exception:  # noqa: BLE001 - as send(): counted, nothing advanced
            self.stats["send_errors"] += 1
            return False
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        if mav.send_callback is not None and mav.send_callback_args is not None \
                and mav.send_callback_kwargs is not None:
            mav.send_callback(msg, *mav.send_callback_args, **mav.send_callback_kwargs)
        return self._sent(msg)

    # ------------------------------------------------------------------ messages
    def heartbeat(self):
        return self.send(self.mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID,
                                                   0, 0, MAV_STATE_ACTIVE))

    def attitude_target(self, time_boot_ms: int, rates, thrust: float):
        """SET_ATTITUDE_TARGET: type_mask 128 (attitude ignored), body rates + thrust used.

        Once per IMU sample: packed by ``mavlink_fast`` (pymavlink's bytes and message object)
        unless the link signs, with ``send``'s checks (non-finite refused, unbound not sent)."""
        args = (int(time_boot_ms) & 0xFFFFFFFF, self.target_system or 0, self.target_component or 0,
                128, [1.0, 0.0, 0.0, 0.0], float(rates[0]), float(rates[1]), float(rates[2]), float(thrust))
        packer = self._att_packer
        if packer is None or self.mav.signing.sign_outgoing:
            return self.send(self.mav.set_attitude_target_encode(*args))
        isfinite = math.isfinite
        if not (isfinite(args[5]) and isfinite(args[6]) and isfinite(args[7]) and isfinite(args[8])):
            self.stats["blocked_nonfinite"] += 1
            return False
        if self.udp_server and self.peer is None:
            return False
        try:
            msg, buf = packer.pack(*args)
        except Exception:  # noqa: BLE001 - as send(): e.g. a struct error on an out-of-range id
            self.stats["send_errors"] += 1
            return False
        return self._send_packed(msg, buf)

    def command_long(self, command: int, params) -> bool:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        return self.send(self.mav.command_long_encode(self.target_system or 0, self.target_component or 0,
                                                      int(command), 0, *p[:7]))

    def param_set(self, name: str, value: float, param_type: int = 6) -> bool:
        return self.send(self.mav.param_set_encode(self.target_system or 0, self.target_component or 0,
                                                   name.encode("ascii"), float(value), int(param_type)))

    def param_read(self, name: str) -> bool:
        return self.send(self.mav.param_request_read_encode(self.target_system or 0, self.target_component or 0,
                                                            name.encode("ascii"), -1))

    def statustext(self, severity: int, text: str) -> bool:
        """STATUSTEXT, chunked as MAVLink 2 does for a text over 50 characters (same ``id`` on
        every chunk, ``chunk_seq`` counting; a GCS reassembles them)."""
        data = text.encode("ascii", "replace")
        if len(data) <= 50:
            return self.send(self.mav.statustext_encode(int(severity), data))
        self._text_id = (getattr(self, "_text_id", 0) % 65535) + 1
        ok = True
        for seq, i in enumerate(range(0, min(len(data), 50 * 8), 50)):   # at most 8 chunks
            ok &= bool(self.send(self.mav.statustext_encode(int(severity), data[i:i + 50],
                                                           self._text_id, seq)))
        return ok


class RateMeter:
    """Rate of a stream in its own (sensor) time: count over a window of ``time`` seconds."""

    def __init__(self, window: float = 2.0):
        self.window = window
        self._t0 = None
        self._n = 0
        self.rate = None

    def add(self, t: float):
        if self._t0 is None or t < self._t0:
            self._t0, self._n = t, 0
            return
        self._n += 1
        if t - self._t0 >= self.window:
            self.rate = self._n / (t - self._t0)
            self._t0, self._n = t, 0
