"""`fgloc calibrate --lag`: a lag injected into a simulated bag's odometry stamps is found to a
few milliseconds, written into CALIB.yaml, and `--calib` removes it; the real AGV bag's lag."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import data_file, run_cli

from fgloc.calib import calibrate_bag, read_calibration
from fgloc.calib.lag import estimate_scan_odom_lag
from fgloc.io import read_log
from fgloc.sim import simulate
from fgloc.sim.scenario import write_bag


@pytest.fixture(scope="module")
def curve(tmp_path_factory):
    return simulate(tmp_path_factory.mktemp("lag") / "curve", world="office", route="curve", seed=4)


def lagged(result, lag_s: float):
    """The simulated records with the odometry stamped `lag_s` early: the scan stamped s then
    agrees with the odometry stamped s - lag_s."""
    shift = int(round(lag_s * 1e9))
    return dataclasses.replace(result, odom=[dataclasses.replace(o, stamp_ns=o.stamp_ns - shift) for o in result.odom])


def test_injected_lag_is_found_written_and_removed(curve, tmp_path):
    bag = write_bag(tmp_path / "lagged", lagged(curve, 0.08))
    out = tmp_path / "calib.yaml"
    run = calibrate_bag(bag, out, ["lag"])
    lag = read_calibration(out).timing.scan_odom_lag_s
    assert abs(lag - 0.08) < 0.01, lag
    assert run.lag.pairs > 100 and run.lag.sigma_s < 0.01
    cost_at_zero = run.lag.cost[np.argmin(np.abs(run.lag.lags_s))]
    assert run.lag.cost.min() < 0.8 * cost_at_zero  # the lag explains part of the disagreement
    # --calib shifts the odometry back: the stamps of the simulator's own odometry, to the estimate
    log = read_calibration(out).apply(read_log(bag))
    back = np.array([o.stamp_ns for o in log.odom]) - np.array([o.stamp_ns for o in curve.odom])
    assert np.all(np.abs(back) < 0.01e9)
    # and the recording itself carries no lag then
    assert abs(estimate_scan_odom_lag(log).lag_s) < 0.01


def test_a_negative_lag(curve):
    early = dataclasses.replace(read_log(curve.bag), odom=lagged(curve, -0.05).odom)
    assert abs(estimate_scan_odom_lag(early).lag_s + 0.05) < 0.01


def test_agv_bag_lag_cli(tmp_path):
    """The AGV's scans agree best with the odometry of 0.10-0.14 s before their stamps."""
    bag = data_file("drl-crob-lab", "jarvis_circular_path_fast.bag")
    out = tmp_path / "calib.yaml"
    res = run_cli("calibrate", bag, "--lag", "--scan-topic", "/driver_laser_navigation/laser_scan", "--out", out)
    assert res.code == 0, res.stderr
    assert "lag: the scans agree best with the odometry" in res.stdout
    timing = read_calibration(out).timing
    assert 0.10 <= timing.scan_odom_lag_s <= 0.15 and timing.lag_pairs > 500
    assert read_calibration(out).odometry is None and read_calibration(out).imu is None
