"""Odometry from /tf when a bag has no odometry topic: the real AGV bag (wheel odometry only
as odom -> base_footprint), the base frame chosen or defaulted, a chain odom -> base_footprint
-> base_link composed, and a wrong --base-frame reported with the frames that exist."""

from __future__ import annotations

import numpy as np
import pytest
from bagtools import S, scan, transforms, write_ros1
from conftest import assert_one_line_error, data_file, run_cli

from fgloc.errors import DataError
from fgloc.io import read_log

NAV_SCAN = "/driver_laser_navigation/laser_scan"


def jarvis():
    return data_file("drl-crob-lab", "jarvis_circular_path_fast.bag")


def test_agv_odometry_is_read_from_tf():
    log = read_log(jarvis(), scan_topic=NAV_SCAN, require=("odom", "scan"))
    assert log.topics["odom"] == "/tf (odom -> base_footprint)"
    assert log.base_frame == "base_footprint"  # no base_link in this bag: the second default
    assert len(log.odom) == 638 and len(log.scans) == 204
    stamps = np.array([r.stamp_ns for r in log.odom])
    assert np.all(np.diff(stamps) > 0)
    rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / S)
    assert 24.0 < rate < 26.0  # ~25 Hz, as SOURCE.md says
    xy = np.array([r.planar[:2] for r in log.odom])
    path = np.sum(np.hypot(*np.diff(xy, axis=0).T))
    assert 10.5 < path < 11.8  # 11.4 m by SOURCE.md
    assert all(r.child_frame_id == "base_footprint" and r.frame_id == "odom" for r in log.odom[:5])
    # the navigation laser's mounting, a constant transform on /tf, resolved to the base
    T = log.extrinsics["base_laser_navigation_link"]
    assert np.allclose(T[:3, 3], [0.194, 0.0, 2.0], atol=1e-6) and np.allclose(T[:3, :3], np.eye(3), atol=1e-9)


def test_agv_base_frame_given_and_wrong():
    log = read_log(jarvis(), scan_topic=NAV_SCAN, base_frame="base_footprint")
    assert log.base_frame == "base_footprint" and len(log.odom) == 638
    with pytest.raises(DataError, match=r"no odom -> base_link transform \(children of odom: base_footprint, map, map_contours_nav\).*--base-frame"):
        read_log(jarvis(), scan_topic=NAV_SCAN, base_frame="base_link")


def test_cli_wrong_base_frame_is_one_line_and_no_output(tmp_path):
    out = tmp_path / "odom.tum"
    res = run_cli("localize", jarvis(), "--method", "odom", "--scan-topic", NAV_SCAN, "--base-frame", "base_link", "--out", out)
    assert_one_line_error(res, jarvis())
    assert "--base-frame" in res.stderr and not out.exists()


def test_an_odometry_topic_still_wins_over_tf():
    log = read_log(data_file("drl-crob-lab", "guardian_3.bag"), scan_topic="/scan")
    assert log.topics["odom"] == "/guardian_node/odom"
    assert log.base_frame == "base_footprint" and len(log.odom) == 2079
    # the front laser hangs off a tilt unit republished on /tf with ~1e-5 rad of jitter: a fixed
    # mounting, 0.4678 + 0.018 m ahead of base_link
    T = log.extrinsics["hokuyo_frontal_laser_link"]
    assert np.allclose(T[:3, 3], [0.4858, 0.0, 0.069 + 0.243 + 0.06], atol=2e-3)


def test_tf_chain_to_base_link_is_composed(tmp_path):
    """odom -> base_footprint moves, base_footprint -> base_link is a constant 0.1 m lift plus a
    0.2 m shift: the odometry of base_link is the composition."""
    msgs = []
    for i in range(30):
        t = 100 * S + i * S // 20
        x, yaw = 0.05 * i, 0.02 * i
        msgs.append(("/tf", "tf2_msgs/msg/TFMessage", t, transforms(t, ("odom", "base_footprint", x, 0.0, yaw),
                                                                    ("base_footprint", "base_link", 0.2, 0.0, 0.0))))
        msgs.append(("/scan", "sensor_msgs/msg/LaserScan", t + 1, scan(t + 1, [1.0, 2.0, 1.0], frame="base_link")))
    bag = write_ros1(tmp_path / "tf_only.bag", msgs)
    log = read_log(bag, require=("odom", "scan"))
    assert log.base_frame == "base_link"
    assert log.topics["odom"] == "/tf (odom -> base_footprint -> base_link)"
    p = log.odom[10].planar
    assert np.allclose(p, [0.5 + 0.2 * np.cos(0.2), 0.2 * np.sin(0.2), 0.2], atol=1e-9)
    foot = read_log(bag, base_frame="base_footprint")
    assert np.allclose(foot.odom[10].planar, [0.5, 0.0, 0.2], atol=1e-9)
