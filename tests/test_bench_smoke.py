"""Smoke runs of the benchmark code (figures are not asserted: speed lives in BENCHMARKS.md)."""
import sys

import pytest

from bench import __main__ as bench_main
from bench.bench_latency import SPOKE, measure_one
from bench.latency_harness import decode_time_boot_ms
from sitl_stub.ports import free_udp_port


def test_runner_writes_a_report_with_machine_command_and_section(tmp_path, capsys):
    out = tmp_path / "B.md"
    assert bench_main.main(["controller", "--quick", "--write", "--output", str(out)]) == 0
    text = out.read_text()
    assert "Produced by `python -m bench controller --quick`" in text
    assert "- Machine:" in text and "## Controller update()" in text
    assert "Goal: at least 10x" in text


def test_runner_refuses_an_unknown_topic():
    with pytest.raises(SystemExit):
        bench_main.main(["no-such-topic"])


@pytest.mark.timeout(60)
def test_latency_harness_pairs_every_answer_of_the_floor_responder():
    port = free_udp_port()
    argv = [sys.executable, "-m", "bench.responders", "floor", "--connect", f"udpin:127.0.0.1:{port}"]
    r = measure_one(argv, decode_time_boot_ms, SPOKE, 250.0, 1.0, port)
    assert r.sent == 250
    assert r.unanswered == 0
    assert 0.0 < r.p50 <= r.p99 <= r.max


def test_latency_fake_vehicle_lifts_off_as_the_daemons_take_off_needs():
    """The daemon's take-off (vtol_offboard/takeoff.py) needs the specific force above g and a
    climb: the latency bench's fake vehicle gives both once the commanded thrust passes its
    hover, and neither on the ground or disarmed (a fake that never moved failed every take-off
    after 8.8 s, and the daemon stopped answering: 12,499 of 15,000 samples in one bench run)."""
    from bench.latency_harness import CLIMB_MAX_M, GRAVITY, HOVER_THRUST, FakeVehicle

    v = FakeVehicle(("127.0.0.1", free_udp_port()))
    try:
        v.thrust = 0.8
        assert v.specific_force() == GRAVITY                      # disarmed: the ground carries it
        v.armed = True
        v.thrust = 0.4
        v.local_position(1000)
        v.local_position(2000)
        assert v.specific_force() == GRAVITY and v.z == v.z0 and v.vz == 0.0   # below hover: on the ground
        v.thrust = 0.6
        assert v.specific_force() == pytest.approx(GRAVITY * 0.6 / HOVER_THRUST)
        v.local_position(3000)
        assert v.vz < 0.0 and v.z0 - v.z == pytest.approx(0.5)    # 1 s at 0.5 m/s
        for ms in range(4000, 10000, 1000):
            v.local_position(ms)
        assert v.z0 - v.z == pytest.approx(CLIMB_MAX_M) and v.vz == 0.0   # and stops climbing
    finally:
        v.close()


def test_profile_table_gives_each_function_its_time_per_controller_step():
    import cProfile
    import pstats

    from bench.profile_daemon import per_step_table

    def leaf(n):
        return sum(range(n))

    prof = cProfile.Profile()
    prof.enable()
    for _ in range(100):
        leaf(10_000)
    prof.disable()
    table = per_step_table(pstats.Stats(prof), steps=100, top=5, sort="cumulative")
    rows = [r for r in table.splitlines() if " leaf" in r]
    assert len(rows) == 1, table
    _, where, calls, own, cum, _ = [c.strip() for c in rows[0].split("|")]
    assert calls == "100" and float(cum) >= float(own) > 0.0, rows[0]


def test_suite_cpu_sums_by_file_and_ranks_the_costliest(tmp_path, capsys):
    from bench import suite_cpu
    log = tmp_path / "cpu.jsonl"
    log.write_text('{"nodeid": "tests/a.py::x", "cpu_s": 3.0, "wall_s": 4.0}\n'
                   '{"nodeid": "tests/a.py::y", "cpu_s": 1.0, "wall_s": 1.0}\n'
                   '{"nodeid": "tests/b.py::z", "cpu_s": 4.0, "wall_s": 9.0}\n')
    assert suite_cpu.main([str(log), "--top", "2"]) == 0
    out = capsys.readouterr().out
    assert "3 tests, CPU 8 s (wall on 2 cores at least 4 s)" in out
    assert "| tests/a.py | 2 | 4.0 | 50.0 % | 5.0 |" in out and "| tests/b.py | 1 | 4.0 | 50.0 % | 9.0 |" in out
    ranked = [line for line in out.splitlines() if line.startswith("| tests/") and "::" in line]
    assert ranked == ["| tests/b.py::z | 4.0 | 9.0 |", "| tests/a.py::x | 3.0 | 4.0 |"]
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    assert suite_cpu.main([str(empty)]) == 2
    assert "has no tests" in capsys.readouterr().err


@pytest.mark.parametrize("raw, want", [(None, 1.0), ("2", 2.0), ("0.5", 0.5)])
def test_arducopter_speedup_comes_from_the_environment(monkeypatch, raw, want):
    from bench import real_stacks
    if raw is None:
        monkeypatch.delenv(real_stacks.ENV_SPEEDUP, raising=False)
    else:
        monkeypatch.setenv(real_stacks.ENV_SPEEDUP, raw)
    assert real_stacks.arducopter_speedup() == want


@pytest.mark.parametrize("raw, says", [("fast", "is not a number"), ("50", "outside 0.1-20")])
def test_a_bad_arducopter_speedup_is_named(monkeypatch, raw, says):
    from bench import real_stacks
    monkeypatch.setenv(real_stacks.ENV_SPEEDUP, raw)
    with pytest.raises(ValueError, match=says):
        real_stacks.arducopter_speedup()


def test_yaw_real_table_gives_medians_over_flights_and_the_hold_ratio():
    from bench import yaw_real
    flights = {"native_yaw": [{"true_yaw_deg": 89.5, "attitude_yaw_error_p50_deg": 0.4, "hold_p50_m": 0.4}],
               "daemon_yaw": [{"true_yaw_deg": 90.8, "attitude_yaw_error_p50_deg": 8.8, "hold_p50_m": 0.30},
                              {"true_yaw_deg": 92.6, "attitude_yaw_error_p50_deg": 2.1, "hold_p50_m": 0.20},
                              {"error": "RuntimeError: no heartbeat"}],
               "daemon": [{"true_yaw_deg": -6.1, "attitude_yaw_error_p50_deg": 6.5, "hold_p50_m": 0.10}]}
    out = yaw_real.markdown({"px4": flights}, "python -m bench.yaw_real --kinds px4")
    assert "| daemon --yaw 90 | 2/3 | 91.7 (90.8–92.6) | 5.5 (2.1–8.8) | - | 0.250 (0.200–0.300) | - |" in out
    assert "| native, yaw 90 | 1/1 | 89.5 (89.5–89.5) |" in out
    assert "medians on the estimate: 2.50x" in out      # 0.25 / 0.10


def test_yaw_real_refuses_no_flights(capsys):
    from bench import yaw_real
    with pytest.raises(SystemExit):
        yaw_real.main(["--flights", "0"])
    assert "--flights must be at least 1 (got 0)" in capsys.readouterr().err
