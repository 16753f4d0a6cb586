"""fgloc.study: Wilson intervals against published values, seed rules, and a tiny study run
serially and on a Dask LocalCluster of 2 worker processes giving the same results."""

from __future__ import annotations

import math

import pytest

from fgloc.study import RunSpec, check_seeds, markdown_table, run_specs, study_seeds, summarize, variants_from, wilson_interval


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        # Newcombe (1998), Statistics in Medicine 17, table I, method 3 (Wilson score, no correction)
        (81, 263, 0.2553, 0.3662),
        (15, 148, 0.0624, 0.1605),
        (0, 20, 0.0, 0.1611),
        (1, 29, 0.0061, 0.1718),
    ],
)
def test_wilson_interval_known_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=5e-5)


def test_wilson_interval_edges():
    assert wilson_interval(20, 20)[1] == 1.0 and wilson_interval(20, 20)[0] == pytest.approx(0.8389, abs=5e-5)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    lo90, hi90 = wilson_interval(10, 20, confidence=0.90)
    lo95, hi95 = wilson_interval(10, 20)
    assert lo95 < lo90 < 0.5 < hi90 < hi95
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_seeds_avoid_the_benchmark_range():
    assert study_seeds(3) == [0, 1, 2]
    assert study_seeds(2, benchmark=True) == [1000, 1001]
    with pytest.raises(ValueError, match="reserved"):
        study_seeds(5, start=998)
    assert check_seeds([1005], benchmark=True) == [1005]


def _tiny_specs():
    variants = variants_from(["odom", "ekf"])
    return [RunSpec("office", "calib-1m", seed, variants) for seed in (0, 1)] + [RunSpec("office", "straight", 2, variants)]


def test_tiny_study_serial_equals_local_cluster():
    """The same study serially and on a LocalCluster of 2 worker processes: equal results
    (dask is the `cluster` extra; without it this test fails, it does not skip)."""
    from dask.distributed import Client, LocalCluster

    specs = _tiny_specs()
    serial = run_specs(specs, workers=1)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            assert len(client.scheduler_info()["workers"]) == 2
        distributed = run_specs(specs, cluster=cluster.scheduler_address)
    assert [o.comparable() for o in distributed] == [o.comparable() for o in serial]
    assert len(serial) == 6 and not any(o.error for o in serial)
    table = markdown_table(summarize(serial))
    assert "| calib-1m | ekf | 2 | 0 |" in table
    # a 1 m drive: dead reckoning ends within the paper-style bound
    calib = [o for o in serial if o.route == "calib-1m"]
    assert all(o.final_position_error_m < 0.10 for o in calib)
