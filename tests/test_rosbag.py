"""Bag reading: a simulated ROS2 bag reads back to the generated records (stamps to the ns,
values to float32), /tf_static extrinsics (the lidar at yaw = pi) are recovered, topics fall
back to the only one of the right type, and static frames found only on /tf are used."""

from __future__ import annotations

import numpy as np
import pytest
from bagtools import S, simple_log, transforms, write_ros1

from fgloc.errors import BagError, DataError
from fgloc.io import read_log
from fgloc.io.frames import StaticTransform
from fgloc.sim import simulate
from fgloc.sim.scenario import write_bag
from fgloc.types import matrix_from_xyz_rpy


def assert_same_records(generated, read):
    assert len(generated) == len(read)
    for a, b in zip(generated, read):
        assert a.stamp_ns == b.stamp_ns
        for name in a.__slots__:
            va, vb = getattr(a, name), getattr(b, name)
            if va is None or vb is None:
                assert va is None and vb is None, name
            elif isinstance(va, np.ndarray):
                assert np.array_equal(np.asarray(va, np.float32), np.asarray(vb, np.float32), equal_nan=True), name
            elif isinstance(va, float):
                assert np.float32(va) == np.float32(vb), name
            else:
                assert va == vb, name


def test_simulated_bag_reads_back_exactly(office_loop):
    log = read_log(office_loop.bag)
    assert log.topics == {"scan": "/scan", "odom": "/odom", "imu": "/imu"}
    assert_same_records(office_loop.odom, log.odom)
    assert_same_records(office_loop.imu, log.imu)
    assert_same_records(office_loop.scans, log.scans)
    assert all(r.orientation is None for r in log.imu[:10])  # orientation_covariance[0] = -1
    # the lidar 0.06 m ahead of base_link, mounted backwards (yaw = pi)
    laser = log.extrinsics["laser"]
    assert np.allclose(laser, office_loop.extrinsics["laser"], atol=1e-12)
    assert np.allclose(laser[:2, 3], [0.06, 0.0])
    assert np.isclose(np.arctan2(laser[1, 0], laser[0, 0]), np.pi) or np.isclose(np.arctan2(laser[1, 0], laser[0, 0]), -np.pi)
    assert "imu_link" in log.extrinsics
    # the simulator's 3 % dropouts are written as inf: a lidar's normal no-returns, no warning
    assert sum(int(np.count_nonzero(np.isinf(r.ranges))) for r in log.scans) > 0
    assert log.warnings == {}


def test_mcap_storage_reads_back(tmp_path):
    result = simulate(tmp_path / "sim", world="office", route="calib-1m", seed=3, storage="mcap")
    assert any(p.suffix == ".mcap" for p in result.bag.iterdir())
    log = read_log(result.bag)
    assert_same_records(result.odom, log.odom)
    assert_same_records(result.scans, log.scans)
    # a bag's storage file can be given instead of its folder
    mcap = next(p for p in result.bag.iterdir() if p.suffix == ".mcap")
    assert len(read_log(mcap).odom) == len(result.odom)


def test_topics_fall_back_to_the_only_one_of_their_type(tmp_path, office_loop):
    bag = write_bag(tmp_path / "renamed", office_loop, topics={"scan": "/front/scan", "odom": "/wheel/odom", "imu": "/imu/data"})
    log = read_log(bag)
    assert log.topics == {"scan": "/front/scan", "odom": "/wheel/odom", "imu": "/imu/data"}
    assert len(log.scans) == len(office_loop.scans)
    with pytest.raises(BagError, match="topic /scan not in bag; sensor_msgs/msg/LaserScan topics in the bag: /front/scan"):
        read_log(bag, scan_topic="/scan")
    with pytest.raises(BagError, match="holds sensor_msgs/msg/Imu, expected sensor_msgs/msg/LaserScan"):
        read_log(bag, scan_topic="/imu/data")


def test_several_candidates_must_be_chosen(tmp_path):
    msgs = simple_log(scan_topic="/a/scan") + simple_log(scan_topic="/b/scan", tf_static=False)[1::2]
    bag = write_ros1(tmp_path / "two.bag", sorted(msgs, key=lambda m: m[2]))
    with pytest.raises(BagError, match=r"several sensor_msgs/msg/LaserScan topics \(/a/scan, /b/scan\).*--scan-topic"):
        read_log(bag)
    assert read_log(bag, scan_topic="/b/scan").topics["scan"] == "/b/scan"


def test_static_frames_published_only_on_tf(tmp_path):
    msgs = simple_log(tf_static=False)
    for i in range(5):  # a static frame on /tf, beside the moving odom -> base_link
        t = 1_000 * S + i * S // 10
        msgs.append(("/tf", "tf2_msgs/msg/TFMessage", t, transforms(t, ("odom", "base_link", 0.1 * i, 0, 0), ("base_link", "laser", 0.2, 0.0, np.pi))))
    log = read_log(write_ros1(tmp_path / "tf.bag", sorted(msgs, key=lambda m: m[2])))
    assert np.allclose(log.extrinsics["laser"], matrix_from_xyz_rpy(0.2, 0, 0, 0, 0, np.pi))


def test_missing_extrinsic_names_frames_and_the_fix(tmp_path):
    bag = write_ros1(tmp_path / "notf.bag", simple_log(tf_static=False))
    with pytest.raises(DataError, match="no transform from base_link to laser .* --static-tf base_link laser X Y Z ROLL PITCH YAW"):
        read_log(bag)
    override = StaticTransform.from_words(["base_link", "laser", "0.3", "0", "0", "0", "0", "3.14159"])
    log = read_log(bag, static_tfs=[override])
    assert np.allclose(log.extrinsics["laser"][:3, 3], [0.3, 0, 0])


def test_static_tf_overrides_the_bag(tmp_path):
    bag = write_ros1(tmp_path / "yaw.bag", simple_log(laser_yaw=np.pi))
    assert np.isclose(read_log(bag).extrinsics["laser"][0, 0], -1.0)
    override = StaticTransform.from_words(["base_link", "laser", "0.1", "0", "0", "0", "0", "0"])
    assert np.isclose(read_log(bag, static_tfs=[override]).extrinsics["laser"][0, 0], 1.0)


def test_repairs_are_counted(tmp_path):
    msgs = simple_log(n=10)
    odom = [m for m in msgs if m[0] == "/odom"]
    scans = [m for m in msgs if m[0] == "/scan"]
    # a duplicate odometry stamp, two scans swapped in the bag, a NaN beam and a zero-length scan
    from bagtools import odometry, scan

    t = odom[3][2]
    extra = [("/odom", "nav_msgs/msg/Odometry", t + 1, odometry(t, 9.0, 9.0, 0.0))]
    scans[4], scans[5] = (scans[4][0], scans[4][1], scans[4][2], scans[5][3]), (scans[5][0], scans[5][1], scans[5][2], scans[4][3])
    scans[6] = (scans[6][0], scans[6][1], scans[6][2], scan(scans[6][3].header.stamp.sec * S + scans[6][3].header.stamp.nanosec, [1.0, np.nan, 2.0, 2.0, 2.0]))
    scans[7] = (scans[7][0], scans[7][1], scans[7][2], scan(scans[7][3].header.stamp.sec * S + scans[7][3].header.stamp.nanosec, []))
    bag = write_ros1(tmp_path / "faults.bag", sorted([msgs[0]] + odom + extra + scans, key=lambda m: m[2]))
    log = read_log(bag)
    assert len(log.odom) == 10 and log.odom[3].position[0] == pytest.approx(0.3)  # the first of the duplicates kept
    assert len(log.scans) == 9  # the zero-length scan skipped
    assert np.all(np.diff([s.stamp_ns for s in log.scans]) > 0)
    assert log.warnings == {
        "/odom: messages with duplicate stamps dropped": 1,
        "/scan: messages out of time order re-sorted": 1,
        "/scan: zero-length scans skipped": 1,
        "/scan: beams NaN or negative read as no-returns": 1,
    }
