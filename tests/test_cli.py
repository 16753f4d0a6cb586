"""The CLI contract's error behaviour (DESIGN.md, "Errors and exit codes"): each fatal input
ends in one stderr line naming the file, exit 1, no traceback and no output file (an existing
one is left as it was); repairable input gives one warning line per repair and a correct run."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
from bagtools import simple_log, write_ros1
from conftest import assert_one_line_error, data_file, run_cli

from fgloc.cli.main import main


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory):
    return write_ros1(tmp_path_factory.mktemp("bags") / "good.bag", simple_log(n=30))


def localize(bag, out, *extra):
    return run_cli("localize", bag, "--method", "odom", "--out", out, *extra)


def assert_fatal(result, path, out):
    assert_one_line_error(result, path)
    assert not out.exists() or out.read_text() == "old\n"
    assert not list(out.parent.glob(f".{out.name}.*"))  # no temporary left behind


def test_good_bag_runs(tmp_path, good_bag):
    res = localize(good_bag, tmp_path / "est.tum", "--timing", tmp_path / "t.json")
    assert res.code == 0 and res.stderr == "", res.stderr
    lines = (tmp_path / "est.tum").read_text().splitlines()
    assert len(lines) == 30  # one pose per scan stamp
    stamp, x = lines[5].split()[:2]
    assert stamp == "1000.550000000" and float(x) == pytest.approx(0.55)  # interpolated at the scan stamp
    timing = json.loads((tmp_path / "t.json").read_text())
    assert {"updates", "median_update_ms", "p99_update_ms", "wall_s"} <= set(timing)


def test_missing_bag(tmp_path):
    out = tmp_path / "est.tum"
    assert_fatal(localize(tmp_path / "nope.bag", out), tmp_path / "nope.bag", out)


def test_not_a_bag(tmp_path):
    bag = tmp_path / "random.bag"
    bag.write_bytes(np.random.default_rng(0).bytes(5000))
    out = tmp_path / "est.tum"
    out.write_text("old\n")
    res = localize(bag, out)
    assert_fatal(res, bag, out)
    assert "not a ROS1 bag" in res.stderr


def test_truncated_ros1_bag(tmp_path):
    bag = tmp_path / "trunc.bag"
    bag.write_bytes(data_file("freiburg-aces/aces.sort.bag").read_bytes()[:300_000])
    out = tmp_path / "est.tum"
    res = localize(bag, out)
    assert_fatal(res, bag, out)
    assert "rosbag reindex" in res.stderr


def test_corrupt_chunk_in_ros1_bag(tmp_path):
    data = bytearray(data_file("freiburg-mit-csail/mit-csail.sort.bag").read_bytes())
    data[len(data) // 2 : len(data) // 2 + 2000] = bytes(2000)
    bag = tmp_path / "corrupt.bag"
    bag.write_bytes(bytes(data))
    out = tmp_path / "est.tum"
    res = localize(bag, out)
    assert_fatal(res, bag, out)
    assert "truncated or corrupt" in res.stderr


def test_truncated_ros2_bag(tmp_path, office_loop):
    bag = tmp_path / "bag"
    shutil.copytree(office_loop.bag, bag)
    db = next(bag.glob("*.db3"))
    db.write_bytes(db.read_bytes()[: db.stat().st_size // 3])
    out = tmp_path / "est.tum"
    assert_fatal(localize(bag, out), bag, out)


def test_folder_that_is_not_a_bag(tmp_path):
    (tmp_path / "empty").mkdir()
    out = tmp_path / "est.tum"
    res = localize(tmp_path / "empty", out)
    assert_fatal(res, tmp_path / "empty", out)
    assert "metadata.yaml" in res.stderr


def test_bag_without_needed_topics(tmp_path):
    bag = write_ros1(tmp_path / "scans.bag", [m for m in simple_log() if m[0] != "/odom"])
    out = tmp_path / "est.tum"
    res = localize(bag, out)
    assert_fatal(res, bag, out)
    assert "no nav_msgs/msg/Odometry topic" in res.stderr and "/scan (sensor_msgs/msg/LaserScan)" in res.stderr


def test_wrong_message_type_on_the_topic(tmp_path, good_bag):
    out = tmp_path / "est.tum"
    res = localize(good_bag, out, "--odom-topic", "/scan")
    assert_fatal(res, good_bag, out)
    assert "holds sensor_msgs/msg/LaserScan, expected nav_msgs/msg/Odometry" in res.stderr


def test_missing_extrinsic(tmp_path):
    bag = write_ros1(tmp_path / "notf.bag", simple_log(tf_static=False))
    out = tmp_path / "est.tum"
    res = localize(bag, out)
    assert_fatal(res, bag, out)
    assert "--static-tf base_link laser" in res.stderr
    assert localize(bag, out, "--static-tf", "base_link", "laser", "0.1", "0", "0", "0", "0", "3.14159").code == 0


@pytest.mark.parametrize(
    "text, message",
    [
        ("input:\n  scan_topc: /scan\n", "input.scan_topc: unknown key"),
        ("odom:\n  interpolation: cubic\n", "odom.interpolation"),
        ("sim:\n  lidar:\n    beams: many\n", "sim.lidar.beams"),
        ("odom: [1, 2\n", "not valid YAML"),
        ("- a list\n", "mapping of sections"),
    ],
)
def test_bad_config(tmp_path, good_bag, text, message):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(text)
    out = tmp_path / "est.tum"
    res = localize(good_bag, out, "--config", cfg)
    assert_fatal(res, cfg, out)
    assert message in res.stderr


def test_bad_map_in_compare(tmp_path, good_bag):
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.05\n")
    res = run_cli("compare", good_bag, "--map", tmp_path / "m.yaml", "--out", tmp_path / "report")
    assert_one_line_error(res, tmp_path / "m.yaml")
    assert not (tmp_path / "report").exists()


def test_evaluate_bad_tum(tmp_path):
    gt, est = tmp_path / "gt.tum", tmp_path / "est.tum"
    gt.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n")
    est.write_text("1.0 0 0 0 0 0 1\n")
    res = run_cli("evaluate", gt, est, "--json", tmp_path / "out.json")
    assert_one_line_error(res, est)
    assert "line 1" in res.stderr and not (tmp_path / "out.json").exists()


def test_evaluate_without_overlap(tmp_path):
    gt, est = tmp_path / "gt.tum", tmp_path / "est.tum"
    gt.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n")
    est.write_text("10.0 0 0 0 0 0 0 1\n")
    res = run_cli("evaluate", gt, est)
    assert res.code == 1 and "no estimate overlaps the ground truth" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["localize", "x.bag", "--method", "ekf2", "--out", "o.tum"], "not available"),
        (["localize", "x.bag", "--method", "odom"], "--out"),
        (["localize", "x.bag", "--method", "odom", "--out", "o.tum", "--static-tf", "a", "b", "1"], "exactly 8 words"),
        (["localize", "x.bag", "--method", "odom", "--out", "o.tum", "--global"], "map-based method"),
        (["evaluate", "a.tum"], "two trajectories"),
        (["frobnicate"], "No such command"),
    ],
)
def test_usage_errors_exit_2(tmp_path, args, message):
    res = run_cli(*args, cwd=tmp_path)
    assert res.code == 2 and message in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert not (tmp_path / "o.tum").exists()


def test_internal_error_is_one_line_exit_3(monkeypatch, capsys, good_bag, tmp_path):
    import fgloc.api

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(fgloc.api, "localize", broken)
    code = main(["localize", str(good_bag), "--method", "odom", "--out", str(tmp_path / "o.tum")])
    err = capsys.readouterr().err
    assert code == 3 and err.count("\n") == 1 and "internal error" in err and "boom" in err and "Traceback" not in err
    code = main(["--debug", "localize", str(good_bag), "--method", "odom", "--out", str(tmp_path / "o.tum")])
    assert code == 3 and "Traceback" in capsys.readouterr().err


def test_repairs_warn_once_each_and_the_run_is_correct(tmp_path):
    bag = data_file("freiburg-aces/aces.sort.bag")
    out = tmp_path / "est.tum"
    res = localize(bag, out)
    assert res.code == 0, res.stderr
    # progress lines (stderr is a pipe here) aside, one warning: the one repair the log needs
    warnings = [line for line in res.stderr.splitlines() if line and not re.match(r"fgloc: odom: \d+ % \(", line)]
    assert warnings == [f"fgloc: warning: {bag}: 1 /odom: messages with duplicate stamps dropped"]
    assert len(out.read_text().splitlines()) == 7374


def test_dump_config_round_trips(tmp_path, good_bag):
    res = run_cli("dump-config")
    assert res.code == 0 and "odom:" in res.stdout and "interpolation: linear" in res.stdout
    (tmp_path / "cfg.yaml").write_text(res.stdout)
    assert localize(good_bag, tmp_path / "o.tum", "--config", tmp_path / "cfg.yaml").code == 0
