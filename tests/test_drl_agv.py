"""The real AGV (drl-crob-lab/jarvis_circular_path_fast.bag, odometry only on /tf) on its given
cropped map, whose outer walls lie on the image border: fg stays "ok" with no particle-filter
re-arm and tracks the reflector-beacon ground truth to about its own floor (~1.5 cm)."""

from __future__ import annotations

import numpy as np
from conftest import data_file

from fgloc import api
from fgloc.estimators import MethodOptions
from fgloc.eval import evaluate_trajectory
from fgloc.io.mapfile import read_map
from fgloc.types import Trajectory, matrix_from_planar, matrix_from_xyz_quat, planar_from_matrix

START = (14.937, 6.079, 3.110)  # the dataset's launch files


def beacon_groundtruth(bag) -> Trajectory:
    """/pose_ground_truth into the map frame as SOURCE.md gives it (inv(C) * pose, its reference
    1.5 cm behind base_footprint). Time: SOURCE.md's 0.078 s pairs the sample with scans matched
    as if instantaneous, whose pose is that of mid-sweep; fgloc deskews each scan to its stamp
    (the first beam), half a sweep (0.0625 s) earlier: 0.14 s, as the dataset's own launch files'
    0.135 s."""
    from rosbags.highlevel import AnyReader

    C_inv = np.linalg.inv(matrix_from_planar(-14.4949, -3.8102, 0.0318))
    stamps, poses = [], []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/pose_ground_truth"]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            p, q = m.pose.position, m.pose.orientation
            T = C_inv @ matrix_from_xyz_quat([p.x, p.y, 0.0], [q.x, q.y, q.z, q.w]) @ matrix_from_planar(0.015, 0.0, 0.0)
            stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec + 135_000_000)
            poses.append(matrix_from_planar(*planar_from_matrix(T)))
    order = np.argsort(stamps)
    return Trajectory(np.asarray(stamps)[order], np.stack(poses)[order])


def test_fg_on_the_cropped_agv_map_is_ok_without_rearm_and_accurate():
    bag = data_file("drl-crob-lab", "jarvis_circular_path_fast.bag")
    map_yaml = data_file("drl-crob-lab", "maps", "i-108_10mm.yaml")
    log = api.load_sensor_log(bag, scan_topic="/driver_laser_navigation/laser_scan", require=("odom", "scan"))
    res = api.localize(log, "fg", options=MethodOptions(initial_pose=START, grid=read_map(map_yaml), map_path=map_yaml))
    status = [s for _, s, _ in res.run.status]
    assert len(status) == 204
    assert np.mean([s == "ok" for s in status]) >= 0.95
    assert res.run.config["stats"]["rearms"] == 0
    ev = evaluate_trajectory(beacon_groundtruth(bag), res.trajectory)
    assert ev.scored >= 195
    assert ev.ate.rmse < 0.025 and ev.ate.max < 0.06, (ev.ate.rmse, ev.ate.max)
    # dead reckoning from the same start drifts to several times that
    odo = api.localize(log, "odom", options=MethodOptions(initial_pose=START))
    assert evaluate_trajectory(beacon_groundtruth(bag), odo.trajectory).ate.rmse > 3 * ev.ate.rmse
