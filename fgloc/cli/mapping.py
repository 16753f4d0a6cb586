"""`fgloc map`: build an occupancy grid (and the SLAM trajectory) from a recording."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from fgloc.cli.main import app

__all__ = ["map_command"]


@app.command("map")
def map_command(
    bag: Path = typer.Argument(..., help="ROS1 .bag, ROS2 bag folder, or CARMEN .clf/.log(.gz)."),
    out: Path = typer.Option(..., "--out", help="Output map_server YAML (the PGM is written beside it)."),
    trajectory: Optional[Path] = typer.Option(None, "--trajectory", help="Write the optimised trajectory at every scan stamp as TUM."),
    static_tf: Optional[List[str]] = typer.Option(None, "--static-tf", help="PARENT CHILD X Y Z ROLL PITCH YAW (8 words, repeatable)."),
    scan_topic: Optional[str] = typer.Option(None, help="LaserScan topic (default /scan)."),
    odom_topic: Optional[str] = typer.Option(None, help="Odometry topic (default /odom)."),
    base_frame: Optional[str] = typer.Option(None, "--base-frame", help="Robot base frame (see `fgloc localize --help`)."),
    config: Optional[Path] = typer.Option(None, "--config", help="fgloc config YAML; its `map:` section sets the mapper (see `fgloc dump-config`)."),
) -> None:
    """Build a map with pose-graph SLAM (scan-to-submap odometry, ISAM2, loop closures).

    Writes MAP.yaml + MAP.pgm and MAP.mapping.json: what the mapper accepted and rejected
    (scan steps matched or taken from the odometry, loop closures accepted or rejected).

    Example: fgloc map mit-csail.sort.bag --out maps/mit-csail.yaml --trajectory slam.tum
    """
    from fgloc.config import load_config
    from fgloc.api import map_bag
    from fgloc.io.outputs import check_outputs
    from fgloc.maps.build import summary_line

    summary_path = out.with_suffix(".mapping.json")
    check_outputs({"input bag": bag, "config": config},
                  {"--out": out, "--out's image": out.with_suffix(".pgm"), "--out's mapping summary": summary_path,
                   "--trajectory": trajectory})

    file_config = load_config(config) if config is not None else None
    result = map_bag(
        bag, out, trajectory_path=trajectory, static_tf_words=[w.split() for w in static_tf or ()],
        scan_topic=scan_topic, odom_topic=odom_topic, base_frame=base_frame,
        config=file_config.map if file_config else None, input_cfg=file_config.input if file_config else None,
    )
    loops = result.n_loop_closures
    note = f"{loops} loop closures" if loops else "no loop closures found (map from scan matching alone)"
    g = result.grid
    print(
        f"map: {len(result.trajectory)} scans, {len(result.keyframe_poses)} keyframes, {note}; "
        f"{g.width} x {g.height} cells at {g.resolution} m -> {out} ({result.wall_s:.1f} s)"
    )
    print(f"mapper: {summary_line(result.summary)} -> {summary_path}")
    if trajectory is not None:
        print(f"trajectory: {len(result.trajectory)} poses -> {trajectory}")
    if not loops:
        print(f"fgloc: warning: {bag}: no loop closures found", file=sys.stderr)
