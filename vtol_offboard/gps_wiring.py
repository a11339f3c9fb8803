"""The raw-GPS wiring: ``position.source = "gps"`` between the messages and the rest of the
daemon (the estimate itself is ``gps_position.GpsBaroPosition``'s).

Owns:

- what a GPS_RAW_INT fix does besides feeding the source (``on_fix``): it counts as a
  position sample for the watchdog when the source used it; the source's origin, once decided,
  is the home (the home selector is not asked: the raw GPS's origin is the home); the origin's
  scatter is the position accuracy the hold radius is sized for; the sequencer's estimate wait
  says what the source still misses; one warning when the barometer's height and the GPS's
  disagree;
- what an IMU sample does for the source (``on_imu``): the accelerometer and the barometer in,
  the attitude the law last asked for only in free flight (on the ground b2 carries the
  ground's reaction, not an acceleration), then the p, v the law flies on this sample.

Pure: times are arguments; returns ``effects`` for the daemon to carry out.
"""
from __future__ import annotations

from . import effects as fx
from .autopilot.sequence import Phase
from .home import Home


def on_fix(gps, inputs, home_sel, seq, fix, now: float) -> list:
    """One decoded fix (``gps_position.decode_gps_raw``, placed on the IMU clock at ``fix.t``)."""
    out = []
    had_origin = gps.origin is not None
    used_before = gps.counters["used"]
    gps.on_fix(fix)
    inputs.pos_rate.add(fix.t)
    if gps.counters["used"] > used_before or (not had_origin and gps.origin is not None):
        inputs.last_pos_t = now
    if not had_origin and gps.origin is not None:
        lat, lon, alt = gps.origin
        home_sel.home = home_sel.home or Home(lat, lon, alt, "GPS_RAW_INT", gps.origin_text())
        out += [fx.say(6, f"position source: GPS_RAW_INT and the barometer, no autopilot estimate; origin "
                          f"{gps.origin_text()}", True), fx.HOME_KNOWN]
        if seq is not None and gps.scatter_m:
            seq.on_position_accuracy(gps.scatter_m)
    elif seq is not None and seq.phase is Phase.WAIT_ESTIMATE and gps.why:
        seq.extra_wait = gps.why
    if abs(gps.alt_disagreement) > gps.ALT_CHECK_WARN_M and not inputs.counters["baro_gps_warned"]:
        inputs.counters["baro_gps_warned"] += 1
        out.append(fx.say(4, f"WARNING: the barometer's height and the GPS's disagree by "
                             f"{gps.alt_disagreement:+.1f} m (low-passed over "
                             f"{gps.ALT_CHECK_TAU_S:g} s): the height flown is the barometer's", True))
    if seq is not None and seq.commanding:
        out.append(fx.CHECK_SAFETY)
    return out


def on_imu(gps, inputs, seq, contact_s: float, t: float, acc, baro, now: float) -> None:
    """One IMU sample at ``t`` (s, the IMU clock): accelerometer ``acc``, barometer height
    ``baro`` (None when not fresh); ``contact_s`` the control step's ground contact time."""
    flying = seq is not None and seq.setpoints == "control" and seq.airborne and contact_s == 0.0
    cmd = inputs.last_cmd if flying else None
    gps.on_imu(t, acc, baro, None if cmd is None else cmd.q_d)
    smp = gps.sample(t)
    if smp is None:
        return
    if seq is not None and seq.phase is Phase.WAIT_ESTIMATE and seq.extra_wait and not gps.why:
        seq.extra_wait = ""
    inputs.p, inputs.v = smp.p, smp.v
    inputs.v_est = smp.v
    if seq is not None:
        seq.on_position(now, smp.p, smp.v)
