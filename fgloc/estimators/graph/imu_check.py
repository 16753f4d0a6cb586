"""The mapless graph's IMU before it is trusted: noise densities (message covariances, `--calib`,
conservative defaults, never below the data's own scatter) and a per-window sanity monitor
(gravity magnitude and direction, gyro yaw against the odometry's turn, with the IMU's own
orientation as referee) that tells the graph which sensor to drop."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from fgloc.estimators.graph.config import ImuCheck, ImuNoise
from fgloc.types import ImuRecord

__all__ = ["ImuDensities", "ImuMonitor", "WindowResult", "densities_from", "diff_scatter_sd", "orientation_sigmas"]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class ImuDensities:
    """White noise densities per axis (gyro rad/s/sqrt(Hz), accel m/s^2/sqrt(Hz)), bias random
    walks, and where each came from."""

    gyro: np.ndarray  # 3
    accel: np.ndarray  # 3
    gyro_walk: float
    accel_walk: float
    source: dict[str, str] = field(default_factory=dict)

    def floored(self, gyro_sd: np.ndarray, accel_sd: np.ndarray, rate_hz: float) -> "ImuDensities":
        """At least the per-sample scatter (sd at rate_hz) the data shows."""
        k = 1.0 / math.sqrt(rate_hz)
        g = np.maximum(self.gyro, np.asarray(gyro_sd) * k)
        a = np.maximum(self.accel, np.asarray(accel_sd) * k)
        src = dict(self.source)
        if np.any(g > self.gyro * 1.001):
            src["gyro"] = "scatter"
        if np.any(a > self.accel * 1.001):
            src["accel"] = "scatter"
        return ImuDensities(g, a, self.gyro_walk, self.accel_walk, src)

    def to_dict(self) -> dict:
        return {"gyro_rad_s_sqrt_hz": [float(v) for v in self.gyro], "accel_mps2_sqrt_hz": [float(v) for v in self.accel],
                "gyro_bias_walk": self.gyro_walk, "accel_bias_walk": self.accel_walk, "source": dict(self.source)}


def _filled(cov: np.ndarray) -> bool:
    """ROS: all zeros is 'unknown', [0] = -1 'not provided'."""
    d = np.diag(np.asarray(cov, dtype=float))
    return bool(d[0] != -1.0 and np.all(np.isfinite(d)) and np.all(d > 0.0))


def densities_from(noise: ImuNoise, first: ImuRecord, rate_hz: float, calibration=None) -> ImuDensities:
    """Densities for the IMU of `first` (rotated into base_link by the caller where needed: the
    values here are per axis of the IMU frame; the graph uses their maximum as isotropic).

    Order: `--calib` (Allan deviation measured on this IMU) when it holds the noise, else the
    messages' covariances when filled, else the config's conservative values."""
    gyro = np.full(3, noise.gyro_noise_rad_s_sqrt_hz)
    accel = np.full(3, noise.accel_noise_mps2_sqrt_hz)
    src = {"gyro": "config", "accel": "config", "gyro_walk": "config", "accel_walk": "config"}
    k = 1.0 / math.sqrt(max(rate_hz, 1e-9))
    if noise.use_message_covariance and _filled(first.angular_velocity_covariance):
        gyro = np.sqrt(np.diag(first.angular_velocity_covariance)) * k
        src["gyro"] = "message"
    if noise.use_message_covariance and _filled(first.linear_acceleration_covariance):
        accel = np.sqrt(np.diag(first.linear_acceleration_covariance)) * k
        src["accel"] = "message"
    gyro_walk, accel_walk = noise.gyro_bias_walk, noise.accel_bias_walk
    cal = getattr(calibration, "imu", None)
    if cal is not None:
        if cal.gyro_arw_rad_sqrt_s is not None:
            gyro, src["gyro"] = np.asarray(cal.gyro_arw_rad_sqrt_s, dtype=float), "calib"
        if cal.accel_vrw_mps_sqrt_s is not None:
            accel, src["accel"] = np.asarray(cal.accel_vrw_mps_sqrt_s, dtype=float), "calib"
        if cal.gyro_bias_instability_rad_s is not None and cal.static_duration_s:
            # a first-order Gauss-Markov bias of sd B read at the longest Allan cluster time
            # tau (a ninth of the static stretch) is driven by B * sqrt(2 / tau)
            tau = max(cal.static_duration_s / 9.0, 1.0)
            gyro_walk, src["gyro_walk"] = float(np.max(cal.gyro_bias_instability_rad_s) * math.sqrt(2.0 / tau)), "calib"
    return ImuDensities(gyro, accel, float(gyro_walk), float(accel_walk), src)


def orientation_sigmas(record: ImuRecord, noise: ImuNoise) -> np.ndarray:
    """Roll, pitch, yaw sigmas of the message's orientation: its covariance's diagonal where
    filled (> 0), the config's value where the message says 0 (unknown)."""
    d = np.diag(np.asarray(record.orientation_covariance, dtype=float))
    default = np.asarray(noise.orientation_sigma_rad, dtype=float)
    ok = np.isfinite(d) & (d > 0.0)
    return np.where(ok, np.sqrt(np.where(ok, d, 1.0)), default)


def diff_scatter_sd(x: np.ndarray) -> np.ndarray:
    """Per-sample white-noise sd from consecutive differences (n x k -> k), robust (MAD):
    slow motion cancels in the difference, noise and vibration do not."""
    d = np.diff(np.asarray(x, dtype=float), axis=0)
    if len(d) < 4:
        return np.zeros(d.shape[1] if d.ndim == 2 else 1)
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    return 1.4826 * mad / math.sqrt(2.0)


@dataclass(slots=True)
class WindowResult:
    end_ns: int
    accel_fault: str = ""  # why the accelerometer fails this window ("" passes)
    gyro_fault: str = ""
    odom_yaw_fault: str = ""  # the odometry's rotation is contradicted by gyro and orientation
    gyro_sd: np.ndarray | None = None  # per-sample scatter in the window (base frame)
    accel_sd: np.ndarray | None = None


class ImuMonitor:
    """Windows of IMU samples (base frame) and the odometry's motion over the same time; each
    closed window is checked (`ImuCheck`). A check failing `fault_windows` windows in a row
    raises the fault: `accel_ok` / `gyro_ok` / `odom_yaw_ok` turn False for good, with one
    warning (`warn`)."""

    def __init__(self, check: ImuCheck, gravity_mps2: float, R_base_imu: np.ndarray, warn: Callable[[str], None]) -> None:
        self.check = check
        self.g = gravity_mps2
        self.R = np.asarray(R_base_imu, dtype=float)
        self.warn = warn
        self.accel_ok = self.gyro_ok = self.odom_yaw_ok = True
        self.windows = 0
        self._start: int | None = None
        self._t: list[int] = []
        self._w: list[np.ndarray] = []
        self._a: list[np.ndarray] = []
        self._yaw: list[float] = []  # orientation yaw (base, world), NaN without
        self._odom_yaw = 0.0
        self._odom_dist = 0.0
        self._runs = {"accel": 0, "gyro": 0, "odom": 0}
        self._static_warned = False
        self.gyro_sd_max = np.zeros(3)
        self.accel_sd_max = np.zeros(3)
        self.reasons: dict[str, str] = {}

    def add_imu(self, m: ImuRecord, yaw_world: float | None) -> None:
        if self._start is None:
            self._start = m.stamp_ns
        self._t.append(m.stamp_ns)
        self._w.append(self.R @ np.asarray(m.angular_velocity, dtype=float))
        self._a.append(self.R @ np.asarray(m.linear_acceleration, dtype=float))
        self._yaw.append(np.nan if yaw_world is None else float(yaw_world))

    def add_odom(self, dyaw: float, dist: float) -> None:
        self._odom_yaw += dyaw
        self._odom_dist += dist

    def advance(self, stamp_ns: int) -> WindowResult | None:
        """Close the window once the keyframe stamp passes its end; its result (or None)."""
        if self._start is None or stamp_ns - self._start < self.check.window_s * 1e9 or len(self._t) < 5:
            return None
        res = self._check_window()
        self._start, self._t, self._w, self._a, self._yaw = None, [], [], [], []
        self._odom_yaw = self._odom_dist = 0.0
        self.windows += 1
        if not self.odom_yaw_ok:
            res.gyro_fault = ""  # the odometry's rotation is known wrong: no evidence against the gyro
        self._count("accel", res.accel_fault)
        self._count("gyro", res.gyro_fault)
        self._count("odom", res.odom_yaw_fault)
        return res

    def _count(self, name: str, reason: str) -> None:
        if not reason:
            self._runs[name] = 0
            return
        self._runs[name] += 1
        if self._runs[name] >= self.check.fault_windows and getattr(self, f"{name if name != 'odom' else 'odom_yaw'}_ok"):
            setattr(self, f"{name if name != 'odom' else 'odom_yaw'}_ok", False)
            self.reasons[name] = reason
            what = {"accel": "accelerometer dropped, the graph goes on without the IMU's preintegration",
                    "gyro": "gyro dropped, the graph goes on with the odometry's rotation",
                    "odom": "the odometry's rotation is not used (the gyro carries the heading)"}[name]
            self.warn(f"IMU check: {reason} for {self._runs[name]} windows of {self.check.window_s:g} s: {what}")

    def _check_window(self) -> WindowResult:
        c = self.check
        t = np.array(self._t, dtype=np.int64)
        w = np.array(self._w)  # n x 3, base frame
        a = np.array(self._a)
        dt = np.diff(t) * 1e-9
        res = WindowResult(int(t[-1]), gyro_sd=diff_scatter_sd(w), accel_sd=diff_scatter_sd(a))
        self.gyro_sd_max = np.maximum(self.gyro_sd_max, res.gyro_sd)
        self.accel_sd_max = np.maximum(self.accel_sd_max, res.accel_sd)
        mean_a = a.mean(axis=0)
        norm = float(np.linalg.norm(mean_a))
        tilt = math.degrees(math.acos(float(np.clip(mean_a[2] / max(norm, 1e-12), -1.0, 1.0))))
        static = self._odom_dist < 1e-3 and abs(self._odom_yaw) < 1e-3
        if abs(norm / self.g - 1.0) > c.gravity_tolerance:
            res.accel_fault = f"mean specific force {norm:.3g} m/s^2, not gravity {self.g:.2f} (units wrong? m/s^2 expected)"
        elif tilt > 90.0:
            res.accel_fault = f"gravity reads {tilt:.0f} deg from base_link +z (accelerometer sign or IMU mounting wrong: at rest it must read +g up)"
        elif tilt > c.max_tilt_deg:
            res.accel_fault = f"gravity reads {tilt:.0f} deg from base_link +z (the IMU frame or its extrinsic is wrong)"
        elif static and tilt > c.static_tilt_warn_deg and not self._static_warned:
            self._static_warned = True
            self.warn(f"IMU check: standing still, gravity reads {tilt:.1f} deg from base_link +z (a slope, or the IMU extrinsic is off)")
        gyro_yaw = float(np.sum(w[1:, 2] * dt))
        odom_yaw = self._odom_yaw
        turn = max(abs(gyro_yaw), abs(odom_yaw))
        if turn >= c.gyro_odom_min_turn_rad:
            ref = abs(odom_yaw) if abs(odom_yaw) >= c.gyro_odom_min_turn_rad else abs(gyro_yaw)
            if abs(gyro_yaw - odom_yaw) > c.gyro_odom_tolerance * ref:
                yaw = np.array(self._yaw)
                ori = float(np.sum(np.angle(np.exp(1j * np.diff(yaw))))) if np.all(np.isfinite(yaw)) and len(yaw) > 1 else None
                agree = (lambda x, y: abs(x - y) <= c.gyro_odom_tolerance * max(abs(x), abs(y), c.gyro_odom_min_turn_rad))
                text = f"gyro turned {gyro_yaw:+.3f} rad where the odometry turned {odom_yaw:+.3f} rad"
                if c.referee_orientation and ori is not None and agree(gyro_yaw, ori) and not agree(odom_yaw, ori):
                    res.odom_yaw_fault = text + f" (the IMU orientation {ori:+.3f} rad agrees with the gyro)"
                else:
                    res.gyro_fault = text + ("" if ori is None else f" (the IMU orientation turned {ori:+.3f} rad)")
        return res
