"""A magnetometer mounted wrongly or disturbed: PX4's own controller against the daemon, on the truth
(issue 18 item 6; a measurement, not a pass/fail).

    python -m bench.mag_disturbance                       # PX4 SIH, SIM_MAG_OFFSET_Y = 0.2 gauss, ~6 min
    python -m bench.mag_disturbance --disturbance rot45   # CAL_MAG0_ROT = 1 (yaw 45 deg): no effect on SIH
    python -m bench.mag_disturbance --baseline --repeat 2 --instance 2 --json out.json

Each flight on a fresh PX4 SIH: the disturbance is set over MAVLink once the stack is up and
before anything arms (the magnetometer the EKF and HIGHRES_IMU report both see it: what a
mis-mounted or disturbed sensor does), then
- **native**: PX4's own position controller with its full EKF (``bench_real.fly_native``);
- **daemon**: ``vtol-offboard run --target 10,5,-8 --hold 20 --land``, default position source
  (PX4's LOCAL_POSITION_NED, which comes from the same EKF);
- **gps**: the daemon with ``[position] source = "gps"`` (the raw GPS and the barometer; the EKF
  is left as it is and not used).
All are judged on the simulator's truth (``real_metrics.truth_metrics``: displacement from the
take-off spot against the target, 5-20 s after the truth's arrival within 1 m), with the true
yaw in that window and the autopilot's yaw error (ATTITUDE yaw minus the true yaw).

What the disturbance does is measured, not assumed: on the ground, before and after setting it,
the heading HIGHRES_IMU's magnetometer reads (``real_metrics.heading_shift_deg``).  PX4 applies
CAL_MAGn_ROT only to a magnetometer it treats as external, and SIH's is internal: CAL_MAG0_ROT = 1
is accepted and read back, and the heading moves by -0.2 deg (noise; 2026-12-21).  The default is
therefore a field disturbance SIH's own magnetometer simulator adds in the body frame:
SIM_MAG_OFFSET_Y = 0.2 gauss (a hard-iron offset; at Zurich the horizontal field is 0.216 gauss),
which moved the heading by -40 deg and |B| from 0.48 to 0.52 gauss.

The law of Roberts & Tayebi uses the magnetometer as one of its two vector measurements and has
no attitude estimate to corrupt; PX4's EKF fuses it into a heading that its position controller
and its own estimate of position and velocity are expressed in.  This is where they should differ.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from bench import bench_real as BR
from bench import real_metrics as RM
from bench.real_stacks import unavailable_reason

DISTURBANCES = {
    # ROTATION_YAW_45 = 1 (src/lib/conversion/rotation.h): the sensor said to be turned 45 deg in yaw
    "rot45": (("CAL_MAG0_ROT", 1, "INT32"),),
    # a body-fixed field of 0.2 gauss on y (SIH's sensor_mag_sim adds it): at Zurich the
    # horizontal field is 0.216 gauss, so about 43 deg of heading at yaw 0
    "offset": (("SIM_MAG_OFFSET_Y", 0.2, "REAL32"),),
}
FLIGHTS = ("native", "daemon", "gps")
TITLE = {"native": "PX4 native (full EKF)", "daemon": "daemon, default source (PX4's estimate)",
         "gps": "daemon, source = \"gps\""}


def _progress(text: str) -> None:
    print(f"[bench mag] {text}", file=sys.stderr, flush=True)


def mag_probe(st, params, sample_s: float = 2.0, settle_s: float = 2.0) -> dict:
    """On a fresh link: HIGHRES_IMU's magnetometer for ``sample_s``, set ``params`` (read back),
    wait ``settle_s``, sample again; the heading shift and the field magnitudes.  With no
    ``params``, just the sample (the shift is then ~0: the noise)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(st.url, source_system=255, source_component=190, dialect="common")
    rec = BR._Recorder(conn, st.sysid)
    mags = []
    orig = rec._one

    def one(m):
        if m.get_type() == "HIGHRES_IMU" and m.get_srcSystem() == st.sysid:
            mags.append((m.xmag, m.ymag, m.zmag))
        orig(m)
    rec._one = one
    hb = {"t": 0.0, "req": 0.0}

    def tick():
        now = time.monotonic()
        if now - hb["t"] >= 1.0:
            conn.mav.heartbeat_send(6, 8, 0, 0, 4)
            hb["t"] = now
        if now - hb["req"] >= 2.0:
            conn.mav.command_long_send(st.sysid, 1, 511, 0, 105, 1e6 / 50, 0, 0, 0, 0, 0)
            hb["req"] = now

    def sample(seconds):
        mags.clear()
        BR._until(rec, lambda: len(mags) > 0, 10, "HIGHRES_IMU", tick)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rec.pump()
            tick()
        return np.array(mags, dtype=float)
    try:
        if conn.wait_heartbeat(timeout=30) is None:
            raise RuntimeError(f"no heartbeat from {st.url}")
        before = sample(sample_s)
        got = BR.set_params(conn, rec, st.sysid, params, tick) if params else {}
        if params:
            end = time.monotonic() + settle_s
            while time.monotonic() < end:
                rec.pump()
                tick()
        after = sample(sample_s)
    finally:
        conn.close()
    out = {"params": got,
           "heading_shift_deg": RM.heading_shift_deg(before[:, :2], after[:, :2]),
           "field_before_gauss": float(np.median(np.linalg.norm(before, axis=1))),
           "field_after_gauss": float(np.median(np.linalg.norm(after, axis=1)))}
    _progress(f"magnetometer on the ground: heading moved {out['heading_shift_deg']:+.1f} deg, |B| "
              f"{out['field_before_gauss']:.3f} -> {out['field_after_gauss']:.3f} gauss")
    return out


def fly(who: str, disturbance: str | None, instance: int, keep_logs: bool = False) -> dict:
    params = DISTURBANCES[disturbance] if disturbance else ()

    def prepare(st):
        return mag_probe(st, params)
    label = TITLE[who] + (f", {disturbance}" if disturbance else ", undisturbed")
    if who == "native":
        return BR.fly_native("px4", instance, label=label, prepare=prepare)
    if who == "daemon":
        return BR.fly_daemon("px4", instance, keep_logs=keep_logs, label=label, prepare=prepare)
    return BR.fly_daemon("px4", instance, keep_logs=keep_logs, config=BR.GPS_CONFIG, estimate="daemon",
                         label=label, prepare=prepare)


def measure(disturbance: str, flights=FLIGHTS, repeat: int = 1, instance: int = 0, baseline: bool = False,
            keep_logs: bool = False) -> list[dict]:
    """Every flight (``repeat`` times, undisturbed too with ``baseline``), interleaved so that a
    slow hour of the machine does not fall on one controller; a failed flight is a result."""
    runs = []
    cases = [(who, disturbance) for who in flights] + ([(who, None) for who in flights] if baseline else [])
    for k in range(repeat):
        for who, dist in cases:
            _progress(f"run {k + 1}/{repeat}: {who}, {dist or 'undisturbed'}")
            try:
                info = fly(who, dist, instance, keep_logs)
            except Exception as exc:  # noqa: BLE001 - reported
                _progress(f"{who} {dist}: FAILED: {exc}")
                info = {"error": f"{type(exc).__name__}: {exc}"}
            runs.append({"who": who, "disturbance": dist, "run": k + 1, **info})
    return runs


ROWS = (("exit (daemon)", lambda r: r.get("exit_code"), "{}"),
        ("heading shift on the ground [deg]", lambda r: r.get("prepare", {}).get("heading_shift_deg"), "{:+.1f}"),
        (f"truth: within {RM.TRUTH_ARRIVE_M:g} m after [s]", lambda r: r.get("truth", {}).get("truth_arrival_s"), "{:.1f}"),
        ("truth: horizontal p50, 5–20 s after arrival [m]", lambda r: r.get("truth", {}).get("truth_h_p50_m"), "{:.3f}"),
        ("truth: horizontal p95, 5–20 s after arrival [m]", lambda r: r.get("truth", {}).get("truth_h_p95_m"), "{:.3f}"),
        ("truth: horizontal p50, 15–30 s after the goal [m]", lambda r: r.get("truth", {}).get("truth_bench_h_p50_m"), "{:.3f}"),
        ("estimate: hold error p50, 15–30 s [m]", lambda r: r.get("metrics", {}).get("hold_error_p50_m"), "{:.3f}"),
        ("tilt p95 [deg]", lambda r: r.get("metrics", {}).get("tilt_p95_deg"), "{:.1f}"),
        ("true yaw in the hold [deg]", lambda r: r.get("yaw", {}).get("true_yaw_deg"), "{:+.1f}"),
        ("PX4 yaw estimate error p50 [deg]", lambda r: r.get("yaw", {}).get("yaw_error_p50_deg"), "{:.1f}"))


def _fmt(v, fmt):
    return "-" if v is None else fmt.format(v)


def markdown(runs: list[dict], command: str, disturbance: str) -> str:
    d = ", ".join(f"{n} = {v:g}" for n, v, _ in DISTURBANCES[disturbance])
    out = [f"## A disturbed magnetometer on PX4 SIH ({d})", "",
           f"Made by `{command}`. Each flight on a fresh PX4 SIH; {d} set over MAVLink on the ground "
           "before arming (the heading shift HIGHRES_IMU's magnetometer showed is in the table). Mission "
           "take-off, (10, 5, -8), hold 20 s, land; judged on the simulator's truth (displacement from the "
           "take-off spot, 5–20 s after arrival within 1 m). The PX4 yaw error is ATTITUDE's yaw against the "
           "truth's in that window (the daemon does not use it; its default source flies on PX4's "
           "position estimate from the same EKF).", ""]
    cols = [r for r in runs]
    head = "| | " + " | ".join(f"{TITLE[r['who']]}, {r['disturbance'] or 'undisturbed'} #{r['run']}" for r in cols) + " |"
    out += [head, "|---|" + "---|" * len(cols)]
    for label, get, fmt in ROWS:
        out.append(f"| {label} | " + " | ".join(_fmt(get(r), fmt) for r in cols) + " |")
    out.append("")
    for r in cols:
        name = f"{TITLE[r['who']]}, {r['disturbance'] or 'undisturbed'} #{r['run']}"
        if "error" in r:
            out.append(f"- {name}: failed: {r['error']}")
        elif "exit_code" in r:
            sm = r.get("summary", {})
            out.append(f"- {name}: exit {r['exit_code']}, phase `{sm.get('phase')}`"
                       + (f" ({sm.get('reason')})" if sm.get("reason") else ""))
    return "\n".join(out).rstrip() + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.mag_disturbance", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--disturbance", choices=sorted(DISTURBANCES), default="offset")
    p.add_argument("--flights", nargs="+", choices=FLIGHTS, default=list(FLIGHTS))
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--baseline", action="store_true", help="fly each controller undisturbed too")
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--json", metavar="FILE")
    p.add_argument("--keep-logs", action="store_true")
    a = p.parse_args(argv)
    why = unavailable_reason("px4")
    if why:
        print(why, file=sys.stderr)
        return 2
    command = ("python -m bench.mag_disturbance --disturbance " + a.disturbance
               + (" --flights " + " ".join(a.flights) if a.flights != list(FLIGHTS) else "")
               + (f" --repeat {a.repeat}" if a.repeat != 1 else "") + (" --baseline" if a.baseline else "")
               + (f" --instance {a.instance}" if a.instance else ""))
    runs = measure(a.disturbance, a.flights, a.repeat, a.instance, a.baseline, a.keep_logs)
    if a.json:
        Path(a.json).write_text(json.dumps(runs, indent=2, default=str))
    print(markdown(runs, command, a.disturbance))
    return 0


if __name__ == "__main__":
    sys.exit(main())
