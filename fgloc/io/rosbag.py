"""ROS1 `.bag` files and ROS2 bag folders (sqlite3, mcap) through rosbags' AnyReader.

`read_bag` turns a bag into a SensorLog: odometry, IMU and scan records in time order (header
stamps, int ns) and the sensor extrinsics from /tf_static (or /tf, where static frames are only
published there), overridden by transforms the caller gives.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from fgloc.errors import BagError, DataError
from fgloc.io.baglimits import check_bag_files, install_caps
from fgloc.io.frames import StaticTransform, TransformTree, check_transform, resolve_other_frames
from fgloc.io.tidy import MAX_SCAN_BEAMS, tidy_stream
from fgloc.types import ImuRecord, OdomRecord, ScanRecord, SensorLog, matrix_from_xyz_quat

__all__ = ["BASE_FRAMES", "DEFAULT_TOPICS", "MAX_MESSAGE_BYTES", "MSGTYPES", "read_bag", "bag_topics"]

log = logging.getLogger(__name__)

MSGTYPES = {
    "scan": "sensor_msgs/msg/LaserScan",
    "odom": "nav_msgs/msg/Odometry",
    "imu": "sensor_msgs/msg/Imu",
}
DEFAULT_TOPICS = {"scan": "/scan", "odom": "/odom", "imu": "/imu"}
TF_TYPE = "tf2_msgs/msg/TFMessage"
ODOM_FRAME = "odom"  # REP-105: the continuous frame wheel odometry is published in
BASE_FRAMES = ("base_link", "base_footprint")  # tried in order when no base frame is given
MOUNTING_TOLERANCE = 1e-3  # a /tf edge that varies less than this (m, ~rad per matrix entry) is a fixed mounting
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


def pose_from_msg(msg) -> OdomRecord:
    """geometry_msgs/PoseWithCovarianceStamped as an OdomRecord of which only the pose counts
    (pose in header.frame_id; no twist)."""
    return OdomRecord(
        stamp_ns=_stamp_ns(msg.header),
        position=_vec3(msg.pose.pose.position),
        orientation=_quat(msg.pose.pose.orientation),
        linear_velocity=np.zeros(3),
        angular_velocity=np.zeros(3),
        pose_covariance=np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6),
        twist_covariance=np.zeros((6, 6)),
        frame_id=msg.header.frame_id.lstrip("/"),
        child_frame_id="",
    )


def twist_from_msg(msg) -> OdomRecord:
    """geometry_msgs/TwistWithCovarianceStamped as an OdomRecord of which only the twist counts
    (twist in header.frame_id, the sensor's frame)."""
    return OdomRecord(
        stamp_ns=_stamp_ns(msg.header),
        position=np.zeros(3),
        orientation=np.array([0.0, 0.0, 0.0, 1.0]),
        linear_velocity=_vec3(msg.twist.twist.linear),
        angular_velocity=_vec3(msg.twist.twist.angular),
        pose_covariance=np.zeros((6, 6)),
        twist_covariance=np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6),
        frame_id="",
        child_frame_id=msg.header.frame_id.lstrip("/"),
    )


# message types of the further input topics a method may ask for (SensorLog.inputs)
INPUT_MSGTYPES = {
    "odom": "nav_msgs/msg/Odometry",
    "imu": "sensor_msgs/msg/Imu",
    "pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "twist": "geometry_msgs/msg/TwistWithCovarianceStamped",
}
_CONVERT = {"scan": scan_from_msg, "odom": odom_from_msg, "imu": imu_from_msg, "pose": pose_from_msg, "twist": twist_from_msg}
_FIELD = {"scan": "scans", "odom": "odom", "imu": "imu"}  # kind -> SensorLog attribute


def _bag_path(path: Path) -> Path:
    if not path.exists():
        raise BagError("bag not found", path)
    check_bag_files(path)  # regular files only; metadata.yaml within our YAML limits (fgloc.io.baglimits)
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

    install_caps()  # decompression capped while it inflates (fgloc.io.baglimits)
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
            check_transform(tr.header.frame_id, tr.child_frame_id, xyz, q, conn.topic)
            T = matrix_from_xyz_quat(xyz, q)
            yield StaticTransform(tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"), T)


def _static_from_tf(reader, connections, odom_edge: tuple[str, str]) -> list[StaticTransform]:
    """Transforms on /tf that do not change over the bag (the moving odom -> base edge skipped).
    A joint republished with jitter far below a planar lidar's resolution (a tilt unit holding
    its angle) counts as unchanging: its first value is used."""
    first: dict[tuple[str, str], StaticTransform] = {}
    moving: set[tuple[str, str]] = set()
    for tf in _transforms(reader, connections):
        key = (tf.parent, tf.child)
        if key == odom_edge or key in moving:
            continue
        if key not in first:
            first[key] = tf
        elif not np.allclose(first[key].matrix, tf.matrix, atol=MOUNTING_TOLERANCE):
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
    inputs: Mapping[str, str] | None = None,
) -> SensorLog:
    """Read odometry, IMU and scans from a ROS1 or ROS2 bag.

    `require` lists the kinds ("odom", "imu", "scan") the caller cannot do without; a bag with
    none of them is an error. `static_tfs` override the bag's transforms. `inputs` (topic ->
    kind of INPUT_MSGTYPES) are further topics read into `SensorLog.inputs`, their records
    tagged with the topic; one absent from the bag is left out (the method says so), one of
    another type is an error.
    """
    path = _bag_path(Path(path))
    reader = _open(path)
    try:
        topics = _topic_table(reader)
        chosen = _select_topics(path, topics, {"scan": scan_topic, "odom": odom_topic, "imu": imu_topic})
        # odometry from /tf only when the bag has no odometry topic at all: an /odom of another
        # type is a mistake to report, not a reason to read something else
        tf_odom = (_odom_from_tf(reader, path, base_frame)
                   if "odom" not in chosen and odom_topic is None and DEFAULT_TOPICS["odom"] not in topics else None)
        missing = [k for k in require if k not in chosen and not (k == "odom" and tf_odom)]
        if missing:
            listing = ", ".join(f"{t} ({mt})" for t, (mt, _) in sorted(topics.items())) or "none"
            raise BagError(
                f"no {' or '.join(MSGTYPES[k] for k in missing)} topic; topics in the bag: {listing}", path
            )
        sensor_log = SensorLog(source=str(path), topics=dict(chosen))
        by_topic = {topic: kind for kind, topic in chosen.items()}
        extra = {}
        for topic, kind in (inputs or {}).items():
            if topic in by_topic or topic not in topics:
                continue
            if topics[topic][0] != INPUT_MSGTYPES[kind]:
                raise BagError(f"topic {topic} holds {topics[topic][0]}, expected {INPUT_MSGTYPES[kind]}", path)
            extra[topic] = kind
        conns = [c for c in reader.connections if c.topic in by_topic or c.topic in extra]
        records: dict[str, list] = {kind: [] for kind in chosen}
        extra_records: dict[str, list] = {topic: [] for topic in extra}
        try:
            for conn, _, raw in reader.messages(connections=conns) if conns else ():
                if len(raw) > MAX_MESSAGE_BYTES:
                    raise BagError(
                        f"a message on {conn.topic} is {len(raw)} bytes, over the limit of {MAX_MESSAGE_BYTES}", path
                    )
                if conn.topic in extra:
                    rec = _CONVERT[extra[conn.topic]](reader.deserialize(raw, conn.msgtype))
                    extra_records[conn.topic].append(dataclasses.replace(rec, topic=conn.topic))
                    continue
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
        for topic, recs in extra_records.items():
            sensor_log.inputs[topic] = tidy_stream(recs, topic, sensor_log)
        if tf_odom:
            label, recs = tf_odom
            sensor_log.topics["odom"] = label
            sensor_log.odom = tidy_stream(recs, label, sensor_log)
        if not any(getattr(sensor_log, _FIELD[k]) for k in chosen) and not sensor_log.odom:
            raise BagError(f"topics {', '.join(chosen.values())} hold no usable messages", path)

        odom_frame, base = "odom", base_frame or "base_link"
        if sensor_log.odom:
            odom_frame = sensor_log.odom[0].frame_id or odom_frame
            base = base_frame or sensor_log.odom[0].child_frame_id or base
        sensor_log.base_frame = base
        tree = _tree([], bag_static, static_tfs)
        extra_imu = [recs for topic, recs in sensor_log.inputs.items() if extra[topic] == "imu"]
        wanted = {f for recs in (sensor_log.scans, sensor_log.imu, *extra_imu) for f in {r.frame_id for r in recs} if f not in ("", base)}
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
        for kind, frame in (("scan", _frame(sensor_log.scans)), ("imu", _frame(sensor_log.imu)),
                            *(("imu", _frame(recs)) for recs in extra_imu)):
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
        resolve_other_frames(sensor_log, tree, base, str(path))
        return sensor_log
    finally:
        reader.close()


def _frame(records: list) -> str | None:
    return records[0].frame_id if records else None


# ---------------------------------------------------------------- odometry from /tf
def _odom_from_tf(reader, path: Path, base_frame: str | None) -> tuple[str, list[OdomRecord]] | None:
    """Wheel odometry as the /tf transform odom -> base, for bags without an odometry topic
    (many robots publish only the tf). The base is `base_frame`, else the first of BASE_FRAMES
    the odom frame's moving child reaches: the moving edge odom -> child is composed with the
    constant transform child -> base when they differ (odom -> base_footprint -> base_link).
    Returns (a label for the source, the records), or None when /tf holds no such edge."""
    tf_conns = [c for c in reader.connections if c.topic == "/tf" and c.msgtype == TF_TYPE]
    if not tf_conns:
        return None
    moving: dict[str, list[tuple[int, np.ndarray]]] = {}  # child of odom -> [(stamp_ns, T)]
    first: dict[tuple[str, str], np.ndarray] = {}  # every other edge: its first value
    changed: set[tuple[str, str]] = set()  # edges whose value changes (not a mounting)
    try:
        for conn, _, raw in reader.messages(connections=tf_conns):
            if len(raw) > MAX_MESSAGE_BYTES:
                raise BagError(f"a message on {conn.topic} is {len(raw)} bytes, over the limit of {MAX_MESSAGE_BYTES}", path)
            for tr in reader.deserialize(raw, conn.msgtype).transforms:
                parent, child = tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/")
                xyz, q = _vec3(tr.transform.translation), _quat(tr.transform.rotation)
                if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(q)) and 0.5 < np.linalg.norm(q) < 2.0):
                    continue  # a broken transform is not a pose (tidy_stream never sees it)
                T = matrix_from_xyz_quat(xyz, q)
                if parent == ODOM_FRAME:
                    moving.setdefault(child, []).append((_stamp_ns(tr.header), T))
                elif (parent, child) not in first:
                    first[(parent, child)] = T
                elif not np.allclose(first[(parent, child)], T, atol=MOUNTING_TOLERANCE):
                    changed.add((parent, child))
    except BagError:
        raise
    except Exception as err:
        raise BagError(f"bag is truncated or corrupt: {_reason(err)}", path) from err
    if not moving:
        return None
    tree = _tree([StaticTransform(p, c, T) for (p, c), T in first.items() if (p, c) not in changed])
    for base in (base_frame,) if base_frame else BASE_FRAMES:
        for child, samples in sorted(moving.items(), key=lambda kv: (kv[0] != base, -len(kv[1]))):
            offset = tree.lookup(child, base)  # base in child; None when not linked by a constant transform
            if offset is None or len(samples) < 2:
                continue
            label = f"/tf ({ODOM_FRAME} -> {child})" if child == base else f"/tf ({ODOM_FRAME} -> {child} -> {base})"
            log.info("%s: odometry from %s, %d samples", path, label, len(samples))
            return label, [_odom_record(stamp, T @ offset, base) for stamp, T in samples]
    if base_frame:
        raise DataError(
            f"no odometry topic, and /tf has no {ODOM_FRAME} -> {base_frame} transform (children of {ODOM_FRAME}: "
            f"{', '.join(sorted(moving))}); choose the robot's base with --base-frame",
            path,
        )
    return None


def _odom_record(stamp_ns: int, T: np.ndarray, base: str) -> OdomRecord:
    """An Odometry record of a tf pose: the pose only (no twist, no covariance), as the
    Freiburg logs' odometry, so estimators use pose differences."""
    from scipy.spatial.transform import Rotation

    return OdomRecord(
        stamp_ns=stamp_ns, position=T[:3, 3].copy(), orientation=Rotation.from_matrix(T[:3, :3]).as_quat(),
        linear_velocity=np.zeros(3), angular_velocity=np.zeros(3), pose_covariance=np.zeros((6, 6)),
        twist_covariance=np.zeros((6, 6)), frame_id=ODOM_FRAME, child_frame_id=base,
    )
