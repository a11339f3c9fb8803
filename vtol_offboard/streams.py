"""Stream negotiation: the message rates the daemon asks the autopilot for, and whether they came.

Owns:

- the acknowledgement state of each requested SET_MESSAGE_INTERVAL (MAV_CMD 511).  Its
  COMMAND_ACK names no message id.  The requests go out together, so an ack belongs to the
  oldest request not yet accepted.  A refusal is said once and not retried; the rate check
  then warns;
- the retry pacing: what is still unaccepted is sent again each ``retry_s`` (wall clock: the
  vehicle clock may not run yet), at most ``max_tries`` times, then one warning;
- the rate check, once, ``check_after_s`` of vehicle time after the IMU stream started: each
  stream's measured rate against the requested one;
- the list of streams to ask for (``stream_list``): the dialect's, and what the configuration
  adds (the raw GPS's rate, the heartbeat rate, the simulator's truth, MISSION_CURRENT).

Pure: times are arguments; each method returns what to send or what to say, and the daemon
does the sending and the saying.
"""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class StreamNegotiation:
    """See the module docstring.  ``requests`` below is the list of (message id, Hz) to ask for."""

    retry_s: float = 1.0
    max_tries: int = 5
    check_after_s: float = 3.0
    acks: dict = field(default_factory=dict)   # message id -> MAV_RESULT of its ack (0: accepted)
    sent_wall: float | None = None
    tries: int = 0
    started_t: float | None = None             # vehicle time of the first IMU sample
    rates_checked: bool = False

    def restart(self) -> None:
        """A new autopilot (bound again): ask for everything again."""
        self.acks, self.tries, self.sent_wall = {}, 0, None

    def due(self, requests, wall: float) -> tuple[list, str | None]:
        """(the requests to send now, a warning to say or None)."""
        missing = [(mid, hz) for mid, hz in requests if self.acks.get(mid) != 0]
        if not missing or (self.sent_wall is not None and wall - self.sent_wall < self.retry_s):
            return [], None
        if self.tries >= self.max_tries:
            if self.tries == self.max_tries:
                self.tries += 1
                return [], f"stream requests not acknowledged for message ids {[m for m, _ in missing]}"
            return [], None
        self.tries += 1
        self.sent_wall = wall
        return missing, None

    def on_ack(self, requests, result: int) -> str | None:
        """A COMMAND_ACK of MAV_CMD_SET_MESSAGE_INTERVAL; a refusal's text, or None."""
        for mid, _ in requests:
            if self.acks.get(mid) != 0:
                if result != 0:
                    self.acks[mid] = 0        # do not insist: the rate check warns
                    return f"message interval for id {mid} refused (result {result})"
                self.acks[mid] = 0
                return None
        return None

    def on_imu(self, t: float) -> None:
        if self.started_t is None:
            self.started_t = t

    def rate_check(self, t: float, streams, tolerance: float) -> list:
        """Once, ``check_after_s`` after the IMU stream started: [(severity, text, to the GCS)]
        for ``streams`` = [(name, measured Hz or None, requested Hz)]; [] before and after."""
        if self.rates_checked or self.started_t is None or t - self.started_t < self.check_after_s:
            return []
        self.rates_checked = True
        out = []
        for name, got, want in streams:
            if got is None or got < tolerance * want:
                out.append((4, f"WARNING: {name} arrives at {got or 0:.0f} Hz, {want:.0f} Hz requested", True))
            else:
                out.append((6, f"{name} at {got:.0f} Hz ({want:.0f} Hz requested)", False))
        return out


def stream_list(dialect_requests, *, heartbeat_hz: float, truth=None, gps_hz: float | None = None,
                mission: bool = False) -> list:
    """(message id, Hz) to request: the dialect's streams (GPS_RAW_INT at ``gps_hz`` with the
    raw GPS: the fixes are the position, as fast as the receiver gives them), the autopilot
    HEARTBEAT rate and, for evaluation against a simulator, its ground truth ``truth`` =
    (message id, Hz) (``Dialect.truth_message``: PX4 SIH's HIL_STATE_QUATERNION, ArduPilot
    SITL's SIM_STATE; Hz 0: none); MISSION_CURRENT with an autopilot mission (a mission
    changed on the autopilot: ``MissionWatch``)."""
    reqs = list(dialect_requests)
    if gps_hz is not None:
        reqs = [(mid, gps_hz if mid == 24 else hz) for mid, hz in reqs]
    if heartbeat_hz > 0 and heartbeat_hz != 1.0:
        reqs.append((0, heartbeat_hz))
    if truth is not None and truth[1] > 0:
        reqs.append(truth)
    if mission:
        reqs.append((42, 1.0))
    return reqs
