"""Real flight stacks (PX4 SITL with SIH, ArduCopter SITL) for the tests marked ``real_sitl``.

Use from a test module::

    import pytest
    from real_fixtures import needs_stack, real_stack  # noqa: F401  (tests/ is on sys.path)
    pytest_plugins = ["real_fixtures"]    # the report hook below: stack logs on failure

    @pytest.mark.real_sitl
    @needs_stack("px4")                   # skipped, with the reason, when the stack is absent
    def test_something(real_stack):
        st = real_stack("px4", instance=0)   # st.url, st.sysid, st.log_path
        ...                                  # stopped at teardown

Each stack is started by ``bench/real_stacks.py`` in its own process group, with its own
instance number (ports) and its own folder ``tmp_path/<kind>-<instance>/``, which is kept:
the stack's log (``stack.log``) stays there, and the tail of every stack log and daemon console
of the test is added to the report of a test that fails (or xfails).  Where the stacks live:
``$VTOL_REAL_SITL_DIR``, else ``../shared/real-sitl`` beside the repository.

(PYTEST_DONT_REWRITE: the module is imported by the tests before pytest loads it as the plugin
of ``pytest_plugins``; it has no asserts to rewrite.)

``run_daemon(argv, deadline_s, tmp_path)``: ``vtol-offboard run`` as a subprocess in its own
process group, its console in ``tmp_path/daemon.log``, SIGTERM at the wall-clock deadline
(SIGKILL 10 s later).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bench.real_stacks import RealStack, RealStackUnavailable, unavailable_reason

ROOT = Path(__file__).resolve().parent.parent
_LOGS = pytest.StashKey[list]()


def needs_stack(kind: str):
    """``skipif`` the stack ``kind`` cannot be started here, with ``unavailable_reason`` as the reason."""
    why = unavailable_reason(kind)
    return pytest.mark.skipif(bool(why), reason=why or f"{kind} available")


def _attach(node, label: str, path: Path) -> None:
    node.stash.setdefault(_LOGS, []).append((label, Path(path)))


@pytest.fixture
def real_stack(request, tmp_path):
    """Factory: ``real_stack(kind, instance=0, **start_kwargs) -> RealStack``; all stopped at teardown."""
    started: list[RealStack] = []

    def start(kind: str, instance: int = 0, **kw) -> RealStack:
        why = unavailable_reason(kind)
        if why:
            pytest.skip(why)
        folder = tmp_path / f"{kind}-{instance}"
        try:
            st = RealStack.start(kind, instance=instance, folder=str(folder), **kw)
        except RealStackUnavailable as exc:
            pytest.fail(f"{kind} instance {instance} is installed but did not start: {exc}")
        started.append(st)
        _attach(request.node, f"{kind} instance {instance} log", st.log_path)
        return st

    yield start
    for st in started:
        st.stop()


def run_daemon(argv: list[str], deadline_s: float, tmp_path: Path, node=None,
               grace_s: float = 10.0) -> tuple[int, str]:
    """Run ``argv`` (the daemon) to its end or to ``deadline_s`` (wall; then SIGTERM, SIGKILL
    ``grace_s`` later); (exit code, console text).  The console goes to ``tmp_path/daemon.log``."""
    log_path = tmp_path / "daemon.log"
    if node is not None:
        _attach(node, "daemon console", log_path)
    with open(log_path, "w") as log:
        proc = subprocess.Popen(argv, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            proc.wait(deadline_s)
        except subprocess.TimeoutExpired:
            log.write(f"\n[test] still running after {deadline_s:.0f} s: SIGTERM\n")
            log.flush()
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
    return proc.returncode, log_path.read_text(errors="replace")


def daemon_argv(*args: str) -> list[str]:
    """``vtol-offboard ARGS`` through this interpreter (the installed package)."""
    return [sys.executable, "-m", "vtol_offboard.cli", *args]


def _tail(path: Path, n: int = 40) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError as exc:
        return f"({exc})"


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    rep = yield
    logs = item.stash.get(_LOGS, None)
    if logs and rep.when == "call" and (rep.failed or hasattr(rep, "wasxfail")):
        for label, path in logs:
            rep.sections.append((f"{label} ({path})", _tail(path)))
    return rep

