"""Static transforms: collect edges parent -> child and resolve a sensor frame to the base frame."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from fgloc.types import matrix_from_xyz_rpy

__all__ = ["StaticTransform", "TransformTree"]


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
