"""Repairs shared by every reader: time order, duplicate stamps, unusable values, odometry resets.

What can be repaired is repaired and counted on the SensorLog (one warning line per kind of
repair, printed at the end of the run). What cannot be repaired raises DataError naming the
source: a stream whose stamps jump backward by more than MAX_BACKWARD_JUMP_NS in recording
order, or leave a gap of more than MAX_GAP_NS (a sensor clock reset: which side of the jump is
right cannot be known, and stitching the two would put the data after it at a wrong time; split
the recording at the jump instead).

Repairs, each with one warning line and a count:
- messages with NaN / inf in a needed number (pose, twist, IMU rates, an IMU orientation that is
  given, scan geometry) or an impossible scan geometry: dropped;
- NaN / inf covariance entries: read as unknown (variance COV_UNKNOWN, correlation 0);
- odometry beyond physical bounds (MAX_POSITION_M, MAX_SPEED_M_S, MAX_TURN_RAD_S): dropped;
- IMU rates or accelerations beyond MAX_GYRO_RAD_S / MAX_ACCEL_M_S2 (a saturated or broken
  sensor; a wheeled indoor robot is far inside them): dropped;
- out of order (re-sorted), duplicate stamps (first kept);
- zero-length scans (skipped), scans whose every beam reads range_max (read as no-returns, as
  nav2's AMCL reads max-range beams), NaN or negative beams (counted: no-returns; inf and
  out-of-range beams are a lidar's normal no-returns, read as such without a warning);
- odometry that resets to the origin mid-run: a new segment, re-anchored so that its first pose
  continues from the last pose before the reset (not a teleport);
- odometry whose pose never moves backward while its twist says the robot reverses (a speed
  integrated without its sign, as some logging drivers do): the pose steps taken while the twist
  is negative are reversed and the pose chain composed again (otherwise the pose runs forward
  while the robot backs out of a doorway).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fgloc.errors import DataError
from fgloc.types import ImuRecord, OdomRecord, Record, ScanRecord, SensorLog, quat_from_matrix

__all__ = [
    "COV_UNKNOWN",
    "MAX_ACCEL_M_S2",
    "MAX_BACKWARD_JUMP_NS",
    "MAX_GAP_NS",
    "MAX_GYRO_RAD_S",
    "MAX_SCAN_BEAMS",
    "finite_record",
    "within_bounds",
    "reanchor_odometry_resets",
    "sign_unsigned_odometry",
    "tidy_stream",
]

MAX_BACKWARD_JUMP_NS = 1_000_000_000  # a stamp this far behind an earlier one of its stream: clock reset
MAX_GAP_NS = 600 * 1_000_000_000  # ten minutes without a message of a stream: clock jump (or two runs)
MAX_GYRO_RAD_S = 20.0  # |angular velocity| per axis beyond this is saturation or a fault
MAX_ACCEL_M_S2 = 100.0  # |linear acceleration| per axis beyond this (about 10 g) likewise
MAX_POSITION_M = 1e7  # an odometry position beyond 10 000 km is corrupt
MAX_SPEED_M_S = 1e3  # odometry twist beyond these is corrupt (a wheeled robot is far inside them)
MAX_TURN_RAD_S = 1e3
MAX_SCAN_BEAMS = 100_000  # 2D lidars give at most a few thousand; readers refuse more
COV_UNKNOWN = 1e9  # variance given to a NaN / inf covariance entry
RESET_ORIGIN_M = 1e-3  # a pose this close to the origin (and yaw) ...
RESET_MIN_STEP = 0.1  # ... reached by a step of at least this (m, or rad of yaw): a reset
UNSIGNED_MIN_STEP_M = 1e-3  # a pose step at least this long (along x of the base) has a direction
UNSIGNED_MIN_SPEED = 0.02  # m/s: a twist this fast (mean of a step's two ends) has a direction
UNSIGNED_MIN_STEPS = 10  # steps reversing by the twist, none by the pose: an unsigned speed was integrated


def _finite(*arrays: np.ndarray) -> bool:
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


def finite_record(record: Record) -> bool:
    """False when a record holds NaN / inf where a number is needed (scan ranges excepted:
    a non-finite range is a no-return), or an impossible scan geometry."""
    if isinstance(record, OdomRecord):
        return bool(
            _finite(record.position, record.orientation, record.linear_velocity, record.angular_velocity)
            and 1e-9 < np.linalg.norm(record.orientation) < 1e9
        )
    if isinstance(record, ImuRecord):
        if record.orientation is not None and not (
            _finite(record.orientation) and 1e-9 < np.linalg.norm(record.orientation) < 1e9
        ):
            return False
        return _finite(record.angular_velocity, record.linear_acceleration)
    return bool(
        np.isfinite(record.angle_min)
        and np.isfinite(record.angle_increment)
        and record.angle_increment != 0
        and np.isfinite(record.range_max)
        and np.isfinite(record.range_min)
        and 0 <= record.range_min < record.range_max
    )


def within_bounds(record: Record) -> bool:
    """False for odometry no robot can report: a position beyond MAX_POSITION_M, a speed beyond
    MAX_SPEED_M_S or MAX_TURN_RAD_S (a corrupt or hostile message; kept, such a value would turn
    every later estimate into overflow). IMU limits are the saturation limits (_saturated)."""
    if isinstance(record, OdomRecord):
        return bool(
            np.all(np.abs(record.position) <= MAX_POSITION_M)
            and np.all(np.abs(record.linear_velocity) <= MAX_SPEED_M_S)
            and np.all(np.abs(record.angular_velocity) <= MAX_TURN_RAD_S)
        )
    return True


def _saturated(record: ImuRecord) -> bool:
    return bool(
        np.any(np.abs(record.angular_velocity) > MAX_GYRO_RAD_S)
        or np.any(np.abs(record.linear_acceleration) > MAX_ACCEL_M_S2)
    )


def _clean_cov(cov: np.ndarray) -> np.ndarray:
    cov = np.array(cov, dtype=float)
    bad = ~np.isfinite(cov)
    diag = np.eye(cov.shape[0], dtype=bool)
    cov[bad & diag] = COV_UNKNOWN
    cov[bad & ~diag] = 0.0
    return cov


_COV_FIELDS = {
    OdomRecord: ("pose_covariance", "twist_covariance"),
    ImuRecord: ("orientation_covariance", "angular_velocity_covariance", "linear_acceleration_covariance"),
}


def _repair_covariance(record: Record) -> Record | None:
    """The record with NaN / inf covariance entries read as unknown; None when none needed it."""
    names = _COV_FIELDS.get(type(record), ())
    bad = [n for n in names if not _finite(getattr(record, n))]
    if not bad:
        return None
    return dataclasses.replace(record, **{n: _clean_cov(getattr(record, n)) for n in bad})


def _check_clock(stamps: np.ndarray, label: str, log: SensorLog) -> None:
    """DataError on a backward jump (recording order) or a gap (time order) no repair can fix."""
    if len(stamps) < 2:
        return
    behind = np.maximum.accumulate(stamps) - stamps
    i = int(np.argmax(behind))
    if behind[i] > MAX_BACKWARD_JUMP_NS:
        raise DataError(
            f"{label}: stamps jump back by {behind[i] / 1e9:.1f} s at message {i + 1} of {len(stamps)} "
            f"(a clock reset?); split the recording at the jump",
            log.source,
        )
    ordered = np.sort(stamps)
    gaps = np.diff(ordered)
    j = int(np.argmax(gaps))
    if gaps[j] > MAX_GAP_NS:
        raise DataError(
            f"{label}: no message for {gaps[j] / 1e9:.0f} s between stamps {ordered[j] / 1e9:.3f} and "
            f"{ordered[j + 1] / 1e9:.3f} (a clock jump?); split the recording at the jump",
            log.source,
        )


def _at_origin(record: OdomRecord) -> bool:
    q = record.orientation / np.linalg.norm(record.orientation)
    return bool(np.linalg.norm(record.position) < RESET_ORIGIN_M and abs(q[2]) < RESET_ORIGIN_M and abs(q[0]) < RESET_ORIGIN_M and abs(q[1]) < RESET_ORIGIN_M)


def _step(a: OdomRecord, b: OdomRecord) -> float:
    """max(distance, yaw change) from a to b."""
    ya, yb = a.planar[2], b.planar[2]
    dyaw = abs((yb - ya + np.pi) % (2 * np.pi) - np.pi)
    return max(float(np.linalg.norm(b.position - a.position)), float(dyaw))


def reanchor_odometry_resets(odom: list[OdomRecord]) -> tuple[list[OdomRecord], int]:
    """Odometry (time order) with each reset to the origin re-anchored: from a reset on, poses
    are composed onto the last pose before it. Returns the records and the number of resets."""
    out: list[OdomRecord] = []
    correction: np.ndarray | None = None  # 4 x 4, applied to every pose of the current segment
    resets = 0
    for prev, rec in zip([None, *odom[:-1]], odom):
        if prev is not None and _at_origin(rec) and not _at_origin(prev) and _step(prev, rec) >= RESET_MIN_STEP:
            correction = out[-1].matrix @ np.linalg.inv(rec.matrix)
            resets += 1
        if correction is not None:
            M = correction @ rec.matrix
            rec = dataclasses.replace(rec, position=M[:3, 3].copy(), orientation=quat_from_matrix(M))
        out.append(rec)
    return out, resets


def sign_unsigned_odometry(odom: list[OdomRecord]) -> tuple[list[OdomRecord], int]:
    """Odometry (time order) whose pose was integrated from an unsigned speed, given its sign
    back. It is, when no pose step goes backward (along the base's x, at least
    UNSIGNED_MIN_STEP_M) while at least UNSIGNED_MIN_STEPS steps reverse by the twist (the mean
    linear x of the step's two messages below -UNSIGNED_MIN_SPEED) and more steps go forward by
    it than backward (a twist of the wrong sign throughout is not believed over the pose). Then
    every step whose twist mean is negative has its translation reversed and the poses are
    composed again from the first one. Returns the records and the number of steps reversed
    (0: the records unchanged)."""
    if len(odom) < 2:
        return odom, 0
    T = np.stack([r.matrix for r in odom])
    steps = np.linalg.inv(T[:-1]) @ T[1:]  # n-1 x 4 x 4, each step in the frame of its start
    fwd = steps[:, 0, 3]
    vx = np.array([r.linear_velocity[0] for r in odom])
    speed = 0.5 * (vx[:-1] + vx[1:])
    moving = np.abs(fwd) >= UNSIGNED_MIN_STEP_M
    back = np.count_nonzero(moving & (speed < -UNSIGNED_MIN_SPEED))
    if np.any(moving & (fwd < 0)) or back < UNSIGNED_MIN_STEPS or np.count_nonzero(moving & (speed > UNSIGNED_MIN_SPEED)) <= back:
        return odom, 0
    out, M, flipped = [odom[0]], T[0], 0
    for rec, D, v in zip(odom[1:], steps, speed):
        if v < 0:
            D = D.copy()
            D[:3, 3] *= -1.0
            flipped += 1
        M = M @ D
        out.append(dataclasses.replace(rec, position=M[:3, 3].copy(), orientation=quat_from_matrix(M)))
    return out, flipped


def tidy_stream(records: list[Record], label: str, log: SensorLog) -> list[Record]:
    """Repair `records` (in recording order) as the module docstring says; `label` names the
    topic in warnings. DataError on a clock jump."""
    usable = [r for r in records if finite_record(r)]
    if len(usable) < len(records):
        log.warn(f"{label}: messages with NaN / inf values dropped", len(records) - len(usable))
    n = len(usable)
    usable = [r for r in usable if within_bounds(r)]
    if len(usable) < n:
        log.warn(f"{label}: messages with values beyond physical bounds (position over {MAX_POSITION_M:g} m, "
                 f"speed over {MAX_SPEED_M_S:g} m/s or {MAX_TURN_RAD_S:g} rad/s) dropped", n - len(usable))
    if usable and isinstance(usable[0], ImuRecord):
        n = len(usable)
        usable = [r for r in usable if not _saturated(r)]
        if len(usable) < n:
            log.warn(
                f"{label}: messages beyond {MAX_GYRO_RAD_S:g} rad/s or {MAX_ACCEL_M_S2:g} m/s^2 (saturated) dropped",
                n - len(usable),
            )
    repaired = 0
    for i, r in enumerate(usable):
        fixed = _repair_covariance(r)
        if fixed is not None:
            usable[i] = fixed
            repaired += 1
    if repaired:
        log.warn(f"{label}: covariances with NaN / inf entries read as unknown", repaired)
    stamps = np.fromiter((r.stamp_ns for r in usable), dtype=np.int64, count=len(usable))
    _check_clock(stamps, label, log)
    if len(stamps) > 1 and np.any(np.diff(stamps) < 0):
        log.warn(f"{label}: messages out of time order re-sorted", int(np.sum(np.diff(stamps) < 0)))
        order = np.argsort(stamps, kind="stable")
        usable = [usable[i] for i in order]
        stamps = stamps[order]
    if len(stamps) > 1:
        keep = np.concatenate([[True], np.diff(stamps) > 0])
        if not keep.all():
            log.warn(f"{label}: messages with duplicate stamps dropped", int((~keep).sum()))
            usable = [r for r, k in zip(usable, keep) if k]
    if usable and isinstance(usable[0], OdomRecord):
        usable, resets = reanchor_odometry_resets(usable)
        if resets:
            log.warn(f"{label}: resets to the origin re-anchored as new segments", resets)
        usable, flipped = sign_unsigned_odometry(usable)
        if flipped:
            log.warn(f"{label}: pose integrated from an unsigned speed (never backward, the twist reverses): steps reversed by the twist's sign", flipped)
    if usable and isinstance(usable[0], ScanRecord):
        nonempty = [r for r in usable if len(r.ranges) > 0]
        if len(nonempty) < len(usable):
            log.warn(f"{label}: zero-length scans skipped", len(usable) - len(nonempty))
        all_max = rewritten = 0
        for i, r in enumerate(nonempty):
            with np.errstate(invalid="ignore"):
                at_max = np.isfinite(r.ranges) & (r.ranges >= r.range_max)
            if at_max.any() and np.count_nonzero(r.valid & ~at_max) == 0:
                nonempty[i] = dataclasses.replace(r, ranges=np.where(at_max, np.float32(np.inf), r.ranges).astype(np.float32))
                all_max += 1
                rewritten += int(at_max.sum())
        if all_max:
            log.warn(f"{label}: scans with every beam at range_max read as no-returns", all_max)
        # inf, below range_min and beyond range_max are how lidars say "no return": normal, not
        # warned about; NaN and negative ranges are no reading at all (a driver fault)
        with np.errstate(invalid="ignore"):
            invalid = sum(int(np.count_nonzero(np.isnan(r.ranges) | (r.ranges < 0))) for r in nonempty)
        if invalid:
            log.warn(f"{label}: beams NaN or negative read as no-returns", invalid)
        usable = nonempty
    return usable
