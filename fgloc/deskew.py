"""Scan deskewing: the beams of a spinning lidar are measured one after another while the robot
moves (sensor_msgs/LaserScan: beam i at stamp + i * time_increment); every beam is moved to
where the laser was at the scan stamp, with the wheel odometry interpolated at its own time for
the translation and, when the log has an IMU, the integrated gyro for the rotation (wheel
odometry's yaw is off by the skid-steer track factor when turning, and drifts with unequal
wheel radii and slip; a gyro measures the rotation itself).

One preprocessing step for every estimator (`fgloc.api.localize` applies it after the
calibration, before the estimator is built): a deskewed scan carries its beams' bearings in
`ScanRecord.beam_angles` and `time_increment` 0 (all its points now belong to its stamp), so
whatever turns scans into points or beams (`ScanRecord.points`, `fgloc.match.scan_points_in_base`,
MCL's beam selection) sees the corrected geometry. Scans with `time_increment` 0 are left as
they are. The odometry used reaches to the end of each sweep, as a live system has it when the
driver publishes the scan (after its last beam). Switch it off with `input.deskew: false` in the
config or `--no-deskew`; `input.deskew_rotation: odometry` takes the rotation from the
odometry even when there is an IMU.

Gyro bias: the mean z rate over the IMU samples taken while the odometry stood still (at least
MIN_STILL_SAMPLES of them; else no correction). Over one 0.1 s sweep a bias left over of
0.3 deg/s turns the last beam by 0.5 mrad (3 mm at 6 m).
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from fgloc.types import OdomRecord, ScanRecord, SensorLog, planar_from_matrix

__all__ = ["deskew_log", "deskew_scan", "gyro_rate_z", "gyro_track", "integrated_yaw", "odometry_track", "still_intervals"]

log = logging.getLogger(__name__)

MIN_STILL_SAMPLES = 20  # IMU samples at standstill needed to estimate the gyro bias
STILL_SPEED = 1e-4  # m/s and rad/s of odometry below which the robot stands still


def odometry_track(odom: list[OdomRecord]) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (n int64) and planar odometry poses (n x 3, yaw unwrapped, so it interpolates
    linearly as slerp about z does)."""
    stamps = np.fromiter((r.stamp_ns for r in odom), dtype=np.int64, count=len(odom))
    xyyaw = planar_from_matrix(np.stack([r.matrix for r in odom])) if odom else np.zeros((0, 3))
    xyyaw[:, 2] = np.unwrap(xyyaw[:, 2])
    return stamps, xyyaw


def gyro_rate_z(imu: list, imu_in_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (n int64) and the gyro's rate about base_link's z (n, rad/s) of IMU records."""
    stamps = np.fromiter((r.stamp_ns for r in imu), dtype=np.int64, count=len(imu))
    return stamps, (np.stack([r.angular_velocity for r in imu]) @ imu_in_base[:3, :3].T)[:, 2]


def integrated_yaw(stamps: np.ndarray, wz: np.ndarray) -> np.ndarray:
    """The yaw (n, rad, 0 at the first stamp) integrated from rates `wz` by the trapezoid rule."""
    t = (stamps - stamps[0]) / 1e9
    return np.concatenate([[0.0], np.cumsum(0.5 * (wz[1:] + wz[:-1]) * np.diff(t))])


def still_intervals(odom_stamps: np.ndarray, odom_xyyaw: np.ndarray) -> np.ndarray:
    """Per odometry interval (n - 1 bools): the robot stood still (speed and turn rate below STILL_SPEED)."""
    dt = np.maximum(np.diff(odom_stamps) / 1e9, 1e-9)
    speed = np.hypot(*np.diff(odom_xyyaw[:, :2], axis=0).T) / dt
    turn = np.abs(np.diff(odom_xyyaw[:, 2])) / dt
    return (speed < STILL_SPEED) & (turn < STILL_SPEED)


def gyro_track(imu: list, imu_in_base: np.ndarray, odom_stamps: np.ndarray, odom_xyyaw: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Stamps (n int64) and the integrated yaw of the base from the gyro (n, rad, trapezoid
    rule, bias removed as the module says); None without IMU records."""
    if len(imu) < 2:
        return None
    stamps, wz = gyro_rate_z(imu, imu_in_base)
    if len(odom_stamps) > 1:
        still = still_intervals(odom_stamps, odom_xyyaw)
        k = np.searchsorted(odom_stamps, stamps, side="right") - 1  # interval of each IMU sample
        inside = (k >= 0) & (k < len(still))
        at_rest = np.zeros(len(stamps), bool)
        at_rest[inside] = still[k[inside]]
        if np.count_nonzero(at_rest) >= MIN_STILL_SAMPLES:
            wz = wz - float(np.mean(wz[at_rest]))
    return stamps, integrated_yaw(stamps, wz)


def _interp(stamps: np.ndarray, xyyaw: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Planar odometry at stamps t (m), linear between samples, held at the ends. m x 3."""
    ts = (stamps - stamps[0]).astype(float)
    tq = (t - stamps[0]).astype(float)
    return np.stack([np.interp(tq, ts, xyyaw[:, i]) for i in range(3)], axis=1)


def deskew_scan(scan: ScanRecord, stamps: np.ndarray, xyyaw: np.ndarray, laser_in_base: np.ndarray,
                gyro: tuple[np.ndarray, np.ndarray] | None = None) -> ScanRecord:
    """`scan` with every valid beam expressed in the laser frame at the scan stamp: beam i was
    measured at stamp + i * time_increment from the laser's pose then (odometry `stamps`,
    `xyyaw` from `odometry_track`, interpolated; the laser's 4 x 4 pose in base_link).
    No-returns keep their bearing. Returns the scan unchanged when it has no time_increment,
    was deskewed already, or there is no odometry. With `gyro` (from `gyro_track`) the rotation
    during the sweep is the gyro's where it covers the sweep, the translation the odometry's."""
    if scan.time_increment == 0.0 or scan.beam_angles is not None or len(stamps) == 0 or not np.isfinite(scan.time_increment):
        return scan
    n = len(scan.ranges)
    valid = scan.valid
    t = scan.stamp_ns + np.round(np.arange(n) * float(scan.time_increment) * 1e9).astype(np.int64)
    ref = _interp(stamps, xyyaw, np.array([scan.stamp_ns]))[0]
    at = _interp(stamps, xyyaw, t[valid])  # m x 3, odometry at each valid beam's time
    # base pose at the beam's time relative to the base pose at the stamp (planar)
    c0, s0 = np.cos(ref[2]), np.sin(ref[2])
    dx, dy = at[:, 0] - ref[0], at[:, 1] - ref[1]
    rel_x, rel_y, rel_th = c0 * dx + s0 * dy, -s0 * dx + c0 * dy, at[:, 2] - ref[2]
    if gyro is not None and gyro[0][0] <= scan.stamp_ns and t[-1] <= gyro[0][-1]:
        g0 = int(gyro[0][0])
        q = (np.concatenate([[scan.stamp_ns], t[valid]]) - g0).astype(float)
        yaw = np.interp(q, (gyro[0] - g0).astype(float), gyro[1])
        rel_th = yaw[1:] - yaw[0]
    ex, ey = laser_in_base[0, 3], laser_in_base[1, 3]
    R = laser_in_base[:2, :2]  # laser -> base rotation (an upside-down mount flips it)
    a = scan.angles[valid]
    r = scan.ranges[valid].astype(float)
    p = np.stack([r * np.cos(a), r * np.sin(a)], axis=1) @ R.T + [ex, ey]  # m x 2, in base at the beam's time
    cr, sr = np.cos(rel_th), np.sin(rel_th)
    q = np.stack([rel_x + cr * p[:, 0] - sr * p[:, 1], rel_y + sr * p[:, 0] + cr * p[:, 1]], axis=1)  # in base at the stamp
    ql = (q - [ex, ey]) @ R  # m x 2, in the laser frame at the stamp (R orthonormal: R^-1 = R^T)
    angles = scan.angles.astype(float).copy()
    ranges = np.array(scan.ranges, dtype=np.float32, copy=True)
    angles[valid] = np.arctan2(ql[:, 1], ql[:, 0])
    ranges[valid] = np.hypot(ql[:, 0], ql[:, 1]).astype(np.float32)
    return dataclasses.replace(scan, ranges=ranges, beam_angles=angles, time_increment=0.0)


def deskew_log(sensor_log: SensorLog, rotation: str = "imu") -> tuple[SensorLog, int]:
    """A new SensorLog whose scans with a time_increment are deskewed with its odometry (and the
    gyro for the rotation, if `rotation` is "imu" and the log has an IMU whose frame is known);
    the number of scans deskewed. The input log is not modified."""
    if not sensor_log.scans or not sensor_log.odom or all(s.time_increment == 0.0 for s in sensor_log.scans):
        return sensor_log, 0
    stamps, xyyaw = odometry_track(sensor_log.odom)
    gyro = None
    imu = sensor_log.imu
    if rotation == "imu" and imu and (imu[0].frame_id in ("", sensor_log.base_frame) or imu[0].frame_id in sensor_log.extrinsics):
        gyro = gyro_track(imu, sensor_log.extrinsic(imu[0].frame_id), stamps, xyyaw)
    scans, done = [], 0
    for scan in sensor_log.scans:
        frame = scan.frame_id
        ext = sensor_log.extrinsic(frame) if (frame in ("", sensor_log.base_frame) or frame in sensor_log.extrinsics) else np.eye(4)
        out = deskew_scan(scan, stamps, xyyaw, ext, gyro)
        done += out is not scan
        scans.append(out)
    log.info("deskewed %d of %d scans with the odometry%s", done, len(scans), " and the gyro" if gyro is not None else "")
    out_log = dataclasses.replace(sensor_log, scans=scans, extrinsics=dict(sensor_log.extrinsics),
                                  topics=dict(sensor_log.topics), warnings=dict(sensor_log.warnings))
    return out_log, done
