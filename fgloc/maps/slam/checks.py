"""Consistency checks of the mapper: every front-end registration against the odometry's own
prediction, and every loop closure against what the pose graph already knows.

Both are chi-square tests of an innovation (registration minus prediction) against the sum of
the prediction's covariance and the measurement's. A scan match is only informative in the
directions its geometry constrains (a corridor leaves the motion along it free): its covariance
is the inverse of its information with the weak directions' variance left large, so those
directions never fail the test, they are carried by the prediction instead.
"""

from __future__ import annotations

from collections import deque
from typing import Sequence

import numpy as np

__all__ = ["OdometryGate", "information_covariance", "loop_innovation_chi2"]

_MIN_INFO = 1e-6  # information below this (per unit^2) counts as none: variance 1e6


def _wrap(t: float) -> float:
    return float((t + np.pi) % (2 * np.pi) - np.pi)


def information_covariance(information: np.ndarray) -> np.ndarray:
    """Covariance of a measurement from its (possibly rank-deficient) information matrix: the
    eigen-directions with (almost) no information get a variance of 1e6."""
    H = 0.5 * (np.asarray(information, float) + np.asarray(information, float).T)
    lam, vec = np.linalg.eigh(H)
    return (vec / np.maximum(lam, _MIN_INFO)) @ vec.T


class OdometryGate:
    """Is a registered scan pose consistent with the odometry's prediction?

    The odometry step's standard deviations follow the model `xy` (a + b * distance, m) and
    `yaw` (a + b * |turn| + c * distance, rad), scaled by how large this robot's odometry
    errors really are: a robust (median-based) scale of the recent innovations of the accepted,
    well-constrained registrations, normalised by the model, never below `floor`. So a robot
    with poor wheels does not have its good matches refused, one with good wheels has them
    weigh as much as they deserve against the scans (the model is a generic bound, several
    times looser than good wheels), and a registration that jumps far outside what the wheels
    have been doing is refused on every robot.

    The innovations are those of the scan data alone: a registration fused with the odometry
    prior is pulled toward it by the prior's weight, and measuring the odometry's scatter on
    the fused pose would shrink the scale step by step as the prior tightens. The scatter also
    holds the registration's own noise: it is an upper bound of the odometry's error, which is
    the safe side (the scans are never trusted more than the data shows)."""

    def __init__(self, xy: Sequence[float], yaw: Sequence[float], *, chi2: float, history: int = 200,
                 min_history: int = 20, floor: float = 1.0, learn_bias: bool = False) -> None:
        self.xy = tuple(float(v) for v in xy)
        self.yaw = tuple(float(v) for v in yaw)
        self.chi2 = float(chi2)
        self.min_history = min_history
        self.floor = float(floor)
        self.learn_bias = learn_bias
        # raw innovations (against the uncorrected odometry) in the step's body frame, with the
        # step's length and model sigma: (e_x, e_y, distance, model_xy) and (e_yaw, distance, model_yaw)
        self._xy: deque[tuple[float, float, float, float]] = deque(maxlen=history)
        self._yaw: deque[tuple[float, float, float]] = deque(maxlen=history)

    def model_sigmas(self, d_odom: np.ndarray) -> np.ndarray:
        dist = float(np.hypot(d_odom[0], d_odom[1]))
        sxy = self.xy[0] + self.xy[1] * dist
        syaw = self.yaw[0] + self.yaw[1] * abs(float(d_odom[2])) + (self.yaw[2] if len(self.yaw) > 2 else 0.0) * dist
        return np.array([sxy, sxy, syaw])

    def scale(self) -> tuple[float, float]:
        """The odometry's error scale (xy, yaw) over the model, from the recent innovations:
        1.4826 times the median of |e| / model (yaw: a Gaussian's sigma; xy, with |e| the 2-d
        error's norm over sqrt(2): 1.23 times a Gaussian's, the safe side); the model itself
        until `min_history` innovations are in."""
        b_x, b_yaw = self.bias()
        z_xy = [np.hypot(ex - b_x * d, ey) / m for ex, ey, d, m in self._xy]
        z_yaw = [abs(e - b_yaw * d) / m for e, d, m in self._yaw]

        def robust(z: list, median_of_unit: float) -> float:
            return max(self.floor, float(np.median(z)) / median_of_unit) if len(z) >= self.min_history else 1.0
        return robust(z_xy, np.sqrt(2.0) / 1.4826), robust(z_yaw, 1.0 / 1.4826)

    def bias(self) -> tuple[float, float]:
        """The odometry's systematic error per metre travelled (along-track scale, yaw), when
        `learn_bias`: the median of the recent raw innovations over their steps' length (steps
        of at least 2 cm). A systematic error never shows in the scatter, yet it adds up step
        after step; corrected (`correct`), the scatter around it is the odometry's noise."""
        if not self.learn_bias:
            return 0.0, 0.0

        def per_m(rows: list) -> float:
            r = [e / d for e, d in rows if d >= 0.02]
            return float(np.median(r)) if len(r) >= self.min_history else 0.0
        return per_m([(ex, d) for ex, _, d, _ in self._xy]), per_m([(e, d) for e, d, _ in self._yaw])

    def correct(self, d_odom: np.ndarray) -> np.ndarray:
        """The odometry step with its measured systematic error (`bias`) removed."""
        b_x, b_yaw = self.bias()
        dist = float(np.hypot(d_odom[0], d_odom[1]))
        if dist == 0.0 or (b_x == 0.0 and b_yaw == 0.0):
            return np.asarray(d_odom, float)
        out = np.asarray(d_odom, float).copy()
        out[:2] *= 1.0 + b_x
        out[2] = _wrap(out[2] + b_yaw * dist)
        return out

    def sigmas(self, d_odom: np.ndarray) -> np.ndarray:
        s_xy, s_yaw = self.scale()
        return self.model_sigmas(d_odom) * np.array([s_xy, s_xy, s_yaw])

    def check(self, pred: np.ndarray, pose: np.ndarray, information: np.ndarray, d_odom: np.ndarray,
              sigmas: np.ndarray | None = None) -> tuple[bool, float]:
        """(consistent, chi-square) of world pose `pose` (a registration with information
        `information` over world x, y, yaw) against the odometry prediction `pred`; the
        odometry step's sigmas (body x, y, yaw) are `sigmas` when given, else `sigmas(d_odom)`."""
        e, R = self._innovation(pred, pose)
        sig = self.sigmas(d_odom) if sigmas is None else np.asarray(sigmas, float)
        S = R @ np.diag(sig ** 2) @ R.T + information_covariance(information)
        d2 = float(e @ np.linalg.solve(S, e))
        return d2 <= self.chi2, d2

    def observe(self, pred: np.ndarray, pose: np.ndarray, information: np.ndarray, d_odom: np.ndarray, *,
                prior: np.ndarray | None = None, prior_sigma: np.ndarray | None = None) -> None:
        """Feed the error scale with an accepted registration's innovation, in the directions
        the match pins down (the others say nothing about the odometry's error). `pose` was
        fused with a Gaussian prior at `prior` with `prior_sigma` (x, y, yaw; None: no prior):
        its shrinkage toward the prior is undone first (at the fused optimum the data's
        gradient balances the prior's, so the data alone sit at pose + C P (pose - prior), C
        the data's covariance, P the prior's information)."""
        cov = information_covariance(information)
        x = np.asarray(pose, float).copy()
        if prior is not None and prior_sigma is not None:
            d = x - np.asarray(prior, float)
            d[2] = _wrap(d[2])
            x = x + cov @ (d / np.asarray(prior_sigma, float) ** 2)
        e, R = self._innovation(pred, x)
        model = self.model_sigmas(d_odom)
        body = R.T @ e
        dist = float(np.hypot(d_odom[0], d_odom[1]))
        b_x, b_yaw = self.bias()  # `pred` is the corrected prediction (`correct`): add the correction back
        body[0] += b_x * dist
        body[2] += b_yaw * dist
        if cov[0, 0] < model[0] ** 2 and cov[1, 1] < model[1] ** 2:
            self._xy.append((float(body[0]), float(body[1]), dist, float(model[0])))
        if cov[2, 2] < model[2] ** 2:
            self._yaw.append((float(body[2]), dist, float(model[2])))

    @staticmethod
    def _innovation(pred: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = np.asarray(pose, float) - np.asarray(pred, float)
        e[2] = _wrap(e[2])
        c, s = np.cos(pred[2]), np.sin(pred[2])
        return e, np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # world innovation, body -> world


def loop_innovation_chi2(isam, key_a: int, key_b: int, est_a: np.ndarray, est_b: np.ndarray, measured: np.ndarray,
                         loop_information: np.ndarray) -> float:
    """Chi-square of a loop closure's measured relative pose a -> b (Pose2 between, `measured`)
    against the graph's current estimate of it, with the joint marginal covariance of the two
    poses from ISAM2 plus the loop measurement's own covariance (from its 3 x 3 information in
    the between factor's frame; weak directions count as unmeasured)."""
    import gtsam

    pa = gtsam.Pose2(*map(float, est_a))
    pb = gtsam.Pose2(*map(float, est_b))
    z_hat = pa.between(pb)
    z = gtsam.Pose2(*map(float, measured))
    e = gtsam.Pose2.Logmap(z_hat.between(z))  # in the frame of the predicted relative pose
    keys = gtsam.KeyVector()
    keys.append(key_a)
    keys.append(key_b)
    joint = isam.jointMarginalCovariance(keys)
    C = np.block([[joint.at(key_a, key_a), joint.at(key_a, key_b)], [joint.at(key_b, key_a), joint.at(key_b, key_b)]])
    J = np.hstack([-z_hat.inverse().AdjointMap(), np.eye(3)])  # d between / d (a, b) in tangent coordinates
    S = J @ C @ J.T + information_covariance(loop_information)
    return float(e @ np.linalg.solve(S, e))
