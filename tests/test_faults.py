"""Fault scenarios (fgloc.sim.faults) and the health status (issue 7, items 2 and 3)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from fgloc import api
from fgloc.estimators import MethodOptions
from fgloc.estimators.base import Estimate, HealthMonitor
from fgloc.sim import simulate_records
from fgloc.sim import faults as F
from fgloc.sim.world import get_world, world_map

NS = 1_000_000_000


@pytest.fixture(scope="module")
def straight():
    return simulate_records(world="office", route="straight", seed=3)


def _t(r, rec):
    return (rec.stamp_ns - r.truth["start_stamp_ns"]) / NS


def test_faults_edit_copies(straight):
    r = straight
    n_scans, n_imu = len(r.scans), len(r.imu)
    b = F.lidar_blackout(r, 3.0, 2.0)
    assert not any(3.0 <= _t(r, s) < 5.0 for s in b.scans) and len(b.scans) == n_scans - 20
    assert len(r.scans) == n_scans and "faults" not in r.truth  # the original is untouched
    assert b.truth["faults"][-1]["kind"] == "lidar_blackout"
    i = F.imu_dropout(r, 3.0, 2.0)
    assert len(i.imu) == n_imu - 200
    s = F.slip_burst(r, 3.0, 2.0, 1.5)
    before = [m for m in s.odom if _t(r, m) < 3.0]
    assert np.allclose(before[-1].position, r.odom[len(before) - 1].position)
    d_orig = np.linalg.norm(r.odom[-1].position - r.odom[0].position)
    d_slip = np.linalg.norm(s.odom[-1].position - s.odom[0].position)
    assert d_slip > d_orig + 0.3  # 2 s at 0.4 m/s, 50 % more
    bb = F.blocked_beams(r, 0.3)
    short = np.mean([np.mean(np.asarray(x.ranges) < np.asarray(y.ranges) - 0.05) for x, y in zip(bb.scans, r.scans)])
    assert 0.15 < short <= 0.31
    o = F.time_offset(r, "scan", 0.1)
    assert o.scans[0].stamp_ns == r.scans[0].stamp_ns + NS // 10 and o.odom[0].stamp_ns == r.odom[0].stamp_ns


def test_kidnap_splices_records_and_truth():
    r = simulate_records(world="office", route="loop", seed=5)
    k = F.kidnap(r, 40.0, keep_s=10.0)
    f = k.truth["faults"][-1]
    assert f["kind"] == "kidnap" and f["jump_m"] >= 3.0
    for kind in (k.odom, k.imu, k.scans):
        st = np.array([m.stamp_ns for m in kind])
        assert np.all(np.diff(st) > 0)
    gt = k.groundtruth
    assert np.all(np.diff(gt.stamps_ns) > 0)
    jump = np.linalg.norm(np.diff(gt.poses[:, :2, 3], axis=0), axis=1).max()
    assert jump >= 3.0  # the truth jumps ...
    odom_step = np.linalg.norm(np.diff([m.position[:2] for m in k.odom], axis=0), axis=1).max()
    assert odom_step < 0.2  # ... the odometry does not
    assert abs(gt.duration_s - 51.0) < 0.2


def test_health_monitor_thresholds(caplog):
    mon = HealthMonitor()
    cov = np.zeros((6, 6))
    assert mon.classify(Estimate(0, np.eye(4), cov))[0] == "ok"
    cov[0, 0] = 0.2**2
    assert mon.classify(Estimate(0, np.eye(4), cov))[0] == "degraded"
    cov[1, 1] = 2.0**2
    assert mon.classify(Estimate(0, np.eye(4), cov))[0] == "lost"
    assert mon.classify(Estimate(0, np.eye(4), None, status="lost", reason="x")) == ("lost", "x")
    cov[1, 1] = np.nan
    assert mon.classify(Estimate(0, np.eye(4), cov))[0] == "lost"


def test_lidar_blackout_degrades_and_recovers(tmp_path, caplog):
    r = simulate_records(world="office", route="straight", seed=3)
    b = F.lidar_blackout(r, 4.0, 5.0)
    start = tuple(r.truth["start_pose_map"])
    with caplog.at_level(logging.INFO, logger="fgloc.estimators.base"):
        res = api.localize(F.sensor_log(b), "fg", options=MethodOptions(initial_pose=start, grid=world_map(get_world("office"))))
    status = res.run.status
    assert len(status) == len(res.trajectory)
    t = np.array([(s - r.truth["start_stamp_ns"]) / NS for s, _, _ in status])
    level = np.array([st for _, st, _ in status])
    assert np.all(level[t < 3.5] == "ok")
    after = (t >= 9.0) & (t < 9.5)
    assert after.any() and np.all(level[after] != "ok")
    assert any("no scan" in why for _, st, why in status if st != "ok")
    assert np.all(level[t > 11.0] == "ok")  # recovered
    assert "status ok -> degraded" in caplog.text and "degraded -> ok" in caplog.text
    api.write_localization(res, tmp_path / "est.tum")
    lines = (tmp_path / "est.status.csv").read_text().splitlines()
    assert lines[0] == "stamp,status,reason" and len(lines) == len(status) + 1
    assert any(",degraded," in line for line in lines)
