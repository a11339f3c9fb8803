"""The real-stack fixture: it starts a stack in its own folder and process group and stops it;
without the stacks, every ``real_sitl`` test is skipped with the reason."""
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from real_fixtures import needs_stack, real_stack  # noqa: F401

pytest_plugins = ["real_fixtures"]
ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.timeout(120)
def test_real_sitl_tests_skip_with_the_reason_when_the_stacks_are_absent(tmp_path):
    env = dict(os.environ, VTOL_REAL_SITL_DIR="/nonexistent")
    r = subprocess.run([sys.executable, "-m", "pytest", "-m", "real_sitl", "-rs", "-q", "-p", "no:cacheprovider", "-n", "0",
                        "tests/test_real_sitl.py", "tests/test_real_fixtures.py"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=110)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    # every real-stack test marked real_sitl (eleven flights in test_real_sitl.py, one here)
    assert "12 skipped" in out and "passed" not in out and "failed" not in out, out
    assert "px4 SITL not found (/nonexistent/px4-sih/bin/px4" in out, out
    assert "arducopter SITL not found (/nonexistent/arducopter/arducopter" in out, out
    assert "set VTOL_REAL_SITL_DIR" in out, out


@pytest.mark.real_sitl
@needs_stack("px4")
@pytest.mark.timeout(90)
def test_fixture_starts_px4_in_its_folder_and_stops_its_process_group(real_stack, tmp_path):
    from pymavlink import mavutil

    st = real_stack("px4", instance=3)          # instance 3: ports 14543 / sysid 4
    assert st.url == "udpin:127.0.0.1:14543" and st.sysid == 4
    assert st.log_path == tmp_path / "px4-3" / "stack.log"
    conn = mavutil.mavlink_connection(st.url, source_system=255, source_component=190, dialect="common")
    try:
        hb = conn.wait_heartbeat(timeout=20)
        assert hb is not None and hb.get_srcSystem() == 4
    finally:
        conn.close()
    pgid = st.proc.pid
    st.stop()
    with pytest.raises(ProcessLookupError):     # nothing of the group is left
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            os.killpg(pgid, 0)
            time.sleep(0.2)
    assert "Ready for takeoff" in st.log_path.read_text(errors="replace")   # the log stays
