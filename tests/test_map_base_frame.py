"""`fgloc map --base-frame` (and the config's `input:` section), as `fgloc localize` reads the
robot: the real AGV bag has no odometry topic, its wheel odometry is /tf odom -> base_footprint;
mapped so, the trajectory follows the reflector-beacon ground truth closer than the odometry does;
a base frame the bag does not have is a one-line error with no output; on a /tf chain odom ->
base_footprint -> base_link the chosen frame is the one the trajectory is of."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from bagtools import S, scan, transforms, write_ros1
from conftest import assert_one_line_error, data_file, run_cli

from fgloc import api
from fgloc.eval import evaluate_trajectory
from fgloc.io.tum import read_tum
from fgloc.types import planar_from_matrix

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from drl import agv_groundtruth  # noqa: E402  (the beacon ground truth as SOURCE.md defines it)

NAV_SCAN = "/driver_laser_navigation/laser_scan"


def jarvis():
    return data_file("drl-crob-lab", "jarvis_circular_path_fast.bag")


def test_map_the_agv_with_its_base_frame_and_beat_its_odometry(tmp_path):
    out, tum = tmp_path / "agv.yaml", tmp_path / "agv.tum"
    res = run_cli("map", jarvis(), "--scan-topic", NAV_SCAN, "--base-frame", "base_footprint", "--out", out, "--trajectory", tum)
    assert res.code == 0, res.stderr
    traj = read_tum(tum)
    assert len(traj) == 204
    summary = json.loads(out.with_suffix(".mapping.json").read_text())
    assert summary["steps_matched"] >= 200 and summary["loops_accepted"] >= 1  # a closed circle
    xy = traj.poses[:, :2, 3]
    assert 10.0 < np.sum(np.hypot(*np.diff(xy, axis=0).T)) < 12.5  # 11.4 m by SOURCE.md
    gt = agv_groundtruth()
    ev = evaluate_trajectory(gt, traj, align_start=True)
    log = api.load_sensor_log(jarvis(), scan_topic=NAV_SCAN, base_frame="base_footprint", require=("odom", "scan"))
    odo = evaluate_trajectory(gt, api.localize(log, "odom").trajectory, align_start=True)
    assert ev.scored >= 195
    assert ev.ate.rmse < 0.09 and ev.ate.rmse < 0.75 * odo.ate.rmse, (ev.ate.rmse, odo.ate.rmse)


def test_map_with_a_base_frame_the_bag_lacks_is_one_line_and_no_output(tmp_path):
    out = tmp_path / "agv.yaml"
    res = run_cli("map", jarvis(), "--scan-topic", NAV_SCAN, "--base-frame", "base_link", "--out", out)
    assert_one_line_error(res, jarvis())
    assert "--base-frame" in res.stderr and not out.exists() and not out.with_suffix(".pgm").exists()


def _chain_bag(tmp_path: Path) -> Path:
    """odom -> base_footprint moves along x turning slowly; base_footprint -> base_link is a
    constant 0.2 m shift: three-beam scans, too few points to match, so the trajectory is the
    odometry of the chosen base."""
    msgs = []
    for i in range(40):
        t = 100 * S + i * S // 10
        msgs.append(("/tf", "tf2_msgs/msg/TFMessage", t, transforms(t, ("odom", "base_footprint", 0.05 * i, 0.0, 0.02 * i),
                                                                    ("base_footprint", "base_link", 0.2, 0.0, 0.0))))
        msgs.append(("/scan", "sensor_msgs/msg/LaserScan", t + 1, scan(t + 1, [1.0, 2.0, 1.0], frame="base_link")))
    return write_ros1(tmp_path / "chain.bag", msgs)


def test_map_base_frame_from_the_option_or_the_config(tmp_path):
    bag = _chain_bag(tmp_path)
    runs = {}
    cfg = tmp_path / "fgloc.yaml"
    cfg.write_text("input:\n  base_frame: base_footprint\n")
    for name, extra in (("default", []), ("option", ["--base-frame", "base_footprint"]), ("config", ["--config", cfg])):
        out, tum = tmp_path / f"{name}.yaml", tmp_path / f"{name}.tum"
        res = run_cli("map", bag, "--out", out, "--trajectory", tum, *extra)
        assert res.code == 0, res.stderr
        runs[name] = planar_from_matrix(read_tum(tum).poses)
    # the map frame is the odometry frame at the first scan: base_link starts 0.2 m ahead
    assert np.allclose(runs["default"][0], [0.2, 0.0, 0.0], atol=1e-3)
    for name in ("option", "config"):
        p = runs[name]
        assert np.allclose(p[0], [0.0, 0.0, 0.0], atol=1e-3), name
        # base_link is base_footprint shifted 0.2 m along the heading, at every pose
        shifted = p[:, :2] + 0.2 * np.stack([np.cos(p[:, 2]), np.sin(p[:, 2])], 1)
        assert np.allclose(shifted, runs["default"][:, :2], atol=2e-3), name
        assert np.allclose(p[:, 2], runs["default"][:, 2], atol=1e-6), name
    assert abs(runs["option"][-1, 2] - 0.02 * 39) < 0.01  # the odometry's turn, not a matcher's
