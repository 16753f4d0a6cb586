"""Distance field: distances to a known wall, gradient against finite differences, origin yaw,
beams through walls."""

from __future__ import annotations

import numpy as np

from fgloc.maps.field import DistanceField
from fgloc.maps.grid import OccupancyGrid


def wall_grid(yaw: float = 0.0) -> OccupancyGrid:
    data = np.zeros((100, 100), dtype=np.int8)
    data[:, 50] = 100  # a wall along the grid's y axis at x = 50.5 cells = 2.525 m
    return OccupancyGrid(data, 0.05, (1.0, -2.0, yaw))


def test_distance_to_a_wall():
    field = DistanceField(wall_grid(), max_distance_m=1.0)
    x_wall = 1.0 + 50.5 * 0.05
    xy = np.array([[x_wall - 0.5, 0.0], [x_wall + 0.3, 0.5], [x_wall, 1.0], [x_wall - 3.0, 0.0], [100.0, 0.0]])
    d = field.distance(xy)
    assert np.allclose(d[:3], [0.5, 0.3, 0.0], atol=1e-9)
    assert d[3] == 1.0 and d[4] == 1.0  # capped; outside the grid reads the cap


def test_gradient_matches_finite_differences_with_origin_yaw():
    field = DistanceField(wall_grid(yaw=0.4), max_distance_m=1.5)
    rng = np.random.default_rng(0)
    c, s = np.cos(0.4), np.sin(0.4)
    local = rng.uniform([1.0, 1.0], [4.0, 4.0], size=(50, 2))
    xy = local @ np.array([[c, s], [-s, c]]) + [1.0, -2.0]
    d, grad = field.distance_and_gradient(xy)
    eps = 1e-4
    num = np.stack([(field.distance(xy + [eps, 0]) - field.distance(xy - [eps, 0])) / (2 * eps),
                    (field.distance(xy + [0, eps]) - field.distance(xy - [0, eps])) / (2 * eps)], axis=1)
    ok = d < 1.4  # away from the cap and not on the wall itself
    ok &= np.abs(d) > 0.1
    # bilinear patches of np.gradient: close to, not equal to, the derivative of the interpolant
    assert np.abs(grad[ok] - num[ok]).max() < 0.15
    # the gradient points away from the wall, along the grid's x axis rotated by the yaw
    left = ok & (local[:, 0] < 2.4)
    assert np.all(grad[left] @ np.array([c, s]) < -0.8)


def test_a_beam_through_a_wall_is_seen_through_and_one_short_of_it_or_on_it_is_not():
    """DistanceField.see_through, origin 1.5 m in front of the wall (x 2.525 m, origin yaw 0.3):
    a return 1 m behind the wall crossed it; one on the wall, one short of it (clutter) and one
    far beyond max_m do not count; a wall drawn 6 cells thick with the return on its far face is
    not crossed (a mapper's smear), one 1 m beyond it is."""
    for yaw in (0.0, 0.3):
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s], [s, c]])
        to_world = lambda local: np.atleast_2d(local) @ rot.T + [1.0, -2.0]  # noqa: E731
        x_wall = 50.5 * 0.05
        origin = to_world([x_wall - 1.5, 2.5])[0]
        ends = to_world([[x_wall + 1.0, 2.5], [x_wall, 2.6], [x_wall - 0.6, 2.0], [x_wall + 1.0, 3.3], [x_wall + 1.0, 2.5]])
        field = DistanceField(wall_grid(yaw), max_distance_m=1.0)
        assert field.see_through(origin, ends[:4]).tolist() == [True, False, False, True]
        assert not field.see_through(origin, ends[4:], max_m=1.0)[0]  # the wall is beyond max_m
        data = np.zeros((100, 100), dtype=np.int8)
        data[:, 50:56] = 100
        thick = DistanceField(OccupancyGrid(data, 0.05, (1.0, -2.0, yaw)), max_distance_m=1.0)
        far_face = to_world([[x_wall + 0.28, 2.5], [x_wall + 1.3, 2.5]])
        assert thick.see_through(origin, far_face).tolist() == [False, True]
    assert DistanceField(wall_grid()).see_through(np.zeros(2), np.zeros((0, 2))).shape == (0,)


def border_wall_grid(yaw: float = 0.0) -> OccupancyGrid:
    """A cropped map: free inside, its outer wall the last column of the image."""
    data = np.zeros((40, 60), dtype=np.int8)
    data[:, -1] = 100
    return OccupancyGrid(data, 0.05, (1.0, -2.0, yaw))


def test_margin_makes_a_wall_on_the_border_reachable_from_outside():
    for yaw in (0.0, 0.7):
        grid = border_wall_grid(yaw)
        plain = DistanceField(grid, max_distance_m=1.0)
        padded = DistanceField(grid, max_distance_m=1.0, margin_m=1.0)
        assert padded.grid.width == 60 + 2 * 20 and padded.grid.height == 40 + 2 * 20
        c, s = np.cos(yaw), np.sin(yaw)
        to_world = lambda gx, gy: np.stack([1.0 + c * gx - s * gy, -2.0 + s * gx + c * gy], axis=1)
        wall_x = 59.5 * 0.05  # the border wall's cell centres, in the grid's axes
        gy = np.full(4, 1.0)
        outside = to_world(wall_x + np.array([0.05, 0.2, 0.5, 1.5]), gy)  # beyond the image
        assert np.all(plain.distance(outside) == 1.0)  # off the image: the cap, a misfit
        assert np.allclose(padded.distance(outside), [0.05, 0.2, 0.5, 1.0], atol=1e-9)  # the wall, then the cap
        # inside the image nothing moves: the same distances and gradients
        inside = to_world(np.array([0.3, 1.0, 2.5, 2.9]), gy)
        d0, g0 = plain.distance_and_gradient(inside)
        d1, g1 = padded.distance_and_gradient(inside)
        assert np.allclose(d0, d1, atol=1e-12) and np.allclose(g0, g1, atol=1e-9)
        assert np.allclose(padded.grid.cell_to_world([[20, 20]]), grid.cell_to_world([[0, 0]]), atol=1e-12)
