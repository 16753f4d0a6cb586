#!/usr/bin/env python3
"""A thin ROS 2 node around fgloc's streaming API.

Subscribes /scan (sensor_msgs/LaserScan), /odom (nav_msgs/Odometry), /imu (sensor_msgs/Imu);
publishes the pose as geometry_msgs/PoseWithCovarianceStamped on /fgloc/pose (frame `map` for
map-based methods, `odom` for mapless ones) and, for map-based methods, the map -> odom
transform on /tf (as AMCL does: map->odom = map->base (estimate) * inverse(odom->base at the
same stamp)).

Run (ROS 2 Humble or later, fgloc installed in the Python that runs rclpy):

    source /opt/ros/humble/setup.bash
    pip install fgloc            # into the same interpreter as rclpy
    python3 scripts/ros2_node.py --method fg --map office.yaml --initial-pose 1.5 5.25 0
    python3 scripts/ros2_node.py --method ekf                      # mapless
    python3 scripts/ros2_node.py --method mcl --map office.yaml --initial-pose 0 0 0 \
        --config nav2_amcl.yaml --scan-topic /scan --odom-topic /odom --imu-topic /imu

Sensor extrinsics: give each sensor frame as --static-tf PARENT CHILD X Y Z ROLL PITCH YAW
(the same words as `fgloc localize`); frames equal to base_link need none. Messages are fed in
stamp order through a short reorder buffer (--reorder-s, default 0.1 s). The estimator is
built when the first message of each subscribed kind has arrived (or after 1 s of data
without one: that sensor is taken as absent; odometry, and scans for the map-based methods,
are always needed), so it sees the same sensor set as `fgloc localize` on a bag. Limitation: mcl with `odom_source: ekf` (the paper's variant, the default)
precomputes its motion input from the whole log; live, use `odom_source: odom` in its config.

The logic (message -> record -> estimator -> pose + map->odom) is `LocalizerLogic`, a plain
class without ROS; rclpy is imported only in `main()`.
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import sys
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from fgloc.estimators import Estimate, MethodOptions, OdometryBuffer, method_module
from fgloc.io.frames import StaticTransform
from fgloc.io.rosbag import imu_from_msg, odom_from_msg, scan_from_msg
from fgloc.types import ImuRecord, OdomRecord, Record, ScanRecord, SensorLog


KIND_RANK = {OdomRecord: 0, ImuRecord: 1, ScanRecord: 2}


@dataclass(frozen=True, slots=True)
class PoseOutput:
    """What the node publishes for one estimate."""

    stamp_ns: int
    frame_id: str  # "map" or "odom"
    pose: np.ndarray  # 4 x 4 of base_link in frame_id
    covariance: np.ndarray | None  # 6 x 6 (x y z roll pitch yaw)
    map_to_odom: np.ndarray | None  # 4 x 4, map-based methods only


class LocalizerLogic:
    """Messages in, poses out, through fgloc's streaming API (no ROS inside).

    `on_scan` / `on_odom` / `on_imu` take deserialized messages (rclpy's, or anything with the
    same attribute names) and return the PoseOutputs they completed; `finish()` flushes."""

    def __init__(
        self,
        method: str,
        *,
        config: Any = None,
        options: MethodOptions | None = None,
        extrinsics: dict[str, np.ndarray] | None = None,
        reorder_s: float = 0.0,
        use_imu: bool = True,
        use_scan: bool = True,
        wait_s: float = 1.0,
    ) -> None:
        self.module = method_module(method)
        self.method = method
        if config is None:
            from fgloc.method_config import default_method_config

            config = default_method_config(method)
        self.config = config
        self.options = options or MethodOptions()
        self.extrinsics = dict(extrinsics or {})
        self.use_imu = use_imu
        self.use_scan = use_scan
        self.wait_ns = int(wait_s * 1e9)
        self.map_based = self.module.MAP != "none" and self.options.grid is not None
        self.frame_id = "map" if self.map_based else "odom"
        self.reorder_ns = int(reorder_s * 1e9)
        self.estimator = None
        self._queue: list[tuple[int, int, int, Record]] = []  # (stamp, kind rank, arrival order, record)
        self._order = itertools.count()
        self._early: list[Record] = []  # records before the estimator is built
        self._odom = OdometryBuffer()
        self._newest = -1

    # ---------------------------------------------------------------- message callbacks
    def on_scan(self, msg) -> list[PoseOutput]:
        return self.push(scan_from_msg(msg))

    def on_odom(self, msg) -> list[PoseOutput]:
        return self.push(odom_from_msg(msg))

    def on_imu(self, msg) -> list[PoseOutput]:
        return self.push(imu_from_msg(msg)) if self.use_imu else []

    # ---------------------------------------------------------------- record flow
    def push(self, record: Record) -> list[PoseOutput]:
        """Queue a record; release (in stamp order) those older than the reorder window."""
        # equal stamps: odometry before IMU before scans, as SensorLog.records() orders them
        heapq.heappush(self._queue, (record.stamp_ns, KIND_RANK[type(record)], next(self._order), record))
        self._newest = max(self._newest, record.stamp_ns)
        out = []
        while self._queue and self._queue[0][0] <= self._newest - self.reorder_ns:
            out += self._release(heapq.heappop(self._queue)[3])
        return out

    def finish(self) -> list[PoseOutput]:
        out = []
        while self._queue:
            out += self._release(heapq.heappop(self._queue)[3])
        if self.estimator is None and self._early:
            self._build()
            for record in self._early:
                out += self._feed(record)
            self._early.clear()
        if self.estimator is not None:
            out += [self._output(e) for e in self.estimator.finish()]
        return out

    def _ready(self) -> bool:
        """Build when every needed kind has arrived, and every subscribed one too (or
        `wait_s` of data has passed without it: that sensor is absent)."""
        kinds = {"odom": OdomRecord, "imu": ImuRecord, "scan": ScanRecord}
        need = {kinds[k] for k in self.module.REQUIRES} | ({ScanRecord} if self.map_based else set())
        wanted = need | {OdomRecord} | ({ScanRecord} if self.use_scan else set()) | ({ImuRecord} if self.use_imu else set())
        have = {type(r) for r in self._early}
        if not need <= have:
            return False
        waited = self._early[-1].stamp_ns - self._early[0].stamp_ns >= self.wait_ns
        return wanted <= have or waited

    def _build(self) -> None:
        first = {kind: [r for r in self._early if isinstance(r, kind)][:1] for kind in (OdomRecord, ImuRecord, ScanRecord)}
        sensor_log = SensorLog(source="ros2", odom=first[OdomRecord], imu=first[ImuRecord], scans=first[ScanRecord],
                               extrinsics=self.extrinsics)
        self.estimator = self.module.build(sensor_log, self.config, self.options)

    def _release(self, record: Record) -> list[PoseOutput]:
        if self.estimator is None:
            self._early.append(record)
            if not self._ready():
                return []
            self._build()
            out = []
            for r in self._early:
                out += self._feed(r)
            self._early.clear()
            return out
        return self._feed(record)

    def _feed(self, record: Record) -> list[PoseOutput]:
        if isinstance(record, OdomRecord):
            self._odom.add(record.stamp_ns, record.position, record.orientation)
        if not self.estimator.uses(record):
            return []
        return [self._output(e) for e in self.estimator.feed(record)]

    def _output(self, estimate: Estimate) -> PoseOutput:
        map_to_odom = None
        if self.map_based and len(self._odom):
            map_to_odom = estimate.pose @ np.linalg.inv(self._odom.pose_at(estimate.stamp_ns))
        return PoseOutput(estimate.stamp_ns, self.frame_id, estimate.pose, estimate.covariance, map_to_odom)


# ---------------------------------------------------------------- ROS 2 plumbing (rclpy only here)
def _parse(argv: list[str]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description="fgloc ROS 2 localization node")
    ap.add_argument("--method", default="fg")
    ap.add_argument("--mode", choices=("online", "batch"), default="online")
    ap.add_argument("--map", dest="map_yaml", default=None)
    ap.add_argument("--initial-pose", type=float, nargs=3, default=None, metavar=("X", "Y", "YAW"))
    ap.add_argument("--global", dest="global_start", action="store_true")
    ap.add_argument("--config", default=None)
    ap.add_argument("--static-tf", nargs=8, action="append", default=[], metavar="W")
    ap.add_argument("--scan-topic", default="/scan")
    ap.add_argument("--odom-topic", default="/odom")
    ap.add_argument("--imu-topic", default="/imu")
    ap.add_argument("--pose-topic", default="/fgloc/pose")
    ap.add_argument("--reorder-s", type=float, default=0.1)
    ap.add_argument("--no-imu", action="store_true")
    return ap.parse_args(argv)


def make_logic(args: argparse.Namespace) -> LocalizerLogic:
    from fgloc import api

    grid = None
    if args.map_yaml:
        from fgloc.io.mapfile import read_map

        grid = read_map(args.map_yaml)
    extrinsics = {}
    for words in args.static_tf:
        tf = StaticTransform.from_words(words)
        extrinsics[tf.child] = tf.matrix
    options = MethodOptions(initial_pose=None if args.initial_pose is None else tuple(args.initial_pose),
                            global_start=args.global_start, grid=grid, mode=args.mode)
    return LocalizerLogic(args.method, config=api.load_method_config(args.method, args.config), options=options,
                          extrinsics=extrinsics, reorder_s=args.reorder_s, use_imu=not args.no_imu)


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Imu, LaserScan
    from tf2_ros import TransformBroadcaster

    from fgloc.types import quat_from_matrix

    args = _parse(sys.argv[1:] if argv is None else argv)
    logic = make_logic(args)
    rclpy.init()

    class FglocNode(Node):
        def __init__(self) -> None:
            super().__init__("fgloc")
            self.pose_pub = self.create_publisher(PoseWithCovarianceStamped, args.pose_topic, 10)
            self.tf = TransformBroadcaster(self)
            self.create_subscription(LaserScan, args.scan_topic, self._wrap(logic.on_scan), qos_profile_sensor_data)
            self.create_subscription(Odometry, args.odom_topic, self._wrap(logic.on_odom), 50)
            if not args.no_imu:
                self.create_subscription(Imu, args.imu_topic, self._wrap(logic.on_imu), qos_profile_sensor_data)

        def _wrap(self, callback: Callable) -> Callable:
            def handle(msg) -> None:
                for out in callback(msg):
                    self.publish(out)

            return handle

        def publish(self, out: PoseOutput) -> None:
            sec, nsec = divmod(out.stamp_ns, 1_000_000_000)
            msg = PoseWithCovarianceStamped()
            msg.header.stamp.sec, msg.header.stamp.nanosec = int(sec), int(nsec)
            msg.header.frame_id = out.frame_id
            q = quat_from_matrix(out.pose)
            p = msg.pose.pose
            p.position.x, p.position.y, p.position.z = (float(v) for v in out.pose[:3, 3])
            p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(v) for v in q)
            if out.covariance is not None:
                msg.pose.covariance = [float(v) for v in np.asarray(out.covariance).ravel()]
            self.pose_pub.publish(msg)
            if out.map_to_odom is not None:
                tf = TransformStamped()
                tf.header = msg.header
                tf.header.frame_id, tf.child_frame_id = "map", "odom"
                t, q = out.map_to_odom[:3, 3], quat_from_matrix(out.map_to_odom)
                tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z = (float(v) for v in t)
                (tf.transform.rotation.x, tf.transform.rotation.y, tf.transform.rotation.z,
                 tf.transform.rotation.w) = (float(v) for v in q)
                self.tf.sendTransform(tf)

    node = FglocNode()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        for out in logic.finish():
            node.publish(out)
        node.destroy_node()
        rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
