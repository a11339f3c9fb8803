"""Live SET_POSITION_TARGET_LOCAL_NED (position fields) from a GCS moves the target, clamped to the
geofence: the GCS sends on its own link, the autopilot forwards it to the companion (component
191), the daemon flies there -- checked against the ground truth -- and SIGTERM hands the vehicle
back to the autopilot's hold."""
from __future__ import annotations

import math

import pytest

from e2e_harness import E2EFlight

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]


def test_gcs_target_moves_the_vehicle_clamped_to_the_fence(tmp_path):
    cfg = {"geofence": {"north": [-50.0, 4.0], "down": [-7.0, 1.0]}}
    with E2EFlight(target="0,0,-5", hold=1.0, land=False, log_dir=tmp_path, config=cfg) as f:
        assert f.wait_console(r"^phase hold", 60), f.report()
        f.gcs_position_target(20.0, 1.0, -9.0)          # outside the fence north and up
        assert f.wait_console(r"new target from the GCS: N 4\.0 E 1\.0 D -7\.0", 20), f.report()
        clamped = (4.0, 1.0, -7.0)
        t_sent = f.sim_t
        ok = f.wait_until(lambda: any(math.dist(s.p, clamped) < 0.2 for s in f.truth if s.t > t_sent), 60)
        assert ok, f.report()
        # it stays there (the reference is shaped: no overshoot past the clamped target)
        t_arrive = next(s.t for s in f.truth if s.t > t_sent and math.dist(s.p, clamped) < 0.2)
        assert f.wait_sim_time(t_arrive + 2.0, 30)
        after = f.truth_between(t_arrive, t_arrive + 2.0)
        assert max(math.dist(s.p, clamped) for s in after) < 0.3, f.report()
        assert max(s.p[0] for s in f.truth) < 4.0 + 0.3
        assert f.texts(r"new target from the GCS"), [t.text for t in f.statustexts]
        f.daemon.terminate()                              # the operator ends the hold
        code = f.wait(30)
        assert code == 0, f.report()
        assert f.console_lines(r"SIGTERM received: handing the vehicle to the autopilot's hold"), f.report()
        beat = f.next_vehicle_heartbeat()
        assert beat is not None and beat.custom_mode == (4 << 16) | (3 << 24), beat   # AUTO.LOITER
