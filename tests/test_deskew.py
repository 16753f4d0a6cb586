"""Deskewing swept scans with odometry (fgloc.deskew): a scan taken while the robot turns or
drives, deskewed, matches the one an instantaneous lidar takes at its stamp; scans without a
time_increment pass unchanged; the switch; every estimator gets the deskewed scans."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fgloc import api
from fgloc.deskew import deskew_log, deskew_scan, odometry_track
from fgloc.estimators import MethodOptions, method_module
from fgloc.method_config import default_method_config
from fgloc.eval import evaluate_trajectory
from fgloc.match import scan_points_in_base
from fgloc.sim import SimConfig, get_world, simulate_records, world_map
from fgloc.sim.faults import sensor_log
from fgloc.sim.world import _point_segment_distance
from fgloc.types import interpolate_poses, wrap_angle

SEED = 7  # fixed test seed; 500-504 and 1000-1099 are reserved for benchmarks


def _runs(route: str):
    """The same ideal-car run with a sweeping and with an instantaneous lidar."""
    swept = simulate_records(world="office", route=route, seed=SEED, sensors="ideal", config=SimConfig.model_validate({"lidar": {"sweep": True}}))
    static = simulate_records(world="office", route=route, seed=SEED, sensors="ideal")
    return swept, static


def _world_residual(r, scan) -> np.ndarray:
    """Distance of each of the scan's points, placed with the laser's true pose at the scan
    stamp, to the nearest wall or object of the world (m)."""
    w = get_world("office")
    T = interpolate_poses(r.groundtruth.stamps_ns, r.groundtruth.poses, [scan.stamp_ns])[0] @ r.extrinsics["laser"]
    p = scan.points() @ T[:2, :2].T + T[:2, 3]
    d = _point_segment_distance(p, w.segments).min(axis=1)
    c = w.circles
    return np.minimum(d, np.abs(np.linalg.norm(p[:, None] - c[None, :, :2], axis=2) - c[None, :, 2]).min(axis=1))


def _range_at(scan, bearings: np.ndarray) -> np.ndarray:
    """The static scan's range at arbitrary bearings (nearest beam)."""
    i = np.round((bearings - scan.angle_min) / scan.angle_increment).astype(int) % len(scan.ranges)
    return scan.ranges[i].astype(float)


@pytest.mark.parametrize("route, moved", [("calib-360", "turning at 0.6 rad/s"), ("straight", "driving at 0.4 m/s")])
def test_deskewed_sweep_matches_the_instantaneous_scan(route, moved):
    swept, static = _runs(route)
    log, n = deskew_log(sensor_log(swept))
    assert n == len(swept.scans)
    mid = len(swept.scans) // 2  # cruising
    raw, fixed, still = swept.scans[mid], log.scans[mid], static.scans[mid]
    assert raw.stamp_ns == still.stamp_ns and fixed.time_increment == 0.0 and raw.time_increment > 0
    before, after = _world_residual(swept, raw), _world_residual(swept, fixed)
    assert np.percentile(before, 90) > 0.01, moved  # the sweep smears the scan by centimetres
    assert np.median(after) < 0.001 and np.percentile(after, 90) < 0.003, moved
    assert np.percentile(_world_residual(static, still), 90) < 0.001
    if route != "calib-360":
        return
    # turning, against the instantaneous scan itself: ranges agree at the deskewed bearings
    ok = fixed.valid
    diff = np.abs(fixed.ranges[ok] - _range_at(still, fixed.angles[ok]))
    diff_raw = np.abs(raw.ranges[ok] - _range_at(still, raw.angles[ok]))
    assert np.median(diff) < 0.01 and np.median(diff) < 0.5 * np.median(diff_raw) + 1e-3


def test_deskew_leaves_instantaneous_and_deskewed_scans_alone():
    static = simulate_records(world="office", route="calib-1m", seed=SEED)
    log = sensor_log(static)
    out, n = deskew_log(log)
    assert n == 0 and out is log
    stamps, xyyaw = odometry_track(log.odom)
    scan = dataclasses.replace(log.scans[3], time_increment=1e-4)
    once = deskew_scan(scan, stamps, xyyaw, log.extrinsic("laser"))
    assert once is not scan and once.beam_angles is not None and once.time_increment == 0.0
    assert deskew_scan(once, stamps, xyyaw, log.extrinsic("laser")) is once
    # the robot stands still at the start: deskewing moves nothing
    assert np.allclose(once.ranges[once.valid], scan.ranges[scan.valid], atol=1e-6)
    assert np.allclose(wrap_angle(once.angles[once.valid] - scan.angles[scan.valid]), 0.0, atol=1e-9)
    assert np.array_equal(np.isfinite(once.ranges), np.isfinite(scan.ranges))


def test_points_of_a_deskewed_scan_use_its_own_bearings():
    swept, _ = _runs("calib-360")
    log, _ = deskew_log(sensor_log(swept))
    raw, fixed = swept.scans[60], log.scans[60]
    E = log.extrinsic("laser")
    p_raw, p_fixed = scan_points_in_base(raw, E), scan_points_in_base(fixed, E)
    assert p_raw.shape == p_fixed.shape
    assert np.abs(p_raw - p_fixed).max() > 0.05  # the matcher sees the corrected geometry
    expected = fixed.points() @ E[:2, :2].T + E[:2, 3]
    assert np.allclose(p_fixed, expected, atol=1e-9)


def test_prepare_log_deskews_unless_switched_off():
    swept, _ = _runs("calib-1m")
    log = sensor_log(swept)
    mcl = method_module("mcl")
    cfg = default_method_config("mcl")
    on = api.prepare_log(log, mcl, cfg, MethodOptions())
    off = api.prepare_log(log, mcl, cfg, MethodOptions(deskew=False))
    assert all(s.beam_angles is not None for s in on.scans) and off.scans == log.scans
    fg = method_module("fg")
    fg_cfg = default_method_config("fg")
    fg_cfg.base.input.deskew = False
    assert api.prepare_log(log, fg, fg_cfg, MethodOptions()).scans == log.scans
    assert all(s.beam_angles is None for s in log.scans)  # the input log is not modified


def test_fg_on_a_swept_harsh_run_is_better_deskewed():
    """The harsh profile's sweeping lidar, fg online, start known: deskewing reaches the estimator."""
    r = simulate_records(world="office", route="straight", seed=SEED, sensors="harsh")
    grid = world_map(get_world("office"))
    start = tuple(r.truth["start_pose_map"])
    ate = {}
    for deskew in (True, False):
        res = api.localize(sensor_log(r), "fg", options=MethodOptions(initial_pose=start, grid=grid, mode="online", deskew=deskew))
        ate[deskew] = evaluate_trajectory(r.groundtruth, res.trajectory).ate.rmse
    assert ate[True] < 0.012 and ate[True] < 0.7 * ate[False], ate


def test_gyro_rotation_beats_skid_steer_odometry_when_turning():
    """A skid-steer car's odometry overstates turns by its track factor (1.15 here); the gyro
    (biased by 0.3 deg/s, the bias taken from the standstill at the start) gives the rotation."""
    cfg = SimConfig.model_validate({"lidar": {"sweep": True}, "track": {"effective_factor": 1.15},
                                    "gyro": {"bias_init_dps": [0.0, 0.0, 0.3]}})
    r = simulate_records(world="office", route="calib-360", seed=SEED, sensors="ideal", config=cfg)
    by_gyro, _ = deskew_log(sensor_log(r))
    by_odom, _ = deskew_log(sensor_log(r), rotation="odometry")
    mid = len(r.scans) // 2
    gyro_err, odom_err = _world_residual(r, by_gyro.scans[mid]), _world_residual(r, by_odom.scans[mid])
    assert np.percentile(gyro_err, 90) < 0.003
    assert np.percentile(odom_err, 90) > 3 * np.percentile(gyro_err, 90)
    no_imu = dataclasses.replace(sensor_log(r), imu=[])
    assert deskew_log(no_imu)[0].scans[mid].angles.tolist() == by_odom.scans[mid].angles.tolist()  # falls back to the odometry
