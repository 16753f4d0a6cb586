"""Sensor models: a GY-85-class IMU (gyro + accelerometer with bias random walk, white noise,
gravity in the accelerometer) and an RPLidar-A2-class 2D scanner (exact ray casting against
segments and circles, range noise, dropouts)."""

from __future__ import annotations

import logging

import numpy as np

__all__ = ["ImuModel", "LidarModel", "cast_rays", "cast_rays_from"]

log = logging.getLogger(__name__)


def cast_rays(
    origin: np.ndarray, angles: np.ndarray, segments: np.ndarray, circles: np.ndarray
) -> np.ndarray:
    """Exact distance along each ray from `origin` (2) at world bearings `angles` (B) to the first
    segment (S x 4: x0 y0 x1 y1) or circle (C x 3: cx cy r) hit; inf where nothing is hit. B."""
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # B x 2, unit
    best = np.full(len(angles), np.inf)
    if len(segments):
        p = segments[:, :2] - origin  # S x 2, segment start relative to the origin
        e = segments[:, 2:] - segments[:, :2]  # S x 2
        denom = d[:, :1] * e[None, :, 1] - d[:, 1:] * e[None, :, 0]  # B x S, d x e
        pe = p[:, 0] * e[:, 1] - p[:, 1] * e[:, 0]  # S, p x e
        with np.errstate(divide="ignore", invalid="ignore"):
            t = pe[None, :] / denom  # B x S, distance along the ray
            u = (p[None, :, 0] * d[:, 1:] - p[None, :, 1] * d[:, :1]) / denom  # B x S, along the segment
        hit = (t > 1e-9) & (u >= 0.0) & (u <= 1.0) & (denom != 0.0)
        best = np.minimum(best, np.where(hit, t, np.inf).min(axis=1))
    if len(circles):
        oc = origin - circles[:, :2]  # C x 2
        b = d @ oc.T  # B x C, d . (o - c)
        cc = (oc * oc).sum(axis=1) - circles[:, 2] ** 2  # C
        disc = b * b - cc[None, :]
        with np.errstate(invalid="ignore"):
            t = -b - np.sqrt(disc)
        hit = (disc >= 0.0) & (t > 1e-9)
        best = np.minimum(best, np.where(hit, t, np.inf).min(axis=1))
    return best


def cast_rays_from(
    origins: np.ndarray, angles: np.ndarray, segments: np.ndarray, circles: np.ndarray
) -> np.ndarray:
    """As `cast_rays`, but every ray has its own origin (B x 2): the beams of a sweeping lidar
    on a moving robot. B."""
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # B x 2, unit
    best = np.full(len(angles), np.inf)
    if len(segments):
        p = segments[None, :, :2] - origins[:, None, :]  # B x S x 2
        e = segments[:, 2:] - segments[:, :2]  # S x 2
        denom = d[:, :1] * e[None, :, 1] - d[:, 1:] * e[None, :, 0]  # B x S
        pe = p[:, :, 0] * e[None, :, 1] - p[:, :, 1] * e[None, :, 0]  # B x S
        with np.errstate(divide="ignore", invalid="ignore"):
            t = pe / denom
            u = (p[:, :, 0] * d[:, 1:] - p[:, :, 1] * d[:, :1]) / denom
        hit = (t > 1e-9) & (u >= 0.0) & (u <= 1.0) & (denom != 0.0)
        best = np.minimum(best, np.where(hit, t, np.inf).min(axis=1))
    if len(circles):
        oc = origins[:, None, :] - circles[None, :, :2]  # B x C x 2
        b = (d[:, None, :] * oc).sum(axis=2)  # B x C
        cc = (oc * oc).sum(axis=2) - circles[None, :, 2] ** 2
        disc = b * b - cc
        with np.errstate(invalid="ignore"):
            t = -b - np.sqrt(disc)
        hit = (disc >= 0.0) & (t > 1e-9)
        best = np.minimum(best, np.where(hit, t, np.inf).min(axis=1))
    return best


class LidarModel:
    """A 360 deg scanner: beams at angle_min + i * increment in the laser frame, all cast from
    the laser's true pose at the scan stamp; noise std = const + rel * range; dropouts and
    ranges outside [range_min, range_max] are reported as inf. Ranges are float32."""

    def __init__(
        self,
        *,
        beams: int,
        range_min_m: float,
        range_max_m: float,
        noise_const_m: float,
        noise_rel: float,
        dropout: float,
        rng: np.random.Generator,
    ) -> None:
        self.beams = beams
        self.angle_min = -np.pi
        self.angle_increment = 2.0 * np.pi / beams
        self.range_min, self.range_max = range_min_m, range_max_m
        self.noise_const, self.noise_rel, self.dropout = noise_const_m, noise_rel, dropout
        self.rng = rng

    @property
    def angles(self) -> np.ndarray:
        """Beam bearings in the laser frame, B."""
        return self.angle_min + self.angle_increment * np.arange(self.beams)

    def true_ranges(self, laser_pose: np.ndarray, segments: np.ndarray, circles: np.ndarray) -> np.ndarray:
        """Noise-free ranges (B) from the laser's planar pose (x, y, yaw) in the world."""
        return cast_rays(np.asarray(laser_pose[:2], float), laser_pose[2] + self.angles, segments, circles)

    def measure(self, laser_pose: np.ndarray, segments: np.ndarray, circles: np.ndarray) -> np.ndarray:
        """One noisy scan, B float32."""
        return self._noisy(self.true_ranges(laser_pose, segments, circles))

    def measure_sweep(self, laser_poses: np.ndarray, segments: np.ndarray, circles: np.ndarray) -> np.ndarray:
        """One noisy scan whose beam i is cast from `laser_poses[i]` (B x 3: the laser's planar
        pose at that beam's time), B float32."""
        r = cast_rays_from(np.asarray(laser_poses[:, :2], float), laser_poses[:, 2] + self.angles, segments, circles)
        return self._noisy(r)

    def _noisy(self, r: np.ndarray) -> np.ndarray:
        """Noise std const + rel * range, dropouts, range limits; B float32."""
        noise = self.rng.standard_normal(self.beams)
        drop = self.rng.random(self.beams) < self.dropout
        finite = np.isfinite(r)
        z = np.where(finite, r + noise * (self.noise_const + self.noise_rel * np.where(finite, r, 0.0)), np.inf)
        z = np.where(drop | (z < self.range_min) | (z > self.range_max), np.inf, z)
        return z.astype(np.float32)


class ImuModel:
    """Gyro and accelerometer: measurement = truth + bias + white noise, biases random walks.
    The accelerometer measures specific force (at rest: +g up, REP-145)."""

    def __init__(
        self,
        *,
        gyro_noise: float,
        gyro_bias_init: np.ndarray,
        gyro_bias_walk: float,
        accel_noise: float,
        accel_bias_init: np.ndarray,
        accel_bias_walk: float,
        gyro_rng: np.random.Generator,
        accel_rng: np.random.Generator,
    ) -> None:
        self.gyro_noise, self.gyro_bias_walk = gyro_noise, gyro_bias_walk  # rad/s, rad/s/sqrt(s)
        self.accel_noise, self.accel_bias_walk = accel_noise, accel_bias_walk  # m/s^2, m/s^2/sqrt(s)
        self.gyro_bias_init = np.asarray(gyro_bias_init, float).reshape(3)
        self.accel_bias_init = np.asarray(accel_bias_init, float).reshape(3)
        self.gyro_rng, self.accel_rng = gyro_rng, accel_rng

    def biases(self, n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Gyro and accel bias at each of n samples (n x 3 each), starting at the initial values."""
        steps_g = self.gyro_rng.standard_normal((n, 3)) * self.gyro_bias_walk * np.sqrt(dt)
        steps_a = self.accel_rng.standard_normal((n, 3)) * self.accel_bias_walk * np.sqrt(dt)
        steps_g[0] = steps_a[0] = 0.0
        return self.gyro_bias_init + np.cumsum(steps_g, axis=0), self.accel_bias_init + np.cumsum(steps_a, axis=0)

    def measure(
        self, omega: np.ndarray, specific_force: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """True angular rate and specific force in the IMU frame (n x 3 each) sampled every dt ->
        (gyro, accel, gyro_bias, accel_bias), n x 3 each."""
        n = len(omega)
        bg, ba = self.biases(n, dt)
        gyro = omega + bg + self.gyro_noise * self.gyro_rng.standard_normal((n, 3))
        accel = specific_force + ba + self.accel_noise * self.accel_rng.standard_normal((n, 3))
        return gyro, accel, bg, ba
