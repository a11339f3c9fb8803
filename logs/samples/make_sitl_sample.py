"""Regenerate logs/samples/sitl-flight.mcap: a flight of the daemon against sitl_stub.

    python logs/samples/make_sitl_sample.py [--seed 1]

Starts ``python -m sitl_stub`` (PX4 personality, real time, not lockstep: the log's times are
the vehicle's, so review's durations, rates and settling times read as in flight) and flies the
daemon (``vtol_offboard.service.run_daemon``, as ``vtol-offboard run`` does) through a short
mission: take-off to 1 m, a step to (1.5, 0.5, -1.5) m, hold 0.5 s, land at 1 m/s, disarm.  About
15 s of flight, to keep the file under 2 MB: a 250 Hz flight records ~1700 messages/s (~140 KB/s
as the recorder writes it).  The file is then compacted: the same records, schemas, channels and
metadata rewritten with zstd level 19 in 8 MiB chunks and without the optional per-chunk
message indexes (the recorder uses the fast level 3 and 0.5 s chunks, for crash safety).  The IMU / position watchdogs are widened (0.25 s / 1 s) so that a
busy machine does not end the sample flight in a failsafe.  Needs nothing else running (free UDP ports on 127.0.0.1).
"""
from __future__ import annotations

import argparse
import glob
import os
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, ROOT)

MISSION = [(1.5, 0.5, -1.5, 0.5)]
NAME = "sitl-flight"


def compact(src: str, dst: str) -> None:
    """Rewrite an MCAP with the same content, zstd level 19, large chunks, no message indexes."""
    import mcap.writer as mw
    import zstandard
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, IndexType, Writer

    class _Level19:  # what mcap.writer calls: zstandard.compress(data)
        _c = zstandard.ZstdCompressor(level=19)

        @staticmethod
        def compress(data):
            return _Level19._c.compress(data)

    saved, mw.zstandard = mw.zstandard, _Level19
    try:
        with open(src, "rb") as f, open(dst, "wb") as out:
            r = make_reader(f)
            hdr = r.get_header()
            # message indexes (16 bytes a record, uncompressed: a third of a small file) are
            # optional in MCAP; chunk, schema, channel, metadata indexes and statistics are kept
            w = Writer(out, chunk_size=8 << 20, compression=CompressionType.ZSTD,
                       index_types=IndexType.ALL & ~IndexType.MESSAGE)
            w.start(profile=hdr.profile, library=hdr.library)
            for m in r.iter_metadata():
                w.add_metadata(m.name, dict(m.metadata))
            schemas, channels = {}, {}
            for sch, ch, msg in r.iter_messages(log_time_order=False):
                if ch.id not in channels:
                    if sch is not None and sch.id not in schemas:
                        schemas[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
                    channels[ch.id] = w.register_channel(ch.topic, ch.message_encoding,
                                                         schemas[sch.id] if sch is not None else 0,
                                                         dict(ch.metadata))
                w.add_message(channels[ch.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
            w.finish()
    finally:
        mw.zstandard = saved


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    from vtol_offboard import config as config_mod
    from sitl_stub.ports import free_udp_port
    from vtol_offboard.reference import Waypoint
    from vtol_offboard.service import run_daemon

    port = free_udp_port()
    sitl = subprocess.Popen([sys.executable, "-m", "sitl_stub", "--seed", str(args.seed),
                             "--companion-port", "0", "--gcs-port", "0",
                             "--companion-remote", f"127.0.0.1:{port}", "--duration", "120"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    tmp = tempfile.mkdtemp()
    try:
        # the watchdogs a little wider than the defaults (50 ms IMU, 0.3 s position): this is a
        # shared machine running both processes in real time, and the sample is for review
        cfg = config_mod.load(None).with_(link={"connect_timeout_s": 20.0},
                                          failsafe={"imu_timeout_s": 0.25, "position_timeout_s": 1.0},
                                          reference={"takeoff_altitude_m": 1.0, "land_speed": 1.0})
        code, summary = run_daemon(cfg, f"udpin:127.0.0.1:{port}", [Waypoint(*w) for w in MISSION],
                                   land=True, log_dir=tmp, status_period_s=5.0)
    finally:
        sitl.terminate()
        try:
            sitl.wait(5)
        except subprocess.TimeoutExpired:
            sitl.kill()
    logs = sorted(glob.glob(os.path.join(tmp, "*.mcap")))
    if code != 0 or not logs:
        print(f"flight failed (exit {code}): {summary.get('reason')}", file=sys.stderr)
        return 1
    src = logs[-1]
    out = os.path.join(HERE, NAME + ".mcap")
    compact(src, out)
    # the .tlog (the same packets as the MCAP's raw channels) is not kept: 2 MB is for the sample
    shutil.rmtree(tmp, ignore_errors=True)
    print(f"{out}: {os.path.getsize(out) / 1e6:.2f} MB, {summary.get('steps')} control steps, "
          f"{summary.get('phase')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
