"""A mission planned in the ground station, flown with ``--mission autopilot`` (issue 20):
the plan (QGC WPL 110, what QGroundControl and MAVProxy write), its upload through the mission
protocol as a GCS does it (pymavlink), and the judgement on the simulator's truth.

    python -m bench.mission_flight px4 [--instance 2]          # PX4 SIH
    python -m bench.mission_flight arducopter [--instance 2]   # ArduCopter SITL

The plan: take-off to 5 m, a speed change (2 m/s), four waypoints on a 6 m square (two with a
heading and a 1 s hold, acceptance radius 1 m), and a land.  Judged: exit 0, a
MISSION_ITEM_REACHED for every navigation item on the GCS link (from the daemon, component
191), and at each the truth (HIL_STATE_QUATERNION on PX4, SIM_STATE on ArduPilot, recorded in
the daemon's log) within the item's acceptance radius of it horizontally (the radius is
horizontal, as PX4's NAV_ACC_RAD; the height error is reported apart).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

HOME = (47.397742, 8.545594, 488.0)
ALT_M = 5.0
SPEED_M_S = 2.0
# (north m, east m, hold s, acceptance radius m, yaw deg or nan).  1 m: PX4 SIH's estimate is
# off its truth by up to 0.7 m (docs/real_stacks.md: p95 0.56-0.69 m), so a tighter radius is not
# one any controller flying on it can meet on the truth (0.75 m was missed by 0.04-0.16 m on 2 of
# 3 PX4 flights, 2026-12-21); PX4's own default NAV_ACC_RAD is 2 m
SQUARE = [(6.0, 0.0, 1.0, 1.0, 90.0), (6.0, 6.0, 1.0, 1.0, 180.0), (0.0, 6.0, 0.0, 1.0, math.nan),
          (0.0, 0.0, 0.0, 1.0, math.nan)]
TAKEOFF_RADIUS_M = 1.0     # the judgement's tolerance for the take-off item (it has none of its own)
LAND_RADIUS_M = 1.0        # likewise for the touchdown beside the last waypoint


def _geo(n, e, home=HOME):
    import pymap3d
    lat, lon, _ = pymap3d.ned2geodetic(n, e, 0.0, *home)
    return lat, lon


def four_waypoint_wpl(home=HOME, ardupilot: bool = False, square=SQUARE, alt=ALT_M, speed=SPEED_M_S) -> str:
    """The plan as QGC WPL 110 text.  Line 0 is the home on ArduPilot (as QGroundControl and
    MAVProxy write it there); PX4 stores every line as an item, so it starts with the take-off."""
    rows = []
    if ardupilot:
        rows.append((0, 16, 0, 0, 0, 0, home[0], home[1], home[2]))
    rows.append((6, 22, 0, 0, 0, math.nan, 0.0, 0.0, alt))
    rows.append((2, 178, 1, speed, -1, 0, 0.0, 0.0, 0.0))
    for n, e, hold, radius, yaw in square:
        lat, lon = _geo(n, e, home)
        rows.append((6, 16, hold, radius, 0, yaw, lat, lon, alt))
    lat, lon = _geo(*square[-1][:2], home)
    rows.append((6, 21, 0, 0, 0, math.nan, lat, lon, 0.0))
    lines = ["QGC WPL 110"]
    for k, (frame, cmd, p1, p2, p3, p4, x, y, z) in enumerate(rows):
        lines.append("\t".join([str(k), "1" if k == 0 else "0", str(frame), str(cmd)]
                               + [f"{v:.8f}" for v in (p1, p2, p3, p4, x, y, z)] + ["1"]))
    return "\n".join(lines) + "\n"


def nav_targets(wpl_text: str, home=HOME, ardupilot: bool = False) -> dict:
    """{seq: (N, E, up, radius)} of the plan's navigation items about ``home`` (truth frame);
    the land's radius is ``LAND_RADIUS_M``, the take-off's ``TAKEOFF_RADIUS_M``."""
    import pymap3d
    from sitl_stub.missions import parse_wpl
    out = {}
    for seq, (frame, cmd, _, _, _, p2, _, _, x, y, z) in enumerate(parse_wpl(wpl_text)):
        if ardupilot and seq == 0:
            continue
        lat, lon = x * 1e-7, y * 1e-7
        if cmd == 22:
            out[seq] = (0.0, 0.0, z, TAKEOFF_RADIUS_M)
        elif cmd == 16:
            n, e, _ = pymap3d.geodetic2ned(lat, lon, home[2], *home)
            out[seq] = (float(n), float(e), z, p2 or 0.2)
        elif cmd == 21:
            n, e, _ = pymap3d.geodetic2ned(lat, lon, home[2], *home)
            out[seq] = (float(n), float(e), 0.0, LAND_RADIUS_M)
    return out


# ------------------------------------------------------------------ the upload (a GCS's side)
def upload(conn, items, target_system: int, target_component: int = 1, timeout_s: float = 30.0,
           mission_type: int = 0) -> int:
    """Upload ``items`` (``sitl_stub.missions`` tuples) over a pymavlink connection as a GCS
    does: MISSION_COUNT (again every 1.5 s until the first request), MISSION_ITEM_INT for each
    MISSION_REQUEST_INT / MISSION_REQUEST, until MISSION_ACK; its result (0 accepted)."""
    mav = conn.mav
    end = time.monotonic() + timeout_s
    sent_count = -math.inf
    requested = False
    while time.monotonic() < end:
        if not requested and time.monotonic() - sent_count > 1.5:
            mav.mission_count_send(target_system, target_component, len(items), mission_type)
            sent_count = time.monotonic()
        m = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True,
                            timeout=0.5)
        if m is None or m.get_srcSystem() != target_system:
            continue
        if m.get_type() == "MISSION_ACK":
            if requested or m.type != 0:
                return int(m.type)
            continue
        requested = True
        f, c, cur, ac, p1, p2, p3, p4, x, y, z = items[m.seq]
        mav.mission_item_int_send(target_system, target_component, m.seq, f, c, cur, ac, p1, p2, p3, p4, x, y, z,
                                  mission_type)
    raise TimeoutError(f"mission upload: no MISSION_ACK within {timeout_s:g} s")


# ------------------------------------------------------------------ the judgement
def judge(kind: str, code: int, log, reached_gcs: list, targets: dict, home=HOME) -> tuple[list, dict]:
    """(failures, measured): exit 0, every navigation item reached on the GCS link, and at each
    MISSION_ITEM_REACHED the daemon sent the truth within the item's radius."""
    import pymap3d
    failures = []
    got = {"exit": code, "reached_on_gcs": reached_gcs, "errors_m": {}}
    if code != 0:
        failures.append(f"exit {code}")
    missing = sorted(set(targets) - set(reached_gcs))
    if missing:
        failures.append(f"no MISSION_ITEM_REACHED on the GCS link for item(s) {missing}")
    truth_topic = "/mavlink/in/HIL_STATE_QUATERNION" if kind == "px4" else "/mavlink/in/SIM_STATE"
    out_topic = "/mavlink/out/MISSION_ITEM_REACHED"
    if not log.has(truth_topic) or not log.has(out_topic):
        failures.append(f"the log lacks {truth_topic if not log.has(truth_topic) else out_topic}")
        return failures, got
    tt = log.t(truth_topic)
    tm = log.messages[truth_topic]
    for t_r, m in zip(log.t(out_topic), log.messages[out_topic]):
        seq = int(m["seq"])
        if seq not in targets:
            continue
        k = min(range(len(tt)), key=lambda i: abs(tt[i] - t_r))
        s = tm[k]
        if kind == "px4":
            lat, lon, alt = s["lat"] * 1e-7, s["lon"] * 1e-7, s["alt"] * 1e-3
        else:
            lat, lon, alt = s["lat_int"] * 1e-7, s["lon_int"] * 1e-7, s["alt"]
        n, e, d = pymap3d.geodetic2ned(lat, lon, alt, *home)
        tn, te, up, radius = targets[seq]
        # the acceptance radius is horizontal (as PX4's NAV_ACC_RAD; its altitude has its own,
        # NAV_MC_ALT_RAD): the height error is measured apart
        err = math.hypot(n - tn, e - te)
        got["errors_m"][seq] = round(err, 3)
        if seq != max(targets):
            got.setdefault("height_errors_m", {})[seq] = round(-d - up, 3)
        if err > radius:
            failures.append(f"item {seq}: truth {err:.2f} m from it horizontally at its MISSION_ITEM_REACHED "
                            f"(radius {radius:g} m)")
    return failures, got


class GcsWatch:
    """A GCS link's MISSION_ITEM_REACHED / MISSION_CURRENT (from the daemon, component 191) and
    STATUSTEXTs, read by a thread; PX4: udpout to 18570 + instance, ArduPilot: tcp 5762 + 10 N."""

    def __init__(self, url: str, sysid: int):
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil
        # ArduCopter opens its GCS port only after the daemon has connected to SERIAL0, which a
        # busy machine delays by seconds: TCP retries for up to 30 s instead of a fixed wait
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="common",
                                               retries=120, reconnect_delay=0.25)
        self.sysid = sysid
        self.reached: list = []
        self.current: list = []
        self.texts: list = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = None

    def start(self):
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self):
        hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() - hb > 1.0:
                with self._lock:
                    self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                hb = time.monotonic()
            m = self.conn.recv_match(blocking=True, timeout=0.2)
            if m is None or m.get_srcSystem() != self.sysid:
                continue
            typ = m.get_type()
            if typ == "MISSION_ITEM_REACHED" and m.get_srcComponent() == 191:
                self.reached.append(int(m.seq))
            elif typ == "MISSION_CURRENT" and m.get_srcComponent() == 191:
                if not self.current or self.current[-1] != m.seq:
                    self.current.append(int(m.seq))
            elif typ == "STATUSTEXT" and m.get_srcComponent() == 191:
                self.texts.append(m.text)

    def upload(self, items, timeout_s: float = 30.0) -> int:
        """The upload on this link, the reader paused."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2)
        try:
            return upload(self.conn, items, self.sysid, 1, timeout_s)
        finally:
            self._stop.clear()
            self.start()

    def close(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2)
        self.conn.close()


def gcs_url(kind: str, instance: int) -> str:
    return f"udpout:127.0.0.1:{18570 + instance}" if kind == "px4" else f"tcp:127.0.0.1:{5762 + 10 * instance}"


def fly(kind: str, instance: int, folder: Path, deadline_s: float, sections=None,
        change_after: int | None = None) -> tuple[list, dict]:
    """Start the stack, upload the plan on its GCS link, fly it with ``--mission autopilot``,
    judge.  (failures, measured).  ``change_after``: once that item is reached, upload the plan
    again 3 m higher (a mission changed mid-flight): the daemon must say so and fly on."""
    import subprocess
    from bench.bench_real import config_toml
    from bench.real_stacks import RealStack
    from sitl_stub.missions import load_wpl
    from vtol_offboard.review.logfile import FlightLog

    folder.mkdir(parents=True, exist_ok=True)
    ardu = kind == "arducopter"
    text = four_waypoint_wpl(ardupilot=ardu)
    plan = folder / "plan.waypoints"
    plan.write_text(text)
    cfg = folder / "flight.toml"
    log_dir = folder / "logs"
    with RealStack.start(kind, instance=instance, folder=str(folder / "stack")) as st:
        cfg.write_text(config_toml(st.sysid, sections))
        argv = [sys.executable, "-m", "vtol_offboard.cli", "run", "--connect", st.url, "--mission", "autopilot",
                "--land", "--config", str(cfg), "--log-dir", str(log_dir),
                "--summary-json", str(folder / "summary.json")]
        gcs = None
        with open(folder / "daemon.log", "w") as out:
            start = lambda: subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,  # noqa: E731
                                             cwd=str(Path(__file__).parent.parent))
            # ArduCopter SITL opens its GCS port (SERIAL1) only once SERIAL0 has a client: the daemon
            # connects first and downloads once its EKF has a home (~20 s), well after the upload
            p = start() if ardu else None
            try:
                gcs = GcsWatch(gcs_url(kind, instance), st.sysid)
                gcs.start()
                time.sleep(1.0)     # PX4 answers a GCS link once it has heard it (the heartbeat)
                t0 = time.monotonic()
                result = None
                while time.monotonic() - t0 < 60:
                    try:
                        result = gcs.upload(load_wpl(str(plan)), timeout_s=20.0)
                    except TimeoutError:
                        result = None
                    if result == 0:
                        break
                    # ArduCopter refuses an upload right after its boot (MISSION_ACK 4, NO_SPACE:
                    # "Only 0 items are supported") until its mission storage is up: ask again
                    time.sleep(1.0)
                if result != 0:
                    return [f"upload: MISSION_ACK {result}"], {}
                p = p or start()
                if change_after is not None:
                    end = time.monotonic() + deadline_s
                    while change_after not in gcs.reached and p.poll() is None and time.monotonic() < end:
                        time.sleep(0.2)
                    higher = [it[:10] + (it[10] + 3.0,) if it[1] == 16 and (not ardu or k) else it
                              for k, it in enumerate(load_wpl(str(plan)))]
                    gcs.changed_upload = gcs.upload(higher, timeout_s=20.0)
                try:
                    code = p.wait(deadline_s)
                except subprocess.TimeoutExpired:
                    p.terminate()
                    code = p.wait(15)
                time.sleep(1.0)
            finally:
                if p is not None and p.poll() is None:
                    p.terminate()
                    p.wait(15)
                if gcs is not None:
                    gcs.close()
    logs = sorted(log_dir.glob("*.mcap"))
    if not logs:
        return [f"exit {code}, no log"], {}
    failures, got = judge(kind, code, FlightLog.open(str(logs[-1])), gcs.reached,
                          nav_targets(text, ardupilot=ardu))
    got["current_on_gcs"] = gcs.current
    got["daemon_texts_on_gcs"] = len(gcs.texts)
    if change_after is not None:
        said = [t for t in gcs.texts if t.startswith("the mission on the autopilot changed")]
        got["changed_upload_ack"] = getattr(gcs, "changed_upload", None)
        got["change_said_on_gcs"] = said[:1]
        if not said:
            failures.append("the mission changed mid-flight was not said on the GCS link")
    return failures, got


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("kind", choices=("px4", "arducopter"))
    ap.add_argument("--instance", type=int, default=2)
    ap.add_argument("--folder", default=None)
    ap.add_argument("--deadline", type=float, default=None, metavar="S")
    ap.add_argument("--change-after", type=int, default=None, metavar="SEQ",
                    help="upload the plan again 3 m higher once item SEQ is reached (a mission changed mid-flight)")
    a = ap.parse_args(argv)
    folder = Path(a.folder or f"/tmp/mission-{a.kind}-{a.instance}-{int(time.time())}")
    deadline = a.deadline or (120.0 if a.kind == "px4" else 200.0)
    failures, got = fly(a.kind, a.instance, folder, deadline, change_after=a.change_after)
    print(json.dumps(got, default=str))
    print("FAIL: " + "; ".join(failures) if failures else "OK", f"(folder {folder})")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
