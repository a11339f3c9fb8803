"""Review on the committed SITL sample flight (logs/samples/sitl-flight.mcap, made by
logs/samples/make_sitl_sample.py): the table, --json metrics, --plot PNGs, replay."""
from __future__ import annotations

import json
import os

import pytest

SAMPLE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "logs", "samples",
                      "sitl-flight.mcap")

pytestmark = pytest.mark.skipif(not os.path.exists(SAMPLE), reason="sample flight not present")


def test_sample_is_small_and_review_prints_the_table(capsys):
    from vtol_offboard.cli import main

    assert os.path.getsize(SAMPLE) <= 2_000_000
    assert main(["review", SAMPLE]) == 0
    out = capsys.readouterr().out
    for section in ("Phases", "Modes", "Reference steps", "Control", "Streams"):
        assert section in out, section
    phase_lines = [line.split()[-1] for line in out.split("Phases", 1)[1].split("Modes", 1)[0].splitlines()
                   if line[:1].isdigit()]
    assert len(phase_lines) == len(set(phase_lines))  # each phase once
    assert {"takeoff", "mission", "land"} <= set(phase_lines)


def test_sample_json_has_the_metrics(capsys):
    from vtol_offboard.cli import main

    assert main(["review", SAMPLE, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["vehicle"] and rep["duration_s"] > 5
    assert len(rep["steps"]) >= 2 and all("rms_error_m" in s for s in rep["steps"])
    assert rep["control"]["steps"] > 1000 if "steps" in rep["control"] else rep["control"]
    imu = rep["streams"]["/mavlink/in/HIGHRES_IMU"]
    assert 200 < imu["rate_hz"] < 300  # recorded in real time: the vehicle's 250 Hz
    assert rep["recorder"]["dropped"] in (0, "0")


def test_sample_real_time_flight_reviews_as_its_daemon_summary_says(capsys):
    """A real-time flight: log_time (the vehicle clock) and publish_time (the wall clock) run at
    the same pace, and review's settling and final error are the daemon's (its summary is in
    the log's metadata): the same samples through vtol_offboard.settling."""
    from vtol_offboard.review import FlightLog, build_report

    log = FlightLog.open(SAMPLE)
    rep = build_report(log)
    summary = {k: log.metadata_json("summary", k) for k in log.metadata["summary"]}
    assert log.metadata["recorder"]["log_time"] == "vehicle clock"
    assert rep["duration_s"] == pytest.approx(summary["duration_s"], rel=0.05)
    assert rep["wall_duration_s"] == pytest.approx(rep["duration_s"], rel=0.02)
    assert rep["streams"]["/mavlink/in/HIGHRES_IMU"]["rate_hz"] == pytest.approx(250.0, rel=0.01)
    assert len(summary["settle_times_s"]) == 1 and summary["settle_times_s"][0] is not None
    assert rep["settling"]["settle_times_s"] == pytest.approx(summary["settle_times_s"], abs=1e-6)
    assert rep["control"]["final_error_m"] == pytest.approx(summary["final_error_m"], abs=1e-6)


def test_sample_plots_and_replay(tmp_path, capsys):
    from vtol_offboard.cli import main

    assert main(["review", SAMPLE, "--plot", str(tmp_path)]) == 0
    for name in ("position.png", "path.png", "thrust_rates.png", "latency.png", "streams.png"):
        assert (tmp_path / name).stat().st_size > 10_000, name
    from vtol_offboard.review import FlightLog
    from vtol_offboard.review.replay import replay

    res = replay(FlightLog.open(SAMPLE))
    assert res.matched > 1000
    s = res.summary()
    # gains and r1 from the JSON metadata, inputs and v_hat0 from the recorded steps: the
    # commands are reproduced up to the 9 significant digits of the log
    assert res.gains.k1 == 20.0 and abs(res.r1[2] - 0.4334) < 1e-3
    assert s["u_t_diff_mps2"]["max_abs"] < 1e-5
    assert all(v["max_abs"] < 1e-5 for v in s["omega_diff_rad_s"].values())
