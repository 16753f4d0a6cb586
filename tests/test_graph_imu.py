"""Map-based fg with the gyro (graph/imu_link.py): fabricated scans (points on the walls of a
room, seen from the true pose), odometry and IMU fed straight to the tracker."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fgloc.estimators.graph.backends import OnlineBackend, BatchBackend
from fgloc.estimators.graph.config import GraphConfig
from fgloc.estimators.graph.imu_link import ImuLink
from fgloc.estimators.graph.tracker import Tracker
from fgloc.maps.grid import OccupancyGrid
from fgloc.match import make_matcher
from fgloc.match.search import shared_field
from fgloc.types import ImuRecord, matrix_from_planar, wrap_angle

RES = 0.05
V, W = 0.1, 0.5  # m/s, rad/s: a slow circle (radius 0.2 m) in the middle of the room
GYRO_BIAS = 0.01  # rad/s
SCAN_HZ, IMU_HZ = 10, 100


def _room() -> tuple[OccupancyGrid, np.ndarray]:
    """A 10 x 7 m room with two boxes (no symmetry); its wall cells' centres."""
    data = np.zeros((140, 200), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    data[20:36, 30:60] = 100
    data[90:100, 130:170] = 100
    grid = OccupancyGrid(data, RES)
    iy, ix = np.nonzero(data == 100)
    return grid, np.c_[(ix + 0.5) * RES, (iy + 0.5) * RES]


def _truth(t: float) -> np.ndarray:
    yaw = W * t
    return np.array([5.0 + (V / W) * math.sin(yaw), 3.5 - (V / W) * (math.cos(yaw) - 1.0), yaw])


def _points(walls: np.ndarray, pose: np.ndarray, rng) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = walls - pose[:2]
    pts = np.c_[c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]]
    pts = pts[rng.choice(len(pts), 400, replace=False)]
    return pts + rng.normal(0.0, 0.01, pts.shape)


def _run(gyro_scale: float | None, *, blackout=(5.0, 10.0), duration=14.0, wheel_turn=0.7, backend=None):
    """Heading errors (rad) per scan of a tracker fed a circle whose turn the wheels report at
    `wheel_turn` of the truth; the gyro reads gyro_scale x the true rate + GYRO_BIAS (None: no
    IMU); no scans inside `blackout`."""
    grid, walls = _room()
    cfg = GraphConfig()
    field = shared_field(grid)
    matcher = make_matcher("field", grid, field=field)
    imu = None
    if gyro_scale is not None:
        imu = ImuLink(cfg, np.eye(4), rate_hz=IMU_HZ)
    tracker = Tracker(matcher, field, cfg.match, cfg.odom, smoother="incremental", lag_s=2.0,
                      backend=backend or OnlineBackend(), imu=imu)
    tracker.start(_truth(0.0), np.diag([0.05, 0.05, 0.03]) ** 2)
    rng = np.random.default_rng(3)
    t0 = 1_000_000_000_000
    errors, outcomes, n_imu = [], [], 0
    for i in range(int(duration * SCAN_HZ) + 1):
        t = i / SCAN_HZ
        while imu is not None and n_imu <= t * IMU_HZ:
            ti = n_imu / IMU_HZ
            imu.add(ImuRecord(t0 + int(round(ti * 1e9)), np.array([0.0, 0.0, gyro_scale * W + GYRO_BIAS]), np.array([0.0, 0.0, 9.80665])))
            n_imu += 1
        if blackout[0] <= t < blackout[1]:
            continue
        truth = _truth(t)
        odom = _truth(t)
        odom[2] = wheel_turn * W * t  # the wheels under-report the turn (the translation is right)
        out = tracker.step(_points(walls, truth, rng), matrix_from_planar(*odom), t0 + int(round(t * 1e9)), confirmed=True)
        errors.append((t, abs(wrap_angle(out.pose[2] - truth[2]))))
        outcomes.append(out)
    return np.array(errors), outcomes, imu


def test_gyro_carries_the_heading_through_a_blackout_in_a_turn():
    """5 s without scans while turning 2.5 rad, the wheels 30 % short: without IMU the first
    scan after the blackout is predicted 0.75 rad off and the match cannot recover it; the
    gyro (its bias learnt from the scans before) predicts it within a degree or two."""
    noimu, _, _ = _run(None)
    withimu, _, imu = _run(1.0)
    after = lambda e: e[e[:, 0] >= 10.0, 1]  # noqa: E731
    assert imu.active and imu.stats["gyro_factors"] > 50
    assert abs(imu.bias - GYRO_BIAS) < 0.003
    assert after(noimu)[0] > 0.3  # odometry alone: ~0.75 rad off at the first scan after the blackout
    assert after(withimu).max() < 0.03
    assert withimu[:, 1].max() < 0.03


def test_gyro_in_the_batch_back_end():
    backend = BatchBackend()
    withimu, _, imu = _run(1.0, backend=backend)
    est = backend.finish()
    assert imu.active and len(est) == 0  # put() was not called: the back end has the factors only
    assert imu.stats["gyro_factors"] >= len(withimu) - 15  # from the first verified turn (~1 s) on
    assert backend.graph.size() >= 2 * len(withimu) + imu.stats["gyro_factors"]  # match + odometry + gyro per scan
    import gtsam

    result = gtsam.LevenbergMarquardtOptimizer(backend.graph, backend.values, gtsam.LevenbergMarquardtParams()).optimize()
    from fgloc.estimators.graph.keys import X

    yaw = np.array([result.atPose2(X(k)).theta() for k in range(len(withimu))])
    truth = np.array([_truth(t)[2] for t in withimu[:, 0]])
    assert np.abs(np.angle(np.exp(1j * (yaw - truth)))).max() < 0.03


@pytest.mark.parametrize("scale", [-1.0, 2.0])
def test_a_wrongly_signed_or_scaled_gyro_never_enters(scale):
    """The gyro joins only after a turn verified it: inverted or doubled, it is dropped by the
    checks and the tracker's poses equal those without IMU."""
    _, ref, _ = _run(None, blackout=(99.0, 99.0), duration=6.0)
    _, got, imu = _run(scale, blackout=(99.0, 99.0), duration=6.0)
    assert imu.dropped and not imu.active and imu.stats["gyro_factors"] == 0
    assert np.array_equal(np.array([o.pose for o in ref]), np.array([o.pose for o in got]))


@pytest.fixture(scope="module")
def office_25s(office_loop):
    """The first 25 s of the session's office loop, seed 0 (tests/conftest.py)."""
    from fgloc.sim.faults import trim
    from fgloc.sim.world import get_world, world_map

    return trim(office_loop, 25.0), world_map(get_world("office"))


@pytest.mark.parametrize("mode", ["online", "batch"])
def test_map_based_with_the_imu_through_the_api(office_25s, mode):
    """The simulated office run with its IMU, both back ends: the gyro is verified and used, the
    poses as good as without it."""
    from fgloc.api import localize
    from fgloc.estimators import MethodOptions, method_module
    from fgloc.eval import evaluate_trajectory
    from fgloc.sim.faults import sensor_log

    sim, grid = office_25s
    options = MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=grid, mode=mode)
    r = localize(sensor_log(sim), "fg", options=options)
    imu = r.run.config["imu"]
    assert imu["active"] and not imu["dropped"] and imu["gyro_factors"] > 180
    assert abs(imu["gyro_bias_z"] - np.radians(0.3)) < 0.002  # the simulator's z bias: 0.3 deg/s
    cfg = method_module("fg").load_config(None)
    cfg.graph.use_imu = False
    ref = localize(sensor_log(sim), "fg", config=cfg, options=options)
    assert ref.run.config["imu"] is None
    ate, ate_ref = (evaluate_trajectory(sim.groundtruth, x.trajectory).ate.rmse for x in (r, ref))
    assert len(r.trajectory) == len(ref.trajectory) == len(sim.scans)
    assert ate < 0.01 and ate < ate_ref + 0.001  # measured 0.0029 / 0.0023 (online / batch), the same without IMU
