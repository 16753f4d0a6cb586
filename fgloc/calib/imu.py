"""IMU calibration from a static period (the paper's section 2.1).

- The static stretch: the longest run of 1 s windows in which the gyro and accelerometer
  spread stays within 3x the quietest window's (and the wheel odometry, when the log has it,
  reports no motion).
- Accelerometer: model a_meas = scale * a_true + bias with a scalar scale. Held static, the
  true specific force is gravity, +g along "up". With one orientation:
    * the gravity direction in the IMU frame is known only if the base sits level and the IMU
      extrinsic is known ("level"): then the bias across gravity is the mean across it, and
      along gravity only scale * g + bias is observable: the scale is kept (1, or a previous
      multi-orientation fit) and the residual |mean along up| - scale * g goes into the bias;
    * otherwise ("along_gravity") the direction is taken from the measured mean, and only the
      bias component along it is observable (the across-gravity part is written as 0).
  With several static orientations `fit_accel_norm` solves the paper's norm condition
  |(m_i - b) / s| = g for the bias vector and the scale ("norm_fit").
- Gyro: bias = the static mean; noise from the overlapping Allan deviation over log-spaced
  cluster times: angle random walk N = the -1/2-slope line of the ADEV read at tau = 1 s (rad/sqrt(s); x 60 * 180/pi for
  deg/sqrt(h)), bias instability = min ADEV / 0.664 (IEEE 952; with a short static stretch the
  minimum may sit at the longest tau computed, so it is then an upper bound).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from fgloc.errors import DataError
from fgloc.types import SensorLog

__all__ = [
    "AllanDeviation",
    "ImuStaticResult",
    "StaticWindow",
    "allan_deviation",
    "calibrate_imu_static",
    "find_static_window",
    "fit_accel_norm",
    "gravity_direction",
]

log = logging.getLogger(__name__)

NS_PER_S = 1_000_000_000
BIAS_INSTABILITY_FACTOR = 0.664  # sqrt(2 ln 2 / pi): flicker floor of the Allan deviation
LEVEL_TOLERANCE_RAD = np.deg2rad(5.0)  # measured gravity this close to the expected "up": level


@dataclass(frozen=True, slots=True)
class StaticWindow:
    start: int  # first IMU sample index
    stop: int  # one past the last
    start_s: float  # from the first IMU stamp
    duration_s: float


@dataclass(frozen=True, slots=True)
class AllanDeviation:
    tau_s: np.ndarray  # m cluster times
    adev: np.ndarray  # m x k (one column per axis)

    def at(self, tau_s: float) -> np.ndarray:
        """ADEV at tau, log-log interpolated (k); NaN outside the computed taus."""
        lt = np.log(self.tau_s)
        out = np.full(self.adev.shape[1], np.nan)
        if len(lt) and lt[0] - 1e-9 <= np.log(tau_s) <= lt[-1] + 1e-9:
            for j in range(self.adev.shape[1]):
                out[j] = np.exp(np.interp(np.log(tau_s), lt, np.log(self.adev[:, j])))
        return out

    def random_walk(self, tau_max_s: float = 1.0) -> np.ndarray:
        """Random walk coefficient N, the -1/2-slope line read at tau = 1 s (IEEE 952): fitted as
        the geometric mean of ADEV(tau) * sqrt(tau) over 10 samples <= tau <= tau_max_s (far more samples than
        ADEV(1 s) alone, which scatters by ~1/sqrt(2 T / 1 s)). rad/sqrt(s) for a gyro,
        m/s/sqrt(s) for an accelerometer; NaN when no tau <= tau_max_s was computed."""
        sel = self.tau_s <= tau_max_s * (1 + 1e-9)
        if (sel & (self.tau_s >= 10 * self.tau_s[0])).any():  # skip the shortest taus (sensor low-pass filters)
            sel &= self.tau_s >= 10 * self.tau_s[0]
        if not sel.any():
            return np.full(self.adev.shape[1], np.nan)
        return np.exp(np.mean(np.log(self.adev[sel] * np.sqrt(self.tau_s[sel, None])), axis=0))

    def bias_instability(self) -> np.ndarray:
        """min ADEV / 0.664 per axis."""
        return self.adev.min(axis=0) / BIAS_INSTABILITY_FACTOR

    def minimum_at_longest_tau(self) -> np.ndarray:
        """True where the curve is still falling at the longest tau (bias instability is then an upper bound)."""
        return np.argmin(self.adev, axis=0) == len(self.tau_s) - 1


@dataclass(slots=True)
class ImuStaticResult:
    window: StaticWindow
    rate_hz: float
    gyro_bias_rad_s: np.ndarray  # 3
    gyro_allan: AllanDeviation
    accel_mean_mps2: np.ndarray  # 3
    accel_bias_mps2: np.ndarray  # 3
    accel_scale: float
    accel_observable: str  # "level" or "along_gravity"
    up_in_imu: np.ndarray  # 3, the gravity ("up") direction used
    tilt_deg: float  # angle between the measured mean and the expected up
    accel_allan: AllanDeviation
    gravity_mps2: float
    notes: list[str] = field(default_factory=list)


def allan_deviation(rate: np.ndarray, dt_s: float, *, points_per_decade: int = 10, min_clusters: int = 9) -> AllanDeviation:
    """Overlapping Allan deviation of a rate signal (n x k, evenly sampled at dt_s) at
    log-spaced cluster sizes m (tau = m dt) up to n / min_clusters."""
    rate = np.asarray(rate, dtype=float)
    if rate.ndim == 1:
        rate = rate[:, None]
    n = len(rate)
    m_max = n // min_clusters
    if m_max < 1:
        raise ValueError(f"{n} samples are too few for an Allan deviation")
    ms = np.unique(np.round(np.logspace(0, np.log10(m_max), max(2, int(points_per_decade * np.log10(max(m_max, 2))) + 1))).astype(int))
    theta = np.concatenate([np.zeros((1, rate.shape[1])), np.cumsum(rate, axis=0) * dt_s])  # (n+1) x k
    adev = np.empty((len(ms), rate.shape[1]))
    for i, m in enumerate(ms):
        d = theta[2 * m :] - 2 * theta[m:-m] + theta[: -2 * m]  # (n+1-2m) x k
        tau = m * dt_s
        adev[i] = np.sqrt(np.mean(d * d, axis=0) / (2 * tau * tau))
    return AllanDeviation(ms * dt_s, adev)


def _windows(stamps_s: np.ndarray, length_s: float) -> np.ndarray:
    """Sample index edges of consecutive windows of length_s."""
    edges_s = np.arange(stamps_s[0], stamps_s[-1] + 1e-9, length_s)
    return np.searchsorted(stamps_s, edges_s)


def _odometry_still(sensor_log: SensorLog, stamps_ns: np.ndarray) -> np.ndarray | None:
    """Per IMU sample: does the nearest odometry record report no motion? None without odometry."""
    if not sensor_log.odom:
        return None
    ot = np.array([r.stamp_ns for r in sensor_log.odom], dtype=np.int64)
    pos = np.array([r.position[:2] for r in sensor_log.odom])
    yaw = np.array([r.planar[2] for r in sensor_log.odom])
    moving = np.zeros(len(ot), dtype=bool)
    moving[1:] = (np.linalg.norm(np.diff(pos, axis=0), axis=1) > 1e-5) | (np.abs(np.diff(yaw)) > 1e-5)
    moving[:-1] |= moving[1:]  # both ends of a moving interval
    twist = np.array([np.abs(r.linear_velocity).max() + np.abs(r.angular_velocity).max() for r in sensor_log.odom])
    moving |= twist > 1e-4
    idx = np.searchsorted(ot, stamps_ns).clip(0, len(ot) - 1)
    still = ~moving[idx]
    still[(stamps_ns < ot[0]) | (stamps_ns > ot[-1])] = False  # not covered by odometry: unknown
    return still


def find_static_window(
    sensor_log: SensorLog, *, window_s: float = 1.0, spread_factor: float = 3.0, min_duration_s: float = 10.0, use_odometry: bool = True
) -> StaticWindow:
    """The longest stretch in which the IMU is still (see the module docstring). With
    `use_odometry` False (or no odometry) only the IMU spread decides, which also accepts
    driving at constant velocity on a smooth floor: prefer the odometry when there is one."""
    if len(sensor_log.imu) < 10:
        raise DataError("the log has no IMU data to calibrate", sensor_log.source)
    t_ns = np.array([r.stamp_ns for r in sensor_log.imu], dtype=np.int64)
    t = (t_ns - t_ns[0]) / NS_PER_S
    w = np.array([r.angular_velocity for r in sensor_log.imu])  # n x 3
    a = np.array([r.linear_acceleration for r in sensor_log.imu])  # n x 3
    edges = _windows(t, window_s)
    still_odom = _odometry_still(sensor_log, t_ns) if use_odometry else None
    spread = []
    for i0, i1 in zip(edges[:-1], edges[1:]):
        if i1 - i0 < 3:
            spread.append((np.inf, np.inf, False))
            continue
        ok = True if still_odom is None else bool(still_odom[i0:i1].all())
        spread.append((np.linalg.norm(w[i0:i1].std(axis=0)), np.linalg.norm(a[i0:i1].std(axis=0)), ok))
    if not spread:
        raise DataError("the IMU data is too short for a static calibration", sensor_log.source)
    gs, as_, ok = (np.array(col) for col in zip(*spread))
    quiet_g = gs[ok].min() if ok.any() else np.inf
    quiet_a = as_[ok].min() if ok.any() else np.inf
    static = ok & (gs <= spread_factor * quiet_g) & (as_ <= spread_factor * quiet_a)
    best, run_start, best_span = None, None, (0, 0)
    for k, s in enumerate(np.append(static, False)):
        if s and run_start is None:
            run_start = k
        elif not s and run_start is not None:
            if k - run_start > best_span[1] - best_span[0]:
                best_span = (run_start, k)
            run_start = None
    if best_span[1] > best_span[0]:
        i0, i1 = int(edges[best_span[0]]), int(edges[best_span[1]])
        dt = float(np.median(np.diff(t[i0:i1]))) if i1 - i0 > 1 else 0.0
        best = StaticWindow(i0, i1, float(t[i0]), float(t[i1 - 1] - t[i0]) + dt)
    if best is None or best.duration_s < min_duration_s:
        found = "none" if best is None else f"the longest is {best.duration_s:.1f} s at {best.start_s:.1f} s"
        if best is None and still_odom is not None and not ok.any():
            found = "the odometry never reports standing still for a whole window"
        raise DataError(f"no static IMU period of {min_duration_s:g} s or more ({found})", sensor_log.source)
    return best


def gravity_direction(sensor_log: SensorLog, imu_frame: str) -> np.ndarray | None:
    """"Up" in the IMU frame for a level base (from the IMU extrinsic), or None when the
    log has no extrinsic for the frame."""
    try:
        T = sensor_log.extrinsic(imu_frame)
    except KeyError:
        return None
    return T[:3, :3].T @ np.array([0.0, 0.0, 1.0])


def fit_accel_norm(means_mps2: np.ndarray, gravity_mps2: float = 9.80665) -> tuple[np.ndarray, float]:
    """Bias (3) and scale from static means in several orientations (k x 3, k >= 4, spread
    over directions): least squares of |m_i - b| = s g (the paper's norm condition)."""
    m = np.asarray(means_mps2, dtype=float).reshape(-1, 3)
    if len(m) < 4:
        raise ValueError("the norm fit needs at least 4 static orientations")

    def residual(p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(m - p[:3], axis=1) - p[3] * gravity_mps2

    sol = least_squares(residual, np.array([0.0, 0.0, 0.0, 1.0]))
    return sol.x[:3], float(sol.x[3])


def calibrate_imu_static(
    sensor_log: SensorLog,
    *,
    window: StaticWindow | None = None,
    gravity_mps2: float = 9.80665,
    accel_scale: float = 1.0,
    min_duration_s: float = 10.0,
    use_odometry: bool = True,
) -> ImuStaticResult:
    """Gyro bias + Allan noise and accelerometer bias from the log's static stretch."""
    window = window or find_static_window(sensor_log, min_duration_s=min_duration_s, use_odometry=use_odometry)
    recs = sensor_log.imu[window.start : window.stop]
    t = np.array([r.stamp_ns for r in recs], dtype=np.int64)
    dt = float(np.median(np.diff(t))) / NS_PER_S
    w = np.array([r.angular_velocity for r in recs])  # n x 3
    a = np.array([r.linear_acceleration for r in recs])  # n x 3
    notes: list[str] = []
    gaps = np.diff(t) / NS_PER_S > 1.5 * dt
    if gaps.any():
        notes.append(f"{int(gaps.sum())} gaps in the IMU stream of the static window (Allan deviation assumes even sampling)")
    gyro_bias = w.mean(axis=0)
    mean_a = a.mean(axis=0)
    frame = recs[0].frame_id
    up = gravity_direction(sensor_log, frame)
    measured_up = mean_a / np.linalg.norm(mean_a)
    tilt = float(np.degrees(np.arccos(np.clip(measured_up @ up, -1, 1)))) if up is not None else float("nan")
    if up is not None and np.radians(tilt) <= LEVEL_TOLERANCE_RAD:
        observable = "level"
        along = float(mean_a @ up)
        bias = mean_a - along * up + (along - accel_scale * gravity_mps2) * up
    else:
        observable = "along_gravity"
        if up is None:
            notes.append(f"no extrinsic for IMU frame {frame}: gravity direction taken from the measured mean")
        else:
            notes.append(f"measured gravity is {tilt:.1f} deg off the level-base 'up' of {frame}: base not level or extrinsic wrong; only the bias along gravity is observable")
        up = measured_up
        bias = (np.linalg.norm(mean_a) - accel_scale * gravity_mps2) * up
    return ImuStaticResult(
        window=window, rate_hz=1.0 / dt, gyro_bias_rad_s=gyro_bias, gyro_allan=allan_deviation(w, dt),
        accel_mean_mps2=mean_a, accel_bias_mps2=bias, accel_scale=accel_scale, accel_observable=observable,
        up_in_imu=up, tilt_deg=tilt, accel_allan=allan_deviation(a, dt), gravity_mps2=gravity_mps2, notes=notes,
    )
