"""sitl_stub.sim: the pure simulation (no sockets)."""
from __future__ import annotations

import math
import random

import pymap3d
import pytest

from sitl_stub.sim import SimConfig, Simulation


def test_fast_geodetic_matches_pymap3d_near_home():
    s = Simulation(SimConfig())
    h = s.cfg.home
    rng = random.Random(1)
    for _ in range(500):
        p = (rng.uniform(-200, 200), rng.uniform(-200, 200), rng.uniform(-100, 0))
        a, b = s.geodetic(p), pymap3d.ned2geodetic(*p, *h)
        assert (a[0] - b[0]) * 111_200 == pytest.approx(0.0, abs=0.01)
        assert (a[1] - b[1]) * 111_200 * math.cos(math.radians(h[0])) == pytest.approx(0.0, abs=0.01)
        assert a[2] == pytest.approx(b[2], abs=0.001)


def test_sim_clock_and_rest_state():
    s = Simulation(SimConfig(imu_rate=500))
    s.run_for(1.0)
    assert s.ticks == 500 and s.time_usec == 1_000_000 and s.time_boot_ms == 1000
    assert s.plant.p == (0.0, 0.0, 0.0) and s.vehicle.landed_state == 1
    assert abs(s.imu.acc[2] + 9.81) < 0.2
    with pytest.raises(ValueError):
        Simulation(SimConfig(imu_rate=300))
