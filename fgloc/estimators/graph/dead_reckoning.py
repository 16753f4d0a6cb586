"""Where a robot whose pose was lost most likely is: its last tracked pose carried on by the
odometry, with a covariance that grows with the motion (a prior for the candidate poses).

A pose is lost when its scan matches fail, not because the robot jumped: the scans kept coming
and the odometry kept observing the motion, so the robot is most likely where the odometry has
carried the last tracked pose. It may also have been moved (carried, pushed) where the wheels
did not see it. The prior of a candidate pose x is therefore a two-part mixture,

    p(x) = (1 - p_moved) exp(-m^2(x) / 2) + p_moved

(m^2: the Mahalanobis distance of x from the dead-reckoned pose under its covariance plus the
uncertainty of the candidate's own scan match), and `log_prior(x)` = log(p(x) / p_moved): 0 for
a pose far from the dead-reckoned one, at most log(1 / p_moved) at it. Added to the
log-likelihood ratios of the hypothesis set (graph/hypotheses.py), a candidate at the
dead-reckoned pose is taken on its first scan when it fits as well as the others, and a pose
elsewhere (a kidnapping) is taken once the scans favour it by more than that bound.

    dr = DeadReckoning(odom_noise, p_moved=0.05, match_cov=HANDOVER_COV)
    dr.start(pose, cov_map, odom_T)   # the last tracked pose at the loss, its covariance (map frame)
    dr.step(odom_T)                   # carried on by each odometry step, the covariance grown
    dr.log_prior(pose)                # the candidate's log-prior bonus (0 when not active)
    dr.expected(pose)                 # the pose lies within the dead-reckoned 99 % region
    dr.stop()                         # the pose is settled, or a gap in the scans voids the prior
"""

from __future__ import annotations

import math

import numpy as np

from fgloc.estimators.graph.factors import odom_sigmas
from fgloc.types import planar_from_matrix, wrap_angle

__all__ = ["CHI2_3DOF_99", "DeadReckoning"]

CHI2_3DOF_99 = 11.345  # 99 % quantile of the chi-square distribution with 3 degrees of freedom


class DeadReckoning:
    """The dead-reckoned pose after a loss and the prior it gives candidates (module docstring)."""

    def __init__(self, odom_noise, *, p_moved: float, match_cov: np.ndarray) -> None:
        self.noise = odom_noise
        self.p_moved = float(min(max(p_moved, 1e-9), 1.0))
        self.match_cov = np.asarray(match_cov, float)
        self.pose: np.ndarray | None = None  # x, y, yaw (map)
        self.cov: np.ndarray | None = None  # 3 x 3 (map frame)
        self._odom: np.ndarray | None = None

    @property
    def active(self) -> bool:
        return self.pose is not None and self.p_moved < 1.0

    def start(self, pose: np.ndarray, cov_map: np.ndarray, odom_T: np.ndarray) -> None:
        self.pose, self.cov, self._odom = np.asarray(pose, float).copy(), np.asarray(cov_map, float).copy(), odom_T

    def stop(self) -> None:
        self.pose = self.cov = self._odom = None

    def step(self, odom_T: np.ndarray) -> None:
        """Carry the pose on by the odometry since the last step; grow the covariance by the
        odometry noise model of the step (graph/factors.py odom_sigmas) and by the yaw
        uncertainty swept along the step's translation (first-order propagation)."""
        if self.pose is None:
            return
        d = planar_from_matrix(np.linalg.inv(self._odom) @ odom_T)
        self._odom = odom_T
        x, y, th = self.pose
        c, s = math.cos(th), math.sin(th)
        dx, dy = c * d[0] - s * d[1], s * d[0] + c * d[1]  # the step in the map frame
        F = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
        sig = odom_sigmas(d, self.noise)
        heading = math.atan2(dy, dx) if math.hypot(dx, dy) > 1e-9 else th
        ch, sh = math.cos(heading), math.sin(heading)
        R = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])
        self.cov = F @ self.cov @ F.T + R @ np.diag(sig**2) @ R.T
        self.pose = np.array([x + dx, y + dy, wrap_angle(th + d[2])])

    def mahalanobis2(self, pose: np.ndarray) -> float:
        """Squared Mahalanobis distance of `pose` from the dead-reckoned pose (inf: not active)."""
        if self.pose is None:
            return math.inf
        e = np.asarray(pose, float) - self.pose
        e[2] = wrap_angle(e[2])
        return float(e @ np.linalg.solve(self.cov + self.match_cov, e))

    def log_prior(self, pose: np.ndarray) -> float:
        """log(p(pose) / p_moved) of the two-part mixture (module docstring); 0 when not active."""
        if not self.active:
            return 0.0
        m2 = self.mahalanobis2(pose)
        return float(math.log1p((1.0 - self.p_moved) / self.p_moved * math.exp(-0.5 * min(m2, 1e3))))

    def expected(self, pose: np.ndarray) -> bool:
        """The pose lies within the 99 % region of the dead-reckoned pose."""
        return self.active and self.mahalanobis2(pose) <= CHI2_3DOF_99
