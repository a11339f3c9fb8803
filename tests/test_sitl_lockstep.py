"""Lockstep: one IMU period per companion SET_ATTITUDE_TARGET; same seed -> same trajectory."""
from __future__ import annotations

import pytest

from sitl_fixtures import LockstepClient, sitl  # noqa: F401
from sitl_stub.sim import SimConfig, Simulation

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(90)]


def _policy():
    """Deterministic companion: arm at t >= 0.5 s, OFFBOARD at t >= 2 s, climb, then roll a bit."""
    state = {"armed": False, "offboard": False}

    def policy(t, msgs):
        cmds = []
        if t >= 0.5 and not state["armed"]:
            state["armed"] = True
            cmds.append((400, 1.0))
        if t >= 2.0 and not state["offboard"]:
            state["offboard"] = True
            cmds.append((176, 1.0, 6.0, 0.0))
        if t < 3.0:
            return (0.0, 0.0, 0.0), 0.7, cmds
        return (0.2 if t < 3.3 else -0.2 if t < 3.6 else 0.0, 0.0, 0.0), 0.55, cmds

    return policy


def _fly(sitl, seed: int):
    stub = sitl("--lockstep", "--seed", str(seed), "--lockstep-timeout", "2")
    client = LockstepClient(stub)
    log = client.run(_policy(), until_t=5.0)
    err = stub.stop()
    lp = [(m.time_boot_ms, round(m.x, 6), round(m.y, 6), round(m.z, 6)) for m in log if m.get_type() == "LOCAL_POSITION_NED"]
    acks = [(m.command, m.result) for m in log if m.get_type() == "COMMAND_ACK"]
    return lp, acks, err


def test_lockstep_same_seed_same_trajectory(sitl):
    a, acks_a, err_a = _fly(sitl, 7)
    b, acks_b, _ = _fly(sitl, 7)
    assert (400, 0) in acks_a and (176, 0) in acks_a, acks_a
    # Compare from arming on (the free-running start before the client speaks may differ in
    # how many idle ticks it saw; from then on every tick is driven by a setpoint).
    ta = {r[0]: r[1:] for r in a if r[0] >= 500}
    tb = {r[0]: r[1:] for r in b if r[0] >= 500}
    common = sorted(set(ta) & set(tb))
    assert len(common) > 150
    assert all(ta[k] == tb[k] for k in common)
    assert min(r[3] for r in a) < -1.0  # it did fly
    assert "lockstep_timeouts=0" in err_a
    c, _, _ = _fly(sitl, 8)
    tc = {r[0]: r[1:] for r in c if r[0] >= 500}
    assert any(ta[k] != tc[k] for k in sorted(set(ta) & set(tc)))  # the seed matters


def test_lockstep_timeout_is_counted_and_free_runs(sitl):
    stub = sitl("--lockstep", "--lockstep-timeout", "0.05", "--speed", "5")
    comp = stub.companion()
    from sitl_fixtures import send_rates, wait_msg
    wait_msg(comp, "HEARTBEAT")
    send_rates(comp, thrust=0.0)  # engage, then go silent
    nv = wait_msg(comp, "NAMED_VALUE_INT", 5, cond=lambda m: m.name == "LS_TMO" and m.value >= 1)
    assert nv is not None
    t0 = wait_msg(comp, "HIGHRES_IMU").time_usec
    t1 = wait_msg(comp, "HIGHRES_IMU", 2, cond=lambda m: m.time_usec > t0 + 500_000)
    assert t1 is not None  # simulation time keeps going without the client
    assert "lockstep_timeouts=" in stub.stop()


def test_same_seed_same_trajectory_whatever_the_pacing():
    """The pure simulation is a function of the tick-indexed inputs: how fast ticks are called
    (real time, --speed N, lockstep) cannot change the trajectory."""
    def fly(chunks):
        s = Simulation(SimConfig(seed=3))
        v = s.vehicle
        out = []
        done = 0
        for n in chunks:
            for _ in range(n):
                k = s.ticks
                if k == 100:
                    v.command(22, [0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan")], s.t)
                s.tick()
            done += n
            out.append((s.ticks, s.plant.p, s.est_p))
        return s.plant.p, s.est_p, s.imu
    a = fly([1500])
    b = fly([1] * 500 + [1000])
    assert a == b
    assert a[0][2] < -1.5  # took off


def test_lockstep_skips_the_samples_the_px4_sih_preset_does_not_send(sitl):
    """px4-sih drops ~11 % of HIGHRES_IMU samples (as PX4 SIH does): in lockstep the stub runs on
    to the next sample that is sent, so the client is never starved (no lockstep timeout) and
    sees the gaps in time_usec, 8 ms instead of 4 ms, as on the real stack."""
    stub = sitl("--lockstep", "--vehicle", "px4-sih", "--lockstep-timeout", "2")
    client = LockstepClient(stub)
    stamps = []

    def policy(t, msgs):
        stamps.append(t)
        return (0.0, 0.0, 0.0), 0.0, []

    client.run(policy, until_t=4.0)
    err = stub.stop()
    assert "lockstep_timeouts=0" in err, err
    dt = [round((b - a) * 1000) for a, b in zip(stamps[200:], stamps[201:])]
    assert dt and set(dt) <= {4, 8, 12, 16}, sorted(set(dt))
    assert 0.05 < sum(d > 4 for d in dt) / len(dt) < 0.2
