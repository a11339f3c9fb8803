"""The gain certificate and `vtol-offboard gains check` (small n: each run is a full flight)."""
import math
from dataclasses import replace

import pytest

from vtol_offboard.certify import CaseSpec, Certificate, certify, run_case, summarise
from vtol_offboard.cli import main as cli_main
from vtol_offboard.gains import Gains

PROTOTYPE_BAD = Gains(kp=4.0, kv=5.0, k1=5.0, gamma1=2.0, gamma2=0.5, ki=0.0, gamma2_floor=1.0)  # the paper's law


def test_prototype_gain_set_fails_the_certificate():
    # docs/frames.md: kp=4, kv=5 diverged with k1=5, gamma1=2, gamma2=0.5 in a prototype; here too
    # (50 seeds, docs/gains.md: k1=5 26/50, k1=10 49/50, k1=20 50/50)
    cert = certify(PROTOTYPE_BAD, n=4, seed=0, duration=40.0)
    assert isinstance(cert, Certificate)
    assert not cert.passed and cert.success_rate < 1.0
    assert cert.worst_seed in cert.failures and cert.worst_final_error > 0.1


def test_summary_and_worst_case():
    from vtol_offboard.certify import CaseResult
    rs = [CaseResult(0, True, 0.05, 10, 12.0, 8, 12, True, False, False, math.nan, 4.0),
          CaseResult(1, False, 7.0, 9, math.inf, 8, 12, True, False, False, math.nan, 30.0),
          CaseResult(2, False, 99.0, 99, math.inf, 8, 12, True, False, True, math.nan, 100.0)]
    c = summarise(Gains(), "observer_free", rs)
    assert c.successes == 1 and c.success_rate == pytest.approx(1 / 3) and not c.passed
    assert c.worst_seed == 2 and c.worst_final_error == 99.0 and c.failures == (1, 2)
    assert c.max_altitude_loss == 100.0 and c.altitude_loss_seed == 2 and c.median_altitude_loss == 30.0
    assert "FAIL" in c.summary() and "seed 2" in c.summary() and "altitude loss 100.0 m" in c.summary()


def test_cli_gains_check_exit_codes(capsys):
    assert cli_main(["gains", "check", "--kp", "5", "--kv", "5"]) == 2  # (27) violated
    rc = cli_main(["gains", "check", "--kp", "4", "--kv", "5", "--k1", "5", "--gamma1", "2",
                   "--gamma2", "0.5", "--ki", "0", "--gamma2-floor", "1", "-n", "2", "--seed", "0",
                   "--duration", "40", "-j", "1"])
    out = capsys.readouterr().out
    assert "[1/2]" in out and "FAIL" in out
    assert rc == 1
    rc = cli_main(["gains", "check", "-n", "1", "--seed", "1", "-j", "1"])   # the defaults
    assert rc == 0 and "PASS" in capsys.readouterr().out


def test_campaign_on_a_dask_local_cluster():
    distributed = pytest.importorskip("distributed")
    from bench.bench_control import run_campaign

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        cert = run_campaign(n=2, seed=0, dask_address=cluster.scheduler_address, max_pos_error=3.0,
                            max_speed=1.0, duration=40.0)
    local = run_campaign(n=2, seed=0, processes=1, max_pos_error=3.0, max_speed=1.0, duration=40.0)
    assert cert.n == 2 and cert.successes == local.successes
    assert cert.worst_seed == local.worst_seed


def test_prototype_gains_pass_with_k1_10():
    # same kp, kv, gamma1, gamma2 with k1 = 10: these 4 seeds pass (49/50 over seeds 0..49,
    # seed 34 fails; k1 = 20: 50/50; docs/gains.md), so docs/frames.md's "k1 >= 10" mostly holds
    cert = certify(replace(PROTOTYPE_BAD, k1=10.0), n=4, seed=0, duration=40.0)
    assert cert.passed, cert.summary()


def test_search_flies_every_set_on_the_same_seeds_and_ranks_them():
    from vtol_offboard.certify import gain_grid, rank_key, search, search_table

    grid = gain_grid(4.0, [5.0, 6.0], [5.0, 20.0], 2.0, 0.5, ki=0.0, gamma2_floor=1.0)   # kv = 6 violates (27): dropped
    assert [(g.kv, g.k1) for g in grid] == [(5.0, 5.0), (5.0, 20.0)]
    certs = search(grid, n=2, seed=0, duration=40.0, processes=1)
    keys = [rank_key(c) for c in certs]
    assert keys == sorted(keys) and {c.gains for c in certs} == set(grid)
    assert all(c.n == 2 and c.settings["seed"] == 0 and c.settings["rate_limit"] == 6.0 for c in certs)
    alone = certify(grid[1], n=2, seed=0, duration=40.0, processes=1)
    again = next(c for c in certs if c.gains == grid[1])
    assert (again.successes, again.worst_seed, again.max_altitude_loss) == \
        (alone.successes, alone.worst_seed, alone.max_altitude_loss)   # same seeds, same flights
    table = search_table(certs)
    assert table.count("\n") == 1 + len(certs) and "| 1 | 4 | 5 |" in table


def test_cli_gains_search(capsys):
    assert cli_main(["gains", "search", "--kp", "5", "--kv", "5"]) == 2       # (27) everywhere
    assert cli_main(["gains", "search", "--k1", "ten"]) == 2
    rc = cli_main(["gains", "search", "--k1", "20", "--gamma1", "3", "--gamma2", "0.3,0.1", "-n", "1",
                   "--seed", "1", "--duration", "40", "-j", "1"])
    out = capsys.readouterr().out
    assert rc == 0 and "| rank |" in out and "best: PASS" in out and out.count("| 2 | 3 | 20 | 3 |") == 2


def test_rate_limit_reaches_the_scenario():
    from vtol_offboard.certify import case_scenario

    assert case_scenario(CaseSpec("observer_free", Gains(), 3)).rate_limit == 6.0
    assert case_scenario(CaseSpec("observer_free", Gains(), 3, rate_limit=None)).rate_limit is None
