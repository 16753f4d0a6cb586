"""Factor builders (small pure functions over GTSAM built-in factors) shared by batch and online."""

from __future__ import annotations

import math

import gtsam
import numpy as np

from fgloc.estimators.graph.config import ImuNoise, OdomNoise

__all__ = [
    "cov3_world",
    "cov6_from_pose2",
    "cov6_from_pose3",
    "imu_params",
    "odom_between_pose2",
    "odom_between_pose3",
    "odom_sigmas",
    "orientation_factor",
    "planar_prior",
    "pose_prior_pose2",
    "pose2_from_matrix",
    "pose3_from_matrix",
    "scan_to_map_factor",
]


def pose2_from_matrix(T: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(T[0, 3]), float(T[1, 3]), math.atan2(T[1, 0], T[0, 0]))


def pose3_from_matrix(T: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(np.asarray(T, dtype=float))


def odom_sigmas(delta: np.ndarray, noise: OdomNoise) -> np.ndarray:
    """Sigmas (x along the step, y sideways, yaw) of an odometry increment (dx, dy, dyaw): the
    variances grow linearly with the distance d and the turn |dyaw| of the step (a random walk
    per metre and per radian, so the sum over a path is the same at any odometry rate), and the
    translation sigma is floored by the tick quantisation and `min_sigma_m`."""
    trans = math.hypot(delta[0], delta[1])
    rot = abs(delta[2])
    floor_t2 = max(noise.min_sigma_m, noise.tick_m / math.sqrt(6.0)) ** 2
    v_along = noise.along_var_per_m * trans + noise.trans_var_per_rad * rot + floor_t2
    v_cross = noise.cross_var_per_m * trans + noise.trans_var_per_rad * rot + floor_t2
    v_yaw = noise.yaw_var_per_rad * rot + noise.yaw_var_per_m * trans + noise.min_sigma_rad**2
    return np.sqrt(np.array([v_along, v_cross, v_yaw]))


def odom_between_pose2(k0: int, k1: int, delta: gtsam.Pose2, noise: OdomNoise, scale: float = 1.0) -> gtsam.NonlinearFactor:
    """Wheel-odometry between-factor on two Pose2 keys (sigmas times `scale`), with a Huber kernel
    of `noise.robust_k` (whitened): a step the scan matches contradict (wheel slip) is down-weighted
    by the residual itself rather than by a rule."""
    sig = scale * odom_sigmas(np.array([delta.x(), delta.y(), delta.theta()]), noise)
    model = gtsam.noiseModel.Diagonal.Sigmas(sig)
    if noise.robust_k > 0:
        model = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(noise.robust_k), model)
    return gtsam.BetweenFactorPose2(k0, k1, delta, model)


def odom_between_pose3(k0: int, k1: int, delta: gtsam.Pose3, noise: OdomNoise, *, yaw_per_rad: float | None = None,
                       yaw_per_m: float | None = None, yaw_floor: float | None = None,
                       tilt_sigma: float = 0.01) -> gtsam.BetweenFactorPose3:
    """Wheel-odometry between-factor on two Pose3 keys (tangent: roll pitch yaw, x y z); z, roll
    and pitch of the increment are held loosely (the planar prior keeps them near zero)."""
    t = delta.translation()
    yaw = delta.rotation().yaw()
    sig = odom_sigmas(np.array([t[0], t[1], yaw]), noise)
    if yaw_per_rad is not None:
        dist = math.hypot(t[0], t[1])
        per_m = math.sqrt(noise.yaw_var_per_m * dist) if yaw_per_m is None else yaw_per_m * dist
        floor = noise.min_sigma_rad if yaw_floor is None else yaw_floor
        sig[2] = yaw_per_rad * abs(yaw) + per_m + floor
    sigmas = np.array([tilt_sigma, tilt_sigma, sig[2], sig[0], sig[1], tilt_sigma])
    return gtsam.BetweenFactorPose3(k0, k1, delta, gtsam.noiseModel.Diagonal.Sigmas(sigmas))


def scan_to_map_factor(key: int, pose_xyyaw: np.ndarray, covariance_world: np.ndarray, robust_k: float) -> gtsam.PriorFactorPose2:
    """A registration result as a Pose2 prior; its covariance (x, y, yaw in the map frame) is
    rotated into the pose's tangent (body) frame, and a Huber kernel bounds a bad match."""
    c, s = math.cos(pose_xyyaw[2]), math.sin(pose_xyyaw[2])
    R = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> body
    cov_body = R @ covariance_world @ R.T
    base = gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov_body + cov_body.T))
    model = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(robust_k), base)
    return gtsam.PriorFactorPose2(key, gtsam.Pose2(*map(float, pose_xyyaw)), model)


def pose_prior_pose2(key: int, pose_xyyaw: np.ndarray, covariance_world: np.ndarray) -> gtsam.PriorFactorPose2:
    """A Gaussian Pose2 prior whose covariance (x, y, yaw in the map frame) is rotated into the
    pose's tangent (body) frame: the start of a graph segment (initial pose, or the particle
    filter's hand-over)."""
    c, s = math.cos(pose_xyyaw[2]), math.sin(pose_xyyaw[2])
    R = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> body
    cov_body = R @ np.asarray(covariance_world, dtype=float) @ R.T
    model = gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov_body + cov_body.T))
    return gtsam.PriorFactorPose2(key, gtsam.Pose2(*map(float, pose_xyyaw)), model)


def planar_prior(key: int, pose: gtsam.Pose3, z_sigma: float, tilt_sigma: float) -> gtsam.PriorFactorPose3:
    """Ground robot: z, roll and pitch near zero; x, y, yaw free (the mean keeps them as they are)."""
    rpy = pose.rotation().rpy()
    t = pose.translation()
    mean = gtsam.Pose3(gtsam.Rot3.Ypr(float(rpy[2]), 0.0, 0.0), np.array([t[0], t[1], 0.0]))
    sig = np.array([tilt_sigma, tilt_sigma, 1e3, 1e3, 1e3, z_sigma])
    return gtsam.PriorFactorPose3(key, mean, gtsam.noiseModel.Diagonal.Sigmas(sig))


def imu_params(noise: ImuNoise, body_T_imu: np.ndarray, densities=None) -> gtsam.PreintegrationCombinedParams:
    """Combined-IMU preintegration parameters: gravity along -z of the navigation frame (the IMU
    reads +g up at rest), noise densities (`densities`, an ImuDensities, per axis; else the
    config's), the IMU's pose in base_link."""
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(noise.gravity_mps2)
    if densities is None:
        gyro, accel = np.full(3, noise.gyro_noise_rad_s_sqrt_hz), np.full(3, noise.accel_noise_mps2_sqrt_hz)
        gyro_walk, accel_walk = noise.gyro_bias_walk, noise.accel_bias_walk
    else:
        gyro, accel = np.asarray(densities.gyro, float), np.asarray(densities.accel, float)
        gyro_walk, accel_walk = densities.gyro_walk, densities.accel_walk
    p.setAccelerometerCovariance(np.diag(np.square(accel)))
    p.setGyroscopeCovariance(np.diag(np.square(gyro)))
    p.setIntegrationCovariance(np.eye(3) * noise.integration_sigma**2)
    p.setBiasAccCovariance(np.eye(3) * accel_walk**2)
    p.setBiasOmegaCovariance(np.eye(3) * gyro_walk**2)
    if not np.allclose(body_T_imu, np.eye(4)):
        p.setBodyPSensor(gtsam.Pose3(np.asarray(body_T_imu, dtype=float)))
    return p


OFF_SIGMA_RAD = 1e3  # an axis turned off in an orientation factor


def orientation_factor(key: int, R_world_base: np.ndarray, sigmas_rpy: np.ndarray, axes: tuple[bool, bool, bool],
                       huber_k: float) -> gtsam.NonlinearFactor | None:
    """The IMU's own orientation (base_link in the world) as a factor on a Pose3 key, with the
    message's roll / pitch / yaw sigmas (read as the body rotation axes, right for the small
    tilts of a ground robot), a Huber kernel, and axes turned off as the user says. Roll and
    pitch without yaw become an attitude (gravity direction) factor. None when all are off."""
    roll, pitch, yaw = axes
    if not (roll or pitch or yaw):
        return None
    R = np.asarray(R_world_base, dtype=float)
    sig = np.where(np.asarray(axes), np.asarray(sigmas_rpy, dtype=float), OFF_SIGMA_RAD)
    if roll and pitch and not yaw:
        base = gtsam.noiseModel.Isotropic.Sigma(2, float(np.sqrt(sig[0] * sig[1])))
        model = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), base)
        up_in_base = gtsam.Unit3(R.T @ np.array([0.0, 0.0, 1.0]))
        return gtsam.AttitudeFactorPose3(key, gtsam.Unit3(np.array([0.0, 0.0, 1.0])), model, up_in_base)
    base = gtsam.noiseModel.Diagonal.Sigmas(sig)
    model = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), base)
    return gtsam.PoseRotationPrior3D(key, gtsam.Rot3(R), model)


def cov3_world(pose: gtsam.Pose2, cov_body: np.ndarray) -> np.ndarray:
    """Pose2 covariance in the body tangent (x, y, yaw) -> x, y, yaw in the map frame."""
    c, s = math.cos(pose.theta()), math.sin(pose.theta())
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return R @ cov_body @ R.T


def cov6_from_pose2(pose: gtsam.Pose2, cov_body: np.ndarray) -> np.ndarray:
    """Pose2 marginal (body tangent x, y, yaw) -> 6 x 6 of x y z roll pitch yaw in the map frame."""
    cw = cov3_world(pose, cov_body)
    out = np.zeros((6, 6))
    idx = [0, 1, 5]
    out[np.ix_(idx, idx)] = cw
    return out


def cov6_from_pose3(pose: gtsam.Pose3, cov_tangent: np.ndarray) -> np.ndarray:
    """Pose3 marginal (body tangent rx ry rz tx ty tz) -> 6 x 6 of x y z roll pitch yaw in the
    world frame (small-angle: body rotation increments as roll pitch yaw)."""
    perm = [3, 4, 5, 0, 1, 2]
    c = cov_tangent[np.ix_(perm, perm)]
    R = pose.rotation().matrix()
    Rb = np.zeros((6, 6))
    Rb[:3, :3] = R
    Rb[3:, 3:] = R
    return Rb @ c @ Rb.T
