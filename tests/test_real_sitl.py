"""Acceptance flights on the real stacks (issue 11 "Done when"), default configuration, no tuning.

    vtol-offboard run --connect udpin:127.0.0.1:14540 --target 10,5,-8 --hold 5 --land   (PX4 SIH)
    vtol-offboard run --connect tcp:127.0.0.1:5760    --target 10,5,-8 --hold 5 --land   (ArduCopter)

on a fresh instance 0 of each stack (what the default configuration targets: system 1 at
14540 / 5760), judged from the flight log (``vtol_offboard/review`` reads it; the rule is
``bench/real_metrics.acceptance``, on the stack's clock): exit 0 (the daemon exits 0 only
once the mission's hold was met within its arrival radius, then landed and disarmed); over
the hold, tilt p95 (ATTITUDE) <= 10 deg and commanded body-rate std <= 0.5 rad/s; disarmed
at the end without forcing.  The hold error's ratio to the stack's own controller
(``bench/real_anchor.json``, from ``python -m bench real``) is asserted where the windows
compare (15-30 s after the goal, which a 5 s hold does not reach: it is then printed, and
``python -m bench real`` flies --hold 20 and holds the ratio there).  Skipped, with the reason,
where the stacks are absent (``VTOL_REAL_SITL_DIR``).
"""
from __future__ import annotations

import json

import pytest

from bench import real_metrics as RM
from bench.bench_real import ANCHOR
from real_fixtures import daemon_argv, needs_stack, real_stack, run_daemon  # noqa: F401
from vtol_offboard.review.logfile import FlightLog

pytest_plugins = ["real_fixtures"]

TARGET = (10.0, 5.0, -8.0)
# wall-clock deadlines for the daemon: a good flight takes ~50 s on PX4, ~85 s on ArduCopter
# (~42 s until it may arm); SIGTERM then (10 s grace).  Worst case, with the stacks' start and
# stop, both stay under the 5 min budget (today's failing flights: 4 min).
DEADLINE_S = {"px4": 90.0, "arducopter": 160.0}
# Until 2026-12-20 PX4 SIH was a known shortfall here (hold error p50 0.30-0.78 m, some holds
# timed out, exit 8): its estimate's velocity disagrees with the derivative of its own position
# by 0.1-0.3 m/s for seconds, and the law settled (kv / kp) x that off the goal.  The daemon now
# flies on the estimate's velocity blended with its position's derivative (vtol_offboard/
# velocity.py): p50 0.22-0.34 m against PX4's own 0.30-0.49 m in the same bench runs, exit 0.


def _case(kind: str, url: str, name: str):
    return pytest.param(kind, url, id=name, marks=[needs_stack(kind), pytest.mark.timeout(DEADLINE_S[kind] + 60)])


@pytest.mark.real_sitl
@pytest.mark.parametrize("kind,url", [_case("px4", "udpin:127.0.0.1:14540", "px4-sih"),
                                      _case("arducopter", "tcp:127.0.0.1:5760", "arducopter-sitl")])
def test_default_config_takes_off_holds_lands_and_exits_0(kind, url, real_stack, tmp_path, request):
    real_stack(kind, instance=0)
    log_dir = tmp_path / "logs"
    argv = daemon_argv("run", "--connect", url, "--target", "10,5,-8", "--hold", "5", "--land",
                       "--log-dir", str(log_dir), "--summary-json", str(tmp_path / "summary.json"))
    code, console = run_daemon(argv, DEADLINE_S[kind], tmp_path, request.node)
    anchor = json.loads(ANCHOR.read_text()) if ANCHOR.exists() else {}
    logs = sorted(log_dir.glob("*.mcap"))
    assert logs, f"{kind}: exit {code}, no flight log written; console:\n{console[-3000:]}"
    failures, got = RM.acceptance(kind, code, FlightLog.open(str(logs[-1])), anchor, TARGET)
    print(f"{kind}: measured {json.dumps(got, default=str)}")
    assert not failures, (f"{kind}: " + "; ".join(failures) + "\nmeasured: " + json.dumps(got, default=str)
                          + "\nconsole tail:\n" + "\n".join(console.splitlines()[-15:]))
