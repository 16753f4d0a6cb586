"""Mapping: the grid written loads with its origin and resolution, a simulated loop matches the
true map, the mit-csail relations error stays below a measured bound, the CLI writes map + TUM,
bad input is a one-line error."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import assert_one_line_error, data_file, run_cli
from fgloc.eval import evaluate_relations, evaluate_trajectory
from fgloc.io import read_log
from fgloc.io.mapfile import read_map, write_map
from fgloc.io.relations import read_relations
from fgloc.io.tum import read_tum
from fgloc.maps.build import MappingConfig, build_map, map_agreement
from fgloc.maps.grid import OccupancyGrid
from fgloc.maps.slam.matcher import Submap, compose, icp_point_to_line, relative
from fgloc.maps.slam.raycast import occupancy_from_scans
from fgloc.sim import simulate
from fgloc.types import interpolate_poses, planar_from_matrix

MIT = ("freiburg-mit-csail", "mit-csail.sort.bag")


def test_icp_recovers_a_known_offset():
    rng = np.random.default_rng(0)
    wall = np.concatenate([
        np.stack([np.linspace(-3, 3, 200), np.full(200, 2.0)], 1),
        np.stack([np.full(150, 3.0), np.linspace(-2, 2, 150)], 1),
        np.stack([np.linspace(-3, 3, 200), np.full(200, -2.0)], 1),
    ])
    true = np.array([0.12, -0.07, np.radians(4.0)])
    scan = compose(np.zeros(3), np.zeros(3))  # identity
    c, s = np.cos(true[2]), np.sin(true[2])
    pts = (wall - true[:2]) @ np.array([[c, -s], [s, c]])  # world -> scan frame
    pts += rng.normal(0, 0.005, pts.shape)
    res = icp_point_to_line(Submap(wall), pts, scan)
    assert np.abs(res.pose[:2] - true[:2]).max() < 0.01
    assert abs(res.pose[2] - true[2]) < np.radians(0.3)
    assert res.inlier_ratio > 0.9


def test_correlative_search_finds_a_known_pose_in_a_wide_window():
    from fgloc.maps.slam.matcher import LikelihoodGrid, correlative_search

    rng = np.random.default_rng(1)
    t = np.linspace(0, 1, 400)[:, None]
    walls = np.concatenate([np.hstack([t * 8 - 4, t * 0 + 3]), np.hstack([t * 0 + 4, t * 6 - 3]),
                            np.hstack([t * 8 - 4, t * 0 - 3]), np.hstack([t * 2 - 1, t * 1.5])])
    true = np.array([1.3, -0.9, np.radians(17.0)])
    c, s = np.cos(true[2]), np.sin(true[2])
    pts = (walls - true[:2]) @ np.array([[c, -s], [s, c]]) + rng.normal(0, 0.01, walls.shape)
    pts = np.vstack([pts[rng.choice(len(pts), 150, replace=False)], [[40.0, 0.0], [0.0, -35.0]]])  # two far returns
    grid = LikelihoodGrid(walls, margin_m=3.0)
    res = correlative_search(grid, pts, np.zeros(3), window_m=2.0, window_rad=np.radians(25.0))
    assert np.abs(res.pose[:2] - true[:2]).max() <= 0.05 + 1e-9  # one cell
    assert abs(res.pose[2] - true[2]) <= np.radians(1.0)
    assert res.score > 0.8


def test_a_corridor_match_is_weak_along_the_corridor_only():
    from fgloc.maps.build import shaped_loop_information, translation_constraint

    rng = np.random.default_rng(2)
    x = np.linspace(-5, 5, 400)
    corridor = np.concatenate([np.stack([x, np.full_like(x, 1.0)], 1), np.stack([x, np.full_like(x, -1.0)], 1)])
    room = np.concatenate([corridor, np.stack([np.full(100, 3.0), np.linspace(-1, 1, 100)], 1)])
    for walls, degenerate in ((corridor, True), (room, False)):
        pts = walls + rng.normal(0, 0.005, walls.shape)
        res = icp_point_to_line(Submap(walls), pts, np.zeros(3))
        ratio = translation_constraint(res.information)
        assert (ratio < 0.01) if degenerate else (ratio > 0.05), ratio
    # the corridor runs along world x; seen from a keyframe heading +90 deg that is its body y
    H = np.diag([1e-3, 1e4, 1e4])
    info = shaped_loop_information(H, np.pi / 2, (0.05, 0.05, 0.01))
    cov = np.linalg.inv(info)
    assert np.sqrt(cov[0, 0]) == pytest.approx(0.05, rel=1e-6)  # across the corridor: loop_sigma
    assert np.sqrt(cov[1, 1]) > 1.0  # along it: hardly constrained
    assert np.sqrt(cov[2, 2]) == pytest.approx(0.01, rel=1e-6)


def test_raycast_marks_wall_and_free_space_at_the_right_place(tmp_path):
    angles = np.linspace(-0.5, 0.5, 50)
    rng_m = 2.0 / np.cos(angles)  # a wall at x = 2 seen from the origin
    pts = np.stack([rng_m * np.cos(angles), rng_m * np.sin(angles)], 1)
    scans = [(pts, rng_m, np.ones(50, bool))] * 5  # five looks: a single miss (p 0.4) is not yet "free"
    grid = occupancy_from_scans(np.zeros((5, 3)), scans, resolution=0.05)
    assert grid.value_at(np.array([[2.01, 0.0]]))[0] == 100
    assert grid.value_at(np.array([[1.0, 0.0]]))[0] == 0
    assert grid.value_at(np.array([[-0.5, 0.0]]))[0] == -1
    path = write_map(grid, tmp_path / "m.yaml")
    back = read_map(path)
    assert back.resolution == pytest.approx(0.05)
    assert back.origin == pytest.approx(grid.origin)
    np.testing.assert_array_equal(back.occupied, grid.occupied)


@pytest.fixture(scope="module")
def office_map(office_loop):
    sim = office_loop  # the session's office loop, seed 0 (tests/conftest.py)
    log = read_log(sim.bag, require=("odom", "scan"))
    gt = sim.groundtruth
    start = planar_from_matrix(interpolate_poses(gt.stamps_ns, gt.poses, [log.scans[0].stamp_ns])[0])
    return sim, build_map(log, initial_pose=start)


def test_simulated_office_loop_matches_the_true_map(office_map):
    sim, result = office_map
    truth = read_map(sim.map_yaml)
    # measured: 0.49 of the occupied cells within one cell of a true wall (0.58 within two)
    assert map_agreement(result.grid, truth) >= 0.42
    ev = evaluate_trajectory(sim.groundtruth, result.trajectory)
    # measured: ATE mean 0.10 m, the front end alone 0.88 m
    assert ev.ate.mean < 0.18
    assert result.n_loop_closures > 0
    assert len(result.trajectory) == len(sim.scans)


def test_mit_csail_relations_error_bound():
    """The first 1000 scans (210 s, with loop closures) keep the test short; the whole log is in
    benchmarks/mapping.py (0.027 m / 0.35 deg)."""
    log = read_log(data_file(*MIT), require=("odom", "scan"))
    log.scans = log.scans[:1000]
    result = build_map(log)
    ev = evaluate_relations(read_relations(data_file("freiburg-mit-csail", "mit-csail.relations")), result.trajectory)
    assert ev.matched > 500
    assert result.n_loop_closures > 20
    # measured: 0.0263 m / 0.354 deg over 552 relations, 63 loop closures (raw odometry: 1.68 m / 5.07 deg)
    assert ev.translation.mean < MIT_BOUND_M
    assert ev.rotation_deg.mean < MIT_BOUND_DEG


MIT_BOUND_M = 0.032
MIT_BOUND_DEG = 0.45


def test_cli_writes_map_and_trajectory(tmp_path):
    sim = simulate(tmp_path / "sim", world="office", route="straight", seed=2)  # short: the CLI path only
    out, tum = tmp_path / "maps" / "office.yaml", tmp_path / "slam.tum"
    assert run_cli("map", sim.bag, "--out", out, "--trajectory", tum).code == 1  # a missing output folder is an error (issue 20)
    out.parent.mkdir()
    result = run_cli("map", sim.bag, "--out", out, "--trajectory", tum)
    assert result.code == 0, result.stderr
    assert "loop closures" in result.stdout
    grid = read_map(out)
    assert isinstance(grid, OccupancyGrid) and grid.resolution == pytest.approx(0.05)
    assert out.with_suffix(".pgm").exists()
    traj = read_tum(tum)
    assert len(traj) == len(sim.scans)
    import json  # the mapper's summary: printed as one line, written beside the map

    summary = json.loads(out.with_suffix(".mapping.json").read_text())
    assert summary["scans"] == len(sim.scans)
    assert summary["steps_matched"] + summary["steps_odometry_inconsistent"] + summary["steps_odometry_weak_match"] == len(sim.scans) - 1
    assert f"{summary['loops_accepted']} loop closures accepted" in result.stdout


def test_cli_missing_bag(tmp_path):
    out = tmp_path / "m.yaml"
    result = run_cli("map", tmp_path / "nope.bag", "--out", out)
    assert_one_line_error(result, tmp_path / "nope.bag")
    assert not out.exists() and not out.with_suffix(".pgm").exists()


def test_cli_not_a_bag(tmp_path):
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"not a bag at all")
    out = tmp_path / "m.yaml"
    result = run_cli("map", bad, "--out", out)
    assert_one_line_error(result, bad)
    assert not out.exists()


def test_no_loop_closures_still_maps():
    from fgloc.types import SensorLog

    log = read_log(data_file(*MIT), require=("odom", "scan"))
    short = SensorLog(source=log.source, odom=log.odom[:80], scans=log.scans[:60], extrinsics=log.extrinsics)
    result = build_map(short)
    assert result.n_loop_closures == 0
    assert result.grid.occupied.sum() > 100


def test_map_section_of_the_config_file_sets_the_mapper(tmp_path):
    from fgloc.config import load_config

    path = tmp_path / "fgloc.yaml"
    path.write_text("map:\n  keyframe_distance_m: 0.5\n  loop_sigma: [0.1, 0.1, 0.02]\n")
    cfg = load_config(path).map
    assert isinstance(cfg, MappingConfig)
    assert cfg.keyframe_distance_m == 0.5 and cfg.loop_sigma == (0.1, 0.1, 0.02)
    assert cfg.submap_keyframes == MappingConfig().submap_keyframes  # the rest keep their defaults


@pytest.mark.parametrize("text, key", [
    ("map:\n  keyframe_distanse_m: 0.5\n", "map.keyframe_distanse_m: unknown key"),
    ("map:\n  loop_every: two\n", "map.loop_every"),
    ("map:\n  loop_sigma: [0.1, 0.1]\n", "map.loop_sigma"),
])
def test_cli_map_config_errors_are_one_line(tmp_path, text, key):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    out = tmp_path / "m.yaml"
    result = run_cli("map", data_file(*MIT), "--out", out, "--config", path)
    assert_one_line_error(result, path)
    assert key in result.stderr
    assert not out.exists()
