"""Small ROS1 bag writer for tests: arbitrary topics, stamps, order and faults."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

TS = get_typestore(Stores.ROS1_NOETIC)
TS.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
T = TS.types
S = 1_000_000_000


def header(stamp_ns: int, frame: str):
    sec, nsec = divmod(int(stamp_ns), S)
    return T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame)


def vec(x=0.0, y=0.0, z=0.0):
    return T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def quat_yaw(yaw: float):
    return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2)))


def odometry(stamp_ns: int, x: float, y: float, yaw: float, *, child="base_link"):
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0), orientation=quat_yaw(yaw))
    return T["nav_msgs/msg/Odometry"](
        header=header(stamp_ns, "odom"),
        child_frame_id=child,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](linear=vec(), angular=vec()), covariance=np.zeros(36)),
    )


def scan(stamp_ns: int, ranges, *, frame="laser", range_min=0.1, range_max=10.0):
    ranges = np.asarray(ranges, dtype=np.float32)
    n = len(ranges)
    return T["sensor_msgs/msg/LaserScan"](
        header=header(stamp_ns, frame), angle_min=-np.pi / 2, angle_max=np.pi / 2,
        angle_increment=np.pi / max(n - 1, 1), time_increment=0.0, scan_time=0.0,
        range_min=range_min, range_max=range_max, ranges=ranges, intensities=np.zeros(0, dtype=np.float32),
    )


def transforms(stamp_ns: int, *edges):
    """edges: (parent, child, x, y, yaw)."""
    out = []
    for parent, child, x, y, yaw in edges:
        tf = T["geometry_msgs/msg/Transform"](translation=vec(x, y, 0.0), rotation=quat_yaw(yaw))
        out.append(T["geometry_msgs/msg/TransformStamped"](header=header(stamp_ns, parent), child_frame_id=child, transform=tf))
    return T["tf2_msgs/msg/TFMessage"](transforms=out)


def write_ros1(path: Path, messages) -> Path:
    """messages: (topic, msgtype, bag_time_ns, message), written in the given order."""
    path = Path(path)
    writer = Writer(path)
    writer.open()
    conns = {}
    try:
        for topic, msgtype, t, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=TS)
            writer.write(conns[topic], int(t), TS.serialize_ros1(msg, msgtype))
    finally:
        writer.close()
    return path


def simple_log(n: int = 20, *, t0: int = 1_000 * S, dt: int = S // 10, scan_topic="/scan", laser_yaw=0.0, tf_static=True):
    """A robot driving along x at 0.1 m per step, a 5-beam scan per step, laser on tf_static."""
    msgs = []
    if tf_static:
        msgs.append(("/tf_static", "tf2_msgs/msg/TFMessage", t0, transforms(t0, ("base_link", "laser", 0.1, 0.0, laser_yaw))))
    for i in range(n):
        t = t0 + i * dt
        msgs.append(("/odom", "nav_msgs/msg/Odometry", t, odometry(t, 0.1 * i, 0.0, 0.0)))
        msgs.append((scan_topic, "sensor_msgs/msg/LaserScan", t + dt // 2, scan(t + dt // 2, [1.0, 2.0, 3.0, 2.0, 1.0])))
    return msgs
