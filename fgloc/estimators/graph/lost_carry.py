"""The pose a lost graph still carries, with lidar odometry on (the map may end where the robot
drives).

A pose is lost when the map match and the lidar odometry fail together. Most often that is not
a robot carried off but one that drove where the map says little (its edge, a part the map's
own run saw only partly) and a submap that could not bridge it (dropped by a gap in the scans,
or a registration that failed once). The robot is then still most likely where the last tracked
pose, carried on by the odometry, puts it, and a candidate pose far from there that the map
proposes is a different hypothesis, not a correction. So, after a loss:

- the last tracked pose is carried on (`CarriedPose.step`): by the lidar odometry on the
  submap where it registers (graph/lidar_odom.py: the same gate against the wheel odometry), by
  the wheel odometry where it does not, its covariance grown by each step's. Where the carried
  pose does not contradict the map (the scan has too few returns on known cells, or enough of
  them on walls) and the submap is empty, the chain restarts from it, and when its own map
  match fits again (`on_map`) the submap restarts from the matched pose;
- it stays the pose the graph would follow: the hypothesis set holds it (as the tracked pose,
  scored by the partial-map likelihood, graph/partial_map.py) and it is put out, status
  degraded while the lidar odometry carries it and it does not contradict the map, lost
  otherwise;
- it is taken back (the graph restarts at it, keeping the submap) once its map match fits and
  it leads by the supervisor's ratio; a candidate outside its 99 % region must beat it by that
  ratio and keep the lead for `hold_s` (the supervisor's confirmation time) before the graph
  moves there (graph/supervisor.py, Evidence.hold_s);
- a gap in the scans drops its submap (the tracker's rule: the robot may have been moved
  unseen; the chain restarts from the carried pose) but not the carried pose: a robot moved
  unseen shows as a carried pose the map contradicts, which a candidate overtakes by the ratio
  once the hold is over (a recovery that waits `hold_s` longer; scan gaps of 1-2 s are common
  in real logs, and ending the carry at each let look-alikes metres away be taken at once).

    carry = CarriedPose(odom_noise, lidar, matcher, tracker)
    carry.start(pose, cov_map, odom_T)
    carry.step(pts, odom_T)      # each scan while lost
    carry.pose, carry.cov, carry.lidar_ok, carry.contradicted, carry.on_map, carry.since_m
    carry.outside(pose)          # the pose lies beyond the carried pose's 99 % region
    carry.stop()
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from fgloc.estimators.graph.dead_reckoning import CHI2_3DOF_99, DeadReckoning
from fgloc.estimators.graph.factors import cov3_world, odom_sigmas
from fgloc.types import planar_from_matrix, wrap_angle

__all__ = ["CarriedPose"]


def _rot3(th: float) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class CarriedPose:
    """The lost graph's carried pose (module docstring). `lidar`: graph/lidar_odom.py
    LidarOdometry (the tracker's, whose submap is kept); `tracker`: graph/tracker.py Tracker, for
    its map match's point selection and judgement (`_mapped`, `_unmapped`, `_judge`)."""

    def __init__(self, odom_noise, lidar, matcher, tracker, *, match_cov: np.ndarray) -> None:
        self.noise, self.lidar, self.matcher, self.tracker = odom_noise, lidar, matcher, tracker
        self.dr = DeadReckoning(odom_noise, p_moved=1.0, match_cov=match_cov)
        self.lidar_ok = False  # this scan's step was a lidar registration
        self.contradicted = False  # this scan misfits known cells at the carried pose
        self.on_map = False  # this scan's map match at the carried pose was accepted
        self.since_m = 0.0  # odometry distance since the loss
        self.stats = {"carried_lidar": 0, "carried_wheels": 0}

    @property
    def active(self) -> bool:
        return self.dr.pose is not None

    @property
    def pose(self) -> np.ndarray | None:
        return self.dr.pose

    @property
    def cov(self) -> np.ndarray | None:
        return self.dr.cov

    def start(self, pose: np.ndarray, cov_map: np.ndarray, odom_T: np.ndarray) -> None:
        self.dr.start(pose, cov_map, odom_T)
        self.lidar_ok = self.contradicted = self.on_map = False
        self.since_m = 0.0

    def stop(self) -> None:
        self.dr.stop()
        self.lidar_ok = self.on_map = False

    def outside(self, pose: np.ndarray) -> bool:
        """`pose` lies beyond the 99 % region of the carried pose (False: not active)."""
        return self.active and self.dr.mahalanobis2(pose) > CHI2_3DOF_99

    def cov_body(self) -> np.ndarray:
        """The carried pose's covariance in its own frame (a prior for the tracker)."""
        R = _rot3(float(self.dr.pose[2]))
        c = R.T @ self.dr.cov @ R
        return 0.5 * (c + c.T)

    def step(self, pts: np.ndarray, odom_T: np.ndarray) -> None:
        """Carry the pose on to this scan (module docstring)."""
        if not self.active:
            return
        dr = self.dr
        d = planar_from_matrix(np.linalg.inv(dr._odom) @ odom_T)
        self.since_m += math.hypot(d[0], d[1])
        prev = gtsam.Pose2(*map(float, dr.pose))
        self.lidar_ok = False
        step = None
        if self.lidar is not None and self.lidar.ready:
            q = np.diag(odom_sigmas(d, self.noise) ** 2)
            step = self.lidar.register(pts, prev, d, q, self.cov_body())
        if step is not None:
            new = prev.compose(gtsam.Pose2(*map(float, step.delta)))
            x, y, th = dr.pose
            dx, dy = new.x() - x, new.y() - y
            F = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
            dr.cov = F @ dr.cov @ F.T + cov3_world(new, step.covariance)
            dr.pose, dr._odom = np.array([new.x(), new.y(), wrap_angle(new.theta())]), odom_T
            self.lidar_ok = True
            self.stats["carried_lidar"] += 1
        else:
            dr.step(odom_T)
            self.stats["carried_wheels"] += 1
        g = dr.pose
        self.contradicted = not self.tracker._unmapped(pts, g)
        self.on_map = False
        keep = self.tracker._mapped(pts, g)
        if keep.sum() >= 20:
            res = self.matcher.match(pts[keep], g)
            failure, _ = self.tracker._judge(res, g, dr.cov)
            if failure is None:
                self.on_map = True
                dr.pose = np.asarray(res.pose, float).copy()
                dr.cov = np.asarray(res.covariance, float).copy()  # map frame, as the tracker's gate uses it
        if self.lidar is not None and (self.on_map or (not self.lidar.ready and not self.contradicted) or self.lidar_ok):
            self.lidar.insert(pts, gtsam.Pose2(*map(float, dr.pose)))  # the chain restarts from, or goes on at, the carried pose


def carried_evidence(carry: CarriedPose | None, lost: bool, leader, confirm_s: float) -> dict:
    """Evidence fields (graph/supervisor.py) while a lost pose is carried: the carried pose is
    taken back only when its own map match fits; a candidate beyond its 99 % region must keep
    its lead for the confirmation time; the status while lidar odometry carries it where the
    map says nothing."""
    if carry is None or not carry.active or not lost:
        return {}
    out = {"lost_carried_m": carry.since_m if carry.lidar_ok and not carry.contradicted else None}
    if leader is not None and leader.tracked:
        out.update(leader_fits=carry.on_map, leader_expected=carry.on_map)
    elif leader is not None and carry.outside(leader.pose):
        out["hold_s"] = confirm_s
    return out
