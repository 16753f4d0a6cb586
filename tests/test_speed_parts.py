"""The per-scan shortcuts of map-based fg (benchmarks/speed.md) give what the plain computations
they replace give: the sorted-window median / MAD of the scan intervals, the fused distance-field
residuals and Jacobians, and the kept beams' points of a deskewed scan."""

from __future__ import annotations

from collections import deque

import numpy as np

from fgloc.estimators.graph.config import GraphConfig
from fgloc.estimators.graph.imu_link import ImuLink, _mad_sorted, _median_sorted
from fgloc.maps.field import DistanceField
from fgloc.maps.grid import FREE, OCCUPIED, OccupancyGrid
from fgloc.match.base import _directions, scan_points_in_base
from fgloc.match.field import _residuals_jacobian, bilinear_distance_and_gradient
from fgloc.types import ScanRecord


def test_sorted_median_and_mad_equal_numpy_exactly():
    rng = np.random.default_rng(5)
    for n in [*range(1, 25), 99, 100]:
        for _ in range(50):
            x = np.round(rng.normal(0.1, 0.003, n), int(rng.integers(2, 6)))  # rounded: ties, as quantised stamps give
            s, med = sorted(x.tolist()), float(np.median(x))
            assert _median_sorted(s) == med
            assert _mad_sorted(s, med) == float(np.median(np.abs(x - med)))


def test_imu_timing_window_equals_numpy_over_the_window():
    """ImuLink's scan-stamp scatter, kept in a sorted window, equals numpy's median / MAD of the
    last 100 intervals at every scan (the window slides: values leave it as new ones come)."""
    link = ImuLink(GraphConfig(), np.eye(4), rate_hz=100.0)
    rng = np.random.default_rng(2)
    stamps = np.cumsum(np.round(rng.normal(0.1, 0.004, 260), 3) * 1e9).astype(np.int64)  # 3 ms steps: ties
    window: deque[float] = deque(maxlen=100)
    for t0, t1 in zip(stamps[:-1], stamps[1:]):
        link._timing(int(t0), int(t1))
        window.append((int(t1) - int(t0)) * 1e-9)
        iv = np.asarray(window)
        if len(iv) >= 10:
            med = float(np.median(iv))
            assert link._jitter_s == 1.4826 * float(np.median(np.abs(iv - med))) / np.sqrt(2.0)
            assert link._offset_s == med  # graph.imu_stamp_sigma_s unset: the median period
    assert len(link._sorted) == 100 and link._sorted == sorted(window)
    assert link._jitter_s > 0.001  # the stamps scatter by 4 ms: not a constant


def _room() -> DistanceField:
    data = np.full((81, 121), FREE, np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = OCCUPIED
    data[30:40, 40:42] = OCCUPIED
    return DistanceField(OccupancyGrid(data, 0.05, origin=(-1.0, 0.5, 0.3)), max_distance_m=1.0)  # a rotated map origin


def test_fused_residuals_equal_the_bilinear_interpolant():
    """The fused residuals / Jacobians equal bilinear_distance_and_gradient at the moved points,
    inside the field and beyond its border (distance capped, gradient zero)."""
    field = _room()
    rng = np.random.default_rng(4)
    pts = rng.uniform(-4.0, 4.0, size=(400, 2))
    for pose in (np.array([2.0, 3.0, 0.4]), np.array([1.0, 1.0, -2.5])):
        d, J = _residuals_jacobian(field, pts, pose)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        rot = pts @ np.array([[c, s], [-s, c]])
        d_ref, g_ref = bilinear_distance_and_gradient(field, rot + pose[:2])
        assert np.max(np.abs(d - d_ref)) < 1e-12
        assert np.max(np.abs(J[:, :2] - g_ref)) < 1e-9
        assert np.max(np.abs(J[:, 2] - (g_ref[:, 1] * rot[:, 0] - g_ref[:, 0] * rot[:, 1]))) < 1e-9
        assert 20 < np.sum(d < 0.5) and 20 < np.sum(np.abs(J[:, :2]).sum(1) > 0)  # near walls, with a slope
    far = _residuals_jacobian(field, pts, np.array([-30.0, 90.0, 1.0]))  # every point beyond the border
    assert np.all(far[0] == field.max_distance_m) and np.all(far[1] == 0.0)


def test_deskewed_scan_points_equal_the_full_computation():
    rng = np.random.default_rng(1)
    n = 800
    ranges = rng.uniform(0.5, 8.0, n).astype(np.float32)
    ranges[rng.random(n) < 0.1] = np.nan
    angles = -np.pi + 2 * np.pi * np.arange(n) / n + rng.normal(0, 1e-3, n)
    scan = ScanRecord(0, -np.pi, 2 * np.pi / n, 0.1, 30.0, ranges, beam_angles=angles)
    ext = np.eye(4)
    ext[:2, :2] = [[-1.0, 0.0], [0.0, -1.0]]  # mounted backwards
    ext[:2, 3] = [0.1, -0.02]
    idx = np.flatnonzero(scan.valid)
    idx = idx[np.linspace(0, len(idx) - 1, 200).astype(np.int64)]
    full = scan.ranges[idx].astype(float)[:, None] * _directions(scan, ext)[idx] + ext[:2, 3]
    assert np.array_equal(scan_points_in_base(scan, ext, max_points=200), full)


def test_keyframes_update_the_smoother_on_every_kth_scan_at_the_same_accuracy():
    """graph.keyframe_every 3: the smoother runs on about a third of the scans (every third, and
    any scan without an accepted match), with every scan's factors; the poses in between (the
    prediction fused with the match) keep the accuracy of the smoother on every scan."""
    from fgloc.api import localize
    from fgloc.estimators import MethodOptions
    from fgloc.eval import evaluate_trajectory
    from fgloc.method_config import default_method_config
    from fgloc.sim import get_world, simulate_records, world_map
    from fgloc.sim.faults import sensor_log

    world = get_world("office")
    sim = simulate_records(world=world, route="straight", seed=3)
    options = MethodOptions(initial_pose=tuple(float(v) for v in sim.truth["start_pose_map"]), grid=world_map(world), mode="online")
    ate, updates = {}, {}
    for k in (1, 3):
        cfg = default_method_config("fg")
        cfg.graph.keyframe_every = k
        r = localize(sensor_log(sim, "office/straight/3"), "fg", config=cfg, options=options)
        ate[k] = evaluate_trajectory(sim.groundtruth, r.trajectory).ate.rmse
        updates[k] = r.run.config["stats"]["smoother_updates"]
        assert len(r.trajectory) == len(sim.scans)
    assert updates[1] >= len(sim.scans) - 2
    assert updates[3] <= 0.45 * updates[1]
    assert ate[1] < 0.02 and ate[3] <= 1.15 * ate[1] + 0.001, ate
