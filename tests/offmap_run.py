"""The off-map runs of tests/test_offmap*.py: a simulated drive down the office world's corridor,
localized with configs/fg_offmap.yaml on a map that knows the world only west of `mapped_x`; and
a rectangular room's scan for the lidar-odometry tests."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from fgloc.api import load_method_config, localize
from fgloc.estimators import MethodOptions
from fgloc.maps.grid import UNKNOWN
from fgloc.sim.scenario import simulate_records
from fgloc.sim.world import Follow, Route, get_world, world_map
from fgloc.types import SensorLog, interpolate_poses, planar_from_matrix

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "fg_offmap.yaml"


def simulate_corridor(name: str, start: tuple, east_x: float, back_x: float, seed: int):
    """Records of a drive from `start` east along y = 5.25 to `east_x` and back along y = 5.6 to `back_x`."""
    world = get_world("office")
    route = Route(name, start, (Follow(((east_x, 5.25),)), Follow(((east_x, 5.6), (back_x, 5.6))),))
    world = dataclasses.replace(world, routes={**world.routes, route.name: route})
    return world, simulate_records(world=world, route=route.name, seed=seed)


def localize_on_half(world, sim, scans, mapped_x: float, name: str):
    """fg (configs/fg_offmap.yaml) on `scans` against the world's map west of `mapped_x`, started
    at the true start: (result, true planar poses at the output stamps)."""
    grid = world_map(world)
    x = grid.cell_to_world(np.argwhere(np.ones(grid.data.shape, bool)))[:, 0].reshape(grid.data.shape)
    data = grid.data.copy()
    data[x > mapped_x] = UNKNOWN
    half = dataclasses.replace(grid, data=data)
    log = SensorLog(name, odom=sim.odom, scans=scans, extrinsics=sim.extrinsics)
    r = localize(log, "fg", config=load_method_config("fg", CONFIG), options=MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=half))
    T = r.trajectory
    return r, planar_from_matrix(interpolate_poses(sim.groundtruth.stamps_ns, sim.groundtruth.poses, T.stamps_ns))


def room_scan(rng, x, y, yaw):
    """A room from x = -3 to 5, y = -3 to 2 seen from (x, y, yaw): points in the base frame."""
    a = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    w = a + yaw
    c, s = np.cos(w), np.sin(w)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, (5.0 - x) / c, np.where(c < 0, (-3.0 - x) / c, np.inf))
        ty = np.where(s > 0, (2.0 - y) / s, np.where(s < 0, (-3.0 - y) / s, np.inf))
    r = np.minimum(tx, ty) + rng.normal(0, 0.01, len(a))
    return np.column_stack([r * np.cos(a), r * np.sin(a)])
