"""Before collecting anything: is this Python the one the project was installed into?

`python -m pytest` in a Python without the install (`pip install -e ".[dev]"`, README) used to
stop with two dozen ModuleNotFoundError tracebacks, one per test file.  This says once what is
missing and what to run, and pytest exits with a usage error (code 4, never 0 or 5).
"""
from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

import pytest

PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"
INSTALL = 'pip install -e ".[dev]"'


def required_distributions(pyproject: Path = PYPROJECT) -> list[str]:
    """The project itself, its dependencies and its dev extras, as distribution names."""
    try:
        import tomllib
    except ModuleNotFoundError:          # Python 3.10: only the project itself is checked
        return ["vtol-offboard"]
    with open(pyproject, "rb") as f:
        project = tomllib.load(f)["project"]
    reqs = list(project.get("dependencies", [])) + list(project.get("optional-dependencies", {}).get("dev", []))
    return [project["name"]] + [re.match(r"[A-Za-z0-9_.-]+", r).group(0) for r in reqs]


def missing_distributions(names) -> list[str]:
    out = []
    for name in names:
        try:
            metadata.distribution(name)
        except metadata.PackageNotFoundError:
            out.append(name)
    return out


def pytest_addoption(parser):
    # pytest_addoption, not pytest_configure: it runs before the command line (and addopts'
    # ``-n auto`` of pytest-xdist, a dev dependency) is parsed, so a Python without the install
    # gets this message and not "unrecognized arguments: -n"
    missing = missing_distributions(required_distributions())
    if missing:
        raise pytest.UsageError(
            f"{sys.executable} lacks what the suite needs: {', '.join(missing)}. "
            f"Install the project into this Python first, from the repository root: {INSTALL} "
            f"(README, 'Set-up'), or run pytest with the Python you installed it into.")


# ---------------------------------------------------------------- the suite in parallel (issue 21)
# pytest-xdist runs the suite on several workers (addopts: ``-n auto --dist loadgroup``).  Most of
# its time is lockstep flights (the daemon and sitl_stub alternate: one core per flight) and
# real-stack flights (PX4 SIH and ArduCopter SITL run on the wall clock and mostly wait), so the
# machine takes two workers more than it has cores.  Each real stack's flights share one
# xdist_group (one instance, one after the other) and are handed out first: they are the longest
# work units, and started last they would be the suite's tail.  (Two lanes per stack on six
# workers were tried on 2026-12-22: the suite is CPU-bound, about 1300-1400 s of CPU on 2 cores
# (VTOL_TEST_CPU_LOG below), so the extra lanes bought nothing and six workers stretched the
# timing-bound tests until one hit its timeout.)
REAL_STACK_WORKERS = 2


def pytest_xdist_auto_num_workers(config):
    import os
    return (os.cpu_count() or 1) + REAL_STACK_WORKERS


def _start_order(item) -> tuple:
    if item.get_closest_marker("real_sitl") is not None:
        return (0, 0.0)
    timeout = item.get_closest_marker("timeout")
    if timeout is not None and timeout.args:
        return (1, -float(timeout.args[0]))      # a longer declared timeout: a longer test
    return (2, 0.0)


def pytest_collection_modifyitems(config, items):
    items.sort(key=_start_order)                  # stable: collection order within each class


# ---------------------------------------------------------------- where the suite's CPU goes (issue 21)
# The suite is CPU-bound on 2 cores (lockstep flights: daemon, stub and recorder processes), so
# wall-clock durations under a busy machine mislead.  With VTOL_TEST_CPU_LOG=FILE each test's CPU
# (this worker's and its waited-for subprocesses', user + system) is appended to FILE as a JSON
# line; `python -m bench.suite_cpu FILE` sums it by file and lists the costliest tests.
@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    import os
    path = os.environ.get("VTOL_TEST_CPU_LOG")
    if not path:
        yield
        return
    import json
    import resource
    import time

    def cpu() -> float:
        s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime

    c0, w0 = cpu(), time.monotonic()
    yield
    rec = {"nodeid": item.nodeid, "cpu_s": round(cpu() - c0, 3), "wall_s": round(time.monotonic() - w0, 3)}
    with open(path, "a") as f:
        f.write(json.dumps(rec) + "\n")
