"""Simulator of the paper's car: worlds, routes, skid-steer kinematics, encoders, IMU, lidar,
and the ROS2 bag + map + ground truth + truth.json a run writes (`fgloc simulate`)."""

from fgloc.sim.config import SimConfig
from fgloc.sim.scenario import SimResult, simulate, simulate_records, write_bag
from fgloc.sim.world import ROUTE_NAMES, WORLD_NAMES, World, get_world, world_map, write_bundled_maps

__all__ = [
    "ROUTE_NAMES",
    "WORLD_NAMES",
    "SimConfig",
    "SimResult",
    "World",
    "get_world",
    "simulate",
    "simulate_records",
    "world_map",
    "write_bag",
    "write_bundled_maps",
]
