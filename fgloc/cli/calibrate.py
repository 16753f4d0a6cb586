"""`fgloc calibrate BAG --out CALIB.yaml`: registers on the main app (see COMMAND_MODULES)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from fgloc.cli.main import app

__all__ = ["calibrate"]


@app.command()
def calibrate(
    bag: Path = typer.Argument(..., help="ROS1 .bag or ROS2 bag folder of one calibration run."),
    out: Path = typer.Option(..., "--out", help="CALIB.yaml to write (atomically)."),
    imu_static: bool = typer.Option(False, "--imu-static", help="IMU from a static period: gyro bias + Allan noise, accelerometer bias."),
    odom_1m: bool = typer.Option(False, "--odom-1m", help="Linear factor (and straight yaw drift) from a commanded straight."),
    odom_360: bool = typer.Option(False, "--odom-360", help="Angular factor from a commanded turn in place."),
    lag: bool = typer.Option(False, "--lag", help="The lag of the odometry behind the scans' stamps, from any drive with scans (scan-to-scan registration)."),
    gyro_scale: bool = typer.Option(False, "--gyro-scale", help="Gyro scale factors and axis misalignment from static orientations with turns between (the IMU tilted, e.g. by hand)."),
    distance: float = typer.Option(1.0, "--distance", min=1e-3, help="True (commanded) distance of the straight, metres."),
    angle: float = typer.Option(360.0, "--angle", min=1e-3, help="True (commanded) angle of the turn, degrees."),
    update: bool = typer.Option(False, "--update", help="Merge into an existing CALIB.yaml (the parts found here replace those there)."),
    min_static: float = typer.Option(10.0, "--min-static", min=0.1, help="Shortest static period accepted for --imu-static, seconds."),
    static_from_imu: bool = typer.Option(False, "--static-from-imu", help="Find the static period from the IMU alone (ignore the odometry)."),
    two_factor: bool = typer.Option(False, "--two-factor", help="The paper's model only: do not write the straight yaw drift."),
    static_tf: Optional[List[str]] = typer.Option(None, "--static-tf", help="PARENT CHILD X Y Z ROLL PITCH YAW (8 words, repeatable)."),
    odom_topic: Optional[str] = typer.Option(None, help="Odometry topic (default /odom)."),
    imu_topic: Optional[str] = typer.Option(None, help="Imu topic (default /imu)."),
    scan_topic: Optional[str] = typer.Option(None, help="LaserScan topic (default /scan; --lag)."),
    base_frame: Optional[str] = typer.Option(None, "--base-frame", help="Robot base frame (see `fgloc localize --help`)."),
) -> None:
    """Calibrate odometry and IMU from one bag; with no procedure flag, run what the bag supports.

    Examples: fgloc calibrate out/calib-1m/bag --out calib.yaml --odom-1m
              fgloc calibrate out/calib-360/bag --out calib.yaml --odom-360 --update
              fgloc calibrate out/static/bag --out calib.yaml --update
              fgloc calibrate drive.bag --out calib.yaml --lag --update
    """
    from fgloc.calib import calibrate_bag
    from fgloc.io.outputs import check_outputs

    check_outputs({"input bag": bag}, {"--out": out})

    chosen = [p for p, on in (("imu-static", imu_static), ("odom-1m", odom_1m), ("odom-360", odom_360), ("gyro-scale", gyro_scale), ("lag", lag)) if on]
    run = calibrate_bag(
        bag, out, chosen, update=update, static_tf_words=[w.split() for w in static_tf or ()],
        odom_topic=odom_topic, imu_topic=imu_topic, scan_topic=scan_topic, base_frame=base_frame, distance_m=distance, angle_deg=angle, two_factor=two_factor,
        min_static_s=min_static, static_from_imu_only=static_from_imu,
    )
    if not chosen:
        print(f"ran {', '.join(run.procedures)} (what {bag} supports)")
        for proc, why in run.skipped.items():
            print(f"  skipped {proc}: {why}")
    for line in run.lines:
        print(line)
    print(f"wrote {out}" + (" (merged)" if update else ""))
