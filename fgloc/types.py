"""Stamped records, planar and 3D pose helpers, and the Trajectory every estimator returns.

Stamps are integer nanoseconds everywhere inside fgloc. Poses are 4 x 4 homogeneous SE(3)
matrices (REP-103: x forward, y left, z up); planar helpers work on (x, y, yaw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Iterator, Union

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "ImuRecord",
    "OdomRecord",
    "Record",
    "ScanRecord",
    "SensorLog",
    "Trajectory",
    "matrix_from_planar",
    "planar_between",
    "planar_compose",
    "matrix_from_xyz_quat",
    "matrix_from_xyz_rpy",
    "interpolate_poses",
    "merge_records",
    "planar_from_matrix",
    "quat_from_matrix",
    "rotation_from_quat",
    "rpy_from_matrix",
    "wrap_angle",
]

NS_PER_S = 1_000_000_000


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Wrap radians into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def rotation_from_quat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of quaternions (... x 4, x y z w; normalised here) -> ... x 3 x 3.
    Plain numpy: scipy's Rotation costs ~100 us per call on single poses."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_from_xyz_quat(xyz: Iterable[float], quat_xyzw: Iterable[float]) -> np.ndarray:
    """4 x 4 pose from a translation and a quaternion (x, y, z, w, ROS order); a zero
    quaternion is read as the identity."""
    q = np.asarray(quat_xyzw, dtype=float)
    T = np.eye(4)
    if np.any(q != 0.0):
        T[:3, :3] = rotation_from_quat(q)
    T[:3, 3] = np.asarray(xyz, dtype=float)
    return T


def matrix_from_xyz_rpy(x: float, y: float, z: float, roll: float, pitch: float, yaw: float) -> np.ndarray:
    """4 x 4 pose from translation and fixed-axis roll, pitch, yaw (as tf2 / static_transform_publisher)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()
    T[:3, 3] = [x, y, z]
    return T


def matrix_from_planar(x: np.ndarray | float, y: np.ndarray | float, yaw: np.ndarray | float) -> np.ndarray:
    """4 x 4 pose(s) from planar x, y, yaw; vector inputs give n x 4 x 4."""
    x, y, yaw = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(yaw, float))
    T = np.zeros(x.shape + (4, 4))
    c, s = np.cos(yaw), np.sin(yaw)
    T[..., 0, 0], T[..., 0, 1], T[..., 1, 0], T[..., 1, 1] = c, -s, s, c
    T[..., 2, 2] = T[..., 3, 3] = 1.0
    T[..., 0, 3], T[..., 1, 3] = x, y
    return T


def planar_from_matrix(T: np.ndarray) -> np.ndarray:
    """(x, y, yaw) of pose(s): ... x 4 x 4 -> ... x 3."""
    yaw = np.arctan2(T[..., 1, 0], T[..., 0, 0])
    return np.stack([T[..., 0, 3], T[..., 1, 3], yaw], axis=-1)


def planar_compose(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The planar pose `a` (x, y, yaw) moved by `d`, a step in a's own frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1], a[2] + d[2]])


def planar_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The step from planar pose `a` to `b` in a's frame (yaw wrapped): planar_compose(a, it) = b."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(b[2] - a[2]))])


def rpy_from_matrix(T: np.ndarray) -> np.ndarray:
    """Fixed-axis roll, pitch, yaw of pose(s): ... x 4 x 4 -> ... x 3."""
    R = np.asarray(T)[..., :3, :3]
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_euler("xyz").reshape(R.shape[:-2] + (3,))


def quat_from_matrix(T: np.ndarray) -> np.ndarray:
    """Quaternion(s) (x, y, z, w, w >= 0) of pose(s) or rotations: ... x 4 x 4 or ... x 3 x 3 -> ... x 4."""
    R = np.asarray(T, dtype=float)[..., :3, :3]
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # Shepperd's method: pick the largest of w, x, y, z to divide by
    cands = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1)
    k = np.argmax(cands, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    r = np.sqrt(np.maximum(np.take_along_axis(cands, k[..., None], -1)[..., 0], 1e-300))
    s = 0.5 / r
    d21, d02, d10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    s21, s02, s10 = R[..., 2, 1] + R[..., 1, 2], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 0] + R[..., 0, 1]
    q_w = np.stack([d21 * s, d02 * s, d10 * s, 0.5 * r], -1)
    q_x = np.stack([0.5 * r, s10 * s, s02 * s, d21 * s], -1)
    q_y = np.stack([s10 * s, 0.5 * r, s21 * s, d02 * s], -1)
    q_z = np.stack([s02 * s, s21 * s, 0.5 * r, d10 * s], -1)
    q = np.choose(k[..., None], [q_w, q_x, q_y, q_z])
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


@dataclass(frozen=True, slots=True)
class OdomRecord:
    """nav_msgs/Odometry: pose of `child_frame` in `frame`, twist in `child_frame`."""

    stamp_ns: int
    position: np.ndarray  # 3, metres
    orientation: np.ndarray  # 4, quaternion x y z w
    linear_velocity: np.ndarray  # 3, m/s in child frame
    angular_velocity: np.ndarray  # 3, rad/s in child frame
    pose_covariance: np.ndarray  # 6 x 6 (x y z roll pitch yaw)
    twist_covariance: np.ndarray  # 6 x 6
    frame_id: str = "odom"
    child_frame_id: str = "base_link"
    topic: str = ""  # "" for the log's odometry stream; an extra input's topic (SensorLog.inputs)

    @property
    def matrix(self) -> np.ndarray:
        return matrix_from_xyz_quat(self.position, self.orientation)

    @property
    def planar(self) -> np.ndarray:
        """(x, y, yaw) of the pose."""
        return planar_from_matrix(self.matrix)

    @property
    def has_twist(self) -> bool:
        return bool(np.any(self.linear_velocity != 0.0) or np.any(self.angular_velocity != 0.0))


@dataclass(frozen=True, slots=True)
class ImuRecord:
    """sensor_msgs/Imu in `frame_id`; `orientation` is None when orientation_covariance[0] == -1."""

    stamp_ns: int
    angular_velocity: np.ndarray  # 3, rad/s
    linear_acceleration: np.ndarray  # 3, m/s^2, gravity included
    orientation: np.ndarray | None = None  # 4, x y z w
    orientation_covariance: np.ndarray = field(default_factory=lambda: np.diag([-1.0, 0.0, 0.0]))
    angular_velocity_covariance: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    linear_acceleration_covariance: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    frame_id: str = "imu_link"
    topic: str = ""  # "" for the log's IMU stream; an extra input's topic (SensorLog.inputs)


@dataclass(frozen=True, slots=True)
class ScanRecord:
    """sensor_msgs/LaserScan in `frame_id`. Ranges outside [range_min, range_max], inf and NaN
    are no-returns, as ROS defines them."""

    stamp_ns: int
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: np.ndarray  # n, float32 metres
    frame_id: str = "laser"
    time_increment: float = 0.0
    scan_time: float = 0.0
    beam_angles: np.ndarray | None = None  # n bearings of a deskewed scan (fgloc.deskew); None: angle_min + i * increment

    @property
    def angles(self) -> np.ndarray:
        """Beam bearings in the sensor frame, n."""
        if self.beam_angles is not None:
            return self.beam_angles
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    @property
    def valid(self) -> np.ndarray:
        """Mask of beams that are real returns, n."""
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= self.range_min) & (r <= self.range_max)

    def points(self) -> np.ndarray:
        """Valid returns as points in the sensor frame, m x 2."""
        mask = self.valid
        r = self.ranges[mask].astype(float)
        a = self.angles[mask]
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


Record = Union[OdomRecord, ImuRecord, ScanRecord]


def merge_records(*streams: Iterable[Record]) -> Iterator[Record]:
    """Merge record lists, each in time order, into one time-ordered stream.

    Ties keep the order of the arguments, so odometry given first precedes a scan at the same stamp.
    """
    import heapq

    return heapq.merge(*streams, key=lambda r: r.stamp_ns)


@dataclass(slots=True)
class SensorLog:
    """Everything an estimator needs from one recording: records by kind, in time order,
    the sensor extrinsics (frame -> 4 x 4 pose of that frame in base_link) and where it came from.

    `warnings` counts what was repaired on reading (duplicate stamps dropped, ...), keyed by a
    message; the CLI prints them once at the end of the run.
    """

    source: str
    odom: list[OdomRecord] = field(default_factory=list)
    imu: list[ImuRecord] = field(default_factory=list)
    scans: list[ScanRecord] = field(default_factory=list)
    extrinsics: dict[str, np.ndarray] = field(default_factory=dict)
    base_frame: str = "base_link"
    topics: dict[str, str] = field(default_factory=dict)  # kind -> topic read
    warnings: dict[str, int] = field(default_factory=dict)
    # further input topics a method asked for (robot_localization's odom1, imu1, pose0, ...):
    # topic -> records tagged with that topic, in time order
    inputs: dict[str, list] = field(default_factory=dict)

    def records(self, *, inputs: bool = False) -> Iterator[Record]:
        """All records in time order (odometry before IMU before scans at equal stamps); with
        `inputs`, the further input topics' records too (after the log's own at equal stamps)."""
        extra = list(self.inputs.values()) if inputs else []
        return merge_records(self.odom, self.imu, self.scans, *extra)

    def extrinsic(self, frame: str) -> np.ndarray:
        """Pose of `frame` in the base frame (identity for the base frame itself)."""
        if frame in ("", self.base_frame):
            return np.eye(4)
        return self.extrinsics[frame]

    def warn(self, message: str, count: int = 1) -> None:
        self.warnings[message] = self.warnings.get(message, 0) + count


class Trajectory:
    """Stamped poses: stamps_ns (n, int64), poses (n x 4 x 4), optional covariance (n x 6 x 6 of
    x y z roll pitch yaw; planar methods leave z, roll, pitch rows zero)."""

    __slots__ = ("covariance", "poses", "stamps_ns")

    def __init__(self, stamps_ns: np.ndarray, poses: np.ndarray, covariance: np.ndarray | None = None) -> None:
        self.stamps_ns = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        self.poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
        if len(self.stamps_ns) != len(self.poses):
            raise ValueError(f"{len(self.stamps_ns)} stamps but {len(self.poses)} poses")
        if covariance is not None:
            covariance = np.asarray(covariance, dtype=float).reshape(-1, 6, 6)
            if len(covariance) != len(self.poses):
                raise ValueError(f"{len(covariance)} covariances but {len(self.poses)} poses")
        self.covariance = covariance

    @classmethod
    def from_planar(
        cls, stamps_ns: np.ndarray, xyyaw: np.ndarray, covariance: np.ndarray | None = None
    ) -> "Trajectory":
        """From planar poses (n x 3: x, y, yaw)."""
        xyyaw = np.asarray(xyyaw, dtype=float).reshape(-1, 3)
        return cls(stamps_ns, matrix_from_planar(xyyaw[:, 0], xyyaw[:, 1], xyyaw[:, 2]), covariance)

    def __len__(self) -> int:
        return len(self.stamps_ns)

    def __repr__(self) -> str:
        return f"Trajectory({len(self)} poses, {self.duration_s:.1f} s)"

    @property
    def stamps_s(self) -> np.ndarray:
        """Stamps as float seconds (for plotting and interpolation weights only)."""
        return self.stamps_ns / NS_PER_S

    @property
    def duration_s(self) -> float:
        return float(self.stamps_ns[-1] - self.stamps_ns[0]) / NS_PER_S if len(self) else 0.0

    @property
    def positions(self) -> np.ndarray:
        """n x 3."""
        return self.poses[:, :3, 3]

    @property
    def xy(self) -> np.ndarray:
        """n x 2."""
        return self.poses[:, :2, 3]

    @property
    def yaw(self) -> np.ndarray:
        """n."""
        return np.arctan2(self.poses[:, 1, 0], self.poses[:, 0, 0])

    @property
    def planar(self) -> np.ndarray:
        """n x 3: x, y, yaw."""
        return planar_from_matrix(self.poses)

    @property
    def path_length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum()) if len(self) > 1 else 0.0

    def subset(self, index: np.ndarray) -> "Trajectory":
        cov = None if self.covariance is None else self.covariance[index]
        return Trajectory(self.stamps_ns[index], self.poses[index], cov)

    def relative_to_first(self) -> "Trajectory":
        """The trajectory expressed from its own first pose (first pose = identity)."""
        if not len(self):
            return self
        inv0 = np.linalg.inv(self.poses[0])
        return Trajectory(self.stamps_ns, inv0 @ self.poses, self.covariance)


def interpolate_poses(stamps_ns: np.ndarray, poses: np.ndarray, query_ns: np.ndarray) -> np.ndarray:
    """Poses at `query_ns` (m), linear in translation and slerp in rotation between the two
    neighbouring samples of (`stamps_ns` n, sorted; `poses` n x 4 x 4). Queries outside
    [stamps_ns[0], stamps_ns[-1]] are clamped to the ends. Returns m x 4 x 4."""
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    poses = np.asarray(poses, dtype=float)
    query_ns = np.asarray(query_ns, dtype=np.int64).reshape(-1)
    if len(stamps_ns) == 1:
        return np.repeat(poses[:1], len(query_ns), axis=0)
    hi = np.searchsorted(stamps_ns, query_ns, side="left").clip(1, len(stamps_ns) - 1)
    lo = hi - 1
    span = (stamps_ns[hi] - stamps_ns[lo]).astype(float)
    w = ((query_ns - stamps_ns[lo]) / np.where(span > 0, span, 1.0)).clip(0.0, 1.0)
    out = np.repeat(np.eye(4)[None], len(query_ns), axis=0)
    out[:, :3, 3] = (1 - w)[:, None] * poses[lo, :3, 3] + w[:, None] * poses[hi, :3, 3]
    q0, q1 = quat_from_matrix(poses[lo]), quat_from_matrix(poses[hi])  # m x 4
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot).clip(-1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-9
    a = np.where(small, 1 - w, np.sin((1 - w) * theta) / np.where(small, 1.0, sin))
    b = np.where(small, w, np.sin(w * theta) / np.where(small, 1.0, sin))
    out[:, :3, :3] = rotation_from_quat(a[:, None] * q0 + b[:, None] * q1)
    return out
