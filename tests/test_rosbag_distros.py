"""ROS 2 bags as the distros' `ros2 bag record` writes them: Humble and Galactic (sqlite3,
metadata version 5) and Foxy (version 4) store no message definitions; they are read with the
default definitions of the distro the metadata names, else Humble's."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import run_cli
from fgloc.io import read_log
from fgloc.sim import simulate


def legacy_bag(src: Path, dst: Path, *, version: int = 5, distro: str | None = None) -> Path:
    """A copy of the rosbags-written bag `src` in the layout of an older rosbag2: the sqlite
    schema of Foxy-Humble (no schema / metadata / message_definitions tables, no type hashes)
    and metadata of `version`, without definitions (and `ros_distro` only when given)."""
    info = yaml.safe_load((src / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    db_name = info["relative_file_paths"][0]
    dst.mkdir(parents=True)
    old = sqlite3.connect(src / db_name)
    new = sqlite3.connect(dst / db_name)
    new.executescript("""
        CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                            serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
        CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL, data BLOB NOT NULL);
        CREATE INDEX timestamp_idx ON messages (timestamp ASC);""")
    new.executemany("INSERT INTO topics VALUES (?, ?, ?, ?, ?)",
                    old.execute("SELECT id, name, type, serialization_format, offered_qos_profiles FROM topics"))
    new.executemany("INSERT INTO messages VALUES (?, ?, ?, ?)", old.execute("SELECT id, topic_id, timestamp, data FROM messages"))
    new.commit()
    new.close()
    old.close()
    topics = []
    for entry in info["topics_with_message_count"]:
        meta = entry["topic_metadata"]
        qos = meta.get("offered_qos_profiles", "")
        topics.append({"topic_metadata": {"name": meta["name"], "type": meta["type"], "serialization_format": "cdr",
                                          "offered_qos_profiles": qos if isinstance(qos, str) else yaml.safe_dump(qos)},
                       "message_count": entry["message_count"]})
    legacy = {"version": version, "storage_identifier": "sqlite3", "relative_file_paths": [db_name],
              "duration": info["duration"], "starting_time": info["starting_time"], "message_count": info["message_count"],
              "topics_with_message_count": topics, "compression_format": "", "compression_mode": ""}
    if version >= 5:
        legacy["files"] = info["files"]
    if distro is not None:
        legacy["ros_distro"] = distro
    (dst / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": legacy}))
    return dst


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    return simulate(tmp_path_factory.mktemp("distros") / "sim", world="office", route="calib-1m", seed=6)


def test_humble_layout_has_no_definitions(sim, tmp_path):
    bag = legacy_bag(sim.bag, tmp_path / "humble")
    tables = {r[0] for r in sqlite3.connect(bag / "bag.db3").execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert tables == {"topics", "messages"}
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 5 and "ros_distro" not in meta
    # rosbags alone cannot open it (the failure fgloc had)
    from rosbags.highlevel import AnyReader

    with pytest.raises(Exception, match="no type definitions"):
        AnyReader([bag]).open()


def test_humble_bag_localizes_as_the_bag_it_was_made_from(sim, tmp_path):
    humble = legacy_bag(sim.bag, tmp_path / "humble")
    start = [str(v) for v in sim.truth["start_pose_map"]]
    outs = {}
    for name, bag in (("original", sim.bag), ("humble", humble)):
        out = tmp_path / f"{name}.tum"
        res = run_cli("localize", bag, "--method", "fg", "--map", sim.bag.parent / "map.yaml", "--initial-pose", *start, "--out", out)
        assert res.code == 0, res.stderr
        outs[name] = out.read_text()
    assert len(outs["original"].splitlines()) == len(sim.scans) > 50
    assert outs["humble"] == outs["original"]


@pytest.mark.parametrize(("version", "distro"), [(4, None), (5, None), (5, "galactic"), (6, "humble"), (8, "jazzy")])
def test_older_layouts_read_back_the_same_records(sim, tmp_path, version, distro):
    log = read_log(legacy_bag(sim.bag, tmp_path / "bag", version=version, distro=distro))
    ref = read_log(sim.bag)
    assert [r.stamp_ns for r in log.scans] == [r.stamp_ns for r in ref.scans]
    assert np.array_equal(np.stack([r.ranges for r in log.scans]), np.stack([r.ranges for r in ref.scans]))
    assert [r.stamp_ns for r in log.odom] == [r.stamp_ns for r in ref.odom] and len(log.imu) == len(ref.imu)
    assert np.allclose(log.extrinsics["laser"], ref.extrinsics["laser"])


@pytest.mark.parametrize(("distro", "store"), [(None, "ROS2_HUMBLE"), ("foxy", "ROS2_FOXY"), ("jazzy", "ROS2_JAZZY"),
                                               ("rosbags", "ROS2_HUMBLE"), ("no such distro!", "ROS2_HUMBLE")])
def test_typestore_follows_the_metadata_distro(sim, tmp_path, monkeypatch, distro, store):
    import rosbags.typesys as typesys

    from fgloc.io import rosbag

    bag = legacy_bag(sim.bag, tmp_path / "bag", distro=distro)
    asked = []
    real = typesys.get_typestore
    monkeypatch.setattr(typesys, "get_typestore", lambda s: asked.append(s) or real(s))
    assert rosbag.default_typestore(bag) is not None
    assert [s.name for s in asked] == [store]
    assert rosbag.default_typestore(sim.bag.parent / "map.yaml") is None  # not a ROS 2 bag folder
