"""Readers and writers: bags, CARMEN logs, TUM trajectories, map_server maps.

`read_log` is the one entry point that turns any supported recording into a SensorLog.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

from fgloc.errors import BagError
from fgloc.io.frames import StaticTransform
from fgloc.types import SensorLog

__all__ = ["CARMEN_SUFFIXES", "read_log"]

CARMEN_SUFFIXES = (".clf", ".log", ".gz", ".carmen")


def read_log(
    path: str | Path,
    *,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    imu_topic: str | None = None,
    static_tfs: Sequence[StaticTransform] = (),
    base_frame: str | None = None,
    require: Sequence[str] = ("odom",),
    inputs: Mapping[str, str] | None = None,
) -> SensorLog:
    """Read a ROS1 bag, a ROS2 bag folder (or its .db3 / .mcap file) or a CARMEN log.
    `inputs`: further topics (topic -> kind) a method reads besides the log's own streams
    (bags only; a CARMEN log has one stream of each kind)."""
    path = Path(path)
    if not path.exists():
        raise BagError("file not found", path)
    if path.is_file() and path.suffix.lower() in CARMEN_SUFFIXES:
        from fgloc.io.carmen import read_carmen

        sensor_log = read_carmen(path)
        for tf in static_tfs:
            if tf.parent == sensor_log.base_frame and tf.child == "laser":
                sensor_log.extrinsics["laser"] = tf.matrix
        missing = [k for k in require if not getattr(sensor_log, {"scan": "scans"}.get(k, k))]
        if missing:
            raise BagError(f"log has no {' or '.join(missing)} data", path)
        return sensor_log
    from fgloc.io.rosbag import read_bag

    return read_bag(
        path, scan_topic=scan_topic, odom_topic=odom_topic, imu_topic=imu_topic, static_tfs=static_tfs, base_frame=base_frame,
        require=require, inputs=inputs,
    )
