"""Simulated indoor worlds: mapped walls (line segments, filled polygons) plus unmapped clutter
(boxes, round legs / bins), the routes the car drives in each, and the bundled map of each.

The map of a world is its mapped geometry rasterised at 0.05 m: cells touched by a wall or
inside a mapped polygon are occupied, the rest of the building's floor is free, and cells
outside the building are unknown. Clutter is never drawn into the map.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fgloc.errors import FglocError
from fgloc.maps.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid

__all__ = [
    "EXTRA_WORLD_NAMES",
    "ROUTE_NAMES",
    "WORLD_NAMES",
    "Follow",
    "Route",
    "Straight",
    "Turn",
    "Wait",
    "World",
    "get_world",
    "world_map",
    "write_bundled_maps",
]

log = logging.getLogger(__name__)

MAP_RESOLUTION_M = 0.05
MAP_MARGIN_M = 1.0
ROUTE_NAMES = ("straight", "curve", "loop", "calib-1m", "calib-360", "static")


# ---------------------------------------------------------------- route legs
@dataclass(frozen=True)
class Follow:
    """Pure pursuit along a polyline from the current position through `waypoints` (x, y)."""

    waypoints: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Straight:
    """Drive exactly `distance_m` straight ahead (truth), trapezoidal speed profile."""

    distance_m: float
    speed_mps: float | None = None  # None: the controller's calib speed


@dataclass(frozen=True)
class Turn:
    """Turn in place by exactly `angle_rad` (truth, positive = left)."""

    angle_rad: float


@dataclass(frozen=True)
class Wait:
    """Stand still for `duration_s`."""

    duration_s: float


Leg = Follow | Straight | Turn | Wait


@dataclass(frozen=True)
class Route:
    name: str
    start: tuple[float, float, float]  # x, y, yaw of base_link in map at the start
    legs: tuple[Leg, ...]


# ---------------------------------------------------------------- worlds
@dataclass
class World:
    """Geometry of one world. Segments are rows (x0, y0, x1, y1); circles rows (cx, cy, r)."""

    name: str
    building: tuple[float, float, float, float]  # xmin, xmax, ymin, ymax of the floor
    walls: np.ndarray  # n x 4 mapped wall segments
    mapped_polygons: list[np.ndarray]  # each k x 2, filled and occupied in the map
    clutter_polygons: list[np.ndarray]  # each k x 2, seen by the lidar, not in the map
    clutter_circles: np.ndarray  # m x 3, seen by the lidar, not in the map
    routes: dict[str, Route] = field(default_factory=dict)

    @property
    def mapped_segments(self) -> np.ndarray:
        """Walls plus the outlines of mapped polygons, n x 4."""
        return np.concatenate([self.walls] + [_outline(p) for p in self.mapped_polygons])

    @property
    def segments(self) -> np.ndarray:
        """Everything the lidar sees as segments (mapped and clutter), n x 4."""
        return np.concatenate([self.mapped_segments] + [_outline(p) for p in self.clutter_polygons])

    @property
    def circles(self) -> np.ndarray:
        return self.clutter_circles.reshape(-1, 3)

    def route(self, name: str) -> Route:
        if name not in self.routes:
            raise FglocError(f"world {self.name!r} has no route {name!r}; routes: {', '.join(self.routes)}")
        return self.routes[name]

    def clearance(self, xy: np.ndarray) -> np.ndarray:
        """Distance of points (n x 2) to the nearest wall, polygon edge or clutter, n.
        Points inside a polygon or circle get a negative value."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        d = _point_segment_distance(xy, self.segments).min(axis=1)
        for poly in self.mapped_polygons + self.clutter_polygons:
            d = np.where(_inside_polygon(xy, poly), -d, d)
        c = self.circles
        if len(c):
            dc = np.linalg.norm(xy[:, None, :] - c[None, :, :2], axis=2) - c[None, :, 2]
            d = np.minimum(d, dc.min(axis=1))
        return d


def _outline(poly: np.ndarray) -> np.ndarray:
    poly = np.asarray(poly, dtype=float).reshape(-1, 2)
    return np.concatenate([poly, np.roll(poly, -1, axis=0)], axis=1)


def _box(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _point_segment_distance(xy: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """n x 2 points, s x 4 segments -> n x s distances."""
    p, q = seg[None, :, :2], seg[None, :, 2:]
    e = q - p  # 1 x s x 2
    w = xy[:, None, :] - p  # n x s x 2
    L2 = np.maximum((e * e).sum(-1), 1e-18)
    t = np.clip((w * e).sum(-1) / L2, 0.0, 1.0)
    return np.linalg.norm(w - t[..., None] * e, axis=-1)


def _inside_polygon(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule, n x 2 points -> n bool."""
    x, y = xy[:, 0:1], xy[:, 1:2]
    a, b = poly, np.roll(poly, -1, axis=0)
    cond = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (b[None, :, 1] - a[None, :, 1])
    return (np.count_nonzero(cond & (x < xc), axis=1) % 2) == 1


def _wall(x0: float, y0: float, x1: float, y1: float, doors: tuple[tuple[float, float], ...] = ()) -> list[tuple]:
    """An axis-aligned wall from (x0, y0) to (x1, y1) with door gaps (centre along the wall, width)."""
    horizontal = y0 == y1
    a, b = (x0, x1) if horizontal else (y0, y1)
    a, b = min(a, b), max(a, b)
    cuts = [a]
    for centre, width in sorted(doors):
        cuts += [centre - width / 2, centre + width / 2]
    cuts.append(b)
    out = []
    for s, e in zip(cuts[0::2], cuts[1::2]):
        if e - s > 1e-9:
            out.append((s, y0, e, y0) if horizontal else (x0, s, x0, e))
    return out


def _rect_walls(x0: float, x1: float, y0: float, y1: float) -> list[tuple]:
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def _calib_routes(start: tuple[float, float, float]) -> dict[str, Route]:
    return {
        "calib-1m": Route("calib-1m", start, (Straight(1.0),)),
        "calib-360": Route("calib-360", start, (Turn(2.0 * np.pi),)),
        "static": Route("static", start, (Wait(60.0),)),
    }


def _office() -> World:
    walls = _rect_walls(0, 15, 0, 10)
    walls += _wall(0, 4.5, 15, 4.5, doors=((2.5, 0.9), (7.5, 0.9), (12.5, 0.9)))
    walls += _wall(0, 6.0, 15, 6.0, doors=((3.5, 0.9), (11.0, 0.9)))
    walls += _wall(5, 0, 5, 4.5, doors=((2.0, 0.9),))
    walls += _wall(10, 0, 10, 4.5)
    walls += _wall(7, 6, 7, 10)
    clutter = [
        _box(0.3, 1.8, 0.3, 1.0),  # S1 desk
        _box(8.5, 9.7, 0.3, 1.1),  # S2 desk
        _box(13.5, 14.7, 3.3, 4.2),  # S3 boxes
        _box(0.2, 1.0, 8.5, 9.8),  # N1 sofa
        _box(14.2, 14.8, 6.5, 8.5),  # N2 cabinet
        _box(12.0, 12.8, 9.2, 9.8),  # N2 boxes
    ]
    circles = np.array(
        [
            [4.6, 0.4, 0.15],  # bin
            [1.2, 1.4, 0.22],  # chair
            [10.4, 0.4, 0.15],  # bin
            [2.0, 8.0, 0.03], [3.0, 8.0, 0.03], [2.0, 8.8, 0.03], [3.0, 8.8, 0.03],  # table legs
            [9.0, 9.5, 0.2],  # chair
            [0.3, 4.8, 0.15],  # plant in the corridor
            [14.7, 5.6, 0.12],  # bin at the corridor's end
        ]
    )
    loop = Follow(
        (
            (2.5, 5.25), (2.5, 3.2), (3.5, 2.5), (3.5, 1.6), (2.4, 1.7), (2.0, 2.6), (2.5, 3.3),
            (2.5, 5.25), (7.5, 5.25), (7.5, 3.0), (6.4, 2.1), (7.3, 1.6), (8.4, 2.2), (7.5, 3.2),
            (7.5, 5.25), (11.0, 5.25), (11.0, 7.2), (12.5, 7.8), (12.8, 8.5), (11.5, 8.8), (9.6, 8.6),
            (8.9, 7.6), (10.0, 7.0), (11.0, 7.0), (11.0, 5.25), (3.5, 5.25), (3.5, 7.0), (5.0, 7.2),
            (5.6, 8.2), (4.6, 9.2), (3.8, 8.3), (3.5, 7.0), (3.5, 5.25), (1.0, 5.25),
        )
    )
    routes = {
        "straight": Route("straight", (1.5, 5.25, 0.0), (Straight(5.0, speed_mps=0.4),)),
        "curve": Route("curve", (8.0, 7.0, 0.0), (Follow(((9.0, 7.0), (10.0, 7.5), (11.0, 8.3), (12.0, 8.5), (13.0, 8.3))),)),
        "loop": Route("loop", (1.0, 5.25, 0.0), (loop,)),
        **_calib_routes((11.0, 8.0, 0.0)),
    }
    return World("office", (0, 15, 0, 10), np.array(walls, float), [], clutter, circles, routes)


def _warehouse() -> World:
    walls = _rect_walls(0, 24, 0, 16)
    walls += _wall(0, 12, 5, 12, doors=((2.5, 1.0),))
    walls += _wall(5, 12, 5, 16)
    shelves = [_box(4, 20, 3.0, 3.8), _box(4, 20, 6.5, 7.3), _box(4, 20, 10.0, 10.8)]
    clutter = [
        _box(21.0, 22.2, 0.3, 1.5),  # pallet
        _box(22.8, 23.7, 13.0, 15.5),  # stacked crates
        _box(8.0, 9.2, 14.8, 15.7),  # pallet
        _box(0.3, 1.3, 0.3, 1.3),  # crate in the corner
        _box(0.3, 1.5, 14.5, 15.7),  # desk in the office
    ]
    circles = np.array(
        [
            [23.5, 8.0, 0.2],  # bin
            [12.0, 1.5, 0.15],  # cone
            [16.0, 15.6, 0.25],  # barrel
            [4.4, 15.4, 0.2],  # office bin
            [6.0, 11.4, 0.05],  # post
        ]
    )
    loop = Follow(
        (
            (21.5, 5.15), (21.5, 8.65), (2.5, 8.65), (2.5, 11.4), (2.5, 13.2), (3.8, 14.2), (2.5, 15.2),
            (1.4, 14.2), (2.5, 13.2), (2.5, 11.4), (2.2, 6.5), (2.0, 5.15), (3.0, 4.6),
        )
    )
    routes = {
        "straight": Route("straight", (3.0, 5.15, 0.0), (Straight(6.0, speed_mps=0.4),)),
        "curve": Route("curve", (8.0, 12.5, 0.0), (Follow(((10.0, 12.5), (11.5, 13.3), (13.0, 14.0), (15.0, 14.0), (16.5, 13.3))),)),
        "loop": Route("loop", (2.0, 5.15, 0.0), (loop,)),
        **_calib_routes((12.0, 13.3, 0.0)),
    }
    return World("warehouse", (0, 24, 0, 16), np.array(walls, float), shelves, clutter, circles, routes)


def _apartment() -> World:
    walls = _rect_walls(0, 10, 0, 8)
    walls += _wall(0, 4.5, 10, 4.5, doors=((3.0, 1.2), (8.0, 0.9)))
    walls += _wall(0, 5.7, 10, 5.7, doors=((2.5, 0.9), (6.2, 0.8), (8.8, 0.9)))
    walls += _wall(6, 0, 6, 4.5, doors=((2.2, 0.9),))
    walls += _wall(5, 5.7, 5, 8)
    walls += _wall(7.5, 5.7, 7.5, 8)
    clutter = [
        _box(0.3, 2.3, 0.3, 1.1),  # sofa
        _box(9.3, 9.9, 0.3, 3.5),  # kitchen counter
        _box(0.3, 2.0, 6.2, 7.8),  # bed
        _box(8.3, 9.9, 7.2, 7.9),  # wardrobe
    ]
    circles = np.array(
        [
            [3.0, 2.0, 0.025], [3.8, 2.0, 0.025], [3.0, 2.6, 0.025], [3.8, 2.6, 0.025],  # coffee table
            [7.4, 0.8, 0.03], [8.2, 0.8, 0.03],  # dining table legs
            [7.1, 7.6, 0.15],  # bin in the bath
            [9.7, 5.1, 0.12],  # plant at the hall's end
        ]
    )
    loop = Follow(
        (
            (3.0, 5.1), (3.0, 3.6), (4.8, 3.3), (5.3, 2.2), (6.8, 2.2), (8.0, 1.7), (8.6, 2.8), (8.0, 3.6),
            (8.0, 5.1), (6.2, 5.1), (6.2, 6.6), (6.9, 7.2), (6.2, 7.5), (5.6, 7.0), (6.2, 6.5), (6.2, 5.1),
            (8.8, 5.1), (8.8, 6.5), (8.0, 6.9), (7.9, 6.2), (8.8, 6.3), (8.8, 5.1), (2.5, 5.1), (2.5, 6.6),
            (3.8, 7.0), (3.4, 7.6), (2.6, 7.2), (2.5, 6.4), (2.5, 5.1), (0.8, 5.1),
        )
    )
    routes = {
        "straight": Route("straight", (0.8, 5.1, 0.0), (Straight(4.0, speed_mps=0.4),)),
        "curve": Route("curve", (0.8, 3.5, 0.0), (Follow(((2.2, 3.5), (3.4, 3.7), (4.6, 3.3), (5.3, 2.5), (5.3, 1.5))),)),
        "loop": Route("loop", (0.8, 5.1, 0.0), (loop,)),
        **_calib_routes((4.5, 1.2, 0.0)),
    }
    return World("apartment", (0, 10, 0, 8), np.array(walls, float), [], clutter, circles, routes)


CORRIDOR_LENGTH_M = 44.0
CORRIDOR_WIDTH_M = 1.8


def _corridor() -> World:
    """Two 6 x 6 m rooms joined by a 44 m long, 1.8 m wide corridor with bare walls (a fault-suite
    world, issue 7): in its middle 20 m the lidar (12 m range) sees two parallel walls only, so
    scan matching cannot tell where along the corridor the robot is."""
    L, half = CORRIDOR_LENGTH_M, CORRIDOR_WIDTH_M / 2
    y0, y1 = 3.0 - half, 3.0 + half
    xb = 6.0 + L  # room B's west wall
    walls = [(0, 0, 6, 0), (0, 6, 6, 6), (0, 0, 0, 6)]  # room A: south, north, west
    walls += _wall(6, 0, 6, 6, doors=((3.0, CORRIDOR_WIDTH_M),))  # room A's east wall, the corridor's mouth
    walls += [(6, y0, xb, y0), (6, y1, xb, y1)]  # the corridor
    walls += _wall(xb, 0, xb, 6, doors=((3.0, CORRIDOR_WIDTH_M),))  # room B's west wall
    walls += [(xb, 0, xb + 6, 0), (xb, 6, xb + 6, 6), (xb + 6, 0, xb + 6, 6)]  # room B: south, north, east
    clutter = [
        _box(0.3, 1.5, 0.3, 1.0),  # desk in room A
        _box(4.2, 5.7, 4.9, 5.7),  # shelf in room A
        _box(xb + 0.4, xb + 1.8, 0.3, 1.1),  # crates in room B
        _box(xb + 4.9, xb + 5.7, 3.8, 5.5),  # cabinet in room B
    ]
    circles = np.array([[1.0, 5.0, 0.2], [4.8, 0.6, 0.15], [xb + 3.0, 5.4, 0.2], [xb + 5.4, 0.6, 0.15]])
    through = Follow(((2.5, 3.0), (xb + 3.0, 3.0), (xb + 3.8, 2.2)))
    back = Follow(((xb + 3.0, 1.8), (xb + 2.2, 2.6), (xb - 0.5, 3.0), (2.0, 3.0), (1.5, 3.6)))
    routes = {
        "straight": Route("straight", (1.5, 3.0, 0.0), (through,)),
        "curve": Route("curve", (1.5, 3.0, 0.0), (Follow(((3.0, 3.0), (4.0, 3.8), (4.5, 2.5), (3.5, 1.8))),)),
        "loop": Route("loop", (1.5, 3.0, 0.0), (through, back)),
        **_calib_routes((3.0, 3.0, 0.0)),
    }
    solid = [_box(6, xb, 0, y0), _box(6, xb, y1, 6)]  # the building either side of the corridor
    return World("corridor", (0, xb + 6.0, 0, 6), np.array(walls, float), solid, clutter, circles, routes)


_WORLDS = {"office": _office, "warehouse": _warehouse, "apartment": _apartment}
WORLD_NAMES = tuple(_WORLDS)  # the demo and benchmark worlds
_EXTRA_WORLDS = {"corridor": _corridor}
EXTRA_WORLD_NAMES = tuple(_EXTRA_WORLDS)  # fault-suite worlds: bundled and simulated, not benchmarked


def get_world(name: str) -> World:
    """The bundled world `name` (office, warehouse, apartment; corridor for the fault suite), or
    `floor-<N>`: an office floor generated from layout seed N (fgloc.sim.procedural)."""
    make = _WORLDS.get(name) or _EXTRA_WORLDS.get(name)
    if make is None and name.startswith("floor-") and name[6:].isdigit():
        from fgloc.sim.procedural import procedural_world

        return procedural_world(int(name[6:]))
    if make is None:
        raise FglocError(f"unknown world {name!r}; worlds: {', '.join(WORLD_NAMES + EXTRA_WORLD_NAMES)}, floor-<N>")
    return make()


def world_map(world: World, resolution: float = MAP_RESOLUTION_M, margin: float = MAP_MARGIN_M) -> OccupancyGrid:
    """Rasterise the mapped geometry: walls and mapped polygons occupied, floor free, outside unknown.

    The grid is offset by half a cell so that cell centres, not cell edges, lie on the walls'
    round coordinates: a wall is then drawn centred on its true line (with the edges on round
    coordinates, a wall fills only the cell above / right of it and every map-based method sees
    a constant 0.025 m bias)."""
    xmin, xmax, ymin, ymax = world.building
    ox, oy = xmin - margin - resolution / 2, ymin - margin - resolution / 2
    width = int(round((xmax - xmin + 2 * margin) / resolution)) + 1
    height = int(round((ymax - ymin + 2 * margin) / resolution)) + 1
    cols, rows = np.meshgrid(np.arange(width), np.arange(height))
    cx = ox + (cols + 0.5) * resolution  # H x W cell centres
    cy = oy + (rows + 0.5) * resolution
    data = np.full((height, width), UNKNOWN, dtype=np.int8)
    data[(cx > xmin) & (cx < xmax) & (cy > ymin) & (cy < ymax)] = FREE
    centres = np.stack([cx.ravel(), cy.ravel()], axis=1)
    for poly in world.mapped_polygons:
        data.ravel()[_inside_polygon(centres, poly)] = OCCUPIED
    for x0, y0, x1, y1 in world.mapped_segments:  # cells the segment passes through
        n = int(np.ceil(np.hypot(x1 - x0, y1 - y0) / (resolution / 4))) + 1
        t = np.linspace(0.0, 1.0, n)
        c = np.floor((x0 + t * (x1 - x0) - ox) / resolution).astype(int)
        r = np.floor((y0 + t * (y1 - y0) - oy) / resolution).astype(int)
        ok = (r >= 0) & (r < height) & (c >= 0) & (c < width)
        data[r[ok], c[ok]] = OCCUPIED
    return OccupancyGrid(data, resolution, (round(ox, 9), round(oy, 9), 0.0))


def write_bundled_maps(out_dir: str | Path) -> list[Path]:
    """Write maps/<world>.yaml + .pgm for every bundled world (the fault-suite ones too); returns
    the YAML paths."""
    from fgloc.io.mapfile import write_map

    out = []
    for name in WORLD_NAMES + EXTRA_WORLD_NAMES:
        out.append(write_map(world_map(get_world(name)), Path(out_dir) / f"{name}.yaml"))
    return out
