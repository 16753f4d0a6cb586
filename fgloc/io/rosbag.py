"""ROS1 `.bag` files and ROS2 bag folders (sqlite3, mcap) through rosbags' AnyReader.

`read_bag` turns a bag into a SensorLog: odometry, IMU and scan records in time order (header
stamps, int ns) and the sensor extrinsics from /tf_static (or /tf, where static frames are only
published there), overridden by transforms the caller gives.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from fgloc.errors import BagError, DataError
from fgloc.io.frames import StaticTransform, TransformTree
from fgloc.io.tidy import MAX_SCAN_BEAMS, tidy_stream
from fgloc.types import ImuRecord, OdomRecord, ScanRecord, SensorLog, matrix_from_xyz_quat

__all__ = ["DEFAULT_TOPICS", "MAX_MESSAGE_BYTES", "MSGTYPES", "read_bag", "bag_topics"]

log = logging.getLogger(__name__)

MSGTYPES = {
    "scan": "sensor_msgs/msg/LaserScan",
    "odom": "nav_msgs/msg/Odometry",
    "imu": "sensor_msgs/msg/Imu",
}
DEFAULT_TOPICS = {"scan": "/scan", "odom": "/odom", "imu": "/imu"}
TF_TYPE = "tf2_msgs/msg/TFMessage"
MAX_MESSAGE_BYTES = 8_000_000  # a LaserScan of MAX_SCAN_BEAMS ranges and intensities is 0.8 MB


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _vec3(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], dtype=float)


def _quat(q) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w], dtype=float)


def odom_from_msg(msg) -> OdomRecord:
    return OdomRecord(
        stamp_ns=_stamp_ns(msg.header),
        position=_vec3(msg.pose.pose.position),
        orientation=_quat(msg.pose.pose.orientation),
        linear_velocity=_vec3(msg.twist.twist.linear),
        angular_velocity=_vec3(msg.twist.twist.angular),
        pose_covariance=np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6),
        twist_covariance=np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6),
        frame_id=msg.header.frame_id.lstrip("/"),
        child_frame_id=msg.child_frame_id.lstrip("/"),
    )


def imu_from_msg(msg) -> ImuRecord:
    ocov = np.asarray(msg.orientation_covariance, dtype=float).reshape(3, 3)
    return ImuRecord(
        stamp_ns=_stamp_ns(msg.header),
        angular_velocity=_vec3(msg.angular_velocity),
        linear_acceleration=_vec3(msg.linear_acceleration),
        orientation=None if ocov[0, 0] == -1.0 else _quat(msg.orientation),
        orientation_covariance=ocov,
        angular_velocity_covariance=np.asarray(msg.angular_velocity_covariance, dtype=float).reshape(3, 3),
        linear_acceleration_covariance=np.asarray(msg.linear_acceleration_covariance, dtype=float).reshape(3, 3),
        frame_id=msg.header.frame_id.lstrip("/"),
    )


def scan_from_msg(msg) -> ScanRecord:
    if len(msg.ranges) > MAX_SCAN_BEAMS:
        raise BagError(f"a LaserScan has {len(msg.ranges)} beams, over the limit of {MAX_SCAN_BEAMS}")
    return ScanRecord(
        stamp_ns=_stamp_ns(msg.header),
        angle_min=float(msg.angle_min),
        angle_increment=float(msg.angle_increment),
        range_min=float(msg.range_min),
        range_max=float(msg.range_max),
        ranges=np.asarray(msg.ranges, dtype=np.float32),
        frame_id=msg.header.frame_id.lstrip("/"),
        time_increment=float(msg.time_increment),
        scan_time=float(msg.scan_time),
    )


_CONVERT = {"scan": scan_from_msg, "odom": odom_from_msg, "imu": imu_from_msg}
_FIELD = {"scan": "scans", "odom": "odom", "imu": "imu"}  # kind -> SensorLog attribute


def _bag_path(path: Path) -> Path:
    if not path.exists():
        raise BagError("bag not found", path)
    if path.is_file() and path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return path.parent  # a ROS2 bag's storage file: open its folder
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise BagError("folder is not a ROS2 bag (no metadata.yaml)", path)
    if path.is_file() and path.suffix not in (".db3", ".mcap"):
        try:
            with open(path, "rb") as fh:
                magic = fh.read(13)
        except OSError as err:
            raise BagError(f"cannot read bag: {err.strerror}", path) from err
        if magic != b"#ROSBAG V2.0\n":
            raise BagError("not a ROS1 bag (no '#ROSBAG V2.0' header) and not a ROS2 bag folder", path)
    return path


def default_typestore(path: Path):
    """The message definitions to read a ROS 2 bag by when it stores none (`ros2 bag record` on
    Foxy, Galactic and Humble writes metadata version 4 / 5 without them): the distro the
    metadata names (`ros_distro`, metadata version 6 on), else Humble, the LTS most robots run
    (the common messages - LaserScan, Odometry, Imu, TFMessage - are the same from Foxy to
    Kilted). None for ROS 1 bags, which always carry their definitions."""
    from rosbags.typesys import Stores, get_typestore

    meta = path / "metadata.yaml" if path.is_dir() else None
    if meta is None or not meta.is_file():
        return None
    distro = ""
    try:
        import yaml

        with open(meta, "rb") as fh:
            info = (yaml.safe_load(fh.read(1_000_000)) or {}).get("rosbag2_bagfile_information", {})
        distro = str(info.get("ros_distro", "") or "").strip().lower()
    except (OSError, ValueError, AttributeError, yaml.YAMLError):
        pass  # rosbags reports an unreadable metadata file itself, with its reason
    store = getattr(Stores, f"ROS2_{distro.upper()}", None) if distro.isidentifier() else None
    return get_typestore(store or Stores.ROS2_HUMBLE)


def _open(path: Path):
    from rosbags.highlevel import AnyReader

    reader = AnyReader([path], default_typestore=default_typestore(path))
    try:
        reader.open()
    except Exception as err:  # rosbags raises several types for unreadable bags
        hint = " (for a ROS1 bag, try `rosbag reindex`)" if path.suffix == ".bag" else ""
        raise BagError(f"cannot open bag: {_reason(err)}{hint}", path) from err
    return reader


def _reason(err: BaseException) -> str:
    """The first line of an exception's message, printable and short."""
    text = " ".join(str(a) for a in err.args) or type(err).__name__
    line = (text.splitlines() or [type(err).__name__])[0]
    line = "".join(c if c.isprintable() else "?" for c in line)
    return line if len(line) <= 160 else line[:157] + "..."


def _topic_table(reader) -> dict[str, tuple[str, int]]:
    out: dict[str, tuple[str, int]] = {}
    for c in reader.connections:
        t, n = out.get(c.topic, (c.msgtype, 0))
        out[c.topic] = (t, n + c.msgcount)
    return out


def bag_topics(path: str | Path) -> dict[str, tuple[str, int]]:
    """topic -> (message type, message count) of a bag."""
    path = _bag_path(Path(path))
    reader = _open(path)
    try:
        return _topic_table(reader)
    finally:
        reader.close()


def _select_topics(
    path: Path, topics: dict[str, tuple[str, int]], requested: dict[str, str | None]
) -> dict[str, str]:
    """kind -> topic. A requested topic must exist with the right type; otherwise the default
    name is used if present and of the right type, else the only topic of the right type."""
    chosen: dict[str, str] = {}
    for kind, msgtype in MSGTYPES.items():
        want = requested.get(kind)
        if want is not None:
            if want not in topics:
                same = sorted(t for t, (mt, _) in topics.items() if mt == msgtype)
                alt = f"; {msgtype} topics in the bag: {', '.join(same)}" if same else f"; the bag has no {msgtype} topic"
                raise BagError(f"topic {want} not in bag{alt}", path)
            if topics[want][0] != msgtype:
                raise BagError(f"topic {want} holds {topics[want][0]}, expected {msgtype}", path)
            chosen[kind] = want
            continue
        default = DEFAULT_TOPICS[kind]
        if default in topics and topics[default][0] == msgtype:
            chosen[kind] = default
            continue
        same = sorted(t for t, (mt, _) in topics.items() if mt == msgtype)
        if len(same) == 1:
            chosen[kind] = same[0]
        elif len(same) > 1:
            raise BagError(
                f"several {msgtype} topics ({', '.join(same)}) and none is {default}: "
                f"choose one with --{kind}-topic",
                path,
            )
    return chosen


def _transforms(reader, connections) -> Iterable[StaticTransform]:
    """The finite transforms of TFMessages (one with NaN / inf is skipped: a missing extrinsic
    is then reported with its fix, never used)."""
    for conn, _, raw in reader.messages(connections=connections):
        if len(raw) > MAX_MESSAGE_BYTES:
            raise BagError(f"a message on {conn.topic} is {len(raw)} bytes, over the limit of {MAX_MESSAGE_BYTES}")
        msg = reader.deserialize(raw, conn.msgtype)
        for tr in msg.transforms:
            xyz, q = _vec3(tr.transform.translation), _quat(tr.transform.rotation)
            if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(q)) and np.linalg.norm(q) < 1e9):
                continue
            T = matrix_from_xyz_quat(xyz, q)
            yield StaticTransform(tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"), T)


def _static_from_tf(reader, connections, odom_edge: tuple[str, str]) -> list[StaticTransform]:
    """Transforms on /tf that do not change over the bag (the moving odom -> base edge skipped)."""
    first: dict[tuple[str, str], StaticTransform] = {}
    moving: set[tuple[str, str]] = set()
    for tf in _transforms(reader, connections):
        key = (tf.parent, tf.child)
        if key == odom_edge or key in moving:
            continue
        if key not in first:
            first[key] = tf
        elif not np.allclose(first[key].matrix, tf.matrix, atol=1e-9):
            moving.add(key)
    return [tf for key, tf in first.items() if key not in moving]


def _tree(*layers: Sequence[StaticTransform]) -> TransformTree:
    """A tree of the layers' transforms; a later layer wins where two give the same pair."""
    tree = TransformTree()
    for layer in layers:
        for tf in layer:
            tree.add(tf)
    return tree


def read_bag(
    path: str | Path,
    *,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    imu_topic: str | None = None,
    static_tfs: Sequence[StaticTransform] = (),
    base_frame: str | None = None,
    require: Sequence[str] = ("odom",),
) -> SensorLog:
    """Read odometry, IMU and scans from a ROS1 or ROS2 bag.

    `require` lists the kinds ("odom", "imu", "scan") the caller cannot do without; a bag with
    none of them is an error. `static_tfs` override the bag's transforms.
    """
    path = _bag_path(Path(path))
    reader = _open(path)
    try:
        topics = _topic_table(reader)
        chosen = _select_topics(path, topics, {"scan": scan_topic, "odom": odom_topic, "imu": imu_topic})
        missing = [k for k in require if k not in chosen]
        if missing:
            listing = ", ".join(f"{t} ({mt})" for t, (mt, _) in sorted(topics.items())) or "none"
            raise BagError(
                f"no {' or '.join(MSGTYPES[k] for k in missing)} topic; topics in the bag: {listing}", path
            )
        sensor_log = SensorLog(source=str(path), topics=dict(chosen))
        by_topic = {topic: kind for kind, topic in chosen.items()}
        conns = [c for c in reader.connections if c.topic in by_topic]
        records: dict[str, list] = {kind: [] for kind in chosen}
        try:
            for conn, _, raw in reader.messages(connections=conns) if conns else ():
                if len(raw) > MAX_MESSAGE_BYTES:
                    raise BagError(
                        f"a message on {conn.topic} is {len(raw)} bytes, over the limit of {MAX_MESSAGE_BYTES}", path
                    )
                kind = by_topic[conn.topic]
                records[kind].append(_CONVERT[kind](reader.deserialize(raw, conn.msgtype)))
            static_conns = [c for c in reader.connections if c.topic == "/tf_static" and c.msgtype == TF_TYPE]
            bag_static = list(_transforms(reader, static_conns)) if static_conns else []
        except BagError as err:
            if err.path is None:
                raise BagError(str(err), path) from err
            raise
        except Exception as err:
            hint = " (for a ROS1 bag, try `rosbag reindex`)" if path.suffix == ".bag" else ""
            raise BagError(f"bag is truncated or corrupt: {_reason(err)}{hint}", path) from err
        for kind, recs in records.items():
            setattr(sensor_log, _FIELD[kind], tidy_stream(recs, chosen[kind], sensor_log))
        if not any(getattr(sensor_log, _FIELD[k]) for k in chosen):
            raise BagError(f"topics {', '.join(chosen.values())} hold no usable messages", path)

        odom_frame, base = "odom", base_frame or "base_link"
        if sensor_log.odom:
            odom_frame = sensor_log.odom[0].frame_id or odom_frame
            base = base_frame or sensor_log.odom[0].child_frame_id or base
        sensor_log.base_frame = base
        tree = _tree([], bag_static, static_tfs)
        wanted = {f for f in (_frame(sensor_log.scans), _frame(sensor_log.imu)) if f not in (None, "", base)}
        if any(tree.lookup(base, f) is None for f in wanted):
            tf_conns = [c for c in reader.connections if c.topic == "/tf" and c.msgtype == TF_TYPE]
            if tf_conns:
                try:
                    from_tf = _static_from_tf(reader, tf_conns, (odom_frame, base))
                except BagError as err:
                    raise BagError(str(err), path) from err
                except Exception as err:
                    raise BagError(f"bag is truncated or corrupt: {_reason(err)}", path) from err
                tree = _tree(from_tf, bag_static, static_tfs)
        for kind, frame in (("scan", _frame(sensor_log.scans)), ("imu", _frame(sensor_log.imu))):
            if frame is None or frame in ("", base):
                continue
            T = tree.lookup(base, frame)
            if T is None:
                raise DataError(
                    f"no transform from {base} to {frame} (the {kind} frame) in /tf_static or /tf; "
                    f"supply it with --static-tf {base} {frame} X Y Z ROLL PITCH YAW",
                    path,
                )
            sensor_log.extrinsics[frame] = T
        return sensor_log
    finally:
        reader.close()


def _frame(records: list) -> str | None:
    return records[0].frame_id if records else None
