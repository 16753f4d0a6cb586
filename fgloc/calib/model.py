"""The calibration a `fgloc calibrate` run writes and every estimator applies (`--calib`).

Semantics (also written as the comment header of every CALIB.yaml):

odometry
  linear_factor   = actual distance / odometry distance on a straight (the paper's "linear
                    velocity correction factor"). Odometry translation increments (and the
                    twist's linear velocity) are multiplied by it.
  angular_factor  = actual angle / odometry angle of a turn in place (the paper's "angular
                    velocity correction factor"). Odometry rotation increments (and the yaw
                    rate) are multiplied by it.
  straight_yaw_drift_rad_per_m
                  = odometry heading change per metre of odometry travel seen on a TRUE
                    straight (wheel-radius asymmetry: the left and right wheel errors differ, so
                    the odometry bends a straight line). Not in the paper: with the paper's two
                    factors alone (this term 0) a heading error of angular_factor * this value
                    rad per metre driven is left (about 1.8 deg/m for the simulator's default
                    car, left +0.4 %, right -0.2 %). It is subtracted from each rotation
                    increment before the angular factor: dtheta' = angular_factor * (dtheta -
                    drift * ds). 0 gives the paper's two-factor model.
  The corrected increments are re-integrated in the odometry frame from the first pose; z,
  roll and pitch of each pose are kept as recorded.

imu (in the IMU's own frame, before any extrinsic)
  gyro_bias_rad_s     static mean of the angular rate; omega' = omega - bias.
  accel_bias_mps2, accel_scale
                      model a_meas = scale * a_true + bias; a' = (a_meas - bias) / scale.
                      From one static orientation only the bias across gravity (when the
                      gravity direction is known from a level base and the IMU extrinsic) and
                      the sum scale * g + bias along gravity are observable: fgloc keeps the
                      scale (1 unless several orientations were fitted) and puts the
                      along-gravity residual into the bias. `accel_observable` says which of
                      the three bias axes were observable ("level": all three under the
                      level-base assumption; "along_gravity": only the component along the
                      measured gravity direction, the rest is written as 0).
  gyro_matrix         3 x 3 row-major, scale factors and axis misalignment (`fgloc.calib.gyro`,
                      the paper's optimisation): omega' = gyro_matrix @ (omega - gyro_bias).
                      gyro_scale / gyro_misalignment_deg report it per axis.
  gyro_arw_rad_sqrt_s, gyro_bias_instability_rad_s, accel_vrw_mps_sqrt_s
                      noise from the overlapping Allan deviation (report only; not applied):
                      angle random walk = the -1/2-slope line of the ADEV read at tau = 1 s, bias instability = min ADEV / 0.664.

timing
  scan_odom_lag_s = the scan stamped s agrees best with the odometry stamped s - lag (a fixed
                    delay between the two clocks or pipelines, `fgloc calibrate --lag`). Applied
                    by adding it to every odometry stamp, so the scans keep their stamps (and
                    every estimator its output stamps).

Every section is optional: a file may hold only the odometry or only the IMU part, and
`merged` builds one file up from several bags.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Literal, Optional

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from fgloc.errors import ConfigError, config_error
from fgloc.io.safeyaml import load_yaml
from fgloc.io.atomic import atomic_path
from fgloc.types import ImuRecord, OdomRecord, SensorLog, wrap_angle

__all__ = [
    "CALIB_SCHEMA",
    "Calibration",
    "ImuCalibration",
    "OdometryCalibration",
    "TimingCalibration",
    "read_calibration",
    "write_calibration",
]

log = logging.getLogger(__name__)

CALIB_SCHEMA = "fgloc.calib/1"
MAX_CALIB_BYTES = 1_000_000

HEADER = """\
# fgloc calibration (schema fgloc.calib/1), written by `fgloc calibrate`, read by `--calib`.
# odometry.linear_factor  = actual distance / odometry distance: multiplies translation increments
# odometry.angular_factor = actual angle / odometry angle: multiplies rotation increments
# odometry.straight_yaw_drift_rad_per_m = odometry heading change per odometry metre on a true
#   straight (wheel asymmetry, not in the paper; 0 = the paper's two-factor model):
#   dtheta' = angular_factor * (dtheta - drift * ds); increments re-integrated from the first pose
# imu (IMU frame): omega' = gyro_matrix @ (omega - gyro_bias) (gyro_matrix: scale factors and
#   axis misalignment, identity when absent); a' = (a - accel_bias) / accel_scale
#   (model a_meas = scale * a_true + bias; one static orientation observes the bias across
#   gravity only on a level base and scale*g + bias along gravity: the scale is kept, the
#   residual goes to the bias; accel_observable says which axes were observable)
# timing.scan_odom_lag_s: the scan stamped s agrees with the odometry stamped s - lag; applied by
#   adding it to every odometry stamp
# imu noise (Allan deviation, report only): ARW = the -1/2-slope line of the ADEV at tau = 1 s,
#   bias instability = min ADEV / 0.664
"""


class _Section(BaseModel):
    # allow_inf_nan=False: every number of a calibration must be finite (a NaN bias would
    # silently turn the IMU off)
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False, allow_inf_nan=False)


Vec3 = tuple[float, float, float]


class OdometryCalibration(_Section):
    linear_factor: float = Field(1.0, gt=0.0)  # actual distance / odometry distance
    angular_factor: float = Field(1.0, gt=0.0)  # actual angle / odometry angle
    straight_yaw_drift_rad_per_m: float = 0.0  # odometry heading change per odometry metre on a true straight
    linear_source: Optional[str] = None  # the run the linear factor (and the drift) came from
    angular_source: Optional[str] = None  # the run the angular factor came from
    commanded_distance_m: Optional[float] = None
    odometry_distance_m: Optional[float] = None
    commanded_angle_deg: Optional[float] = None
    odometry_angle_deg: Optional[float] = None

    @field_validator("linear_factor", "angular_factor", "straight_yaw_drift_rad_per_m")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not np.isfinite(v):
            raise ValueError("must be finite")
        return v


class ImuCalibration(_Section):
    frame_id: Optional[str] = None  # the IMU frame the numbers are in
    gyro_bias_rad_s: Vec3 = (0.0, 0.0, 0.0)
    gyro_matrix: Optional[tuple[float, float, float, float, float, float, float, float, float]] = None  # 3 x 3 row-major
    gyro_scale: Optional[Vec3] = None  # report: column norms of gyro_matrix
    gyro_misalignment_deg: Optional[Vec3] = None  # report: each corrected axis's angle from the nominal one
    gyro_source: Optional[str] = None
    accel_bias_mps2: Vec3 = (0.0, 0.0, 0.0)
    accel_scale: float = Field(1.0, gt=0.0)
    accel_observable: Literal["level", "along_gravity", "norm_fit", "none"] = "none"
    gravity_mps2: float = Field(9.80665, gt=0.0)
    gyro_arw_rad_sqrt_s: Optional[Vec3] = None  # angle random walk per axis
    gyro_bias_instability_rad_s: Optional[Vec3] = None
    accel_vrw_mps_sqrt_s: Optional[Vec3] = None  # velocity random walk per axis
    static_source: Optional[str] = None
    static_start_s: Optional[float] = None  # from the log's first IMU stamp
    static_duration_s: Optional[float] = None


class TimingCalibration(_Section):
    scan_odom_lag_s: float = Field(0.0, ge=-1.0, le=1.0)  # scan stamped s ~ odometry stamped s - lag
    lag_sigma_s: Optional[float] = None  # 1-sigma of the estimate
    lag_source: Optional[str] = None  # the run it came from
    lag_pairs: Optional[int] = None  # registered scan pairs it rests on

    @field_validator("scan_odom_lag_s")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not np.isfinite(v):
            raise ValueError("must be finite")
        return v


class Calibration(_Section):
    """What `fgloc calibrate` found; `apply` corrects a SensorLog (a new one: inputs untouched)."""

    schema_: str = Field(CALIB_SCHEMA, alias="schema")
    odometry: Optional[OdometryCalibration] = None
    imu: Optional[ImuCalibration] = None
    timing: Optional[TimingCalibration] = None

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @field_validator("schema_")
    @classmethod
    def _schema(cls, v: str) -> str:
        if v != CALIB_SCHEMA:
            raise ValueError(f"expected {CALIB_SCHEMA!r}")
        return v

    # ------------------------------------------------------------------ building up
    def merged(self, newer: "Calibration") -> "Calibration":
        """This calibration with the parts `newer` holds replacing ours, field by field
        (so a 360 deg bag adds the angular factor to a file that holds the linear one)."""
        odom = _merge_section(self.odometry, newer.odometry)
        imu = newer.imu if newer.imu is not None else self.imu
        timing = newer.timing if newer.timing is not None else self.timing
        return Calibration(odometry=odom, imu=imu, timing=timing)

    def to_document(self) -> dict:
        doc: dict = {"schema": CALIB_SCHEMA}
        for name in ("odometry", "imu", "timing"):
            section = getattr(self, name)
            if section is not None:
                doc[name] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in section.model_dump().items() if v is not None}
        return doc

    # ------------------------------------------------------------------ applying
    def apply(self, sensor_log: SensorLog) -> SensorLog:
        """A new SensorLog with the odometry rescaled (and its stamps shifted by the lag) and the
        IMU bias / scale corrected."""
        odom = sensor_log.odom if self.odometry is None else correct_odometry(sensor_log.odom, self.odometry)
        if self.timing is not None and self.timing.scan_odom_lag_s != 0.0:
            shift = int(round(self.timing.scan_odom_lag_s * 1e9))
            odom = [dataclasses.replace(r, stamp_ns=r.stamp_ns + shift) for r in odom]
        imu = sensor_log.imu if self.imu is None else correct_imu(sensor_log.imu, self.imu)
        if self.imu is not None and self.imu.frame_id and sensor_log.imu and sensor_log.imu[0].frame_id != self.imu.frame_id:
            log.warning("calibration is for IMU frame %s, the log's IMU is in %s", self.imu.frame_id, sensor_log.imu[0].frame_id)
        return dataclasses.replace(
            sensor_log, odom=odom, imu=imu, scans=list(sensor_log.scans), extrinsics=dict(sensor_log.extrinsics),
            topics=dict(sensor_log.topics), warnings=sensor_log.warnings,  # shared: warnings of the run reach the caller
        )


def _merge_section(old, new):
    if new is None:
        return old
    if old is None:
        return new
    # fields explicitly set in the newer section win; the rest stay
    values = old.model_dump()
    values.update({k: getattr(new, k) for k in new.model_fields_set})
    return type(new)(**values)


# ---------------------------------------------------------------------- corrections
def correct_odometry(records: list[OdomRecord], cal: OdometryCalibration) -> list[OdomRecord]:
    """Re-integrate the corrected increments from the first pose (planar; z, roll, pitch kept)."""
    if not records:
        return []
    from scipy.spatial.transform import Rotation

    T = np.stack([r.matrix for r in records])  # n x 4 x 4
    rpy = Rotation.from_matrix(T[:, :3, :3]).as_euler("xyz")  # n x 3
    x, y, yaw = T[:, 0, 3], T[:, 1, 3], rpy[:, 2]
    # increments in the previous pose's frame
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    gx, gy = np.diff(x), np.diff(y)
    dx, dy = c * gx + s * gy, -s * gx + c * gy  # n-1
    dth = wrap_angle(np.diff(yaw))
    ds = dx * np.cos(dth / 2) + dy * np.sin(dth / 2)  # signed chord length (midpoint / arc models)
    dth_c = cal.angular_factor * (dth - cal.straight_yaw_drift_rad_per_m * ds)
    turn = (dth_c - dth) / 2  # the chord turns with the midpoint heading
    ct, st = np.cos(turn), np.sin(turn)
    dx_c = cal.linear_factor * (ct * dx - st * dy)
    dy_c = cal.linear_factor * (st * dx + ct * dy)
    yaw_c = np.concatenate([[yaw[0]], yaw[0] + np.cumsum(dth_c)])
    cy, sy = np.cos(yaw_c[:-1]), np.sin(yaw_c[:-1])
    x_c = np.concatenate([[x[0]], x[0] + np.cumsum(cy * dx_c - sy * dy_c)])
    y_c = np.concatenate([[y[0]], y[0] + np.cumsum(sy * dx_c + cy * dy_c)])
    quats = Rotation.from_euler("xyz", np.stack([rpy[:, 0], rpy[:, 1], wrap_angle(yaw_c)], axis=1)).as_quat()  # n x 4
    out = []
    for i, r in enumerate(records):
        v = np.asarray(r.linear_velocity, dtype=float) * cal.linear_factor
        w = np.array(r.angular_velocity, dtype=float)
        w[2] = cal.angular_factor * (w[2] - cal.straight_yaw_drift_rad_per_m * float(r.linear_velocity[0]))
        out.append(
            dataclasses.replace(
                r, position=np.array([x_c[i], y_c[i], r.position[2]]), orientation=quats[i], linear_velocity=v, angular_velocity=w
            )
        )
    return out


def correct_imu(records: list[ImuRecord], cal: ImuCalibration) -> list[ImuRecord]:
    """gyro_matrix @ (omega - gyro_bias) and (a - accel_bias) / accel_scale, as new records."""
    bg = np.asarray(cal.gyro_bias_rad_s, dtype=float)
    ba = np.asarray(cal.accel_bias_mps2, dtype=float)
    C = np.eye(3) if cal.gyro_matrix is None else np.asarray(cal.gyro_matrix, dtype=float).reshape(3, 3)
    return [
        dataclasses.replace(
            r,
            angular_velocity=C @ (np.asarray(r.angular_velocity, dtype=float) - bg),
            linear_acceleration=(np.asarray(r.linear_acceleration, dtype=float) - ba) / cal.accel_scale,
        )
        for r in records
    ]


# ---------------------------------------------------------------------- files
def read_calibration(path: str | Path) -> Calibration:
    """Read and validate a CALIB.yaml (ConfigError naming the file on any problem)."""
    path = Path(path)
    doc = load_yaml(path, ConfigError, "calibration file", max_bytes=MAX_CALIB_BYTES)
    if not isinstance(doc, dict):
        raise ConfigError(f"calibration file must be a mapping with `schema: {CALIB_SCHEMA}`", path)
    if "schema" not in doc:
        raise ConfigError(f"schema: missing (expected {CALIB_SCHEMA!r})", path)
    try:
        return Calibration.model_validate(doc)
    except ValidationError as err:
        raise config_error(err, path) from err


class _CalibDumper(yaml.SafeDumper):
    """Sections in block style, vectors on one line."""


_CalibDumper.add_representer(list, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))


def write_calibration(calibration: Calibration, path: str | Path) -> Path:
    """Write CALIB.yaml atomically, with the semantics as a comment header."""
    text = HEADER + yaml.dump(calibration.to_document(), Dumper=_CalibDumper, sort_keys=False, default_flow_style=False)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)
