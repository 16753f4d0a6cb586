"""Scan-to-map registration: every back end recovers a known offset on a synthetic room; the
distance-field Jacobian agrees with numerical differences; a long corridor is degenerate."""

from __future__ import annotations

import numpy as np
import pytest

from fgloc.maps.field import DistanceField
from fgloc.maps.grid import FREE, OCCUPIED, OccupancyGrid
from fgloc.match import BACKENDS, make_matcher, scan_points_in_base
from fgloc.match.field import _residuals_jacobian, beam_inflation, field_statistics
from fgloc.types import ScanRecord, matrix_from_xyz_rpy

RES = 0.05


def _room(width_m: float = 6.0, height_m: float = 4.0) -> tuple[OccupancyGrid, np.ndarray]:
    """A walled room with a pillar and a box; walls drawn through cell centres. Returns the grid
    and the wall segments (for ray casting)."""
    w, h = int(width_m / RES) + 1, int(height_m / RES) + 1
    data = np.full((h, w), FREE, np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = OCCUPIED
    data[30:40, 40:42] = OCCUPIED  # pillar
    data[10:14, 90:100] = OCCUPIED  # box
    grid = OccupancyGrid(data, RES, origin=(-0.5 * RES, -0.5 * RES, 0.0))  # cell (r, c) centre at (c, r) * RES
    return grid, data


def _scan_of(grid: OccupancyGrid, pose: np.ndarray, laser_T: np.ndarray, beams: int = 720) -> ScanRecord:
    """Ray-march the grid from the laser's pose (pose of base in the map, laser mounted at laser_T)."""
    T = np.array([[np.cos(pose[2]), -np.sin(pose[2]), pose[0]], [np.sin(pose[2]), np.cos(pose[2]), pose[1]], [0, 0, 1]])
    L = T @ np.array([[laser_T[0, 0], laser_T[0, 1], laser_T[0, 3]], [laser_T[1, 0], laser_T[1, 1], laser_T[1, 3]], [0, 0, 1]])
    angles = -np.pi + 2 * np.pi * np.arange(beams) / beams
    steps = np.arange(1, 2000) * 0.0025  # m
    world_a = np.arctan2(L[1, 0], L[0, 0]) + angles
    xs = L[0, 2] + np.cos(world_a)[:, None] * steps
    ys = L[1, 2] + np.sin(world_a)[:, None] * steps
    hit = grid.value_at(np.stack([xs.ravel(), ys.ravel()], 1)).reshape(xs.shape) >= OCCUPIED
    first = np.where(hit.any(1), hit.argmax(1), -1)
    ranges = np.where(first >= 0, steps[first], np.inf).astype(np.float32)
    return ScanRecord(0, -np.pi, 2 * np.pi / beams, 0.1, 12.0, ranges)


LASER = matrix_from_xyz_rpy(0.06, 0.0, 0.12, 0.0, 0.0, np.pi)  # mounted backwards


@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_recovers_known_offset(backend):
    grid, _ = _room()
    truth = np.array([2.3, 1.7, 0.4])
    scan = _scan_of(grid, truth, LASER)
    pts = scan_points_in_base(scan, LASER)
    matcher = make_matcher(backend, grid)
    guess = truth + np.array([0.08, -0.06, 0.05])  # 10 cm, 2.9 deg off
    res = matcher.match(pts, guess)
    err = res.pose - truth
    assert np.hypot(err[0], err[1]) < 0.02, (backend, err)
    assert abs(err[2]) < np.radians(0.5), (backend, err)
    assert res.fitness > 0.9
    assert not res.degenerate
    assert np.all(np.linalg.eigvalsh(res.covariance) > 0)


def test_field_matcher_is_sub_centimetre_on_the_truth():
    grid, _ = _room()
    truth = np.array([4.1, 2.2, -1.2])
    pts = scan_points_in_base(_scan_of(grid, truth, LASER), LASER)
    res = make_matcher("field", grid).match(pts, truth + [0.03, 0.03, -0.02])
    assert np.hypot(*(res.pose[:2] - truth[:2])) < 0.01
    assert abs(res.pose[2] - truth[2]) < np.radians(0.2)


def test_field_jacobian_matches_numerical_differences():
    grid, _ = _room()
    field = DistanceField(grid)
    rng = np.random.default_rng(3)
    pts = rng.uniform([-1.5, -1.5], [1.5, 1.5], size=(200, 2))
    pose = np.array([3.0, 2.0, 0.3])
    d, J = _residuals_jacobian(field, pts, pose)
    eps = 1e-6
    for i in range(3):
        dp = np.zeros(3)
        dp[i] = eps
        num = (_residuals_jacobian(field, pts, pose + dp)[0] - _residuals_jacobian(field, pts, pose - dp)[0]) / (2 * eps)
        ok = np.abs(num - J[:, i]) < 1e-4  # differs only where a point sits on a cell edge (kink)
        assert ok.mean() > 0.97, (i, ok.mean())


def test_long_corridor_is_degenerate():
    w, h = 400, 25  # 20 m x 1.25 m corridor, no features
    data = np.full((h, w), FREE, np.int8)
    data[0, :] = data[-1, :] = OCCUPIED
    grid = OccupancyGrid(data, RES, origin=(-0.5 * RES, -0.5 * RES, 0.0))
    truth = np.array([10.0, 0.6, 0.0])
    scan = _scan_of(grid, truth, LASER)
    scan = ScanRecord(0, scan.angle_min, scan.angle_increment, 0.1, 4.0, scan.ranges)  # short range: no end walls
    res = make_matcher("field", grid).match(scan_points_in_base(scan, LASER), truth + [0.05, 0.02, 0.01])
    assert res.degenerate
    assert res.eigenvalues[0] < 0.02 < res.eigenvalues[-1]
    # the weak direction is along the corridor; the walls still fix the offset across it and the
    # heading, and the covariance stays finite (an exactly axis-aligned corridor has a singular
    # Hessian: the factor graph enters such a match as a partial factor)
    assert abs(res.weak_direction[0]) > 0.99
    assert abs(res.pose[1] - truth[1]) < 0.01 and abs(res.pose[2] - truth[2]) < np.radians(0.5)
    assert np.all(np.isfinite(res.covariance)) and np.sqrt(res.covariance[1, 1]) < 0.05


def test_beam_inflation_is_one_for_white_residuals_and_grows_with_correlation():
    rng = np.random.default_rng(0)
    white = rng.normal(0, 0.01, 4000)
    assert beam_inflation(white) == pytest.approx(1.0, abs=0.1)
    ar = np.zeros(4000)  # AR(1), rho 0.5: n / n_eff = (1 + 0.5) / (1 - 0.5) = 3
    for i in range(1, len(ar)):
        ar[i] = 0.5 * ar[i - 1] + white[i]
    assert beam_inflation(ar) == pytest.approx(3.0, rel=0.15)
    assert beam_inflation(np.zeros(10)) == 1.0


def test_sandwich_covariance_agrees_with_the_pooled_one_for_white_noise():
    """Homoscedastic, uncorrelated residuals: H^-1 (sum r^2 J J^T) H^-1 ~ H^-1 var."""
    grid, _ = _room()
    field = DistanceField(grid)
    truth = np.array([3.0, 2.0, 0.4])
    pts = scan_points_in_base(_scan_of(grid, truth, LASER), LASER)
    rng = np.random.default_rng(1)
    pts = pts + rng.normal(0, 0.01, pts.shape)
    kw = dict(huber_m=0.05, max_distance_m=0.25, covariance_scale=1.0, min_eigenvalue=0.02, beam_correlation=False)
    a = field_statistics(field, pts, truth, sandwich=True, **kw).covariance
    b = field_statistics(field, pts, truth, sandwich=False, **kw).covariance
    ratio = np.sqrt(np.diag(a) / np.diag(b))
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio


def _corridor_match_scatter(**options):
    """(claimed sigmas, actual RMS errors) of 40 matches of noisy scans in a 10 m corridor."""
    w, h = 201, 31
    data = np.full((h, w), FREE, np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = OCCUPIED
    grid = OccupancyGrid(data, RES, origin=(-0.5 * RES, -0.5 * RES, 0.0))
    truth = np.array([3.0, 0.75, 0.0])
    # exact ranges to the walls' centre lines x = 0, 10 m and y = 0, 1.5 m (the map's cell centres)
    beams = 720
    a = -np.pi + 2 * np.pi * np.arange(beams) / beams + truth[2] + np.pi  # the laser is mounted backwards
    lx, ly = truth[0] + 0.06, truth[1]  # the laser 6 cm ahead of base_link
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (10.0 - lx) / c, -lx / c)
        ty = np.where(s > 0, (1.5 - ly) / s, -ly / s)
    exact = np.minimum(np.abs(tx), np.abs(ty))
    matcher = make_matcher("field", grid, **options)
    rng = np.random.default_rng(3)
    poses, sig = [], []
    for _ in range(40):
        r = exact + rng.normal(0.0, 0.004 + 0.01 * exact)
        scan = ScanRecord(0, -np.pi, 2 * np.pi / beams, 0.1, 12.0, r.astype(np.float32))
        res = matcher.match(scan_points_in_base(scan, LASER, max_points=200), truth + [0.03, 0.01, 0.005])
        assert not res.degenerate
        poses.append(res.pose)
        sig.append(np.sqrt(np.diag(res.covariance)))
    poses, sig = np.array(poses), np.array(sig)
    claimed = np.sqrt(np.mean(sig**2, axis=0))
    actual = np.sqrt(np.mean((poses - truth) ** 2, axis=0))
    return claimed, actual


def test_corridor_match_covariance_is_honest_along_and_across():
    """A 10 m x 1.5 m corridor with end walls, range noise of 4 mm + 1 % of the range: only the
    end walls (3 and 7 m away) fix the along-corridor position, and their returns are the
    noisiest (many lie beyond the Huber threshold). The match's sigma along the corridor is >>
    across it, and both agree with the scatter of the matched poses over independent noisy
    scans (within 1.6x) with `huber_curvature`; without it (the Gauss-Newton weights as the
    curvature) the sigma along is about half the scatter."""
    claimed, actual = _corridor_match_scatter(huber_curvature=True, beam_correlation=False)
    assert claimed[0] > 3 * claimed[1], claimed
    assert 0.6 < actual[0] / claimed[0] < 1.6, (actual, claimed)
    assert 0.6 < actual[1] / claimed[1] < 1.6, (actual, claimed)
    gn, _ = _corridor_match_scatter(huber_curvature=False, beam_correlation=False)
    assert actual[0] / gn[0] > 1.8 and gn[1] == pytest.approx(claimed[1], rel=0.05), (actual, gn)


def _noisy_points(grid, pose, rng):
    """The scan of `grid` from `pose` with range noise of 4 mm + 1 % of the range, in the base frame."""
    scan = _scan_of(grid, pose, LASER)
    r = scan.ranges.astype(float)
    r = r + rng.standard_normal(len(r)) * (0.004 + 0.01 * np.where(np.isfinite(r), r, 0.0))
    return scan_points_in_base(ScanRecord(0, scan.angle_min, scan.angle_increment, 0.1, 12.0, r.astype(np.float32)), LASER)


def _room_with_cabinet(shift_cells: int | None) -> OccupancyGrid:
    """A 6 x 4 m room with a 3 m long, 0.5 m deep cabinet along its right wall, moved
    `shift_cells` cells into the room (towards -x); None: no cabinet."""
    w, h = int(6.0 / RES) + 1, int(4.0 / RES) + 1
    data = np.full((h, w), FREE, np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = OCCUPIED
    if shift_cells is not None:
        c0 = 100 - shift_cells
        data[10:70, c0:c0 + 10] = OCCUPIED
    return OccupancyGrid(data, RES, origin=(-0.5 * RES, -0.5 * RES, 0.0))


def test_redescending_weights_keep_a_moved_cabinet_from_dragging_the_match():
    """The cabinet moved 0.15 m since mapping: 0.5 m from the robot, its face is the closest
    surface and seen by a third of the beams. With Huber weights alone every one of those points
    pulls (bounded, not zero) towards the map's copy of the face, and the match settles more than
    10 cm across; with the redescending cut (0.08 m + 0.04 x range: 0.10 m there) those points have
    no weight: the match stays within 1 cm of where the static room alone puts it (the same
    scan matched on a map without the cabinet)."""
    from fgloc.match.field import FieldMatcher, outlier_cuts

    truth = np.array([4.2, 2.0, np.pi / 2])
    rng = np.random.default_rng(3)

    def points(grid):
        return _noisy_points(grid, truth, rng)

    mapped = _room_with_cabinet(0)
    moved_pts = points(_room_with_cabinet(3))
    reference = FieldMatcher(_room_with_cabinet(None), iterations=30).match(moved_pts, truth).pose
    for redescend, bound in ((None, None), ((0.08, 0.04), 0.01)):
        res = FieldMatcher(mapped, iterations=30, redescend=redescend).match(moved_pts, truth)
        off = float(np.hypot(*(res.pose[:2] - reference[:2])))
        if bound is None:
            assert off > 0.10, off  # Huber alone: dragged
        else:
            assert off < bound, off
            assert res.fitness > 0.9  # fitness still counts every point near the map
    cuts = outlier_cuts(np.array([[1.0, 0.0], [0.0, 5.0]]), (0.08, 0.04))
    assert np.allclose(cuts, [0.12, 0.28])
    assert outlier_cuts(moved_pts, (0.0, 0.04)) is None



def test_redescending_cut_falls_back_to_huber_when_the_guess_is_beyond_it():
    """A guess 0.9 m and 5 deg off (a kidnapping's prediction) leaves most of the points near
    the map beyond their redescending cut: with the cut alone they pull nothing and the match
    fits a sixth of the scan; with `redescend_min_share` 0.5 the match is redone with Huber
    alone and is Huber's (the same pose, over a third of the scan near the map: what the
    innovation gate and the fitness checks then judge). The moved cabinet (a third of the
    points beyond their cuts at the truth) keeps the cut: the match stays within 1 cm."""
    from fgloc.match.field import FieldMatcher

    truth = np.array([4.2, 2.0, np.pi / 2])
    rng = np.random.default_rng(3)

    def points(grid):
        return _noisy_points(grid, truth, rng)

    static = _room_with_cabinet(None)
    pts = points(static)
    far = truth + np.array([0.8, 0.4, np.radians(5.0)])
    huber = FieldMatcher(static, iterations=4).match(pts, far)
    cut = FieldMatcher(static, iterations=4, redescend=(0.08, 0.04)).match(pts, far)
    held = FieldMatcher(static, iterations=4, redescend=(0.08, 0.04), redescend_min_share=0.5)
    res = held.match(pts, far)
    assert cut.fitness < 0.2 and huber.fitness > 0.35
    assert held.fallbacks == 1 and np.allclose(res.pose, huber.pose) and res.fitness == huber.fitness
    moved = _room_with_cabinet(0)
    moved_pts = points(_room_with_cabinet(3))
    reference = FieldMatcher(static, iterations=30).match(moved_pts, truth).pose
    held = FieldMatcher(moved, iterations=30, redescend=(0.08, 0.04), redescend_min_share=0.5)
    res = held.match(moved_pts, truth)
    assert held.fallbacks == 0 and np.hypot(*(res.pose[:2] - reference[:2])) < 0.01

def test_returns_near_the_range_limit_are_biased_short_and_are_selected_by_the_map():
    """The harsh lidar (4 mm + 1 % of the range, no return measured beyond 12 m) on walls at true
    ranges 11.5-12 m: the returns that survive the limit are short by more than 1 cm on average,
    and selecting by the measured range only moves that bias to the new threshold (the returns
    measured within 11.64 m are short by more than 5 cm). Selected by the range the map predicts
    (graph/range_limit.py), the kept returns are unbiased: in a 30 m corridor the beams to the
    end wall 11.8 m ahead are left out, those to the side walls and to a wall 11 m behind kept."""
    from fgloc.estimators.graph.range_limit import beyond_range_limit
    from fgloc.sim.sensors import LidarModel

    lidar = LidarModel(beams=200_000, range_min_m=0.1, range_max_m=12.0, noise_const_m=0.004, noise_rel=0.01, dropout=0.0,
                       rng=np.random.default_rng(5))
    true = np.linspace(11.5, 12.0, lidar.beams)
    z = lidar._noisy(true).astype(float)
    ok = np.isfinite(z)
    assert np.mean(z[ok] - true[ok]) < -0.01
    by_measured = ok & (z <= 12.0 * 0.97)
    assert np.mean(z[by_measured] - true[by_measured]) < -0.05
    by_map = ok & (true <= 12.0 * 0.97)  # the walls the map puts within the margin
    assert by_map.sum() > 20_000 and abs(np.mean(z[by_map] - true[by_map])) < 0.003

    w, h = int(30.0 / RES) + 1, int(2.0 / RES) + 1
    data = np.full((h, w), FREE, np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = OCCUPIED
    grid = OccupancyGrid(data, RES, origin=(-0.5 * RES, -0.5 * RES, 0.0))
    field = DistanceField(grid, max_distance_m=1.0, margin_m=1.0)
    pose = np.array([11.0, 1.0, 0.0])  # the west wall 11 m behind, the east wall 19 m ahead
    pts = np.array([[11.8, 0.0], [-10.95, 0.0], [0.0, 0.95], [5.0, -0.95], [11.75, 0.1]])  # base_link (laser at the origin)
    out = beyond_range_limit(field, pts, pose, np.zeros(2), 12.0, 0.03)
    assert out.tolist() == [True, False, False, False, True]
    pose_near = np.array([18.9, 1.0, 0.0])  # the east wall now 11.1 m ahead: its beam is kept
    assert not beyond_range_limit(field, np.array([[11.05, 0.0]]), pose_near, np.zeros(2), 12.0, 0.03).any()
    assert not beyond_range_limit(field, pts, pose, np.zeros(2), 12.0, 0.0).any()
