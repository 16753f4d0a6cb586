"""fgloc.ros2 without ROS (runs in `make test`, rclpy or not): the node's logic on records
(start conditions, late messages, a new initial pose), message conversion on fake messages,
the environment the wheels need, and `fgloc ros2`'s refusals before rclpy is imported.
The node itself on real middleware: tests/test_ros2.py (`make ros-test`)."""

from __future__ import annotations

import math
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import REPO, run_cli
from fgloc import api
from fgloc.estimators import MethodOptions
from fgloc.method_config import default_method_config
from fgloc.types import SensorLog


@pytest.fixture(scope="module")
def run():
    from fgloc.sim import get_world, simulate_records, world_map

    sim = simulate_records(world="office", route="calib-1m", seed=9)
    return sim, world_map(get_world("office"))


def _log(sim) -> SensorLog:
    return SensorLog(source="sim", odom=sim.odom, imu=sim.imu, scans=sim.scans, extrinsics=sim.extrinsics)


def test_map_based_node_waits_for_map_and_initial_pose(run):
    from fgloc.ros2.logic import LocalizerLogic

    sim, grid = run
    logic = LocalizerLogic("fg", options=MethodOptions(mode="online"), use_map=True, extrinsics=sim.extrinsics)
    assert logic.map_based and logic.frame_id == "map"
    assert logic.waiting_for() == "a map, an initial pose, odom messages, scan messages"
    records = list(_log(sim).records())
    out = []
    for r in records[:40]:  # data before the map: kept, nothing localized
        out += logic.push(r)
    assert out == [] and "a map" in logic.waiting_for()
    logic.set_map(grid)
    logic.set_initial_pose(tuple(sim.truth["start_pose_map"]))
    for r in records[40:]:
        out += logic.push(r)
    out += logic.finish()
    # kept records fed once the estimator could start: the same poses as localize from the start
    expected = api.localize(_log(sim), "fg", options=MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=grid,
                                                                    mode="online")).trajectory
    assert [o.stamp_ns for o in out] == expected.stamps_ns.tolist()
    assert np.allclose(np.stack([o.pose for o in out]), expected.poses, atol=1e-9)
    assert {o.status for o in out} == {"ok"}


def test_missing_extrinsic_is_waited_for_then_named(run):
    from fgloc.ros2.logic import LocalizerLogic

    sim, _ = run
    logic = LocalizerLogic("ekf", options=MethodOptions(), wait_s=1.0)
    for r in list(_log(sim).records())[:30]:
        logic.push(r)
    assert "the transform base_link -> imu_link" in logic.waiting_for()
    logic.extrinsics.update(sim.extrinsics)  # /tf_static arrives
    out = []
    for r in list(_log(sim).records())[30:]:
        out += logic.push(r)
    assert logic.estimator is not None and len(out) > 0


def test_a_busy_spell_worked_off_topic_by_topic_keeps_the_order(run):
    """After a 2 s stall the middleware hands the queued messages over one per topic in turn
    (the scan stream's stamps run ahead of the IMU's): none is late, the poses are localize's.
    A stream that stops while messages come as they are received holds nothing back."""
    from fgloc.ros2.logic import LocalizerLogic
    from fgloc.types import ImuRecord, OdomRecord, ScanRecord

    sim, grid = run
    start = tuple(sim.truth["start_pose_map"])
    options = MethodOptions(initial_pose=start, grid=grid, mode="online")
    records = list(_log(sim).records())
    t0 = records[0].stamp_ns
    stall = [r for r in records if 2e9 <= r.stamp_ns - t0 < 4e9]
    by_kind = {k: [r for r in stall if isinstance(r, k)] for k in (OdomRecord, ImuRecord, ScanRecord)}
    turns = []
    while any(by_kind.values()):
        for queue in by_kind.values():
            if queue:
                turns.append(queue.pop(0))
    handled_at = (stall[-1].stamp_ns / 1e9) + 0.5  # all handled after the stall
    logic = LocalizerLogic("fg", options=options, extrinsics=sim.extrinsics)
    out = []
    for r in [r for r in records if r.stamp_ns - t0 < 2e9]:
        out += logic.push(r)
    for r in turns:
        out += logic.push(r, r.stamp_ns / 1e9, handled_at)
    for r in [r for r in records if r.stamp_ns - t0 >= 4e9]:
        out += logic.push(r)
    out += logic.finish()
    expected = api.localize(_log(sim), "fg", options=options).trajectory
    assert logic.late == 0 and [o.stamp_ns for o in out] == expected.stamps_ns.tolist()
    assert np.allclose(np.stack([o.pose for o in out]), expected.poses, atol=1e-9)
    # the lidar stops: odometry and IMU go on being released, not queued until a flush
    logic = LocalizerLogic("ekf", options=MethodOptions(), extrinsics=sim.extrinsics)
    cut = records[0].stamp_ns + 3e9
    for r in records:
        if not (isinstance(r, ScanRecord) and r.stamp_ns > cut):
            logic.push(r)
    assert logic.pending < 40  # 0.3 s of 120 Hz of messages at most
    assert logic.late == 0


def test_late_and_repeated_messages_are_dropped_and_counted(run):
    from fgloc.ros2.logic import LocalizerLogic

    sim, _ = run
    logic = LocalizerLogic("odom", options=MethodOptions(), use_imu=False, use_scan=False)
    odom = sim.odom[:50]
    out = []
    for r in odom[:30]:
        out += logic.push(r)
    out += logic.push(odom[29])  # the same message again
    out += logic.push(odom[5])  # long after newer ones were fed
    bad = odom[30].__class__(**{**{k: getattr(odom[30], k) for k in odom[30].__slots__}, "position": np.array([np.nan, 0, 0])})
    out += logic.push(bad)
    for r in odom[31:]:
        out += logic.push(r)
    out += logic.finish()
    assert logic.late == 2 and logic.invalid == 1
    assert len(out) == 49 and [o.stamp_ns for o in out] == [r.stamp_ns for r in odom if r is not odom[30]]


def test_new_initial_pose_restarts_from_there(run):
    """As amcl on /initialpose: the estimator starts again at the given pose (dead reckoning
    here, whose output then is exactly that pose carried on by the odometry)."""
    from fgloc.ros2.logic import LocalizerLogic

    sim, _ = run
    logic = LocalizerLogic("odom", options=MethodOptions(initial_pose=(0.0, 0.0, 0.0)), use_imu=False)
    records = list(_log(sim).records())
    half = len(records) // 2
    before = []
    for r in records[:half]:
        before += logic.push(r)
    first = logic.estimator
    logic.set_initial_pose((5.0, -2.0, math.pi / 2))
    after = []
    for r in records[half:]:
        after += logic.push(r)
    after += logic.finish()
    assert logic.estimator is not first and before and after
    assert len(before) + len(after) == len(sim.scans)
    x, y = after[0].pose[0, 3], after[0].pose[1, 3]
    assert math.hypot(x - 5.0, y + 2.0) < 0.05  # at the new pose (moved on by < 0.1 s of driving)
    assert math.hypot(before[-1].pose[0, 3] - 5.0, before[-1].pose[1, 3] + 2.0) > 4.0


def _pose(x, y, yaw):
    return SimpleNamespace(position=SimpleNamespace(x=x, y=y, z=0.0),
                           orientation=SimpleNamespace(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def test_map_message_to_grid(run):
    from fgloc.ros2.convert import grid_from_msg, planar_from_pose_msg

    _, grid = run
    x0, y0, _ = grid.origin
    msg = SimpleNamespace(info=SimpleNamespace(width=grid.width, height=grid.height, resolution=grid.resolution,
                                               origin=_pose(x0, y0, 0.0)), data=grid.data.ravel().tolist())
    back = grid_from_msg(msg)
    assert np.array_equal(back.data, grid.data) and back.resolution == grid.resolution
    assert np.allclose(back.origin, grid.origin)
    assert np.allclose(planar_from_pose_msg(_pose(1.0, 2.0, -2.5)), (1.0, 2.0, -2.5))
    msg.data = msg.data[:-1]
    with pytest.raises(ValueError, match="carries"):
        grid_from_msg(msg)


def test_odometry_from_a_transform():
    from fgloc.ros2.convert import odom_from_transform_msg

    yaw = 0.7
    tf = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=12, nanosec=345), frame_id="/odom"),
                         child_frame_id="base_link",
                         transform=SimpleNamespace(translation=SimpleNamespace(x=1.5, y=-2.0, z=0.0),
                                                   rotation=SimpleNamespace(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))))
    r = odom_from_transform_msg(tf)
    assert r.stamp_ns == 12_000_000_345 and (r.frame_id, r.child_frame_id) == ("odom", "base_link")
    assert np.allclose(r.planar, (1.5, -2.0, yaw)) and not r.has_twist


def test_ros_environment():
    from fgloc.ros2.env import isolated_environment, library_dirs, ros_environment

    env = ros_environment({"LD_LIBRARY_PATH": "/opt/x", "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"})
    parts = env["LD_LIBRARY_PATH"].split(":")
    assert parts[-1] == "/opt/x" and parts[0] == library_dirs()[0] == f"{sys.prefix}/lib"
    assert env["RMW_IMPLEMENTATION"] == "rmw_cyclonedds_cpp"  # a sourced install's choice is kept
    assert ros_environment({})["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
    iso = isolated_environment(42, {"ROS_LOCALHOST_ONLY": "1"})
    assert iso["ROS_DOMAIN_ID"] == "42" and iso["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and "ROS_LOCALHOST_ONLY" not in iso
    with pytest.raises(ValueError):
        isolated_environment(200)


def test_package_imports_without_rclpy():
    code = ("import sys; sys.modules['rclpy'] = None\n"
            "import fgloc.ros2.logic, fgloc.ros2.convert, fgloc.ros2.node, fgloc.ros2.player, fgloc.ros2.tf2_build\n"
            "from fgloc.cli.main import main; sys.exit(main(['ros2', '--help']))")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "amcl_pose" in done.stdout and "--ros-args" in done.stdout


def test_mcl_with_an_offline_motion_input_is_refused(tmp_path):
    from fgloc.errors import ConfigError
    from fgloc.estimators import mcl
    from fgloc.ros2.logic import LocalizerLogic

    cfg = default_method_config("mcl").model_copy(update={"odom_source": "ekf"})
    with pytest.raises(ConfigError, match="use odom_source: odom"):
        LocalizerLogic("mcl", config=cfg)


def test_ros2_command_refuses_batch_mode():
    res = run_cli("ros2", "--mode", "batch")
    assert res.code == 2 and "online" in res.stderr
