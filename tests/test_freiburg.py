"""The real logs in ../shared/data: every Freiburg bag and the CARMEN .clf load, and dead
reckoning scored against the hand-verified relations reproduces SOURCE.md's raw-odometry errors.

SOURCE.md's figures pair each relation stamp with the nearest odometry message; fgloc's
default interpolates the odometry at the scan stamp (as a tf lookup does), which on aces,
whose odometry is up to 90 ms off the scans, gives a lower error. Both are checked. fr079's pose
was integrated from an unsigned speed (it never goes backward; its twist does): fgloc gives it
its sign back (fgloc.io.tidy.sign_unsigned_odometry), which lowers the translation error below
SOURCE.md's figure for the pose as recorded and leaves the rotation error as it was."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from conftest import assert_one_line_error, data_file, run_cli

from fgloc import api
from fgloc.config import FglocConfig
from fgloc.eval import evaluate_relations
from fgloc.io import read_log
from fgloc.io.relations import read_relations

# log -> (bag, scans, odometry after repairs, published mean translation m, rotation deg)
LOGS = {
    "intel": ("freiburg-intel/intel.sort.bag", 13631, 26915, 7.38, 39.3),
    "aces": ("freiburg-aces/aces.sort.bag", 7374, 7374, 0.563, 2.64),
    "fr079": ("freiburg-fr079/fr079.sort.bag", 4934, 8951, 6.51, 30.4),
    "mit-csail": ("freiburg-mit-csail/mit-csail.sort.bag", 1988, 1988, 1.68, 5.07),
}


@functools.lru_cache(maxsize=None)
def sensor_log(name: str):
    return read_log(data_file(LOGS[name][0]))


@pytest.mark.parametrize("name", list(LOGS))
def test_bag_loads_with_extrinsic_and_pose_only_odometry(name):
    _, scans, odom, _, _ = LOGS[name]
    log = sensor_log(name)
    assert (len(log.scans), len(log.odom), len(log.imu)) == (scans, odom, 0)
    assert np.all(np.diff([r.stamp_ns for r in log.odom]) > 0)
    laser = log.extrinsics["laser"]
    assert np.allclose(laser[:3, 3], [0.04 if name == "fr079" else 0.0, 0, 0])
    if name == "aces":
        assert log.warnings == {"/odom: messages with duplicate stamps dropped": 1}
    reversed_steps = {k: v for k, v in log.warnings.items() if "unsigned speed" in k}
    assert reversed_steps == ({"/odom: pose integrated from an unsigned speed (never backward, the twist reverses): "
                               "steps reversed by the twist's sign": 575} if name == "fr079" else {})


def test_killian_loads():
    log = read_log(data_file("freiburg-mit-killian/mit-killian.clf2bag.bag"))
    assert (len(log.scans), len(log.odom)) == (17480, 17480)
    assert log.scans[1].stamp_ns - log.scans[0].stamp_ns == 100_000_000  # the synthetic 10 Hz stamps


def test_carmen_clf_matches_the_bag():
    clf = read_log(data_file("freiburg-mit-csail/mit-csail.clf"))
    bag = sensor_log("mit-csail")
    assert len(clf.scans) == len(bag.scans) == 1988
    assert len(clf.scans[0].ranges) == 361
    assert np.isclose(clf.scans[0].angle_increment, np.pi / 360)
    assert np.isclose(clf.scans[0].angle_min, -np.pi / 2)
    # same stamps (to the 5 us of the bag converter's rounding) and the same ranges
    diff = np.abs(np.array([s.stamp_ns for s in clf.scans]) - [s.stamp_ns for s in bag.scans])
    assert diff.max() < 10_000
    assert np.array_equal(clf.scans[100].ranges, bag.scans[100].ranges)
    assert np.allclose(clf.odom[500].planar, bag.odom[500].planar, atol=1e-5)


@pytest.mark.parametrize("name", list(LOGS))
def test_dead_reckoning_reproduces_source_md(name):
    *_, trans, rot = LOGS[name]
    relations = read_relations(data_file(LOGS[name][0]).with_suffix("").with_suffix(".relations"))
    results = {}
    for interpolation in ("nearest", "linear"):
        cfg = FglocConfig.model_validate({"odom": {"interpolation": interpolation}})
        traj = api.localize(sensor_log(name), "odom", config=cfg).trajectory
        assert len(traj) == LOGS[name][1]  # one pose per scan stamp
        ev = evaluate_relations(relations, traj)  # nearest pose within 50 ms: the scan stamps
        assert ev.matched == ev.total == len(relations)
        results[interpolation] = (ev.translation.mean, ev.rotation_deg.mean)
    t, r = results["nearest"]
    if name == "fr079":  # the sign given back: 6.51 -> 5.03 m, the heading untouched
        assert t < 0.8 * trans and abs(r / rot - 1) < 0.02, results
        return
    assert abs(t / trans - 1) < 0.02 and abs(r / rot - 1) < 0.02, results
    t, r = results["linear"]
    if name == "aces":  # interpolation removes the scan / odometry timing error
        assert r < 0.9 * rot and t < trans, results
    else:
        assert abs(t / trans - 1) < 0.02 and abs(r / rot - 1) < 0.02, results


def test_cli_localize_and_evaluate_relations(tmp_path):
    bag = data_file("freiburg-mit-csail/mit-csail.sort.bag")
    est = tmp_path / "odom.tum"
    res = run_cli("localize", bag, "--method", "odom", "--out", est, "--timing", tmp_path / "timing.json")
    assert res.code == 0, res.stderr
    import json

    timing = json.loads((tmp_path / "timing.json").read_text())
    assert timing["updates"] == 1988  # one update per scan cycle
    assert timing["median_update_ms"] > 0 and timing["wall_s"] > 0
    res = run_cli("evaluate", "--relations", bag.with_name("mit-csail.relations"), est, "--json", tmp_path / "rel.json")
    assert res.code == 0, res.stderr
    doc = json.loads((tmp_path / "rel.json").read_text())
    assert doc["matched"] == 1172
    assert abs(doc["translation_m"]["mean"] / 1.68 - 1) < 0.02
    assert abs(doc["rotation_deg"]["mean"] / 5.07 - 1) < 0.02


def test_bag_without_imu_extrinsic_names_the_fix(tmp_path):
    bag = data_file("robot-localization-testbags/test1.bag")
    res = run_cli("localize", bag, "--method", "odom", "--imu-topic", "/imu/data", "--out", tmp_path / "o.tum")
    # test1.bag has odometry but no /tf: reading the IMU needs base_link -> imu_link
    assert_one_line_error(res, bag)
    assert "--static-tf base_link imu_link" in res.stderr
    assert not (tmp_path / "o.tum").exists()
    res = run_cli(
        "localize", bag, "--method", "odom", "--imu-topic", "/imu/data", "--out", tmp_path / "o.tum",
        "--static-tf", "base_link", "imu_link", "0", "0", "0", "0", "0", "0",
    )
    assert res.code == 0, res.stderr
    assert (tmp_path / "o.tum").is_file()
