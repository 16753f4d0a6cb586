"""Dead reckoning: the wheel odometry alone (the paper's track prediction).

The odometry pose is interpolated at every scan stamp (every odometry stamp when the log has
no scans): linearly by default (as a tf lookup at the scan stamp would), or the nearest
odometry pose (`odom.interpolation: nearest`, how the Freiburg raw-odometry figures were
made). With an initial pose the track is expressed in the map frame:
map_T_base(t) = initial * odom_T_base(t0)^-1 * odom_T_base(t); without one it stays in `odom`.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from fgloc.errors import DataError
from fgloc.estimators.base import Estimate, Estimator, OdometryBuffer
from fgloc.types import OdomRecord, Record, ScanRecord, matrix_from_planar

__all__ = ["DESCRIPTION", "MAP", "REQUIRES", "DeadReckoning", "build", "config_input", "default_config", "parse_config"]

DESCRIPTION = "dead reckoning from the wheel odometry alone"
REQUIRES = ("odom",)
MAP = "none"


class DeadReckoning(Estimator):
    name = "odom"

    def __init__(
        self,
        *,
        output_at_scans: bool,
        initial_pose: tuple[float, float, float] | None = None,
        interpolation: str = "linear",
    ) -> None:
        self.output_at_scans = output_at_scans
        self.initial_pose = initial_pose
        self._odom = OdometryBuffer(interpolation=interpolation)
        self._pending: deque[int] = deque()  # scan stamps waiting for odometry to cover them
        self._anchor: np.ndarray | None = None  # initial * odom(t0)^-1

    def uses(self, record: Record) -> bool:
        return isinstance(record, OdomRecord) or (self.output_at_scans and isinstance(record, ScanRecord))

    def _estimate(self, stamp_ns: int) -> Estimate:
        return Estimate(stamp_ns, self._anchor @ self._odom.pose_at(stamp_ns))

    def feed(self, record: Record) -> list[Estimate]:
        if isinstance(record, ScanRecord):
            if self._anchor is not None and self._odom.covers(record.stamp_ns):
                return [self._estimate(record.stamp_ns)]
            self._pending.append(record.stamp_ns)
            return []
        assert isinstance(record, OdomRecord)
        if self._anchor is None:
            self._anchor = np.eye(4)
            if self.initial_pose is not None:
                self._anchor = matrix_from_planar(*self.initial_pose) @ np.linalg.inv(record.matrix)
        self._odom.add(record.stamp_ns, record.position, record.orientation)
        if not self.output_at_scans:
            return [self._estimate(record.stamp_ns)]
        out = []
        while self._pending and self._odom.covers(self._pending[0]):
            out.append(self._estimate(self._pending.popleft()))
        return out

    def finish(self) -> list[Estimate]:
        out = [self._estimate(t) for t in self._pending] if self._anchor is not None else []
        self._pending.clear()
        return out

    def config_in_effect(self) -> dict:
        return {
            "method": "odom",
            "output_at_scans": self.output_at_scans,
            "initial_pose": self.initial_pose,
            "interpolation": self._odom.interpolation,
        }


def default_config():
    """fgloc's config defaults (sections `input`, `odom`, ...)."""
    from fgloc.config import FglocConfig

    return FglocConfig()


def parse_config(doc, source):
    """A loaded fgloc config document (a subset of its sections)."""
    from fgloc.config import parse_config as parse_fgloc_config

    return parse_fgloc_config(doc, source)


def config_input(cfg):
    return cfg.input


def build(sensor_log, cfg, options) -> DeadReckoning:
    if not sensor_log.odom:
        raise DataError("dead reckoning needs odometry and the log has none", sensor_log.source)
    initial = options.initial_pose if options.initial_pose is not None else cfg.odom.initial_pose
    return DeadReckoning(output_at_scans=bool(sensor_log.scans), initial_pose=initial, interpolation=cfg.odom.interpolation)
