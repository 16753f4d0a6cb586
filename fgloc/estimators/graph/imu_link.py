"""The gyro in the map-based graph's tracker (issue 16): heading carried by the gyro through lidar
blackouts and fast turns, and wheel slip seen where the gyro and the wheels disagree.

The tracker's states are Pose2 X(k) at scan stamps (a planar robot); the IMU adds one scalar
gyro z bias state B(j) (a Vector1, rad/s) and, between keyframes k-1 and k:

- a yaw factor  theta_k - theta_{k-1} + b_j dt = integral of the gyro's yaw rate (base_link
  z: the extrinsic's rotation applied), sigma = the gyro's white-noise density x sqrt(dt) and
  the timing: the scan stamps' scatter x the rate, and a stamp offset between lidar and IMU
  (`graph.imu_stamp_sigma_s`, default one scan period) x the change of the rate. The
  factor is linear in the heading's tangent and the bias, so it is a built-in GTSAM
  JacobianFactor held in a LinearContainerFactor (exact at every linearization point: a Pose2's
  heading coordinate is additive), no Python in the solver's inner loop;
- a bias random walk  BetweenFactorVector(B(j-1), B(j), 0, gyro_bias_walk x sqrt(dt)), a bias
  key per BIAS_PERIOD_S (1 s: the bias walks slowly, and a key per scan triples the cost);
- the prediction of the next scan turns by the bias-corrected gyro instead of the wheels;
- slip as a likelihood: the odometry's yaw increment against the gyro's (their variances
  summed) gives a chi2; the odometry step's sigmas are scaled by sqrt(chi2) when it exceeds 1
  (wheels that disagree with the gyro beyond their noise model are slipping: the step counts
  less, in proportion to how far it is off).

The accelerometer is not used (a planar robot on a floor: its velocity is the wheels' and the
scans'); it is still checked, as a sign of the IMU's mounting.

Trust. The gyro's sign and scale are unverified until it has been compared with a turn: it joins
only after a check window (graph/imu_check.py ImuMonitor, `graph.imu_check`) in which the
robot turned and the gyro agreed with the wheels, so a wrongly signed or scaled gyro never
enters (the result equals the run without IMU). The referee of a disagreement is the scans:
when the accepted scan matches' heading change over the window agrees with the gyro, the wheels
slipped (that window only); otherwise the gyro counts as faulty, and after `fault_windows`
windows in a row it is dropped with a warning: the graph goes on with the odometry. Factors
already in the graph stay (the online smoother forgets them after its lag; the batch solve
keeps the <= fault_windows windows before the drop).
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np

from fgloc.estimators.graph.config import GraphConfig
from fgloc.estimators.graph.imu_check import ImuMonitor, densities_from
from fgloc.estimators.graph.keys import B, X
from fgloc.types import ImuRecord, wrap_angle

__all__ = ["GyroStep", "ImuLink", "ScanRefereedMonitor"]

log = logging.getLogger(__name__)

IMU_WAIT_S = 0.25  # a scan waits for the IMU to cover its stamp at most this long past the odometry
MAX_GAP_PERIODS = 5.0  # a gap between IMU samples longer than this many periods: that step has no gyro factor
REFEREE_S = 0.3  # a window end is refereed by scan matches this close to it
BIAS_PERIOD_S = 1.0  # one gyro bias key per this long
KEEP_S = 60.0  # IMU samples kept between two scans at most


@dataclass(frozen=True, slots=True)
class GyroStep:
    """The gyro between two scan stamps."""

    yaw: float  # rad: raw integral of the yaw rate (no bias correction)
    dt: float  # s
    sigma: float  # rad: white noise of the integral


class ScanRefereedMonitor(ImuMonitor):
    """The mapless ImuMonitor with the scans as the referee of a gyro-odometry disagreement
    (instead of the IMU's own orientation): the accepted scan matches' heading change over the
    window. When it sides with the gyro (or lies nearer the gyro's turn than the wheels') the
    wheels slipped in that window (counted in `slip_windows`, never a fault for good: slip
    comes and goes); when it does not, or no matches cover the window, the gyro is at fault
    for the window."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.slip_windows = 0
        self.turn_windows_passed = 0  # windows with a turn in which the gyro agreed with the wheels or the scans
        self._referee: Callable[[int, int], float | None] = lambda t0, t1: None

    def set_referee(self, referee: Callable[[int, int], float | None]) -> None:
        """`referee(t0_ns, t1_ns)`: the scans' heading change over [t0, t1], or None."""
        self._referee = referee

    def _check_window(self):
        t0, t1 = self._t[0], self._t[-1]
        change = self._referee(t0, t1)
        self._yaw = [np.nan] if change is None else [0.0, float(change)]  # the base class sums the yaw differences
        res = super()._check_window()
        if res.gyro_fault and change is not None:  # the scans nearer the gyro's turn than the wheels': the wheels are off
            w = np.array(self._w)
            gyro = float(np.sum(w[1:, 2] * np.diff(np.array(self._t, dtype=np.int64)) * 1e-9))
            if abs(gyro - change) < abs(self._odom_yaw - change):
                res.gyro_fault, res.odom_yaw_fault = "", res.gyro_fault
        if res.odom_yaw_fault:  # the scans side with the gyro: slip, in this window only
            self.slip_windows += 1
            res.odom_yaw_fault = ""
        if not res.gyro_fault and not res.accel_fault and self._turned():
            self.turn_windows_passed += 1
        return res

    def _turned(self) -> bool:
        w = np.array(self._w)
        dt = np.diff(np.array(self._t, dtype=np.int64)) * 1e-9
        gyro = abs(float(np.sum(w[1:, 2] * dt)))
        return max(gyro, abs(self._odom_yaw)) >= self.check.gyro_odom_min_turn_rad


class ImuLink:
    """The gyro of one map-based run (module docstring). The tracker calls `step` per scan; the
    MapGraph feeds the IMU records to `add`."""

    def __init__(self, cfg: GraphConfig, imu_T: np.ndarray, *, rate_hz: float, first_imu: ImuRecord | None = None,
                 calibration=None, warn: Callable[[str], None] | None = None) -> None:
        self.cfg = cfg
        self.noise = cfg.imu
        self.imu_T = np.asarray(imu_T, dtype=float)
        self.Rz = self.imu_T[2, :3]  # base z in IMU coordinates: yaw rate = Rz . omega
        self.rate_hz = rate_hz
        self.period_s = 1.0 / max(rate_hz, 1e-6)
        self._warn = warn or (lambda msg: log.warning("%s", msg))
        self._gyro_sigma: tuple = (None, 0.0)  # (the densities it was computed from, gyro_sigma)
        self.densities = densities_from(self.noise, first_imu or ImuRecord(0, np.zeros(3), np.zeros(3)), rate_hz, calibration)
        self.monitor = ScanRefereedMonitor(cfg.imu_check, self.noise.gravity_mps2, self.imu_T[:3, :3], self._warn)
        self.monitor.set_referee(self._scan_turn)
        keep = int(KEEP_S * max(rate_hz, 1.0))  # while no graph runs (the pose searched) only the last KEEP_S are kept
        self._samples: deque[tuple[int, float]] = deque(maxlen=keep)  # (stamp, cumulative yaw of the gyro at it)
        self._queue: deque[ImuRecord] = deque(maxlen=keep)  # received, not yet given to the monitor
        self._cum = 0.0
        self._last_stamp: int | None = None
        self._matches: deque[tuple[int, float]] = deque(maxlen=200)  # (stamp, yaw) of accepted scan matches
        self.bias = 0.0  # rad/s, gyro z bias (base frame): the graph's latest estimate
        self.bias_var = self.noise.gyro_bias_prior**2
        self._bkey: int | None = None  # the bias key in effect
        self._bkey_stamp: int | None = None  # ... since
        self._bj = -1
        self._fresh = False
        self.dropped = False
        self._intervals: deque[float] = deque(maxlen=100)  # s between consecutive scans
        self._sorted: list[float] = []  # the same, sorted (their median and MAD per scan without numpy's per-call cost)
        self._jitter_s, self._offset_s = 0.0, 0.1
        self._rate: float | None = None  # the last step's mean yaw rate
        self.time_offset_ns = 0  # the scans' lag behind the IMU (graph/time_offset.py): the scan stamped s is the IMU's s - this
        self.stats = {"gyro_factors": 0, "no_coverage": 0, "slip_inflated": 0}

    # -- data ------------------------------------------------------------------------------
    @property
    def gyro_sigma(self) -> float:
        """rad/s/sqrt(Hz): white noise density of the yaw rate (the IMU axes' densities along base z)."""
        if self._gyro_sigma[0] is not self.densities:  # once per densities object (read every scan)
            g = np.asarray(self.densities.gyro, dtype=float)
            self._gyro_sigma = (self.densities, float(math.sqrt(np.sum((self.Rz**2) * g**2))))
        return self._gyro_sigma[1]

    @property
    def active(self) -> bool:
        """The gyro enters the graph: verified on a turn and not dropped."""
        return not self.dropped and self.monitor.turn_windows_passed > 0

    def add(self, m: ImuRecord) -> None:
        if self._last_stamp is not None and m.stamp_ns <= self._last_stamp:
            return  # out of order or repeated: the integral keeps its order
        w = float(self.Rz @ np.asarray(m.angular_velocity, dtype=float))
        if self._last_stamp is not None:
            self._cum += w * (m.stamp_ns - self._last_stamp) * 1e-9  # each sample held over the interval before it
        self._last_stamp = m.stamp_ns
        self._samples.append((m.stamp_ns, self._cum))
        self._queue.append(m)

    def covers(self, stamp_ns: int, odom_stamp_ns: int | None) -> bool:
        """A scan at `stamp_ns` may be processed: the IMU reached it (less time_offset_ns), or it
        lags the odometry by more than IMU_WAIT_S (late or gone: that scan goes without it)."""
        stamp_ns -= self.time_offset_ns
        if self.dropped or (self._last_stamp is not None and self._last_stamp >= stamp_ns):
            return True
        return odom_stamp_ns is not None and odom_stamp_ns - stamp_ns > IMU_WAIT_S * 1e9

    def _cum_at(self, t: int) -> float | None:
        """Cumulative gyro yaw at `t` (linear between samples, i.e. each sample's rate held over the
        interval before it); None when no samples bracket `t` closely."""
        s = self._samples
        if not s or t > s[-1][0] or t < s[0][0]:
            return None
        lo, hi = 0, len(s) - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if s[mid][0] <= t:
                lo = mid
            else:
                hi = mid
        (ta, ca), (tb, cb) = s[lo], s[hi]
        if tb == ta:
            return ca
        return ca + (cb - ca) * (t - ta) / (tb - ta)

    def _gap_free(self, t0: int, t1: int) -> bool:
        limit = MAX_GAP_PERIODS * self.period_s * 1e9
        prev = None
        for t, _ in self._samples:
            if prev is not None and t > t0 and prev < t1 and t - prev > limit:
                return False
            prev = t
        return True

    # -- per scan ----------------------------------------------------------------------------
    def gyro_between(self, t0: int | None, t1: int) -> GyroStep | None:
        """The gyro's yaw between the scans stamped t0 and t1, i.e. over [t0, t1] less
        time_offset_ns (None: not trusted yet, dropped, or not covered)."""
        t0 = None if t0 is None else t0 - self.time_offset_ns
        t1 = t1 - self.time_offset_ns
        self._feed_monitor(t1)
        self._timing(t0, t1)
        c0, c1 = (None, None) if t0 is None else (self._cum_at(t0), self._cum_at(t1))
        gap_free = t0 is not None and self._gap_free(t0, t1)
        while len(self._samples) > 2 and self._samples[1][0] <= t1:  # the next step starts at t1
            self._samples.popleft()
        if t0 is None or not self.active or t1 <= t0:
            self._rate = None
            return None
        if c0 is None or c1 is None or not gap_free:
            self.stats["no_coverage"] += 1
            return None
        dt = (t1 - t0) * 1e-9
        yaw = float(c1 - c0)
        rate, prev = yaw / dt, self._rate
        self._rate = rate
        var = self.gyro_sigma**2 * dt + self.noise.integration_sigma**2 * dt * dt
        var += 2.0 * (self._jitter_s * rate) ** 2  # each end's stamp scatters
        if prev is not None:  # a stamp offset shifts the turn in time: the error follows the change of rate
            var += (self._offset_s * (rate - prev)) ** 2
        return GyroStep(yaw, dt, math.sqrt(var))

    def _timing(self, t0: int | None, t1: int) -> None:
        """The scan stamps' scatter (robust, from consecutive intervals) and the stamp offset
        allowed (graph.imu_stamp_sigma_s, else the median scan period)."""
        if t0 is not None and t1 > t0:
            if len(self._intervals) == self._intervals.maxlen:  # the oldest leaves the window
                del self._sorted[bisect.bisect_left(self._sorted, self._intervals[0])]
            iv = (t1 - t0) * 1e-9
            self._intervals.append(iv)
            bisect.insort(self._sorted, iv)
        if len(self._sorted) >= 10:
            period = _median_sorted(self._sorted)
            self._jitter_s = 1.4826 * _mad_sorted(self._sorted, period) / math.sqrt(2.0)
        else:
            period = _median_sorted(self._sorted) if self._sorted else 0.1
        cfg = self.cfg.imu_stamp_sigma_s
        self._offset_s = period if cfg is None else float(cfg)

    def _feed_monitor(self, t1: int) -> None:
        while self._queue and self._queue[0].stamp_ns <= t1:
            self.monitor.add_imu(self._queue.popleft(), None)

    def observe(self, stamp_ns: int, match_yaw: float | None, odom_dyaw: float, odom_dist: float) -> None:
        """After a scan's match: the accepted match's heading (None: no accepted match), the
        odometry's step; closes a monitor window when due."""
        stamp_ns -= self.time_offset_ns
        if match_yaw is not None:
            self._matches.append((stamp_ns, float(match_yaw)))
        self.monitor.add_odom(odom_dyaw, odom_dist)
        self.monitor.advance(stamp_ns)
        if not self.dropped and not (self.monitor.gyro_ok and self.monitor.accel_ok):
            self.dropped = True
            self._warn("map-based fg: the IMU failed its checks: the graph goes on with the odometry's rotation")

    def _scan_turn(self, t0: int, t1: int) -> float | None:
        """The accepted scan matches' heading change from t0 to t1 (each end within REFEREE_S of a match)."""
        m = [(t, y) for t, y in self._matches if t0 - REFEREE_S * 1e9 <= t <= t1 + REFEREE_S * 1e9]
        if len(m) < 2:
            return None
        ts = np.array([t for t, _ in m], dtype=np.int64)
        ys = np.unwrap(np.array([y for _, y in m]))
        if ts[0] > t0 + REFEREE_S * 1e9 or ts[-1] < t1 - REFEREE_S * 1e9:
            return None
        y0, y1 = np.interp([t0, t1], ts.astype(float), ys)
        return float(y1 - y0)

    # -- factors -----------------------------------------------------------------------------
    def slip_scale(self, g: GyroStep, odom_dyaw: float, odom_sigma_yaw: float) -> float:
        """sqrt(chi2) of the wheels' yaw against the bias-corrected gyro's (>= 1): the factor by
        which the odometry step's sigmas are scaled."""
        r = wrap_angle(odom_dyaw - (g.yaw - self.bias * g.dt))
        var = odom_sigma_yaw**2 + g.sigma**2 + self.bias_var * g.dt**2
        chi2 = r * r / var
        if chi2 > 1.0:
            self.stats["slip_inflated"] += 1
        return float(math.sqrt(max(chi2, 1.0)))

    def predicted_yaw(self, g: GyroStep) -> tuple[float, float]:
        """(bias-corrected yaw increment, its variance)."""
        return g.yaw - self.bias * g.dt, g.sigma**2 + self.bias_var * g.dt**2

    def predict(self, g: GyroStep, last: gtsam.Pose2, delta: gtsam.Pose2, odom_var_yaw: float) -> tuple[gtsam.Pose2, float, float]:
        """(the scan's predicted pose: the odometry's translation turned to the gyro's midpoint
        heading and the gyro's yaw, the yaw variance of the step (odometry and gyro fused), the
        odometry's slip scale)."""
        yaw, var = self.predicted_yaw(g)
        slip = self.slip_scale(g, delta.theta(), math.sqrt(odom_var_yaw))
        c, s = math.cos(0.5 * (yaw - delta.theta())), math.sin(0.5 * (yaw - delta.theta()))
        step = gtsam.Pose2(c * delta.x() - s * delta.y(), s * delta.x() + c * delta.y(), yaw)
        return last.compose(step), 1.0 / (1.0 / (odom_var_yaw * slip * slip) + 1.0 / var), slip

    def add_factors(self, graph, values, k: int, starts: bool, prev_pose: gtsam.Pose2 | None, guess: gtsam.Pose2,
                    g: GyroStep | None, stamp_ns: int) -> int | None:
        """This step's gyro factor on X(k-1), X(k) and the bias key in effect, into (graph,
        values); the bias key to stamp now (None: no gyro). One bias key holds for
        BIAS_PERIOD_S (a bias walks slowly; a key per scan would triple the smoother's cost),
        the next follows by the random walk over the time between them. A new chain (a
        segment's start, or the gyro joining) starts with the bias carried from before, its
        variance grown by the walk."""
        if not self.active:
            self._bkey = None
            return None
        walk = self.noise.gyro_bias_walk
        if starts or self._bkey is None:
            elapsed = 0.0 if self._bkey_stamp is None else (stamp_ns - self._bkey_stamp) * 1e-9
            var = min(self.bias_var + walk**2 * elapsed, self.noise.gyro_bias_prior**2)
            self._new_bias_key(values, stamp_ns)
            graph.add(gtsam.PriorFactorVector(self._bkey, np.array([self.bias]), gtsam.noiseModel.Isotropic.Sigma(1, math.sqrt(var))))
            if starts:
                return self._bkey
        if g is not None and prev_pose is not None:
            graph.add(yaw_factor(X(k - 1), X(k), self._bkey, prev_pose, guess, self.bias, g))
            self.stats["gyro_factors"] += 1
        elapsed = (stamp_ns - self._bkey_stamp) * 1e-9
        if elapsed >= BIAS_PERIOD_S:
            prev = self._bkey
            self._new_bias_key(values, stamp_ns)
            graph.add(gtsam.BetweenFactorVector(prev, self._bkey, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, max(walk * math.sqrt(elapsed), 1e-9))))
        return self._bkey

    def _new_bias_key(self, values, stamp_ns: int) -> None:
        self._bj += 1  # keys unique over the run (the batch back end keeps every segment's)
        self._bkey, self._bkey_stamp, self._fresh = B(self._bj), stamp_ns, True
        values.insert(self._bkey, np.array([self.bias]))

    def update_bias(self, smoother, key: int) -> None:
        """The bias estimate after the smoother's update (its variance when the key is new)."""
        self.bias = float(smoother.calculateEstimateVector(key)[0])
        if self._fresh:
            self.bias_var = float(smoother.marginalCovariance(key)[0, 0])
            self._fresh = False

    def summary(self) -> dict:
        mon = self.monitor
        return {"active": self.active, "dropped": self.dropped, "gyro_bias_z": self.bias, "gyro_bias_sigma": math.sqrt(self.bias_var),
                "gyro_noise_rad_s_sqrt_hz": self.gyro_sigma, "windows": mon.windows, "turn_windows_passed": mon.turn_windows_passed,
                "slip_windows": mon.slip_windows, "reasons": dict(mon.reasons), **self.stats}


def _median_sorted(s: list[float]) -> float:
    """Median of a sorted non-empty list (the mean of the two middle values for an even count, as numpy)."""
    m = len(s) // 2
    return s[m] if len(s) % 2 else (s[m - 1] + s[m]) / 2


def _mad_sorted(s: list[float], med: float) -> float:
    """Median of |x - med| over a sorted non-empty list: the deviations grow outward from med on
    both sides, so merging the two runs up to the middle rank gives it in O(n / 2)."""
    n = len(s)
    j = bisect.bisect_left(s, med)  # s[:j] < med <= s[j:]
    i = j - 1
    dev: list[float] = []
    while len(dev) <= n // 2:
        if i >= 0 and (j >= n or med - s[i] <= s[j] - med):
            dev.append(med - s[i])
            i -= 1
        else:
            dev.append(s[j] - med)
            j += 1
    return dev[-1] if n % 2 else (dev[-2] + dev[-1]) / 2


def yaw_factor(k0: int, k1: int, b0: int, lin0: gtsam.Pose2, lin1: gtsam.Pose2, blin: float, g: GyroStep) -> gtsam.LinearContainerFactor:
    """theta(k1) - theta(k0) + b(b0) dt = g.yaw with sigma g.sigma, as a linear factor on the
    heading tangents and the bias, linearized at (lin0, lin1, blin): exact everywhere, since a
    Pose2's heading coordinate adds (its tangent's third component is the heading change)."""
    r = wrap_angle(g.yaw - (wrap_angle(lin1.theta() - lin0.theta()) + blin * g.dt))
    jf = gtsam.JacobianFactor(k0, np.array([[0.0, 0.0, -1.0]]), k1, np.array([[0.0, 0.0, 1.0]]), b0, np.array([[g.dt]]),
                              np.array([r]), gtsam.noiseModel.Diagonal.Sigmas(np.array([g.sigma])))
    lin = gtsam.Values()
    lin.insert(k0, lin0)
    lin.insert(k1, lin1)
    lin.insert(b0, np.array([blin]))
    return gtsam.LinearContainerFactor(jf, lin)
