"""The intake: what each message from the autopilot means to the flight's rooms.

Owns:

- the handler of each entry of ``dispatch.ROUTES`` (``HANDLERS``): positions (local, global
  about the home), the home messages, the raw GPS fixes, the heartbeat (mode and arming: a
  pilot takeover is checked at once; a vehicle already armed at the start is not taken over),
  the acks (stream intervals, home requests, the sequencer's commands), parameters, landed
  state, the position accuracy, STATUSTEXT, a GCS target, the mission messages, the heading;
- the compute part of an IMU sample (``imu``): decode, the raw GPS's share, the control step
  and its outcome; the daemon then sends the setpoint and records;
- the safety check's wiring (``check_safety``): the monitor's inputs, the first failsafe;
- what a decided home changes (``home_known``): r1 from the World Magnetic Model there when
  the configuration gives none, and the words for it.

Pure: ``vwall`` is the wall time the vehicle clock advances with (the daemon's
``monotonic()``), ``wall`` the wall clock of the link (heartbeat age, mission timeouts),
``peer`` whom the link is bound to (its ``target_system``, ``target_component``), the date for
the field model an argument; every handler returns ``effects``.
"""
from __future__ import annotations

from . import dispatch, gps_wiring
from . import effects as fx
from .autopilot.sequence import Phase
from .control_step import ImuReading
from .gps_position import decode_gps_raw
from .home_watch import ned_from_global
from .safety import Action
from .vehicle_inputs import NONFINITE, baro_altitude, decode_imu


def position(r, t_s: float, p, v, vwall: float) -> list:
    """A position sample with its own stamp ``t_s`` (s)."""
    seq = r.seq
    t = r.inputs.on_position(t_s, p, v, vwall, seq is not None and seq.commanding)
    if t is None or seq is None:
        return []
    seq.on_position(t, p, r.inputs.v)
    # the IMU watchdog at this sample's time, not at the end of its batch: a backlog read at
    # once would otherwise notice a dead IMU stream as late as the batch ends
    return [fx.CHECK_SAFETY] if seq.commanding else []


def local_position(r, msg, vwall, wall, peer):
    return position(r, msg.time_boot_ms * 1e-3, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), vwall)


def global_position(r, msg, vwall, wall, peer):
    now = r.clock.now(vwall)
    r.home_sel.on_global(now, msg.lat, msg.lon, msg.alt)
    out = r.home.progress(r.home_sel, r.seq, now)
    h = r.home_sel.home
    if r.cfg.position.source != "global" or h is None:
        return out   # no NED origin before a valid home (home.py): no position, so no arming
    if msg.lat == 0 and msg.lon == 0:
        r.inputs.counters["global_position_at_0_0"] += 1
        return out
    p = ned_from_global(msg.lat, msg.lon, msg.alt, h.geo)
    v = (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)
    return out + position(r, msg.time_boot_ms * 1e-3, p, v, vwall)


def home_position(r, msg, vwall, wall, peer):
    return r.home.on_home_position(r.home_sel, r.seq, r.clock.now(vwall), msg.latitude, msg.longitude, msg.altitude)


def gps_raw(r, msg, vwall, wall, peer):
    if r.gps is None:   # the home decision's fallback needs a 3D fix
        r.home_sel.on_gps_raw(r.clock.now(vwall), msg.fix_type, msg.satellites_visible)
        return r.home.progress(r.home_sel, r.seq, r.clock.now(vwall))
    if r.step.last_us is None:
        return []      # no IMU clock yet to place it on (the source subtracts the receiver's latency)
    fix = decode_gps_raw(r.step.last_us * 1e-6, msg.fix_type, msg.lat, msg.lon, msg.alt, msg.eph, msg.vel,
                         msg.cog, msg.satellites_visible, getattr(msg, "h_acc", 0) or 0, msg.time_usec)
    return gps_wiring.on_fix(r.gps, r.inputs, r.home_sel, r.seq, fix, r.clock.now(vwall))


def heartbeat(r, msg, vwall, wall, peer):
    if msg.get_srcComponent() != peer.target_component:
        return []
    seq = r.seq
    r.inputs.last_hb_wall = wall
    seq.on_heartbeat(r.clock.now(vwall), msg.base_mode, msg.custom_mode)
    if seq.commanding and not seq.in_control_mode:
        return [fx.CHECK_SAFETY]   # pilot takeover: stop before the next IMU sample of this batch
    if seq.phase is Phase.WAIT_ESTIMATE and seq.armed and not r.dry_run and not r.armed_warned:
        r.armed_warned = True
        seq._finish(Phase.ERROR, 6, "vehicle already armed at start")
        return [fx.say(3, "the vehicle is already armed: not taking it over", True)]
    return []


def command_ack(r, msg, vwall, wall, peer):
    if msg.command == 511:          # SET_MESSAGE_INTERVAL (streams.py)
        text = r.streams.on_ack(r.stream_list(), msg.result)
        return [fx.say(4, text)] if text else []
    if msg.command == 512:          # our HOME_POSITION requests (ArduPilot: accepted, sent once home is set)
        r.inputs.counters[f"home_request_result_{msg.result}"] += 1
    else:
        r.seq.on_ack(r.clock.now(vwall), msg.command, msg.result)
    return []


def gcs_target(r, msg, vwall, wall, peer):
    p, count = dispatch.gcs_target(msg, r.cfg.link.system_id, r.cfg.link.component_id)
    if count:
        r.inputs.counters[count] += 1
    elif p is not None and not r.seq.set_goal(p):
        return [fx.say(5, "GCS target ignored: not in the mission or hold phase")]
    return []


def mission(r, msg, vwall, wall, peer):
    src = (msg.get_srcSystem(), msg.get_srcComponent())
    ap = src == (peer.target_system, peer.target_component)
    return [fx.mission(r.mission.on_message(wall, msg, ap, f"system {src[0]} component {src[1]}"))]


def _seq(call):
    def handler(r, msg, vwall, wall, peer):
        call(r, msg)
        return []
    return handler


def _yaw(r, yaw):
    r.inputs.autopilot_yaw = yaw    # the autopilot's heading, for the console only


HANDLERS = {
    "local_position": local_position, "global": global_position, "home_position": home_position,
    "gps_raw": gps_raw, "heartbeat": heartbeat, "command_ack": command_ack, "gcs_target": gcs_target,
    "mission": mission,
    "param_value": _seq(lambda r, m: r.seq.on_param(dispatch.text(m.param_id), m.param_value)),
    "extended_sys_state": _seq(lambda r, m: r.seq.on_landed_state(m.landed_state)),
    "estimator_status": _seq(lambda r, m: r.seq.on_position_accuracy(m.pos_horiz_accuracy)),
    "statustext": _seq(lambda r, m: r.seq.on_statustext(dispatch.text(m.text))),
    "attitude": _seq(lambda r, m: _yaw(r, m.yaw)),
    "attitude_quaternion": _seq(lambda r, m: _yaw(r, dispatch.quaternion_yaw(m.q1, m.q2, m.q3, m.q4))),
}
assert set(HANDLERS) == set(dispatch.ROUTES.values()) | {"mission"}


def imu(r, msg, vwall: float):
    """(effects, the step result when its setpoint goes out else None, the decoded sample)."""
    sample, seq = decode_imu(msg), r.seq
    if sample is None or sample is NONFINITE:
        if sample is NONFINITE:
            r.inputs.imu_nonfinite(seq.commanding)
        return [], None, None
    tus, prev = sample.time_usec, r.step.last_us
    if r.gps is not None and (prev is None or tus > prev):
        gps_wiring.on_imu(r.gps, r.inputs, seq, r.step.contact_s, tus * 1e-6, sample.acc, baro_altitude(msg),
                          r.clock.now(vwall))
    res = r.step.sample(ImuReading(tus, sample.acc, sample.mag), mode=seq.setpoints, p=r.inputs.p,
                        v=r.inputs.v, reference=seq.step_reference, airborne=seq.airborne, integrate=seq.integrating)
    out, go = r.inputs.on_step(res, tus, prev, vwall, seq, r.step, r.streams)
    return out, (res if go else None), sample


def check_safety(r, vwall: float, wall: float):
    """The safety monitor now: (the failsafe decision, its vehicle time), or (None, time)."""
    s = r.seq
    if s is None or s.finished:
        return None, None
    now = r.clock.now(vwall)
    d = r.safety.check(r.inputs.safety_inputs(now, s, wall, r.gps))
    if d.ok:
        return None, now
    r.inputs.on_failsafe(d, now)
    s.failsafe(now, d)
    if d.action is Action.RECONNECT:
        r.inputs.last_hb_wall = None     # the daemon reopens the link
    return d, now


def home_known(r, when) -> list:
    """The home is decided: r1 from the World Magnetic Model there on ``when`` (UTC) when none."""
    h = r.home_sel.home
    if r.seq is not None and r.seq.extra_wait:
        r.seq.extra_wait = ""
    if r.r1 is None:
        r.r1 = r.resolve_r1(when)
        r.r1_source = f"World Magnetic Model at {h.where}"
        return [fx.say(6, f"r1 from the {r.r1_source}: N {r.r1[0]:.4f} E {r.r1[1]:.4f} "
                          f"D {r.r1[2]:.4f} gauss", True)]
    return [fx.say(6, f"home from {h.where}; r1 from the {r.r1_source}", True)]
