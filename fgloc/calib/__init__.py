"""Calibration (the paper's section 2): IMU from a static period, odometry factors from a
commanded 1 m straight and a 360 deg turn, written as CALIB.yaml and applied to the SensorLog
of every method (`fgloc localize --calib`). Semantics: `fgloc.calib.model`."""

from fgloc.calib.model import (
    CALIB_SCHEMA,
    Calibration,
    ImuCalibration,
    OdometryCalibration,
    TimingCalibration,
    read_calibration,
    write_calibration,
)
from fgloc.calib.run import PROCEDURES, CalibrationRun, calibrate, calibrate_bag, supported_procedures

__all__ = [
    "CALIB_SCHEMA",
    "PROCEDURES",
    "Calibration",
    "CalibrationRun",
    "ImuCalibration",
    "OdometryCalibration",
    "TimingCalibration",
    "calibrate",
    "calibrate_bag",
    "read_calibration",
    "supported_procedures",
    "write_calibration",
]
