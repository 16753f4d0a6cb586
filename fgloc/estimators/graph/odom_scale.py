"""The wheel odometry's scale, estimated online from the scan-to-map matches (map-based fg).

Wheel odometry integrates encoder counts with the nominal wheel radius and track: a radius
off by e makes every reported distance 1 / (1 + e) of the true one, and a skid-steer base
reports its turns by its effective-track factor too large. Both are scales: slowly varying
(tyre wear, load, floor) and the same over every step. Left in, the odometry factors of the
smoother pull every pose back along the track by the scale error of the steps behind it, and a
stretch the scans cannot fix along the track (a corridor) is dead-reckoned with that error.

Two scalar Kalman filters (distance scale, turn scale), each a random walk per metre driven /
per radian turned around a prior of 1:
- the distance scale is measured on straight stretches (the odometry turns at most
  straight_max_rad from the stretch's first match): every accepted, non-degenerate match in the
  stretch gives its displacement from the first one projected on the odometry's direction of
  travel (rotated into the map by the first match's heading), against the odometry's distance;
  the weighted least-squares slope of a line through them (its intercept takes the first
  match's own error) is one measurement, with the slope's variance plus the odometry's random
  walk (`random_var_per_m`) over the stretch. A stamp offset L between the scans and the
  odometry (a late driver stamp, the sweep's first-beam stamp) makes each match show the
  odometry's position L earlier, v * L behind; where the speed changes along the stretch
  (the ramp out of a turn) that term grows with the distance and biases the slope by
  L * dv/ds. So the fit also has a term in the odometry's speed at each match, its coefficient
  (the offset) held by a prior of `lag_sigma_s`: at constant speed it is the intercept's and
  stays at 0, where the speed varies it takes the offset instead of the slope. A stretch closes after baseline_m, or when it
  turns (if it is at least baseline_m / 2 long by then);
- the turn scale: the matched heading change between two matches against the odometry's turn,
  once the odometry has turned baseline_rad; its variance is the two matches' yaw variances plus
  the odometry's yaw random walk;
- measurements do not overlap (the match errors of consecutive ones are then independent);
- an innovation beyond `gate` sigmas (a slip burst, a match in a wrong minimum) is not taken;
- the estimate is clamped to 1 +- max_dev (a scale beyond it is a wrong configuration, not wear).

    scale = OdomScale(cfg.odom_scale, cfg.odom)
    delta = scale.apply(delta)                       # an odometry increment, corrected
    scale.observe(match_pose, match_cov, odom_T, t)  # an accepted match of a confirmed pose (t: its stamp, ns)
    scale.reset_baseline()                           # a new segment (a relocalisation)
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from fgloc.estimators.graph.config import OdomNoise, OdomScaleConfig
from fgloc.types import wrap_angle

__all__ = ["OdomScale", "ScalarScale"]


class ScalarScale:
    """A scale s with variance P: a random walk of `walk_var` per unit of travel, measured as
    z = s * o + noise."""

    def __init__(self, prior_sigma: float, walk_var: float, max_dev: float, gate: float) -> None:
        self.value, self.var = 1.0, prior_sigma**2
        self.walk_var, self.max_dev, self.gate = walk_var, max_dev, gate
        self.updates = self.rejected = 0

    def travel(self, amount: float) -> None:
        self.var += self.walk_var * abs(amount)

    def update(self, z: float, o: float, r: float) -> bool:
        """Take the measurement z = s * o (variance r); False when beyond the gate."""
        y = z - self.value * o
        s = o * o * self.var + r
        if y * y > self.gate**2 * s:
            self.rejected += 1
            return False
        k = self.var * o / s
        self.value = float(np.clip(self.value + k * y, 1.0 - self.max_dev, 1.0 + self.max_dev))
        self.var = (1.0 - k * o) * self.var
        self.updates += 1
        return True

    @property
    def sigma(self) -> float:
        return math.sqrt(self.var)


class OdomScale:
    """Distance and turn scales of the wheel odometry (module docstring)."""

    def __init__(self, cfg: OdomScaleConfig, noise: OdomNoise) -> None:
        self.cfg, self.noise = cfg, noise
        self.distance = ScalarScale(cfg.prior_sigma, cfg.walk_var_per_m, cfg.max_dev, cfg.gate)
        self.turn = ScalarScale(cfg.turn_prior_sigma, cfg.turn_walk_var_per_rad, cfg.turn_max_dev, cfg.gate)
        self._anchor: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # turn: (match pose, its covariance, odometry)
        self._stretch: list[tuple] = []  # distance: (match pose, covariance, odometry, stamp ns or None) of this straight stretch
        self._turned = 0.0  # the odometry's turn since the turn anchor, summed step by step (no wrap at +-pi)

    def apply(self, delta: gtsam.Pose2) -> gtsam.Pose2:
        """The odometry increment with its distance and turn scaled by the current estimates."""
        if not self.cfg.enabled:
            return delta
        self.distance.travel(math.hypot(delta.x(), delta.y()))
        self.turn.travel(delta.theta())
        self._turned += delta.theta()
        sd, st = self.distance.value, self.turn.value
        return gtsam.Pose2(sd * delta.x(), sd * delta.y(), st * delta.theta())

    def reset_baseline(self) -> None:
        self._anchor = None
        self._stretch = []
        self._turned = 0.0

    def observe(self, pose: np.ndarray, cov: np.ndarray, odom_T: np.ndarray, stamp_ns: int | None = None) -> None:
        """An accepted, non-degenerate match (`pose` x, y, yaw and its covariance in the map frame)
        at the scan stamped `stamp_ns` whose raw odometry is `odom_T` (4 x 4): closes a baseline
        when the odometry has covered baseline_m or baseline_rad since the last one. Without
        stamps the distance fit has no speed term."""
        if not self.cfg.enabled:
            return
        pose, cov = np.asarray(pose, float), np.asarray(cov, float)
        self._observe_distance(pose, cov, odom_T, stamp_ns)
        self._observe_turn(pose, cov, odom_T)

    def _observe_distance(self, pose: np.ndarray, cov: np.ndarray, odom_T: np.ndarray, stamp_ns: int | None) -> None:
        cs = self.cfg
        entry = (pose, cov, odom_T, stamp_ns)
        if not self._stretch:
            self._stretch = [entry]
            return
        rel = np.linalg.inv(self._stretch[0][2]) @ odom_T
        turned = abs(math.atan2(rel[1, 0], rel[0, 0])) > cs.straight_max_rad
        dist = math.hypot(rel[0, 3], rel[1, 3])
        if turned:
            self._fit_stretch(min_m=0.5 * cs.baseline_m)
            self._stretch = [entry]
            return
        self._stretch.append(entry)
        if dist >= cs.baseline_m:
            self._fit_stretch(min_m=cs.baseline_m)
            self._stretch = [entry]  # the next stretch starts here (its own intercept)

    def _fit_stretch(self, min_m: float) -> None:
        """One distance-scale measurement from the matches of a straight stretch (module docstring)."""
        p0, _, o0, _ = self._stretch[0]
        inv0 = np.linalg.inv(o0)
        last = inv0 @ self._stretch[-1][2]
        length = math.hypot(last[0, 3], last[1, 3])
        if len(self._stretch) < 4 or length < min_m:
            return
        ang = p0[2] + math.atan2(last[1, 3], last[0, 3])  # the stretch's direction in the map
        u = np.array([math.cos(ang), math.sin(ang)])
        R0 = np.array([[math.cos(p0[2]), -math.sin(p0[2])], [math.sin(p0[2]), math.cos(p0[2])]])  # odometry frame -> map
        o = np.array([u @ (R0 @ (inv0 @ T)[:2, 3]) for _, _, T, _ in self._stretch])  # odometry distance along u
        # the matched displacement along the matches' own chord: a heading error of the first
        # match (its yaw noise, the heading a late stamp shows) would shorten it by cos(error)
        chord = self._stretch[-1][0][:2] - p0[:2]
        um = chord / np.linalg.norm(chord) if np.linalg.norm(chord) > 0.5 * min_m else u
        z = np.array([um @ (p[:2] - p0[:2]) for p, _, _, _ in self._stretch])
        w = 1.0 / np.array([um @ c[:2, :2] @ um for _, c, _, _ in self._stretch])
        stamps = [t for _, _, _, t in self._stretch]
        fit = self._fit_line(o, z, w, stamps)
        if fit is None:
            return
        slope, var = fit
        r = var + self.cfg.random_var_per_m / length  # the slope's variance + the odometry's random walk
        self.distance.update(slope, 1.0, r)

    def _fit_line(self, o: np.ndarray, z: np.ndarray, w: np.ndarray, stamps: list) -> tuple[float, float] | None:
        """(slope, its variance) of z = slope * o + c (+ lag * speed, with the lag's prior; module
        docstring) by weighted least squares; None when the stretch does not determine it."""
        cols = [o, np.ones_like(o)]
        prior = [0.0, 0.0]
        sig = self.cfg.lag_sigma_s
        if sig > 0 and all(t is not None for t in stamps):
            t = (np.asarray(stamps, dtype=np.int64) - int(stamps[0])) * 1e-9
            if np.all(np.diff(t) > 0):
                cols.append(np.gradient(o, t))  # the odometry's speed at each match, m/s
                prior.append(1.0 / sig**2)
        A = np.column_stack(cols)
        N = A.T @ (w[:, None] * A) + np.diag(prior)
        try:
            cov = np.linalg.inv(N)
        except np.linalg.LinAlgError:
            return None
        if not np.isfinite(cov[0, 0]) or cov[0, 0] <= 0:
            return None
        theta = cov @ (A.T @ (w * z))
        return float(theta[0]), float(cov[0, 0])

    def _observe_turn(self, pose: np.ndarray, cov: np.ndarray, odom_T: np.ndarray) -> None:
        if self._anchor is None:
            self._anchor, self._turned = (pose, cov, odom_T), 0.0
            return
        p0, c0, o0 = self._anchor
        rel = np.linalg.inv(o0) @ odom_T
        odyaw = self._turned
        dist = math.hypot(rel[0, 3], rel[1, 3])
        if abs(odyaw) < self.cfg.baseline_rad:
            if dist >= self.cfg.baseline_m:  # a straight drive: the next turn is measured from here
                self._anchor, self._turned = (pose, cov, odom_T), 0.0
            return
        self._anchor, self._turned = (pose, cov, odom_T), 0.0
        if abs(odyaw) > 0.5 * math.pi:  # turned that far between two matches: the matched turn's wrap is ambiguous
            return
        z = odyaw + wrap_angle(pose[2] - p0[2] - odyaw)  # the matched turn, unwrapped near the odometry's
        r = float(c0[2, 2] + cov[2, 2]) + self.noise.yaw_var_per_rad * abs(odyaw) + self.noise.yaw_var_per_m * dist
        self.turn.update(z, odyaw, r)

    def summary(self) -> dict:
        return {"distance_scale": self.distance.value, "distance_scale_sigma": self.distance.sigma,
                "distance_updates": self.distance.updates, "distance_rejected": self.distance.rejected,
                "turn_scale": self.turn.value, "turn_scale_sigma": self.turn.sigma,
                "turn_updates": self.turn.updates, "turn_rejected": self.turn.rejected}
