"""ROS 2 messages <-> fgloc's records and outputs. The message classes are imported inside the
functions (rclpy's generated types; only the node and the player call the `*_msg` builders),
so the readers (`*_from_msg`) also take anything with the same attribute names."""

from __future__ import annotations

import array
import math

import numpy as np

from fgloc.io.rosbag import imu_from_msg, odom_from_msg, scan_from_msg
from fgloc.maps.grid import OccupancyGrid
from fgloc.types import ImuRecord, OdomRecord, ScanRecord, matrix_from_xyz_quat, quat_from_matrix

__all__ = [
    "DIAGNOSTIC_LEVEL", "grid_from_msg", "grid_msg", "imu_from_msg", "imu_msg", "matrix_from_transform_msg",
    "odom_from_msg", "odom_from_transform_msg", "odom_msg",
    "planar_from_pose_msg", "pose_msg", "record_msg", "scan_from_msg", "scan_msg", "stamp_ns_of", "transform_msg",
]

DIAGNOSTIC_LEVEL = {"ok": 0, "degraded": 1, "lost": 2}  # diagnostic_msgs/DiagnosticStatus OK, WARN, ERROR


def stamp_ns_of(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _set_stamp(header, stamp_ns: int, frame_id: str) -> None:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    header.stamp.sec, header.stamp.nanosec = int(sec), int(nsec)
    header.frame_id = frame_id


def _set_xyz(v, xyz) -> None:
    v.x, v.y, v.z = (float(c) for c in xyz)


def _set_quat(q, xyzw) -> None:
    q.x, q.y, q.z, q.w = (float(c) for c in xyzw)


def planar_from_pose_msg(msg) -> tuple[float, float, float]:
    """x, y, yaw of a geometry_msgs Pose (what RViz's "2D Pose Estimate" sends)."""
    p, q = msg.position, msg.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return float(p.x), float(p.y), float(yaw)


def grid_from_msg(msg) -> OccupancyGrid:
    """nav_msgs/OccupancyGrid -> OccupancyGrid (row-major from the lower-left cell, as both are)."""
    info = msg.info
    w, h = int(info.width), int(info.height)
    data = np.asarray(msg.data, dtype=np.int8)
    if w <= 0 or h <= 0 or data.size != w * h:
        raise ValueError(f"map of {w} x {h} cells carries {data.size} values")
    origin = planar_from_pose_msg(info.origin)
    return OccupancyGrid(data.reshape(h, w), float(info.resolution), origin)


# ---------------------------------------------------------------- fgloc -> ROS (rclpy types)
def grid_msg(grid: OccupancyGrid, frame_id: str = "map", stamp_ns: int = 0):
    from nav_msgs.msg import OccupancyGrid as GridMsg

    msg = GridMsg()
    _set_stamp(msg.header, stamp_ns, frame_id)
    msg.info.resolution = float(grid.resolution)
    msg.info.width, msg.info.height = grid.width, grid.height
    x, y, yaw = grid.origin
    _set_xyz(msg.info.origin.position, (x, y, 0.0))
    _set_quat(msg.info.origin.orientation, (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))
    msg.data = array.array("b", np.ascontiguousarray(grid.data, dtype=np.int8).ravel().tobytes())
    return msg


def odom_msg(r: OdomRecord):
    from nav_msgs.msg import Odometry

    msg = Odometry()
    _set_stamp(msg.header, r.stamp_ns, r.frame_id)
    msg.child_frame_id = r.child_frame_id
    _set_xyz(msg.pose.pose.position, r.position)
    _set_quat(msg.pose.pose.orientation, r.orientation)
    msg.pose.covariance = array.array("d", np.asarray(r.pose_covariance, float).ravel())
    _set_xyz(msg.twist.twist.linear, r.linear_velocity)
    _set_xyz(msg.twist.twist.angular, r.angular_velocity)
    msg.twist.covariance = array.array("d", np.asarray(r.twist_covariance, float).ravel())
    return msg


def imu_msg(r: ImuRecord):
    from sensor_msgs.msg import Imu

    msg = Imu()
    _set_stamp(msg.header, r.stamp_ns, r.frame_id)
    _set_quat(msg.orientation, r.orientation if r.orientation is not None else (0.0, 0.0, 0.0, 1.0))
    ocov = np.asarray(r.orientation_covariance, float).ravel().copy()
    if r.orientation is None:
        ocov[0] = -1.0  # sensor_msgs/Imu: no orientation
    msg.orientation_covariance = array.array("d", ocov)
    _set_xyz(msg.angular_velocity, r.angular_velocity)
    msg.angular_velocity_covariance = array.array("d", np.asarray(r.angular_velocity_covariance, float).ravel())
    _set_xyz(msg.linear_acceleration, r.linear_acceleration)
    msg.linear_acceleration_covariance = array.array("d", np.asarray(r.linear_acceleration_covariance, float).ravel())
    return msg


def scan_msg(r: ScanRecord):
    from sensor_msgs.msg import LaserScan

    msg = LaserScan()
    _set_stamp(msg.header, r.stamp_ns, r.frame_id)
    msg.angle_min = float(r.angle_min)
    msg.angle_increment = float(r.angle_increment)
    msg.angle_max = float(r.angle_min + r.angle_increment * (len(r.ranges) - 1))
    msg.time_increment, msg.scan_time = float(r.time_increment), float(r.scan_time)
    msg.range_min, msg.range_max = float(r.range_min), float(r.range_max)
    msg.ranges = array.array("f", np.asarray(r.ranges, dtype=np.float32).tobytes())
    return msg


def record_msg(r):
    """The ROS message of a record (what a robot's drivers would publish)."""
    if isinstance(r, OdomRecord):
        return odom_msg(r)
    if isinstance(r, ImuRecord):
        return imu_msg(r)
    return scan_msg(r)


def pose_msg(stamp_ns: int, frame_id: str, pose: np.ndarray, covariance: np.ndarray | None):
    """geometry_msgs/PoseWithCovarianceStamped, as nav2_amcl's amcl_pose (zero covariance when
    the method has none)."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    msg = PoseWithCovarianceStamped()
    _set_stamp(msg.header, stamp_ns, frame_id)
    _set_xyz(msg.pose.pose.position, pose[:3, 3])
    _set_quat(msg.pose.pose.orientation, quat_from_matrix(pose))
    if covariance is not None:
        msg.pose.covariance = array.array("d", np.asarray(covariance, float).ravel())
    return msg


def transform_msg(stamp_ns: int, parent: str, child: str, T: np.ndarray):
    """geometry_msgs/TransformStamped of `child` in `parent` (4 x 4)."""
    from geometry_msgs.msg import TransformStamped

    msg = TransformStamped()
    _set_stamp(msg.header, stamp_ns, parent)
    msg.child_frame_id = child
    _set_xyz(msg.transform.translation, T[:3, 3])
    _set_quat(msg.transform.rotation, quat_from_matrix(T))
    return msg


def odom_from_transform_msg(tf) -> OdomRecord:
    """odom -> base on /tf as an OdomRecord: the pose only (zero twist, unknown covariance), as
    a robot that publishes no Odometry topic gives it. fg, mcl and odom use only odometry pose
    differences; ekf needs an odom0_config that fuses the pose (odom0_differential)."""
    t, q = tf.transform.translation, tf.transform.rotation
    return OdomRecord(
        stamp_ns=stamp_ns_of(tf.header.stamp), position=np.array([t.x, t.y, t.z], float),
        orientation=np.array([q.x, q.y, q.z, q.w], float), linear_velocity=np.zeros(3), angular_velocity=np.zeros(3),
        pose_covariance=np.zeros((6, 6)), twist_covariance=np.zeros((6, 6)),
        frame_id=tf.header.frame_id.lstrip("/"), child_frame_id=tf.child_frame_id.lstrip("/"),
    )


def matrix_from_transform_msg(tf) -> np.ndarray:
    t, q = tf.transform.translation, tf.transform.rotation
    return matrix_from_xyz_quat((t.x, t.y, t.z), (q.x, q.y, q.z, q.w))
