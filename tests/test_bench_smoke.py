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
