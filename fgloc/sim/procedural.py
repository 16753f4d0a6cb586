"""Worlds generated from a layout seed (`floor-<N>`): an office floor along one long corridor.

The generator draws everything from the layout seed, so no layout was chosen by hand: the
corridor's length (24-36 m) and width (1.6-2.2 m); rooms on both sides with widths of 3-6 m,
depths of 3.5-5 m and one door each (0.85-1.1 m) at a random place of the corridor wall;
mapped cabinets along some back walls; unmapped clutter in the rooms (boxes along the walls,
chair and table legs, bins) and along the corridor walls (bins, plants). The routes are made
from the layout too: `loop` drives the corridor to its far end and back, entering three rooms
on the way (a triangle inside each), `straight` drives 6 m along the corridor, `curve` turns
from the corridor through a door into a room; the calibration routes stand in the corridor.
Clutter never comes closer than CLUTTER_CLEARANCE_M to a route's waypoint polyline.
"""

from __future__ import annotations

import logging

import numpy as np

from fgloc.errors import FglocError
from fgloc.sim.world import Follow, Route, Straight, World, _box, _calib_routes, _point_segment_distance, _rect_walls, _wall

__all__ = ["PROCEDURAL_PREFIX", "procedural_world"]

log = logging.getLogger(__name__)

PROCEDURAL_PREFIX = "floor-"
CLUTTER_CLEARANCE_M = 0.5  # clutter keeps this far from the route polylines (the driven path rounds corners)
WALL_MARGIN_M = 0.8  # route waypoints inside a room keep this far from its walls


def _partition(length: float, lo: float, hi: float, rng: np.random.Generator) -> list[tuple[float, float]]:
    """[0, length] cut into pieces of lo-hi (the last piece merged when shorter than lo)."""
    cuts = [0.0]
    while length - cuts[-1] > hi:
        cuts.append(cuts[-1] + rng.uniform(lo, hi))
    if length - cuts[-1] < lo and len(cuts) > 1:
        cuts.pop()
    cuts.append(length)
    return list(zip(cuts[:-1], cuts[1:]))


def procedural_world(layout_seed: int) -> World:
    """The world `floor-<layout_seed>`."""
    if layout_seed < 0:
        raise FglocError(f"layout seed must be non-negative, got {layout_seed}")
    rng = np.random.default_rng(np.random.SeedSequence([0x666C6F6F72, int(layout_seed)]))
    L = float(rng.uniform(24.0, 36.0))
    wc = float(rng.uniform(1.6, 2.2))
    ds, dn = (float(v) for v in rng.uniform(3.5, 5.0, 2))
    yc0, yc1 = ds, ds + wc  # corridor walls
    yc = 0.5 * (yc0 + yc1)
    H = ds + wc + dn
    walls = _rect_walls(0.0, L, 0.0, H)
    rooms = []  # (x0, x1, y_wall, y_back, door_x, side): side -1 south, +1 north
    for side, y_wall, y_back in ((-1, yc0, 0.0), (1, yc1, H)):
        pieces = _partition(L, 3.0, 6.0, rng)
        doors = []
        for x0, x1 in pieces:
            width = float(rng.uniform(0.85, 1.1))
            dx = float(rng.uniform(x0 + 0.6 + width / 2, x1 - 0.6 - width / 2))
            doors.append((dx, width))
            rooms.append((x0, x1, y_wall, y_back, dx, side))
        walls += _wall(0.0, y_wall, L, y_wall, doors=tuple(doors))
        for x0, _ in pieces[1:]:
            walls += _wall(x0, min(y_wall, y_back), x0, max(y_wall, y_back))
    mapped, boxes, circles = [], [], []
    for x0, x1, y_wall, y_back, dx, side in rooms:
        if rng.random() < 0.4:  # a mapped cabinet along the back wall
            w = float(rng.uniform(1.0, min(2.0, x1 - x0 - 1.0)))
            cx = float(rng.uniform(x0 + 0.2 + w / 2, x1 - 0.2 - w / 2))
            mapped.append(_box(cx - w / 2, cx + w / 2, *sorted((y_back - side * 0.05, y_back - side * 0.55))))

    # routes: three rooms, spread along the corridor, alternating sides where possible
    order = sorted(rooms, key=lambda r: r[4])
    picks = [order[int(i)] for i in np.linspace(1, len(order) - 2, 3).round()]
    start = (1.0, yc, 0.0)
    out_pts: list[tuple[float, float]] = []
    polylines: list[np.ndarray] = []
    for x0, x1, y_wall, y_back, dx, side in picks:
        depth = abs(y_back - y_wall)
        a = (dx, y_wall + side * 1.0)
        far_x = x0 + WALL_MARGIN_M if dx - x0 > x1 - dx else x1 - WALL_MARGIN_M
        b = (far_x, y_wall + side * 0.55 * depth)
        c = (dx + 0.4 * (far_x - dx), y_back - side * (WALL_MARGIN_M + 0.6))
        out_pts += [(dx, yc), a, b, c, a, (dx, yc)]
    out_pts += [(L - 1.2, yc)]
    back = [(1.0 + 0.5, yc)]
    loop = Follow(tuple(out_pts + back))
    polylines.append(np.array([start[:2], *out_pts, *back]))
    sx = float(rng.uniform(1.5, L - 8.0))
    straight = Route("straight", (sx, yc, 0.0), (Straight(6.0, speed_mps=0.4),))
    polylines.append(np.array([(sx, yc), (sx + 6.0, yc)]))
    x0, x1, y_wall, y_back, dx, side = picks[1]
    curve_pts = ((dx - 1.0, yc), (dx - 0.2, yc + side * 0.3 * wc), (dx, y_wall + side * 0.4), (dx, y_wall + side * 1.4))
    curve = Route("curve", (dx - 2.5, yc, 0.0), (Follow(curve_pts),))
    polylines.append(np.array([(dx - 2.5, yc), *curve_pts]))
    calib_at = (L / 2, yc, 0.0)
    polylines.append(np.array([calib_at[:2], (calib_at[0] + 1.0, yc)]))
    segs = np.concatenate([np.concatenate([p[:-1], p[1:]], axis=1) for p in polylines])  # n x 4

    def clear(xy: tuple[float, float], size: float) -> bool:
        return float(_point_segment_distance(np.array([xy]), segs).min()) > size + CLUTTER_CLEARANCE_M

    for x0, x1, y_wall, y_back, dx, side in rooms:  # unmapped clutter in every room
        ylo, yhi = sorted((y_wall, y_back))
        for _ in range(int(rng.integers(1, 4))):  # boxes along the side and back walls
            w, h = (float(v) for v in rng.uniform(0.4, 1.2, 2))
            along_back = rng.random() < 0.5
            if along_back:
                cx = float(rng.uniform(x0 + 0.1 + w / 2, x1 - 0.1 - w / 2))
                cy = y_back - side * (0.1 + h / 2)
            else:
                cx = x0 + 0.1 + w / 2 if rng.random() < 0.5 else x1 - 0.1 - w / 2
                cy = float(rng.uniform(ylo + 0.1 + h / 2, yhi - 0.1 - h / 2))
            if clear((cx, cy), 0.5 * float(np.hypot(w, h))) and abs(cx - dx) > 1.0 + w / 2:
                boxes.append(_box(cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2))
        for _ in range(int(rng.integers(0, 5))):  # legs, bins
            r = float(rng.choice([0.025, 0.03, 0.15, 0.2]))
            cx, cy = float(rng.uniform(x0 + 0.3, x1 - 0.3)), float(rng.uniform(ylo + 0.3, yhi - 0.3))
            if clear((cx, cy), r):
                circles.append((cx, cy, r))
    for _ in range(int(rng.integers(2, 6))):  # bins and plants along the corridor walls
        r = float(rng.uniform(0.1, 0.2))
        cx = float(rng.uniform(0.5, L - 0.5))
        cy = yc0 + 0.05 + r if rng.random() < 0.5 else yc1 - 0.05 - r
        if clear((cx, cy), r) and all(abs(cx - d[4]) > 1.0 for d in rooms):
            circles.append((cx, cy, r))
    routes = {
        "straight": straight,
        "curve": curve,
        "loop": Route("loop", start, (loop,)),
        **_calib_routes(calib_at),
    }
    name = f"{PROCEDURAL_PREFIX}{layout_seed}"
    world = World(name, (0.0, L, 0.0, H), np.array(walls, float), mapped, boxes, np.array(circles, float).reshape(-1, 3), routes)
    log.debug("%s: %.1f x %.1f m, corridor %.2f m wide, %d rooms", name, L, H, wc, len(rooms))
    return world
