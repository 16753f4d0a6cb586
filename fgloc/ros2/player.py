"""Play a recording onto ROS 2 topics at its recorded rate and record what a localization node
answers: the other side of `make ros-test`, and a way to try `fgloc ros2` without a robot.

Publishes /tf_static (the recording's extrinsics), the map (transient local, as map_server)
and /initialpose, waits until a node subscribes to the scan topic, then every odometry, IMU and
scan message at (stamp - first stamp) / rate after the start. Meanwhile it records every
amcl_pose, /tf and /diagnostics message with its arrival time (time.time(), the same clock
for every process of the machine), and writes them with the scan publish times as JSON.

    python -m fgloc.ros2.player BAG --map MAP.yaml --initial-pose X Y YAW --duration 40 --out answers.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path

__all__ = ["play"]


def play(sensor_log, *, grid=None, initial_pose=None, rate: float = 1.0, linger_s: float = 3.0,
         connect_timeout_s: float = 30.0, pose_topic: str = "amcl_pose", odom_as_tf: bool = False) -> dict:
    """Publish `sensor_log` and record the answers (see the module docstring). `odom_as_tf`:
    the odometry as odom -> base on /tf instead of on the odom topic."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import OccupancyGrid as GridMsg
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, LaserScan
    from tf2_msgs.msg import TFMessage

    from fgloc.ros2 import convert
    from fgloc.types import ImuRecord, OdomRecord, ScanRecord

    KIND = {OdomRecord: "odom", ImuRecord: "imu", ScanRecord: "scan"}

    rclpy.init()
    node = rclpy.create_node("fgloc_player")
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pubs = {OdomRecord: node.create_publisher(Odometry, "odom", reliable),
            ImuRecord: node.create_publisher(Imu, "imu", reliable),
            ScanRecord: node.create_publisher(LaserScan, "scan", reliable)}
    answers: dict[str, list] = {"poses": [], "tf": [], "diagnostics": []}

    def on_pose(msg) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        answers["poses"].append([time.time(), convert.stamp_ns_of(msg.header.stamp), msg.header.frame_id,
                                 [p.x, p.y, p.z, q.x, q.y, q.z, q.w], list(msg.pose.covariance)])

    def on_tf(msg) -> None:
        for tf in msg.transforms:
            t, q = tf.transform.translation, tf.transform.rotation
            answers["tf"].append([time.time(), convert.stamp_ns_of(tf.header.stamp), tf.header.frame_id, tf.child_frame_id,
                                  [t.x, t.y, t.z, q.x, q.y, q.z, q.w]])

    def on_diag(msg) -> None:
        for s in msg.status:
            answers["diagnostics"].append([time.time(), s.name, int(s.level[0]) if isinstance(s.level, bytes) else int(s.level),
                                           s.message, {kv.key: kv.value for kv in s.values}])

    node.create_subscription(PoseWithCovarianceStamped, pose_topic, on_pose, QoSProfile(
        depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    node.create_subscription(TFMessage, "/tf", on_tf, reliable)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, reliable)
    static = node.create_publisher(TFMessage, "/tf_static", QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    records = list(sensor_log.records())
    first = records[0].stamp_ns
    static.publish(TFMessage(transforms=[convert.transform_msg(first, sensor_log.base_frame, frame, T)
                                         for frame, T in sensor_log.extrinsics.items()]))
    if grid is not None:
        map_pub = node.create_publisher(GridMsg, "map", latched)
        map_pub.publish(convert.grid_msg(grid, stamp_ns=first))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    deadline = time.monotonic() + connect_timeout_s
    tf_pub = node.create_publisher(TFMessage, "/tf", reliable)
    odom_pub = tf_pub if odom_as_tf else pubs[OdomRecord]
    # the player's own /tf subscriber counts too
    while pubs[ScanRecord].get_subscription_count() == 0 or odom_pub.get_subscription_count() < 1 + odom_as_tf:
        if time.monotonic() > deadline:
            raise TimeoutError(f"no subscriber on scan / odom within {connect_timeout_s:g} s")
        time.sleep(0.05)
    if initial_pose is not None:
        init_pub = node.create_publisher(PoseWithCovarianceStamped, "initialpose", 10)
        while init_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        x, y, yaw = initial_pose
        init = PoseWithCovarianceStamped()
        init.header.frame_id = "map"
        init.pose.pose.position.x, init.pose.pose.position.y = float(x), float(y)
        init.pose.pose.orientation.z, init.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        init_pub.publish(init)
    time.sleep(1.0)  # map, transforms and initial pose delivered before the data
    def message(r):
        if odom_as_tf and isinstance(r, OdomRecord):
            T = r.matrix
            return TFMessage(transforms=[convert.transform_msg(r.stamp_ns, r.frame_id, r.child_frame_id, T)])
        return convert.record_msg(r)

    if odom_as_tf:
        pubs[OdomRecord] = tf_pub
    messages = [(r, message(r)) for r in records]  # converted ahead: the schedule is kept
    published: list[list] = []
    start = time.monotonic()
    for r, msg in messages:
        due = start + (r.stamp_ns - first) / 1e9 / rate
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        pubs[type(r)].publish(msg)
        published.append([r.stamp_ns, KIND[type(r)], time.time()])
    time.sleep(linger_s)
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    return {"scans": [[stamp, t] for stamp, kind, t in published if kind == "scan"], "published": published, "behind_ms": max(0.0, (time.monotonic() - start - linger_s) * 1e3
                                                 - (records[-1].stamp_ns - first) / 1e6 / rate), **answers}


def main(argv: list[str] | None = None) -> int:
    from fgloc import api
    from fgloc.io.mapfile import read_map

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bag")
    ap.add_argument("--map", default=None)
    ap.add_argument("--initial-pose", type=float, nargs=3, default=None, metavar=("X", "Y", "YAW"))
    ap.add_argument("--duration", type=float, default=None, help="play only the first S seconds")
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--odom-as-tf", action="store_true", help="odometry as odom -> base on /tf, not on /odom")
    ap.add_argument("--out", required=True, help="JSON of the scans' publish times and the answers")
    args = ap.parse_args(argv)
    sensor_log = api.load_sensor_log(args.bag)
    if args.duration is not None:
        sensor_log = trim(sensor_log, args.duration)
    grid = read_map(args.map) if args.map else None
    doc = play(sensor_log, grid=grid, initial_pose=args.initial_pose, rate=args.rate, odom_as_tf=args.odom_as_tf)
    Path(args.out).write_text(json.dumps(doc))
    print(f"played {len(doc['scans'])} scans; {len(doc['poses'])} poses, {len(doc['tf'])} transforms answered")
    return 0


def trim(sensor_log, duration_s: float):
    """The first `duration_s` of a SensorLog (every stream cut at the same stamp)."""
    import dataclasses

    first = min(r[0].stamp_ns for r in (sensor_log.odom, sensor_log.imu, sensor_log.scans) if r)
    end = first + int(duration_s * 1e9)
    return dataclasses.replace(sensor_log, odom=[r for r in sensor_log.odom if r.stamp_ns <= end],
                               imu=[r for r in sensor_log.imu if r.stamp_ns <= end],
                               scans=[r for r in sensor_log.scans if r.stamp_ns <= end])


if __name__ == "__main__":
    sys.exit(main())
