"""Poses recorded on a bag topic as a Trajectory: ground truth a motion-capture or beacon
system published beside the sensors (geometry_msgs PoseStamped / PoseWithCovarianceStamped,
nav_msgs Odometry), in the frame its header names, stamped by its header.

    traj = read_pose_topic("run.bag", "/pose_ground_truth")
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fgloc.errors import BagError
from fgloc.io.rosbag import _bag_path, _open, _topic_table
from fgloc.types import Trajectory, matrix_from_xyz_quat

__all__ = ["POSE_TYPES", "read_pose_topic"]

POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry")


def _pose_of(msg):
    """The geometry_msgs/Pose inside any of POSE_TYPES."""
    pose = msg.pose
    return pose.pose if hasattr(pose, "pose") else pose


def read_pose_topic(path: str | Path, topic: str) -> Trajectory:
    """Every pose on `topic` (one of POSE_TYPES), sorted by header stamp. Messages whose
    position or quaternion is not finite, or whose quaternion has no length, are skipped."""
    path = _bag_path(Path(path))
    reader = _open(path)
    try:
        table = _topic_table(reader)
        if topic not in table:
            raise BagError(f"no topic {topic} (topics: {', '.join(sorted(table)) or 'none'})", path)
        msgtype = table[topic][0]
        if msgtype not in POSE_TYPES:
            raise BagError(f"{topic} is {msgtype}, not a pose ({', '.join(POSE_TYPES)})", path)
        stamps, poses = [], []
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            pose = _pose_of(msg)
            p, q = pose.position, pose.orientation
            xyz, quat = np.array([p.x, p.y, p.z], float), np.array([q.x, q.y, q.z, q.w], float)
            if not (np.isfinite(xyz).all() and np.isfinite(quat).all()) or np.linalg.norm(quat) < 1e-6:
                continue
            stamps.append(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec))
            poses.append(matrix_from_xyz_quat(xyz, quat / np.linalg.norm(quat)))
    finally:
        reader.close()
    if not poses:
        raise BagError(f"{topic} holds no valid pose", path)
    order = np.argsort(stamps, kind="stable")
    return Trajectory(np.asarray(stamps, np.int64)[order], np.stack(poses)[order])
