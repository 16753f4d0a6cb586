"""The scans' time offset against the odometry and the IMU, estimated online from the map
matches and applied (`graph.time_offset`; issues 16-18).

A driver that stamps a scan late (or early: the sweep's end, the message's arrival, a clock
of its own) pairs each scan with odometry and gyro readings of another moment. With the lag L
the scan stamped s shows the robot as the odometry stamped s - L does. The graph's keys are the
scans' poses, so the odometry is read at s - L and the gyro integrated over [s_a - L, s_b - L]:
the between factors and the yaw factors then describe the motion between the moments the
scans were taken. The output keeps the scan stamps (as `--calib`'s lag does), or with
`output_clock: odometry` is stamped at the scan's moment in the odometry's clock.

Observability. Two accepted map matches a and b (map-frame poses, their covariances) fix the
motion between them; the odometry read at s_a - L and s_b - L predicts it. Shifting both ends
of the odometry by dL changes the prediction by the change of velocity between the ends times
dL (a turn, a speed change): at constant velocity every lag predicts the same motion, and such
pairs carry no information (their Jacobian is ~0). Each pair is one measurement of a scalar
Kalman filter per sensor (a constant with a slow random walk, the clock's drift):

    r = m_b (-) (m_a (+) odom(s_a - L, s_b - L)),  r ~ H (L_true - L) + noise,
    H = d prediction / dL (central difference),   R = C_b + J_a C_a J_a' + odometry noise,

and for the gyro r = (yaw_b - yaw_a) - (gyro integral over [s_a - L, s_b - L] - bias dt),
R = the two matches' yaw variances + the gyro's white noise. A measurement whose chi2 (against
its predicted spread, the lag's own variance included) exceeds `gate_chi2` is rejected (a slip,
a wrong match). Pairs are chained (each match is the end of one pair and the start of the next,
`pair_s` apart at least), never across a gap in the tracking. The prior: mean 0 and
`prior_sigma_s`; with `--calib` the odometry's stamps are already shifted by its lag, so the
online estimate is the residual, with the calibration's own sigma when it gives one; the IMU
(whose stamps --calib does not shift) starts from the calibrated lag (an IMU is most often
stamped by the odometry's clock) with `prior_sigma_s`. The estimate is bounded to +-max_s.
The measurements' stated noise is scaled to what their residuals show (LagFilter).

The gyro's lag includes the graph's sample convention: each sample's rate is held over the
interval before it (graph/imu_link.py), so an IMU whose samples give the rate at their stamp
reads half a sample period later; applying that value is right for the graph's integral.
"""

from __future__ import annotations

import logging
import math
from collections import deque

import numpy as np

from fgloc.estimators.graph.config import OdomNoise, TimeOffsetConfig
from fgloc.estimators.graph.factors import odom_sigmas
from fgloc.types import planar_between as _between, planar_compose as _compose, planar_from_matrix, wrap_angle

__all__ = ["LagFilter", "TimeOffset"]

log = logging.getLogger(__name__)

DIFF_S = 0.02  # s, half-step of the central differences (of the odometry prediction, of the gyro integral)
MAX_PAIR_FACTOR = 4.0  # a pair spanning more than this x pair_s (a gap in the matches) is not formed
GYRO_KEEP_S = 10.0  # gyro history kept for the pairs


class LagFilter:
    """A scalar Kalman filter of one time offset (s): a constant with a random walk. The
    measurements' stated covariances are scaled by `noise_scale`, the mean normalised
    innovation squared of the last NIS_WINDOW accepted measurements (at least 1): when the
    residuals scatter more than the match and odometry covariances say (they are often
    optimistic, and a match's errors are correlated from scan to scan), the estimate's sigma
    and the gate widen accordingly, so the reported sigma stays consistent with the data."""

    NIS_WINDOW = 50

    def __init__(self, mean: float, sigma: float, *, walk: float, bound: float, gate_chi2: float) -> None:
        self.mean, self.var = float(mean), float(sigma) ** 2
        self.walk, self.bound, self.gate = walk, bound, gate_chi2
        self.updates = self.rejected = 0
        self.noise_scale = 1.0
        self._nis: deque[float] = deque(maxlen=self.NIS_WINDOW)
        self._t: float | None = None

    @property
    def sigma(self) -> float:
        return math.sqrt(self.var)

    def update(self, t_s: float, r: np.ndarray, H: np.ndarray, R: np.ndarray) -> bool:
        """One measurement r ~ H (L - mean) + N(0, R) at time t_s (s); False when gated out."""
        if self._t is not None and t_s > self._t:
            self.var += self.walk**2 * (t_s - self._t)
        self._t = t_s
        r, H, R = np.atleast_1d(r).astype(float), np.atleast_1d(H).astype(float), np.atleast_2d(R).astype(float)
        S = self.var * np.outer(H, H) + self.noise_scale * R
        try:
            Si = np.linalg.inv(S)
        except np.linalg.LinAlgError:
            return False
        chi2 = float(r @ Si @ r)
        if not math.isfinite(chi2) or chi2 > self.gate:
            self.rejected += 1
            return False
        K = self.var * (H @ Si)  # 1 x m
        self.mean = float(np.clip(self.mean + K @ r, -self.bound, self.bound))
        self.var = max(float(self.var - self.var * (K @ H)), 1e-12)
        self.updates += 1
        self._nis.append(chi2 / len(r))
        if len(self._nis) >= 10:  # the scale that makes the recent normalised innovations 1 on average
            scale = max(1.0, self.noise_scale * float(np.mean(self._nis)))
            self.var *= scale / self.noise_scale  # the information so far came from measurements of that noise
            self.noise_scale = scale
            self._nis.clear()
        return True


class TimeOffset:
    """The scans' lags behind the odometry and the gyro in one map-based run (module docstring).
    `odometry`: the run's OdometryBuffer (pose_at, covers). A pair is evaluated once the
    odometry and the gyro cover its end plus the central difference's step."""

    def __init__(self, cfg: TimeOffsetConfig, odom_noise: OdomNoise, odometry, *, calibration=None) -> None:
        self.cfg, self.noise, self._odometry = cfg, odom_noise, odometry
        self._odom_at = odometry.pose_at
        timing = getattr(calibration, "timing", None)
        self.calib_lag_s = float(getattr(timing, "scan_odom_lag_s", 0.0) or 0.0)
        calib_sigma = getattr(timing, "lag_sigma_s", None)
        odom_sigma = cfg.prior_sigma_s if calib_sigma is None or timing is None else max(float(calib_sigma), 1e-3)
        kw = dict(walk=cfg.walk_s_per_sqrt_s, bound=cfg.max_s, gate_chi2=cfg.gate_chi2)
        self.odom = LagFilter(0.0, odom_sigma, **kw)  # residual after --calib's shift of the odometry stamps
        self.imu = LagFilter(float(np.clip(self.calib_lag_s, -cfg.max_s, cfg.max_s)), cfg.prior_sigma_s, **kw)
        self._anchor: tuple[int, np.ndarray, np.ndarray] | None = None  # (stamp, pose, covariance) of the last pair's end
        self._gyro: deque[tuple[int, float]] = deque()  # (stamp, cumulative base-frame yaw of the gyro)
        self._gyro_last: int | None = None
        self._cum = 0.0
        self.imu_used = False
        self._last_out: int | None = None
        self._pending: deque[tuple] = deque()  # pairs (a, b, gyro bias, gyro sigma) waiting for data past b

    # -- what is applied -------------------------------------------------------------------
    def odom_lag_ns(self, include_calib: bool = False) -> int:
        """The lag applied to the odometry (ns): read the odometry at scan stamp - this (the
        online residual: --calib's share is in the odometry's stamps already; with
        `include_calib`, the total, for the output's clock)."""
        lag = self.odom.mean if self.cfg.apply else 0.0
        return int(round((lag + (self.calib_lag_s if include_calib else 0.0)) * 1e9))

    def output_stamp_ns(self, scan_stamp_ns: int) -> int:
        """The stamp of the pose of the scan stamped `scan_stamp_ns`: the same (output_clock
        "scan"), or the moment in the odometry's own clock (before --calib's shift) the scan was
        taken ("odometry"), never before the previous output's."""
        if self.cfg.output_clock == "scan":
            return scan_stamp_ns
        t = scan_stamp_ns - self.odom_lag_ns(include_calib=True)
        if self._last_out is not None and t <= self._last_out:
            t = self._last_out + 1
        self._last_out = t
        return t

    def imu_lag_ns(self) -> int:
        """The lag applied to the gyro (ns)."""
        return int(round(self.imu.mean * 1e9)) if self.cfg.apply else 0

    # -- data -------------------------------------------------------------------------------
    def add_gyro(self, stamp_ns: int, yaw_rate: float) -> None:
        """One gyro sample's base-frame yaw rate (rad/s), held over the interval before it."""
        if self._gyro_last is not None:
            if stamp_ns <= self._gyro_last:
                return
            self._cum += yaw_rate * (stamp_ns - self._gyro_last) * 1e-9
        self._gyro_last = stamp_ns
        self._gyro.append((stamp_ns, self._cum))
        while len(self._gyro) > 2 and self._gyro[0][0] < stamp_ns - GYRO_KEEP_S * 1e9:
            self._gyro.popleft()

    def _gyro_at(self, t_ns: float) -> float | None:
        g = self._gyro
        if len(g) < 2 or t_ns < g[0][0] or t_ns > g[-1][0]:
            return None
        ts = np.fromiter((s for s, _ in g), dtype=np.float64, count=len(g))
        i = int(np.searchsorted(ts, t_ns))
        if i == 0:
            return g[0][1]
        (ta, ca), (tb, cb) = g[i - 1], g[i]
        return ca + (cb - ca) * (t_ns - ta) / max(tb - ta, 1)

    def reset(self) -> None:
        """A break in the tracking (a new segment, a loss): the next match starts a new pair."""
        self._anchor = None

    # -- measurements ---------------------------------------------------------------------------
    def track(self, stamp_ns: int, tracking: bool, outcome, imu=None) -> None:
        """One scan's tracker outcome: a full match of a pose tracked with no gap is a measurement
        (observe); no outcome, a new graph segment or a pose not tracked breaks the pairs (reset);
        a failed match leaves them as they are."""
        if outcome is None or not tracking or outcome.key == 0:
            self.reset()
        elif outcome.reason == "ok" and outcome.match_covariance is not None:
            gyro = imu is not None and imu.active
            self.observe(stamp_ns, outcome.match_pose, outcome.match_covariance,
                         gyro_bias=imu.bias if gyro else None, gyro_sigma=imu.gyro_sigma if gyro else None)

    def observe(self, stamp_ns: int, pose: np.ndarray, cov: np.ndarray, *, gyro_bias: float | None = None,
                gyro_sigma: float | None = None) -> None:
        """An accepted (full) map match of the tracked pose at scan stamp `stamp_ns`: pose (x, y,
        yaw, map frame), covariance 3 x 3 (map frame). `gyro_bias` (rad/s) and `gyro_sigma`
        (rad/s/sqrt(Hz)) when a verified gyro is in the graph."""
        pose, cov = np.asarray(pose, float), np.asarray(cov, float)
        self.flush()
        a = self._anchor
        if a is not None:
            span = (stamp_ns - a[0]) * 1e-9
            if span < self.cfg.pair_s:
                return  # the anchor stays: the pair grows to pair_s
            if span <= MAX_PAIR_FACTOR * self.cfg.pair_s:
                self._pending.append((a, (stamp_ns, pose, cov), gyro_bias, gyro_sigma))
        self._anchor = (stamp_ns, pose, cov)
        self.flush()

    def flush(self) -> None:
        """Evaluate the pairs whose data are in: the odometry and the gyro past the pair's end
        less the lag, by the central difference's step (a pair at the end of a log is left)."""
        h = int(2 * DIFF_S * 1e9)
        while self._pending:
            a, b, bias, sigma = self._pending[0]
            odom_in = self._odometry.covers(b[0] - int(round(self.odom.mean * 1e9)) + h)
            gyro_in = bias is None or (self._gyro_last is not None and self._gyro_last >= b[0] - int(round(self.imu.mean * 1e9)) + h)
            if not (odom_in and gyro_in):
                return
            self._pending.popleft()
            self._odom_pair(a, b)
            if bias is not None and sigma is not None:
                self.imu_used = True
                self._gyro_pair(a, b, bias, sigma)

    def _odom_pred(self, a, b, lag_s: float) -> np.ndarray | None:
        lag_ns = lag_s * 1e9
        try:
            oa = planar_from_matrix(self._odom_at(int(round(a[0] - lag_ns))))
            ob = planar_from_matrix(self._odom_at(int(round(b[0] - lag_ns))))
        except ValueError:
            return None
        return _compose(a[1], _between(np.asarray(oa, float), np.asarray(ob, float)))

    def _odom_pair(self, a, b) -> None:
        L, h = self.odom.mean, DIFF_S
        f0, fp, fm = self._odom_pred(a, b, L), self._odom_pred(a, b, L + h), self._odom_pred(a, b, L - h)
        if f0 is None or fp is None or fm is None:
            return
        H = (fp - fm) / (2 * h)
        H[2] = wrap_angle(fp[2] - fm[2]) / (2 * h)
        m_b = b[1]
        r = np.array([m_b[0] - f0[0], m_b[1] - f0[1], wrap_angle(m_b[2] - f0[2])])
        Ja = np.array([[1.0, 0.0, -(f0[1] - a[1][1])], [0.0, 1.0, f0[0] - a[1][0]], [0.0, 0.0, 1.0]])
        d = _between(a[1], f0)  # the odometry's step in a's frame
        c, s = math.cos(a[1][2]), math.sin(a[1][2])
        Rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        Q = Rot @ np.diag(odom_sigmas(d, self.noise) ** 2) @ Rot.T
        R = b[2] + Ja @ a[2] @ Ja.T + Q
        self.odom.update(b[0] * 1e-9, r, H, R)

    def _gyro_pred(self, a, b, lag_s: float, bias: float) -> float | None:
        g0, g1 = self._gyro_at(a[0] - lag_s * 1e9), self._gyro_at(b[0] - lag_s * 1e9)
        if g0 is None or g1 is None:
            return None
        return g1 - g0 - bias * (b[0] - a[0]) * 1e-9

    def _gyro_pair(self, a, b, bias: float, sigma: float) -> None:
        L, h = self.imu.mean, DIFF_S
        f0, fp, fm = self._gyro_pred(a, b, L, bias), self._gyro_pred(a, b, L + h, bias), self._gyro_pred(a, b, L - h, bias)
        if f0 is None or fp is None or fm is None:
            return
        H = (fp - fm) / (2 * h)
        r = wrap_angle(float(b[1][2] - a[1][2]) - f0)
        dt = (b[0] - a[0]) * 1e-9
        R = float(a[2][2, 2] + b[2][2, 2] + sigma**2 * dt)
        self.imu.update(b[0] * 1e-9, np.array([r]), np.array([H]), np.array([[R]]))

    # -- report -------------------------------------------------------------------------------
    def summary(self) -> dict:
        """The estimates for the run's sidecar: the total lag (the calibration's + the online
        residual for the odometry), its sigma, the measurements used and gated out."""
        out = {"applied": self.cfg.apply, "calib_lag_s": self.calib_lag_s,
               "odometry": {"lag_s": self.calib_lag_s + self.odom.mean, "online_s": self.odom.mean, "sigma_s": self.odom.sigma,
                            "updates": self.odom.updates, "rejected": self.odom.rejected, "noise_scale": self.odom.noise_scale}}
        if self.imu_used:
            out["imu"] = {"lag_s": self.imu.mean, "sigma_s": self.imu.sigma, "updates": self.imu.updates, "rejected": self.imu.rejected,
                          "noise_scale": self.imu.noise_scale}
        return out
