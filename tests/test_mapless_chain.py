"""The mapless graph's odometry chain (no IMU) in the online smoother, factorized by QR
(graph/backends.py make_smoother): the estimate is where the odometry puts it (a fabricated
stream), and intel's long Pose2 chain stays clear of GTSAM's "Indeterminate linear system"
(with Cholesky: a restart every ~1500 keyframes)."""

from __future__ import annotations

import dataclasses

import numpy as np

from conftest import data_file
from fgloc import api
from fgloc.estimators.graph.backends import make_smoother
from fgloc.types import OdomRecord, SensorLog


def _fabricated_odometry(n: int = 3000, seed: int = 5) -> list[OdomRecord]:
    """A wandering drive at 20 Hz (0.3 m/s, yaw rate a random walk), pose-only odometry."""
    rng = np.random.default_rng(seed)
    x = y = th = w = 0.0
    out, cov = [], np.zeros((6, 6))
    for i in range(n):
        out.append(OdomRecord(1_000_000_000 + i * 50_000_000, np.array([x, y, 0.0]), np.array([0.0, 0.0, np.sin(th / 2), np.cos(th / 2)]),
                              np.zeros(3), np.zeros(3), cov, cov))
        w = float(np.clip(w + rng.normal(0.0, 0.05), -0.8, 0.8))
        th += w * 0.05
        x += 0.3 * 0.05 * np.cos(th)
        y += 0.3 * 0.05 * np.sin(th)
    return out


def test_odometry_chain_in_qr_is_where_the_odometry_puts_it():
    odom = _fabricated_odometry()
    sl = SensorLog("fabricated", odom=odom)
    r = api.localize(sl, "fg")
    assert r.run.config["restarts"] == 0
    dr = api.localize(SensorLog("fabricated", odom=odom), "odom").trajectory
    d = np.linalg.norm(r.trajectory.relative_to_first().positions - dr.relative_to_first().positions, axis=1)
    assert len(r.trajectory) == len(odom) and d.max() < 1e-6, d.max()
    # QR for the chain, Cholesky otherwise
    assert make_smoother("incremental", 2.0, "QR").params().getFactorization() == "QR"
    assert make_smoother("incremental", 2.0).params().getFactorization() == "CHOLESKY"


def test_intel_long_pose2_chain_never_restarts_the_smoother():
    """GTSAM's IncrementalFixedLagSmoother (Cholesky) failed on intel's odometry chain at
    scan 1693 (336 s in: "Indeterminate linear system", one restart); QR does
    not square the condition number."""
    sl = api.load_sensor_log(data_file("freiburg-intel", "intel.sort.bag"))
    end = sl.scans[1750].stamp_ns
    sl = dataclasses.replace(sl, odom=[r for r in sl.odom if r.stamp_ns <= end], scans=sl.scans[:1751])
    r = api.localize(sl, "fg")
    assert r.run.config["restarts"] == 0
    assert not any("smoother failed" in w for w in sl.warnings)
    dr = api.localize(sl, "odom").trajectory
    d = np.linalg.norm(r.trajectory.relative_to_first().positions - dr.relative_to_first().positions, axis=1)
    assert d.max() < 0.01, d.max()


def test_long_baseline_yaw_keeps_what_tick_quantisation_does_not_add_up():
    """graph/odom_yaw.py on a fabricated stream: an odometry counting 3 mrad yaw ticks (0 or 1 per
    0.1 s keyframe in a slow turn) against an exact gyro. Over a 1 s span the misfit is about a
    tick, not sqrt(10) keyframes' worth; a slip inside the span gives no factor."""
    from fgloc.estimators.graph.odom_yaw import LongYaw

    rng = np.random.default_rng(7)
    tick, dt = 0.003, 0.1
    ly = LongYaw(1.0)
    true, counted, out, per_kf = 0.0, 0.0, [], []
    for k in range(300):
        w = 0.02 + 0.01 * np.sin(k / 15.0)  # slow turn, rad/s
        true_new = true + w * dt
        counted_new = tick * np.floor((true_new + rng.uniform(0, tick)) / tick)  # what the encoders count
        oyaw, gyro = counted_new - counted, true_new - true + rng.normal(0.0, 1e-5)
        per_kf.append(oyaw - gyro)
        res = ly.add(k, int(k * dt * 1e9), oyaw, gyro, 1e-10)
        if res is not None:
            out.append((k, *res))
        true, counted = true_new, counted_new
    assert len(out) > 200
    k, j, dyaw, sigma = out[-1]
    assert k - j == 10  # 1 s back at 10 Hz
    per_sd = float(np.std(per_kf))
    # white per-keyframe noise of that scatter would make the span's sqrt(10) x per_sd (5 mrad)
    assert per_sd > 0.5 * tick and sigma < tick and sigma < 0.5 * np.sqrt(10) * per_sd, (sigma, per_sd)
    # a wheel spins: the odometry turns 0.03 rad the gyro did not
    assert ly.add(300, int(300 * dt * 1e9), 0.03, 0.0, 1e-10) is None


def test_long_baseline_yaw_in_the_graph_runs_online_and_batch():
    """graph.odom_yaw_span_s on the simulated curve (office, default sensors): the factors enter
    (online and batch) and the track stays bounded. It is worse here than the per-keyframe
    graph (measured ATE 0.114 m online, 0.088 batch, against 0.029): the option stays off
    (benchmarks/mapless.md)."""
    from fgloc.estimators.graph import mapless as ML
    from fgloc.eval import evaluate_trajectory
    from fgloc.method_config import default_method_config
    from fgloc.sim import simulate_records

    sim = simulate_records(world="office", route="curve", seed=0)
    made = []
    orig = ML.LongYaw.add

    def counting(self, *a):
        res = orig(self, *a)
        made.append(res is not None)
        return res

    ML.LongYaw.add = counting
    try:
        errs = {}
        for span, mode in ((0.0, "online"), (1.0, "online"), (1.0, "batch")):
            cfg = default_method_config("fg")
            cfg.graph.odom_yaw_span_s = span
            cfg.graph.mode = mode
            log = SensorLog("sim", odom=sim.odom, imu=sim.imu, scans=sim.scans, extrinsics=sim.extrinsics)
            errs[(span, mode)] = evaluate_trajectory(sim.groundtruth, api.localize(log, "fg", config=cfg).trajectory,
                                                     align_start=True).ate.rmse
    finally:
        ML.LongYaw.add = orig
    assert sum(made) > 50, sum(made)
    assert errs[(0.0, "online")] < 0.06, errs
    assert errs[(1.0, "online")] < 0.2 and errs[(1.0, "batch")] < 0.2, errs
