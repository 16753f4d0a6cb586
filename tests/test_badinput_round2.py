"""Hostile input, round two (issue 21): limits applied before allocation (YAML expanded size,
special files, compression caps, image pixels, gzip'd logs, TUM memory) and the numbers that
enter the estimators (initial pose, transforms, calibration, odometry). Each case is crafted
here; each gives one stderr line and exit 1, or a correct run with a warning."""

from __future__ import annotations

import bz2
import gzip
import os
import sqlite3
import threading
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from badinput_tools import MAP_YAML as MAP, cli, map_files, ros2_bag, tiny_records
from bagtools import TS, T, header, odometry, scan, simple_log, vec, write_ros1
from conftest import assert_one_line_error

from fgloc.io import baglimits
from fgloc.io.tum import read_tum

# 33 levels of 3 aliases each: 96 aliases (under the alias limit of 100), 3^33 = 5.6e15 leaves
BOMB = "a0: &a0 [x, x, x]\n" + "".join(f"a{i}: &a{i} [*a{i - 1}, *a{i - 1}, *a{i - 1}]\n" for i in range(1, 33))


@pytest.fixture()
def bag(tmp_path):
    return write_ros1(tmp_path / "g.bag", simple_log(n=20))


# ------------------------------------------------------------------ YAML expanded size
@pytest.mark.parametrize("method, flag, doc", [
    ("mcl", "--map", "image: *a32\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.2\n"),
    ("ekf", "--config", "ekf_filter_node:\n  ros__parameters:\n    frequency: *a32\n"),
    ("mcl", "--config", "amcl:\n  ros__parameters:\n    alpha1: *a32\n"),
    ("odom", "--config", "odom:\n  initial_pose: *a32\n"),
    ("odom", "--calib", "schema: fgloc.calib/1\nimu:\n  gyro_bias_rad_s: *a32\n"),
])
def test_a_yaml_alias_bomb_under_the_alias_limit_is_refused_by_its_expanded_size(tmp_path, bag, method, flag, doc):
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(BOMB + doc)
    args = ["localize", bag, "--method", method, "--out", tmp_path / "e.tum", flag, bomb]
    if method == "mcl" and flag != "--map":
        args += ["--map", map_files(tmp_path / "map")]
    res = cli(*args, *(["--initial-pose", "0", "0", "0"] if method == "mcl" else []))
    assert_one_line_error(res, bomb)
    assert "expands to more than" in res.stderr


def test_a_bomb_in_a_ros2_bags_metadata_is_refused_before_rosbags_reads_it(tmp_path):
    b = ros2_bag(tmp_path / "bag", tiny_records())
    meta = b / "metadata.yaml"
    meta.write_text(BOMB + meta.read_text().replace("ros_distro: ", "ros_distro: *a32\n  distro_was: ", 1))
    res = cli("localize", b, "--method", "odom", "--out", tmp_path / "e.tum")
    assert_one_line_error(res, b)
    assert "expands to more than" in res.stderr


# ------------------------------------------------------------------ special files
def _unblock_later(fifo: Path) -> None:
    """If the code under test opens the FIFO for reading, this writer ends the wait (so a
    failing test fails instead of hanging)."""
    def writer():
        import time

        time.sleep(20)
        with open(fifo, "wb"):
            pass

    threading.Thread(target=writer, daemon=True).start()


@pytest.mark.parametrize("what", ["--config", "--map", "--calib", ".db3", ".bag", ".log"])
def test_a_fifo_as_an_input_is_refused_by_type(tmp_path, what):
    if what == ".db3":
        b = ros2_bag(tmp_path / "bag", tiny_records())
        fifo = next(b.glob("*.db3"))
        fifo.unlink()
        os.mkfifo(fifo)
        args = ["localize", fifo, "--method", "odom"]
    elif what in (".bag", ".log"):
        fifo = tmp_path / f"fifo{what}"
        os.mkfifo(fifo)
        args = ["localize", fifo, "--method", "odom"]
    else:
        fifo = tmp_path / "fifo.yaml"
        os.mkfifo(fifo)
        b = write_ros1(tmp_path / "g.bag", simple_log(n=5))
        method = "mcl" if what == "--map" else "odom"
        args = ["localize", b, "--method", method, what, fifo] + (["--initial-pose", "0", "0", "0"] if what == "--map" else [])
    _unblock_later(fifo)
    res = cli(*args, "--out", tmp_path / "e.tum")
    assert res.code == 1, res.stderr
    assert "FIFO" in res.stderr and len(res.stderr.strip().splitlines()) == 1


# ------------------------------------------------------------------ sizes before allocation
def test_a_png_map_of_9999_squared_is_refused_from_its_header(tmp_path, bag):
    from PIL import Image

    Image.new("L", (9999, 9999), 254).save(tmp_path / "m.png")
    assert (tmp_path / "m.png").stat().st_size < 1_000_000
    (tmp_path / "m.yaml").write_text(MAP.replace("m.pgm", "m.png"))
    tracemalloc.start()
    res = cli("localize", bag, "--method", "mcl", "--map", tmp_path / "m.yaml", "--initial-pose", "1", "1", "0", "--out", tmp_path / "e.tum")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert_one_line_error(res, tmp_path / "m.png")
    assert "over the limit" in res.stderr and peak < 50_000_000


def _bz2_bomb_bag(path: Path, inflated: int) -> Path:
    from rosbags.rosbag1 import Writer

    bomb = bz2.compress(b"\0" * inflated, 9)
    writer = Writer(path)
    writer.set_compression(Writer.CompressionFormat.BZ2)
    writer.compressor = lambda data: bomb  # the chunk's data: a small file that inflates to `inflated` bytes
    writer.open()
    conns = {}
    for topic, msgtype, t, msg in simple_log(n=5):
        if topic not in conns:
            conns[topic] = writer.add_connection(topic, msgtype, typestore=TS)
        writer.write(conns[topic], int(t), TS.serialize_ros1(msg, msgtype))
    writer.close()
    return path


def _zstd():
    try:
        from compression import zstd
    except ImportError:
        from backports import zstd
    return zstd


def _zstd_bomb_bag(path: Path, inflated: int) -> Path:
    zstd = _zstd()
    b = ros2_bag(path, tiny_records())
    db = next(b.glob("*.db3"))
    con = sqlite3.connect(db)
    for rowid, data in con.execute("SELECT id, data FROM messages").fetchall():  # message-mode compression
        con.execute("UPDATE messages SET data = ? WHERE id = ?", (zstd.compress(data), rowid))
    con.execute("UPDATE messages SET data = ? WHERE id = (SELECT min(id) FROM messages)", (zstd.compress(b"\0" * inflated),))
    con.commit()
    con.close()
    meta = b / "metadata.yaml"
    meta.write_text(meta.read_text().replace("compression_format: ''", "compression_format: zstd")
                    .replace("compression_mode: ''", "compression_mode: message"))
    return b


@pytest.mark.parametrize("make", [_bz2_bomb_bag, _zstd_bomb_bag], ids=["ros1-bz2-chunk", "ros2-zstd-message"])
def test_compressed_data_is_inflated_with_a_cap(tmp_path, monkeypatch, make):
    monkeypatch.setattr(baglimits, "MAX_INFLATED_BYTES", 2_000_000)  # the mechanism, at a test's scale
    path = make(tmp_path / ("b.bag" if make is _bz2_bomb_bag else "bag"), 20_000_000)
    tracemalloc.start()
    res = cli("localize", path, "--method", "odom", "--out", tmp_path / "e.tum")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert_one_line_error(res, path)
    assert "inflates to more than 2000000 bytes" in res.stderr
    assert peak < 15_000_000  # the 20 MB were never allocated


def test_capped_inflation_reads_normal_data_exactly():
    import lz4.frame

    data = os.urandom(300_000) + b"\0" * 700_000
    assert baglimits.inflate_bz2(bz2.compress(data[:400_000]) + bz2.compress(data[400_000:])) == data  # two streams
    assert baglimits.inflate_zstd(_zstd().compress(data)) == data
    assert baglimits.inflate_lz4(lz4.frame.compress(data)) == data
    with pytest.raises(ValueError, match="inflates to more than 999999"):
        baglimits.inflate_zstd(_zstd().compress(data), 999_999)
    with pytest.raises(ValueError):
        baglimits.inflate_lz4(lz4.frame.compress(data), 500_000)


def test_a_gzipd_carmen_bomb_is_refused_while_it_inflates(tmp_path):
    log = tmp_path / "bomb.log.gz"
    with gzip.open(log, "wb", compresslevel=9) as fh:
        fh.write(b"ODOM 0.0 0.0 0.0 0.0 0.0 0.0 1000.0 host 0\n" * 300_000)  # 13 MB of text
    assert log.stat().st_size < 60_000
    tracemalloc.start()
    res = cli("localize", log, "--method", "odom", "--out", tmp_path / "e.tum")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert_one_line_error(res, log)
    assert "inflates past" in res.stderr and peak < 60_000_000  # 13 MB of ODOM lines would take ~300 MB


def test_a_gzipd_carmen_log_of_ordinary_ratio_reads(tmp_path):
    log = tmp_path / "ok.log.gz"
    lines = "".join(f"ODOM {0.01 * i:.3f} 0.0 0.0 0.1 0.0 0.0 {1000 + 0.1 * i:.3f} host 0\n" for i in range(2000))
    with gzip.open(log, "wt") as fh:
        fh.write(lines)
    res = cli("localize", log, "--method", "odom", "--out", tmp_path / "e.tum")
    assert res.code == 0, res.stderr
    assert len(read_tum(tmp_path / "e.tum")) == 2000


def test_reading_a_tum_costs_under_350_bytes_a_pose(tmp_path):
    n = 30_000
    path = tmp_path / "big.tum"
    path.write_text("".join(f"{1000 + i * 0.01:.2f} {i * 1e-3:.3f} 0 0 0 0 0 1\n" for i in range(n)))
    tracemalloc.start()
    traj = read_tum(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert len(traj) == n and traj.poses[-1, 0, 3] == pytest.approx(29.999)
    assert peak / n < 350, peak / n  # the 4 x 4 poses alone are 128 bytes; was 1.6 KB


# ------------------------------------------------------------------ numbers entering the estimators
def test_an_all_unknown_map_is_exit_1(tmp_path, bag):
    yaml_path = map_files(tmp_path / "map", shade=205)
    for method in ("fg", "mcl"):
        res = cli("localize", bag, "--method", method, "--map", yaml_path, "--initial-pose", "0", "0", "0", "--out", tmp_path / "e.tum")
        assert_one_line_error(res, yaml_path)
        assert "no free cells" in res.stderr


@pytest.mark.parametrize("method", ["fg", "mcl", "odom"])
@pytest.mark.parametrize("pose", [("nan", "nan", "nan"), ("inf", "0", "0"), ("1e300", "0", "0")])
def test_a_non_finite_or_absurd_initial_pose_is_exit_1(tmp_path, bag, method, pose):
    extra = ["--map", map_files(tmp_path / "map")] if method != "odom" else []
    res = cli("localize", bag, "--method", method, *extra, "--initial-pose", *pose, "--out", tmp_path / "e.tum")
    assert res.code == 1, res.stderr
    assert "--initial-pose" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "e.tum").exists()


@pytest.mark.parametrize("method", ["fg", "odom"])
def test_odometry_at_1e300_is_dropped_with_a_warning(tmp_path, method):
    msgs = simple_log(n=20)
    i = next(k for k, m in enumerate(msgs) if m[0] == "/odom" and k > 10)
    topic, mt, t, _ = msgs[i]
    msgs[i] = (topic, mt, t, odometry(t, 1e300, 0.0, 0.0))
    b = write_ros1(tmp_path / "g.bag", msgs)
    extra = ["--map", map_files(tmp_path / "map"), "--initial-pose", "0", "0", "0"] if method == "fg" else []
    res = cli("localize", b, "--method", method, *extra, "--out", tmp_path / "e.tum")
    assert res.code == 0, res.stderr
    assert "beyond physical bounds" in res.stderr and "RuntimeWarning" not in res.stderr
    traj = read_tum(tmp_path / "e.tum")
    assert np.all(np.abs(traj.poses[:, :3, 3]) < 5.0)


def test_a_scan_frame_without_a_transform_is_dropped_never_read_as_identity(tmp_path):
    msgs = simple_log(n=20)
    t0 = msgs[0][2]
    switched = 0
    for k, (topic, mt, t, m) in enumerate(msgs):
        if topic == "/scan" and t > t0 + 1_000_000_000:
            msgs[k] = (topic, mt, t, scan(t, [1.0, 2.0, 3.0, 2.0, 1.0], frame="laser_rear"))
            switched += 1
    b = write_ros1(tmp_path / "g.bag", msgs)
    res = cli("localize", b, "--method", "fg", "--map", map_files(tmp_path / "map"), "--initial-pose", "0", "0", "0", "--out", tmp_path / "e.tum")
    assert res.code == 0, res.stderr
    assert f"{switched} scan messages in frame(s) laser_rear dropped" in res.stderr


def test_a_zero_quaternion_on_tf_static_is_an_error(tmp_path):
    msgs = simple_log(n=20)
    tf = T["geometry_msgs/msg/Transform"](translation=vec(0.1, 0, 0), rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=0.0))
    ts = T["geometry_msgs/msg/TransformStamped"](header=header(msgs[0][2], "base_link"), child_frame_id="laser", transform=tf)
    msgs[0] = (msgs[0][0], msgs[0][1], msgs[0][2], T["tf2_msgs/msg/TFMessage"](transforms=[ts]))
    b = write_ros1(tmp_path / "g.bag", msgs)
    res = cli("localize", b, "--method", "mcl", "--map", map_files(tmp_path / "map"), "--initial-pose", "0", "0", "0", "--out", tmp_path / "e.tum")
    assert_one_line_error(res, b)
    assert "quaternion of length 0" in res.stderr


def test_a_static_tf_beyond_a_kilometre_is_an_error(tmp_path, bag):
    res = cli("localize", bag, "--method", "odom", "--static-tf", "base_link", "laser", "1e300", "0", "0", "0", "0", "0", "--out", tmp_path / "e.tum")
    assert res.code == 1 and "within 1000 m" in res.stderr, res.stderr


@pytest.mark.parametrize("doc", ["imu:\n  gyro_bias_rad_s: [.nan, 0.0, 0.0]\n", "odometry:\n  linear_factor: .inf\n",
                                 "imu:\n  accel_bias_mps2: [0.0, .nan, 0.0]\n"])
def test_nan_in_calibration_values_is_an_error(tmp_path, doc):
    b = ros2_bag(tmp_path / "bag", tiny_records())
    calib = tmp_path / "calib.yaml"
    calib.write_text("schema: fgloc.calib/1\n" + doc)
    res = cli("localize", b, "--method", "ekf", "--calib", calib, "--out", tmp_path / "e.tum")
    assert_one_line_error(res, calib)
    assert "finite" in res.stderr


def test_evaluate_with_a_pose_at_1e300_is_an_error_without_numpy_warnings(tmp_path):
    gt, est = tmp_path / "gt.tum", tmp_path / "est.tum"
    gt.write_text("".join(f"{i} {0.1 * i} 0 0 0 0 0 1\n" for i in range(10)))
    est.write_text("".join(f"{i} {1e300 if i == 5 else 0.1 * i} 0 0 0 0 0 1\n" for i in range(10)))
    res = cli("evaluate", gt, est)
    assert_one_line_error(res, est)
    assert "line 6" in res.stderr and "RuntimeWarning" not in res.stderr


def _zstd_file_bag(path: Path, padding: int) -> Path:
    """A ROS 2 bag compressed per file (`compression_mode: file`), its storage file padded with
    `padding` zero bytes before compression (a bomb when large)."""
    zstd = _zstd()
    b = ros2_bag(path, tiny_records())
    db = next(b.glob("*.db3"))
    (b / (db.name + ".zstd")).write_bytes(zstd.compress(db.read_bytes() + b"\0" * padding))
    db.unlink()
    meta = b / "metadata.yaml"
    text = meta.read_text().replace("compression_format: ''", "compression_format: zstd").replace("compression_mode: ''", "compression_mode: file")
    meta.write_text(text.replace(f"- {db.name}", f"- {db.name}.zstd"))
    return b


def test_a_file_compressed_bag_reads_and_a_file_bomb_is_refused(tmp_path, monkeypatch):
    ok = _zstd_file_bag(tmp_path / "ok", 0)
    res = cli("localize", ok, "--method", "odom", "--out", tmp_path / "ok.tum")
    assert res.code == 0, res.stderr
    monkeypatch.setattr(baglimits, "MAX_INFLATED_BYTES", 2_000_000)  # the mechanism, at a test's scale
    bomb = _zstd_file_bag(tmp_path / "bomb", 30_000_000)
    assert sum(f.stat().st_size for f in bomb.iterdir()) < 100_000
    res = cli("localize", bomb, "--method", "odom", "--out", tmp_path / "e.tum")
    assert_one_line_error(res, bomb)
    assert "inflates to more than" in res.stderr
