"""SLAM pieces of the mapping pipeline: scan matching, the keyframe pose graph, ray casting."""

from fgloc.maps.slam.graph import KeyframeGraph, robust_noise
from fgloc.maps.slam.matcher import Submap, correlative_search, icp_point_to_line
from fgloc.maps.slam.raycast import occupancy_from_scans

__all__ = ["KeyframeGraph", "Submap", "correlative_search", "icp_point_to_line", "occupancy_from_scans", "robust_noise"]
