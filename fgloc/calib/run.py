"""`fgloc calibrate`: run the chosen procedures on one log and build a Calibration."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from fgloc.calib import imu as imu_calib
from fgloc.calib import odometry as odom_calib
from fgloc.calib.model import Calibration, ImuCalibration, OdometryCalibration, TimingCalibration, read_calibration, write_calibration
from fgloc.errors import DataError
from fgloc.types import SensorLog

if TYPE_CHECKING:
    from fgloc.calib.lag import LagEstimate

__all__ = ["PROCEDURES", "CalibrationRun", "calibrate", "calibrate_bag", "supported_procedures"]

log = logging.getLogger(__name__)

PROCEDURES = ("imu-static", "odom-1m", "odom-360", "gyro-scale")  # what a run without flags tries
LAG = "lag"  # the scan / odometry stamp lag (fgloc.calib.lag): only when asked, from any drive with scans


@dataclass(slots=True)
class CalibrationRun:
    calibration: Calibration  # what this log gave (merged with the old file by calibrate_bag when asked)
    procedures: list[str]
    lines: list[str] = field(default_factory=list)  # human-readable results
    imu: imu_calib.ImuStaticResult | None = None
    linear: odom_calib.LinearRun | None = None
    angular: odom_calib.AngularRun | None = None
    lag: "LagEstimate | None" = None
    skipped: dict[str, str] = field(default_factory=dict)  # procedure -> why not run


def supported_procedures(
    sensor_log: SensorLog, *, distance_m: float = 1.0, angle_deg: float = 360.0, min_static_s: float = 10.0, static_from_imu_only: bool = False
) -> dict[str, str | None]:
    """Procedure -> None if the log supports it, else the reason it does not."""
    out: dict[str, str | None] = {"gyro-scale": "only when asked (--gyro-scale): it needs the IMU tilted into several orientations"}
    try:
        imu_calib.find_static_window(sensor_log, min_duration_s=min_static_s, use_odometry=not static_from_imu_only)
        out["imu-static"] = None
    except DataError as err:
        out["imu-static"] = str(err).split(": ", 1)[-1] if sensor_log.imu else "no IMU data"
    if len(sensor_log.odom) < 2:
        out["odom-1m"] = out["odom-360"] = "no odometry"
        return out
    out["odom-1m"] = None if odom_calib.looks_like_straight(sensor_log, distance_m) else f"odometry does not look like a {distance_m:g} m straight"
    out["odom-360"] = None if odom_calib.looks_like_turn(sensor_log, angle_deg) else f"odometry does not look like a {angle_deg:g} deg turn in place"
    return out


def calibrate(
    sensor_log: SensorLog,
    procedures: Sequence[str] = (),
    *,
    distance_m: float = 1.0,
    angle_deg: float = 360.0,
    two_factor: bool = False,
    gravity_mps2: float = 9.80665,
    min_static_s: float = 10.0,
    static_from_imu_only: bool = False,
) -> CalibrationRun:
    """Run `procedures` (empty: every one the log supports) and return the calibration.

    `two_factor` leaves the straight yaw drift at 0 (the paper's model)."""
    unknown = [p for p in procedures if p not in PROCEDURES + (LAG,)]
    if unknown:
        raise ValueError(f"unknown procedures {unknown}; choose from {PROCEDURES + (LAG,)}")
    skipped: dict[str, str] = {}
    if not procedures:
        support = supported_procedures(
            sensor_log, distance_m=distance_m, angle_deg=angle_deg, min_static_s=min_static_s, static_from_imu_only=static_from_imu_only
        )
        procedures = [p for p in PROCEDURES if support[p] is None]
        skipped = {p: why for p, why in support.items() if why is not None}
        if not procedures:
            raise DataError(
                "the log supports no calibration procedure (" + "; ".join(f"{p}: {w}" for p, w in skipped.items()) + ")",
                sensor_log.source,
            )
    if "gyro-scale" in procedures and len(sensor_log.imu) < 10:
        raise DataError("gyro-scale needs IMU data", sensor_log.source)
    if "odom-1m" in procedures and "odom-360" in procedures:
        raise DataError("one run cannot be both the 1 m straight and the 360 deg turn; give one procedure per bag", sensor_log.source)
    run = CalibrationRun(Calibration(), list(procedures), skipped=skipped)
    odom_fields: dict = {}
    imu_section = None
    if "imu-static" in procedures:
        res = run.imu = imu_calib.calibrate_imu_static(
            sensor_log, gravity_mps2=gravity_mps2, min_duration_s=min_static_s, use_odometry=not static_from_imu_only
        )
        arw = res.gyro_allan.random_walk()
        bi = res.gyro_allan.bias_instability()
        vrw = res.accel_allan.random_walk()
        imu_section = ImuCalibration(
            frame_id=sensor_log.imu[0].frame_id,
            gyro_bias_rad_s=tuple(float(v) for v in res.gyro_bias_rad_s),
            accel_bias_mps2=tuple(float(v) for v in res.accel_bias_mps2),
            accel_scale=res.accel_scale, accel_observable=res.accel_observable, gravity_mps2=gravity_mps2,
            gyro_arw_rad_sqrt_s=None if np.isnan(arw).any() else tuple(float(v) for v in arw),
            gyro_bias_instability_rad_s=tuple(float(v) for v in bi),
            accel_vrw_mps_sqrt_s=None if np.isnan(vrw).any() else tuple(float(v) for v in vrw),
            static_source=sensor_log.source, static_start_s=round(res.window.start_s, 3), static_duration_s=round(res.window.duration_s, 3),
        )
        w = res.window
        run.lines += [
            f"imu-static: static {w.duration_s:.1f} s from {w.start_s:.1f} s ({w.stop - w.start} samples at {res.rate_hz:.0f} Hz)",
            f"  gyro bias [{', '.join(f'{v:+.5f}' for v in res.gyro_bias_rad_s)}] rad/s"
            f" = [{', '.join(f'{v:+.4f}' for v in np.degrees(res.gyro_bias_rad_s))}] deg/s",
            f"  gyro ARW [{', '.join(f'{v:.2e}' for v in arw)}] rad/sqrt(s) = [{', '.join(f'{v:.3f}' for v in np.degrees(arw) * 60)}] deg/sqrt(h);"
            f" bias instability [{', '.join(f'{v:.2e}' for v in bi)}] rad/s = [{', '.join(f'{v:.2f}' for v in np.degrees(bi) * 3600)}] deg/h"
            + (" (upper bound: ADEV still falling at the longest tau)" if res.gyro_allan.minimum_at_longest_tau().any() else ""),
            f"  accel mean [{', '.join(f'{v:+.4f}' for v in res.accel_mean_mps2)}] m/s^2 (|mean| {np.linalg.norm(res.accel_mean_mps2):.4f}),"
            f" bias [{', '.join(f'{v:+.4f}' for v in res.accel_bias_mps2)}] m/s^2, scale {res.accel_scale:g} ({res.accel_observable})",
        ] + [f"  note: {n}" for n in res.notes]
    if "gyro-scale" in procedures:
        from fgloc.calib.gyro import fit_gyro_matrix

        bias = np.asarray(imu_section.gyro_bias_rad_s) if imu_section is not None else None
        fit = fit_gyro_matrix(sensor_log.imu, bias)
        base = imu_section.model_dump() if imu_section is not None else {"frame_id": sensor_log.imu[0].frame_id}
        base.update(gyro_matrix=tuple(float(v) for v in fit.matrix.ravel()), gyro_scale=tuple(float(v) for v in fit.scale),
                    gyro_misalignment_deg=tuple(float(v) for v in fit.misalignment_deg), gyro_source=sensor_log.source)
        imu_section = ImuCalibration(**base)
        run.lines += [
            f"gyro-scale: {fit.turns} turns between static orientations; gravity misfit {fit.residual_before_deg:.3f} -> {fit.residual_deg:.3f} deg rms",
            f"  scale [{', '.join(f'{v:.5f}' for v in fit.scale)}], misalignment [{', '.join(f'{v:.3f}' for v in fit.misalignment_deg)}] deg,"
            f" excitation [{', '.join(f'{v:.1f}' for v in fit.excitation_rad)}] rad per axis",
        ]
    if "odom-1m" in procedures:
        lin = run.linear = odom_calib.linear_factor_from_run(sensor_log, distance_m)
        odom_fields.update(
            linear_factor=lin.linear_factor, linear_source=sensor_log.source,
            commanded_distance_m=distance_m, odometry_distance_m=round(lin.odometry_distance_m, 6),
            straight_yaw_drift_rad_per_m=0.0 if two_factor else lin.straight_yaw_drift_rad_per_m,
        )
        run.lines += [
            f"odom-1m: odometry {lin.odometry_distance_m:.4f} m for a commanded {distance_m:g} m: linear factor {lin.linear_factor:.5f}",
            f"  odometry heading change {np.degrees(lin.odometry_heading_change_rad):+.3f} deg on the straight:"
            f" yaw drift {lin.straight_yaw_drift_rad_per_m:+.5f} rad/m" + (" (not written: --two-factor)" if two_factor else ""),
        ]
    if "odom-360" in procedures:
        ang = run.angular = odom_calib.angular_factor_from_run(sensor_log, angle_deg)
        odom_fields.update(
            angular_factor=ang.angular_factor, angular_source=sensor_log.source,
            commanded_angle_deg=angle_deg, odometry_angle_deg=round(ang.odometry_angle_deg, 4),
        )
        run.lines.append(f"odom-360: odometry {ang.odometry_angle_deg:.2f} deg for a commanded {angle_deg:g} deg: angular factor {ang.angular_factor:.5f}")
    timing = None
    if LAG in procedures:
        from fgloc.calib.lag import estimate_scan_odom_lag

        est = run.lag = estimate_scan_odom_lag(sensor_log)
        timing = TimingCalibration(
            scan_odom_lag_s=round(est.lag_s, 4), lag_sigma_s=round(est.sigma_s, 4) if np.isfinite(est.sigma_s) else None,
            lag_source=sensor_log.source, lag_pairs=est.pairs,
        )
        run.lines.append(
            f"lag: the scans agree best with the odometry {est.lag_s:+.3f} s (+- {est.sigma_s:.3f}) before their stamps, "
            f"from {est.pairs} registered scan pairs (disagreement RMS {1000 * est.rms_at_lag_m:.1f} mm there, "
            f"{1000 * est.rms_at_zero_m:.1f} mm at lag 0)"
        )
    run.calibration = Calibration(
        odometry=OdometryCalibration(**odom_fields) if odom_fields else None, imu=imu_section, timing=timing
    )
    return run


def calibrate_bag(
    bag: str | Path,
    out: str | Path,
    procedures: Sequence[str] = (),
    *,
    update: bool = False,
    static_tf_words: Sequence[Sequence[str]] = (),
    odom_topic: str | None = None,
    imu_topic: str | None = None,
    scan_topic: str | None = None,
    base_frame: str | None = None,
    **kwargs,
) -> CalibrationRun:
    """Read BAG, calibrate, write OUT (merged into the existing OUT with `update`)."""
    from fgloc.api import load_sensor_log

    previous = read_calibration(out) if update and Path(out).exists() else None
    needs = set(procedures)
    require: tuple[str, ...] = ()
    if needs and needs <= {"imu-static", "gyro-scale"}:
        require = ("imu",)
    elif needs and not needs & {"imu-static", "gyro-scale"}:
        require = ("odom", "scan") if LAG in needs else ("odom",)
    sensor_log = load_sensor_log(
        bag, static_tf_words=static_tf_words, odom_topic=odom_topic, imu_topic=imu_topic, scan_topic=scan_topic,
        base_frame=base_frame, require=require,
    )
    if not sensor_log.odom and not sensor_log.imu:
        raise DataError("the log has neither odometry nor IMU data", bag)
    run = calibrate(sensor_log, procedures, **kwargs)
    final = previous.merged(run.calibration) if previous is not None else run.calibration
    write_calibration(final, out)
    run.calibration = final
    return run
