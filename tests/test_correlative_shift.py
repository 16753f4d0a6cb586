"""match/search.py: the correlative search's whole-cell shifts read the field as field.distance does."""

import numpy as np

from fgloc.maps.grid import OccupancyGrid
from fgloc.match.search import _cell_shifts, _shifted_distance, correlative_search, shared_field


def _room(origin=(-3.0, -2.0, 0.0)) -> OccupancyGrid:
    data = np.zeros((120, 160), dtype=np.int8)
    data[[0, -1], :] = 100
    data[:, [0, -1]] = 100
    data[40:45, 30:90] = 100  # a wall inside
    data[80:, 120] = 100
    data[100:, 10:20] = -1  # unknown space
    return OccupancyGrid(data, 0.05, origin)


def test_shifted_distance_equals_the_field_at_the_shifted_points():
    field = shared_field(_room())
    rng = np.random.default_rng(3)
    xy = rng.uniform([-4.0, -3.0], [6.0, 5.0], size=(80, 2))  # some beyond the grid
    offs = np.arange(-0.6, 0.6 + 1e-9, 0.1)
    dx, dy = (g.ravel() for g in np.meshgrid(offs, offs, indexing="ij"))
    shifts = _cell_shifts(field, dx, dy)
    assert shifts is not None and shifts[1].max() == 12
    got = _shifted_distance(field, xy, *shifts)
    want = np.stack([field.distance(xy + [a, b]) for a, b in zip(dx, dy)])
    assert got.shape == (len(dx), len(xy))
    assert np.abs(got - want).max() < 1e-9


def test_offsets_off_the_cells_or_a_rotated_grid_take_the_general_path():
    field = shared_field(_room())
    offs = np.arange(-0.5, 0.5 + 1e-9, 0.07)
    assert _cell_shifts(field, offs, offs) is None
    assert _cell_shifts(shared_field(_room((-3.0, -2.0, 0.3))), np.zeros(3), np.zeros(3)) is None


def test_the_search_finds_a_displaced_pose(monkeypatch):
    grid = _room()
    field = shared_field(grid)
    # a scan of the inner wall's top face (y 0.25) and the room's right wall (x 4.95) from (2.0, 1.0, 0.2)
    wall = np.stack([np.linspace(-1.4, 1.4, 40), np.full(40, 0.26)], axis=1)
    side = np.stack([np.full(30, 4.93), np.linspace(-1.8, 3.8, 30)], axis=1)
    world = np.vstack([wall, side])
    true = np.array([2.0, 1.0, 0.2])
    c, s = np.cos(true[2]), np.sin(true[2])
    pts = (world - true[:2]) @ np.array([[c, -s], [s, c]])  # world = R pts + t
    kw = dict(radius_m=0.5, step_m=0.1, radius_rad=np.radians(6), step_rad=np.radians(2))
    found = correlative_search(field, pts, true + [0.3, -0.2, 0.05], **kw)
    assert np.hypot(*(found[0][:2] - true[:2])) <= 0.15 and abs(found[0][2] - true[2]) <= np.radians(2.5)
    import fgloc.match.search as search

    monkeypatch.setattr(search, "_cell_shifts", lambda *a: None)  # the general path: every offset point put on the grid
    general = correlative_search(field, pts, true + [0.3, -0.2, 0.05], **kw)
    assert np.allclose(np.array(found), np.array(general))
