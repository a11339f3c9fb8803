"""`vtol-offboard review`: the verdict on a recorded flight, plots, export, comparison, recovery."""
from __future__ import annotations

HELP = "the verdict on a recorded flight (table, --plot, --json, --csv, compare two, --recover)"

DESCRIPTION = """\
Read a flight recorded by `vtol-offboard run` (an MCAP file in logs/) and print what a person
needs in ten seconds: duration, phases and modes with their times, failsafes, for each
reference step the position RMS / max error, settling time and overshoot, max tilt, thrust
saturation time, body-rate extremes, control-step latency p50/p99/max, and the rate, gaps and
dropouts of every MAVLink stream.

examples:
  vtol-offboard review logs/flight-20250101-120000.mcap
  vtol-offboard review LOG.mcap --plot out/          # PNGs: position, path, thrust, latency ...
  vtol-offboard review LOG.mcap --json > report.json
  vtol-offboard review LOG.mcap --csv /controller/state /mavlink/in/HIGHRES_IMU --csv-dir out/
  vtol-offboard review A.mcap B.mcap                 # side by side
  vtol-offboard review --recover LOG.mcap            # after a crash: rebuild the index

Times are the vehicle's clock (the MCAP log_time; the simulated clock of a lockstep flight), so
a lockstep and a real-time flight of the same mission review the same; the wall-clock span is
printed beside the duration, and the step latency is wall clock.

Reference steps, settling and final error (the definition the daemon's end-of-flight summary
uses too, vtol_offboard/settling.py, docs/metrics.md): a step is a run of control steps with the
same target (take-off point, waypoint, GCS target, landing point), labelled with the phase it
began in.  Its settling time runs from its first control step to the first one after which
|p - target| stays within the band up to its last; "not settled" when outside at its end.  The
band is max(2 % of the step size, the flight's waypoint tolerance reference.arrive_radius_m,
0.2 m by default; recorded in the log).  The final error is |p - target| at the last control
step of the last mission/hold step (the end of the last hold, before landing).  Logs without a
recorded target: steps inferred from p_ref, same settling rule.

A recording killed mid-flight (SIGKILL, power loss) has no index; --recover writes
LOG.recovered.mcap from every complete chunk (the recorder closes one every 0.5 s) and says
how many messages it kept.  Try it all on the sample: logs/samples/*.mcap.
"""


def add_arguments(parser) -> None:
    parser.add_argument("logs", nargs="+", metavar="LOG.mcap",
                        help="the recorded flight; two files: compare them side by side")
    parser.add_argument("--plot", metavar="DIR", help="write PNG plots into DIR")
    parser.add_argument("--json", action="store_true", help="print the report as JSON instead of the table")
    parser.add_argument("--csv", nargs="+", metavar="TOPIC",
                        help="export these topics as CSV (e.g. /controller/state); see --topics")
    parser.add_argument("--csv-dir", metavar="DIR",
                        help="where --csv writes (default: <log stem>-csv/ beside the log)")
    parser.add_argument("--topics", action="store_true", help="list the topics of the log and their counts")
    parser.add_argument("--recover", action="store_true",
                        help="rebuild an indexed file from a recording cut short by a crash")
    parser.add_argument("-o", "--output", metavar="FILE", help="with --recover: the output file")
    parser.add_argument("--band", type=float, default=None, metavar="M",
                        help="minimum settling band in metres (default: the flight's "
                             "reference.arrive_radius_m, 0.5; the band is max(2%% of the step, this); "
                             "another value no longer matches the daemon's summary)")


def main(args) -> int:
    import os
    import sys

    from ..review.logfile import FlightLog, LogError

    def fail(text: str) -> int:
        print(f"vtol-offboard review: {text}", file=sys.stderr)
        return 2

    if args.recover:
        from ..recording.recover import recover

        if len(args.logs) != 1:
            return fail("--recover takes one log")
        try:
            report = recover(args.logs[0], args.output)
        except (OSError, ValueError) as exc:
            return fail(str(exc))
        print(report.describe())
        return 0

    from ..review.report import build_report, format_comparison, format_table, to_json

    try:
        logs = [FlightLog.open(p) for p in args.logs]
    except LogError as exc:
        return fail(str(exc))
    if len(logs) > 2:
        return fail("give one log to review or two to compare")
    if args.topics:
        for log in logs:
            print(log.path)
            for topic, info in sorted(log.topics.items()):
                print(f"  {topic:40s} {info.count:8d}  {info.message_encoding}  {info.schema_name}")
        return 0
    reports = [build_report(log, band_min=args.band) for log in logs]
    if args.csv:
        from ..review.export import export_csv

        for log in logs:
            out = args.csv_dir or os.path.splitext(log.path)[0] + "-csv"
            try:
                paths = export_csv(log, args.csv, out)
            except LogError as exc:
                return fail(str(exc))
            for p in paths:
                print(f"wrote {p}", file=sys.stderr)
    if args.json:
        if len(reports) == 1:
            print(to_json(reports[0]))
        else:
            import json

            print(json.dumps({"a": reports[0], "b": reports[1]}, indent=2, allow_nan=False))
    elif len(reports) == 2:
        print(format_comparison(*reports))
    else:
        print(format_table(reports[0]))
    if args.plot:
        from ..review.plots import write_plots

        for log, rep in zip(logs, reports):
            out = args.plot if len(logs) == 1 else os.path.join(
                args.plot, os.path.splitext(os.path.basename(log.path))[0])
            for p in write_plots(log, rep, out):
                print(f"wrote {p}", file=sys.stderr)
    return 0
