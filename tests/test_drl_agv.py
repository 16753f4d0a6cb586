"""The real AGV (drl-crob-lab/jarvis_circular_path_fast.bag, odometry only on /tf) on its given
cropped map, whose outer walls lie on the image border: fg stays "ok" with no particle-filter
re-arm and tracks the reflector-beacon ground truth to about its own floor (~1.5 cm)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from conftest import data_file

from fgloc import api
from fgloc.estimators import MethodOptions
from fgloc.eval import evaluate_trajectory
from fgloc.io.mapfile import read_map

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from drl import AGV_START as START, agv_groundtruth  # noqa: E402  (the beacon ground truth as SOURCE.md defines it)


def test_fg_on_the_cropped_agv_map_is_ok_without_rearm_and_accurate():
    bag = data_file("drl-crob-lab", "jarvis_circular_path_fast.bag")
    map_yaml = data_file("drl-crob-lab", "maps", "i-108_10mm.yaml")
    log = api.load_sensor_log(bag, scan_topic="/driver_laser_navigation/laser_scan", require=("odom", "scan"))
    res = api.localize(log, "fg", options=MethodOptions(initial_pose=START, grid=read_map(map_yaml), map_path=map_yaml))
    status = [s for _, s, _ in res.run.status]
    assert len(status) == 204
    assert np.mean([s == "ok" for s in status]) >= 0.95
    assert res.run.config["stats"]["rearms"] == 0
    ev = evaluate_trajectory(agv_groundtruth(), res.trajectory)
    assert ev.scored >= 195
    assert ev.ate.rmse < 0.025 and ev.ate.max < 0.06, (ev.ate.rmse, ev.ate.max)
    # dead reckoning from the same start drifts to several times that
    odo = api.localize(log, "odom", options=MethodOptions(initial_pose=START))
    assert evaluate_trajectory(agv_groundtruth(), odo.trajectory).ate.rmse > 3 * ev.ate.rmse


def test_pose_topic_reader_gives_the_beacon_poses_and_names_bad_topics():
    import pytest

    from fgloc.errors import BagError
    from fgloc.io.bagposes import read_pose_topic

    bag = data_file("drl-crob-lab", "jarvis_circular_path_fast.bag")
    gt = read_pose_topic(bag, "/pose_ground_truth")
    assert len(gt) > 150 and np.all(np.diff(gt.stamps_ns) > 0)
    dt = np.diff(gt.stamps_ns) * 1e-9
    assert 0.08 < np.median(dt) < 0.2  # SOURCE.md: 8 Hz
    step = np.linalg.norm(np.diff(gt.poses[:, :2, 3], axis=0), axis=1)
    assert 8.0 < step.sum() < 16.0  # SOURCE.md: 11.4 m driven
    with pytest.raises(BagError, match="no topic /nope"):
        read_pose_topic(bag, "/nope")
    with pytest.raises(BagError, match="not a pose"):
        read_pose_topic(bag, "/driver_laser_navigation/laser_scan")
