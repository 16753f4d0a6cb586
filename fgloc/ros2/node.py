"""`fgloc ros2`: a localization node that takes nav2_amcl's place.

Subscribes (names relative, so a namespace or remapping moves them as for amcl):
  scan_topic (scan, sensor_msgs/LaserScan), odom_topic (odom, nav_msgs/Odometry; with
  odom_from_tf, odom_frame_id -> base_frame_id on /tf instead, as amcl takes it),
  imu_topic (imu, sensor_msgs/Imu), map_topic (map, nav_msgs/OccupancyGrid, transient local
  as map_server publishes it), initialpose (geometry_msgs/PoseWithCovarianceStamped, RViz's
  "2D Pose Estimate"), /tf_static (sensor extrinsics: base_frame_id -> the scan / IMU frames).
Publishes:
  amcl_pose (PoseWithCovarianceStamped in global_frame_id; odom_frame_id for mapless methods;
  transient local, as amcl's), global_frame_id -> odom_frame_id on /tf (map-based methods,
  tf_broadcast; stamped scan time + transform_tolerance, as amcl does) and /diagnostics (the
  health status: OK / WARN / ERROR for ok / degraded / lost, with its reason).

Parameters by nav2_amcl's names where they mean the same: global_frame_id, odom_frame_id,
base_frame_id, scan_topic, map_topic, set_initial_pose, initial_pose.{x,y,yaw},
tf_broadcast, transform_tolerance, first_map_only. fgloc's own: method, mode, config (the
method's file, as `fgloc localize --config`), map_yaml (a map file instead of map_topic),
odom_topic, odom_from_tf, imu_topic, use_imu, pose_topic, global_localization, static_tf (list of
"PARENT CHILD X Y Z ROLL PITCH YAW"), reorder_s, wait_s.

Records go through fgloc.ros2.logic.LocalizerLogic: the same estimators, fed in the same order,
as `fgloc localize` on a recording of these topics.
"""

from __future__ import annotations

import logging
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from fgloc.errors import FglocError

__all__ = ["NodeSettings", "run_node"]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class NodeSettings:
    """Parameter defaults (the command line's options set them; --ros-args -p overrides)."""

    method: str = "fg"
    mode: str = "online"
    config: str = ""
    map_yaml: str = ""
    initial_pose: tuple[float, float, float] | None = None
    global_localization: bool = False
    static_tf: list[str] = field(default_factory=list)


def _import_rclpy():
    """rclpy, with the wheels' libraries on the loader path (re-executing this process once
    with them set when the loader could not find them)."""
    try:
        import rclpy  # noqa: F401
    except ImportError as err:
        if "cannot open shared object" in str(err) and not os.environ.get("FGLOC_ROS_REEXEC"):
            from fgloc.ros2.env import ros_environment

            env = ros_environment()
            env["FGLOC_ROS_REEXEC"] = "1"
            os.execve(sys.executable, sys.orig_argv, env)
        raise FglocError(f"ROS 2's Python client is not importable ({err}); install it with pip install 'fgloc[ros]'") from err
    import rclpy

    return rclpy


def run_node(settings: NodeSettings, ros_args: list[str] | None = None) -> int:
    rclpy = _import_rclpy()
    from rclpy.executors import ExternalShutdownException

    os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    rclpy.init(args=["fgloc"] + list(ros_args or []))
    node = None
    try:
        node = _make_node(settings)
        while rclpy.ok() and node.error is None:
            rclpy.spin_once(node, timeout_sec=0.1)
        if node.error is not None:
            raise FglocError(node.error)
        return 0
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if node is not None:
            node.stop()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def _make_node(settings: NodeSettings):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import OccupancyGrid as GridMsg
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, LaserScan

    from fgloc import api
    from fgloc.estimators import MethodOptions, method_module
    from fgloc.io.frames import StaticTransform, TransformTree
    from fgloc.ros2 import convert
    from fgloc.ros2.logic import LocalizerLogic

    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        TFMessage = None
    import rclpy.subscription

    WITH_INFO = hasattr(rclpy.subscription, "MessageInfo")  # callbacks may take (msg, info)

    # best effort takes any driver's publisher; 1000 deep holds 10 s of a 100 Hz IMU while a callback
    # is busy (building the estimator on the first messages computes the map's distance field)
    sensor_qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    static_qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

    class FglocNode(Node):
        def __init__(self) -> None:
            super().__init__("fgloc")
            p = self._declare_parameters()
            self.error: str | None = None
            self.p = p
            module = method_module(p["method"])
            grid = None
            if p["map_yaml"]:
                from fgloc.io.mapfile import read_map

                grid = read_map(p["map_yaml"])
            initial = None
            if p["set_initial_pose"]:
                initial = (p["initial_pose.x"], p["initial_pose.y"], p["initial_pose.yaw"])
            options = MethodOptions(initial_pose=initial, global_start=p["global_localization"], grid=grid, mode=p["mode"],
                                    deskew=p["deskew"])
            self.static_tfs: dict[tuple[str, str], StaticTransform] = {}
            self.param_tfs = [StaticTransform.from_words(words.split()) for words in p["static_tf"]]
            use_map = module.MAP != "none" and (grid is not None or bool(p["map_topic"]))
            self.logic = LocalizerLogic(
                p["method"], config=api.load_method_config(p["method"], p["config"] or None), options=options,
                use_map=use_map, use_imu=p["use_imu"], reorder_s=p["reorder_s"], wait_s=p["wait_s"],
                global_frame=p["global_frame_id"], odom_frame=p["odom_frame_id"], base_frame=p["base_frame_id"],
            )
            self._update_extrinsics()
            if self.logic.map_based and p["tf_broadcast"] and TFMessage is None:
                raise FglocError("tf2_msgs is not importable, so map -> odom cannot go on /tf: build it with "
                                 "`python -m fgloc.ros2.tf2_build`, or set tf_broadcast false")
            self.pose_pub = self.create_publisher(PoseWithCovarianceStamped, p["pose_topic"],
                                                  QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                                             durability=DurabilityPolicy.TRANSIENT_LOCAL))
            self.tf_pub = self.create_publisher(TFMessage, "/tf", 100) if TFMessage is not None and p["tf_broadcast"] else None
            self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
            self.create_subscription(LaserScan, p["scan_topic"], self._on(convert.scan_from_msg), sensor_qos)
            if p["odom_from_tf"]:  # no Odometry topic: odom_frame_id -> base_frame_id on /tf
                if TFMessage is None:
                    raise FglocError("odom_from_tf needs tf2_msgs: build it with `python -m fgloc.ros2.tf2_build`")
                on_tf = (lambda msg, info: self._on_tf(msg, info)) if WITH_INFO else (lambda msg: self._on_tf(msg))
                self.create_subscription(TFMessage, "/tf", on_tf, QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
            else:
                self.create_subscription(Odometry, p["odom_topic"], self._on(convert.odom_from_msg), sensor_qos)
            if p["use_imu"]:
                self.create_subscription(Imu, p["imu_topic"], self._on(convert.imu_from_msg), sensor_qos)
            if use_map and grid is None:
                self.create_subscription(GridMsg, p["map_topic"], self._on_map, latched)
            self.create_subscription(PoseWithCovarianceStamped, "initialpose", self._on_initial_pose, 10)
            if TFMessage is not None:
                self.create_subscription(TFMessage, "/tf_static", self._on_tf_static, static_qos)
            self.poses = 0
            self.last: tuple[str, str] = ("ok", "")
            # callbacks only stamp and queue; one worker thread runs the estimator and publishes,
            # so a slow update (the first one builds the map's distance field) never holds the
            # middleware's queues back, and reception times stay true
            self.inbox: queue.SimpleQueue = queue.SimpleQueue()
            self.worker = threading.Thread(target=self._work, name="fgloc-estimator", daemon=True)
            self.worker.start()
            self.create_timer(1.0, self._publish_diagnostics)
            self.get_logger().info(f"fgloc {p['method']} ({'map-based' if self.logic.map_based else 'mapless'}); "
                                   f"waiting for {self.logic.waiting_for() or 'nothing'}")

        def _declare_parameters(self) -> dict:
            defaults = {
                "method": settings.method, "mode": settings.mode, "config": settings.config, "map_yaml": settings.map_yaml,
                "global_frame_id": "map", "odom_frame_id": "odom", "base_frame_id": "base_link",
                "scan_topic": "scan", "odom_topic": "odom", "odom_from_tf": False, "imu_topic": "imu", "map_topic": "map", "pose_topic": "amcl_pose",
                "use_imu": True, "deskew": True, "set_initial_pose": settings.initial_pose is not None,
                "initial_pose.x": 0.0, "initial_pose.y": 0.0, "initial_pose.z": 0.0, "initial_pose.yaw": 0.0,
                "global_localization": settings.global_localization, "tf_broadcast": True, "transform_tolerance": 1.0,
                "first_map_only": False, "static_tf": list(settings.static_tf) or [""], "reorder_s": 0.1, "wait_s": 1.0,
            }
            if settings.initial_pose is not None:
                defaults.update(zip(("initial_pose.x", "initial_pose.y", "initial_pose.yaw"), map(float, settings.initial_pose)))
            values = {}
            for name, default in defaults.items():
                values[name] = self.declare_parameter(name, default).value
            values["static_tf"] = [w for w in values["static_tf"] if w.strip()]
            return values

        # ------------------------------------------------------------ inputs
        def _on(self, to_record):
            """A subscription callback. The reception time orders streams (see logic.py): the
            middleware's (rclpy >= Iron passes MessageInfo), else the time the callback runs."""

            def handle_info(msg, info) -> None:
                received = info["received_timestamp"] / 1e9
                self.inbox.put(lambda: self.logic.push(to_record(msg), received, time.time()))

            def handle(msg) -> None:
                received = time.time()
                self.inbox.put(lambda: self.logic.push(to_record(msg), received, time.time()))

            return handle_info if WITH_INFO else handle

        def _on_tf(self, msg, info=None) -> None:
            odom, base = self.p["odom_frame_id"], self.p["base_frame_id"]
            for tf in msg.transforms:
                if tf.header.frame_id.lstrip("/") == odom and tf.child_frame_id.lstrip("/") == base:
                    received = info["received_timestamp"] / 1e9 if info is not None else time.time()
                    self.inbox.put(lambda tf=tf, received=received: self.logic.push(
                        convert.odom_from_transform_msg(tf), received, time.time()))

        def _on_map(self, msg) -> None:
            self.inbox.put(lambda: self._set_map(msg))

        def _set_map(self, msg) -> None:
            if self.p["first_map_only"] and self.logic.options.grid is not None:
                return
            try:
                self.logic.set_map(convert.grid_from_msg(msg))
            except ValueError as err:
                self.get_logger().error(f"{self.p['map_topic']}: {err}; map ignored")
                return
            self.get_logger().info(f"map {msg.info.width} x {msg.info.height} cells at {msg.info.resolution:g} m")

        def _on_initial_pose(self, msg) -> None:
            self.inbox.put(lambda: self._set_initial_pose(msg))

        def _set_initial_pose(self, msg) -> None:
            x, y, yaw = convert.planar_from_pose_msg(msg.pose.pose)
            self.logic.set_initial_pose((x, y, yaw))
            self.get_logger().info(f"initial pose {x:.3f} {y:.3f} {np.degrees(yaw):.1f} deg")

        def _on_tf_static(self, msg) -> None:
            self.inbox.put(lambda: self._set_tf_static(msg))

        def _set_tf_static(self, msg) -> None:
            for tf in msg.transforms:
                T = convert.matrix_from_transform_msg(tf)
                if np.all(np.isfinite(T)):
                    parent, child = tf.header.frame_id.lstrip("/"), tf.child_frame_id.lstrip("/")
                    self.static_tfs[(parent, child)] = StaticTransform(parent, child, T)
            self._update_extrinsics()

        def _update_extrinsics(self) -> None:
            """base -> sensor frames from /tf_static, the static_tf parameter winning."""
            tree = TransformTree()
            for tf in [*self.static_tfs.values(), *self.param_tfs]:
                tree.add(tf)
            base = self.p["base_frame_id"]
            frames = {f for tf in [*self.static_tfs.values(), *self.param_tfs] for f in (tf.parent, tf.child)}
            for frame in frames - {base}:
                T = tree.lookup(base, frame)
                if T is not None:
                    self.logic.extrinsics[frame] = T

        # ------------------------------------------------------------ outputs
        def _work(self) -> None:
            """The worker: queued steps in arrival order; everything queued is released when
            nothing has arrived for reorder_s."""
            while True:
                try:
                    step = self.inbox.get(timeout=max(self.p["reorder_s"], 0.01))
                except queue.Empty:
                    if self.logic.pending:
                        self._publish(self.logic.flush)
                    continue
                if step is None:
                    return
                self._publish(step)

        def stop(self) -> None:
            self.inbox.put(None)
            self.worker.join(timeout=10)

        def _publish(self, step) -> None:
            if self.error is not None:
                return
            try:
                outputs = step() or []
            except FglocError as err:  # bad input the method cannot run on: say so, and stop
                self.error = str(err)
                self.get_logger().error(self.error)
                self._publish_diagnostics()
                return
            for out in outputs:
                self.poses += 1
                self.pose_pub.publish(convert.pose_msg(out.stamp_ns, out.frame_id, out.pose, out.covariance))
                if self.tf_pub is not None and out.map_to_odom is not None:
                    stamp = out.stamp_ns + int(self.p["transform_tolerance"] * 1e9)
                    tf = convert.transform_msg(stamp, self.p["global_frame_id"], self.p["odom_frame_id"], out.map_to_odom)
                    self.tf_pub.publish(TFMessage(transforms=[tf]))
                if (out.status, out.reason) != self.last:
                    self.last = (out.status, out.reason)
                    self._publish_diagnostics()

        def _publish_diagnostics(self) -> None:
            status = DiagnosticStatus()
            status.name = f"fgloc: {self.p['method']} localization"
            status.hardware_id = self.get_name()
            waiting = self.logic.waiting_for()
            if self.error is not None:
                level, message = 2, f"error: {self.error}"
            elif waiting:
                level, message = 1, f"waiting for {waiting}"
            else:
                level = convert.DIAGNOSTIC_LEVEL.get(self.last[0], 1)
                message = self.last[0] + (f": {self.last[1]}" if self.last[1] else "")
            status.level = bytes([level])
            status.message = message
            status.values = [KeyValue(key=k, value=str(v)) for k, v in (
                ("poses", self.poses), ("late_messages", self.logic.late), ("invalid_messages", self.logic.invalid),
                ("queued", self.logic.pending), ("frame", self.logic.frame_id))]
            msg = DiagnosticArray()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.status = [status]
            self.diag_pub.publish(msg)

    return FglocNode()
