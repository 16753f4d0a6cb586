"""Freiburg SLAM-benchmark relation files (Kuemmerle et al. 2009).

One relation per line: `t1 t2 x y z roll pitch yaw`, stamps in decimal seconds, the relative
pose `pose(t1)^-1 * pose(t2)` (the pose at t2 expressed in the frame of the pose at t1), with
fixed-axis roll, pitch, yaw in radians.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgloc.errors import TrajectoryError
from fgloc.io.tum import data_lines, parse_stamp
from fgloc.types import matrix_from_xyz_rpy

__all__ = ["Relations", "read_relations"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Relations:
    """Reference relative poses between pairs of stamps."""

    t1_ns: np.ndarray  # n, int64
    t2_ns: np.ndarray  # n, int64
    poses: np.ndarray  # n x 4 x 4, pose(t1)^-1 * pose(t2)
    source: str = ""

    def __len__(self) -> int:
        return len(self.t1_ns)


def read_relations(path: str | Path) -> Relations:
    """Read a `.relations` file; TrajectoryError (with the line number) on a malformed line."""
    path = Path(path)
    t1, t2, poses = [], [], []
    for number, fields in data_lines(path):
        if len(fields) != 8:
            raise TrajectoryError(
                f"line {number}: expected 8 fields (t1 t2 x y z roll pitch yaw), got {len(fields)}", path
            )
        try:
            a, b = parse_stamp(fields[0]), parse_stamp(fields[1])
            values = [float(v) for v in fields[2:]]
        except ValueError as err:
            raise TrajectoryError(f"line {number}: {err}", path) from err
        if not np.all(np.isfinite(values)):
            raise TrajectoryError(f"line {number}: relation holds NaN or inf", path)
        t1.append(a)
        t2.append(b)
        poses.append(matrix_from_xyz_rpy(*values))
    if not t1:
        raise TrajectoryError("no relations in file", path)
    return Relations(
        np.array(t1, dtype=np.int64), np.array(t2, dtype=np.int64), np.stack(poses), source=str(path)
    )
