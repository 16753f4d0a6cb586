"""Static transforms: collect edges parent -> child and resolve a sensor frame to the base frame."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from fgloc.errors import BagError, DataError
from fgloc.types import matrix_from_xyz_rpy

__all__ = ["MAX_EXTRINSIC_M", "StaticTransform", "TransformTree", "check_transform", "resolve_other_frames"]

MAX_EXTRINSIC_M = 1000.0  # a sensor mounted farther than this from the base is a wrong transform


def check_transform(parent: str, child: str, xyz, quat, where: str) -> None:
    """BagError for a transform that is no rigid motion: a quaternion of zero (or too small to
    normalise) length, or a translation beyond MAX_EXTRINSIC_M (NaN / inf are handled by the
    caller). A zero quaternion is not the identity: reading it as one mounts the sensor wrongly
    without a word."""
    norm = float(np.linalg.norm(np.asarray(quat, dtype=float)))
    if not norm > 1e-6:
        raise BagError(f"transform {parent} -> {child} on {where} has a quaternion of length {norm:.3g}: not a rotation")
    if float(np.max(np.abs(np.asarray(xyz, dtype=float)))) > MAX_EXTRINSIC_M:
        raise BagError(f"transform {parent} -> {child} on {where} is over {MAX_EXTRINSIC_M:g} m long: not a sensor mount")


def resolve_other_frames(sensor_log, tree: "TransformTree", base: str, source: str) -> None:
    """Scans and IMU messages whose frame differs from their stream's first frame: the
    extrinsic of each further frame from `tree`; those in a frame `tree` cannot reach are
    dropped with a warning (never read with an identity or another frame's extrinsic)."""
    for attr, kind in (("scans", "scan"), ("imu", "IMU")):
        records = getattr(sensor_log, attr)
        frames = {r.frame_id for r in records} - {"", base} - set(sensor_log.extrinsics)
        missing = set()
        for frame in sorted(frames):
            T = tree.lookup(base, frame)
            if T is None:
                missing.add(frame)
            else:
                sensor_log.extrinsics[frame] = T
        if missing:
            kept = [r for r in records if r.frame_id not in missing]
            sensor_log.warn(f"{kind} messages in frame(s) {', '.join(sorted(missing))} dropped: no transform from {base} "
                            f"(supply it with --static-tf {base} FRAME X Y Z ROLL PITCH YAW)", len(records) - len(kept))
            setattr(sensor_log, attr, kept)
            if not kept:
                raise DataError(f"no {kind} message left: none has a frame with a transform to {base}", source)


@dataclass(frozen=True, slots=True)
class StaticTransform:
    """Pose of `child` in `parent` (4 x 4), as one /tf_static entry or one `--static-tf`."""

    parent: str
    child: str
    matrix: np.ndarray

    @classmethod
    def from_words(cls, words: tuple[str, ...] | list[str]) -> "StaticTransform":
        """From `PARENT CHILD X Y Z ROLL PITCH YAW` (metres, radians), the `--static-tf` order."""
        if len(words) != 8:
            raise ValueError(f"a static transform needs 8 words (PARENT CHILD X Y Z ROLL PITCH YAW), got {len(words)}")
        parent, child, *nums = words
        try:
            values = [float(v) for v in nums]
        except ValueError as err:
            raise ValueError(f"static transform {parent} -> {child}: X Y Z ROLL PITCH YAW must be numbers") from err
        if not np.all(np.isfinite(values)):
            raise ValueError(f"static transform {parent} -> {child}: values must be finite")
        if max(abs(v) for v in values[:3]) > MAX_EXTRINSIC_M:
            raise ValueError(f"static transform {parent} -> {child}: X Y Z must be within {MAX_EXTRINSIC_M:g} m")
        return cls(parent, child, matrix_from_xyz_rpy(*values))


class TransformTree:
    """Undirected graph of static transforms; later edges for the same pair replace earlier ones,
    so overrides are added last."""

    def __init__(self) -> None:
        self._edges: dict[tuple[str, str], np.ndarray] = {}

    def add(self, tf: StaticTransform) -> None:
        self._edges.pop((tf.child, tf.parent), None)
        self._edges[(tf.parent.lstrip("/"), tf.child.lstrip("/"))] = tf.matrix

    def __contains__(self, frame: str) -> bool:
        return any(frame in edge for edge in self._edges)

    def lookup(self, target: str, source: str) -> np.ndarray | None:
        """Pose of `source` in `target` (T_target_source), or None when not connected."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return np.eye(4)
        neighbours: dict[str, list[tuple[str, np.ndarray]]] = {}
        for (parent, child), T in self._edges.items():
            neighbours.setdefault(parent, []).append((child, T))
            neighbours.setdefault(child, []).append((parent, np.linalg.inv(T)))
        seen = {target: np.eye(4)}
        queue = deque([target])
        while queue:
            frame = queue.popleft()
            for nxt, T in neighbours.get(frame, []):
                if nxt not in seen:
                    seen[nxt] = seen[frame] @ T
                    if nxt == source:
                        return seen[nxt]
                    queue.append(nxt)
        return None
