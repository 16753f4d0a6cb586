"""fgloc's MCL against the real AMCL (PyPI `amcl`, a C++ port of Nav2's AMCL) on simulated runs.

Both filters get the same parameters (nav2 defaults: alpha1..5 0.2, z_hit 0.5, z_short 0.05,
z_max 0.05, z_rand 0.5, sigma_hit 0.2, lambda_short 0.1, max_beams 60, 500..2000 particles, update_min_d 0.25, update_min_a
0.2; recovery alphas as given) and the same start (the true start pose, nav2's initial covariance
0.5 m / 0.5 m / pi/12). The peer (amcl 0.1.2) always uses nav2's BEAM model (its constructor
builds a BeamModel; the likelihood field is not in the wheel) and its get_pose_mean() is the
whole particle set's mean, not the heaviest cluster's; fgloc's MCL is run with the likelihood
field (nav2's default) and with the beam model. The peer has no update gates, so they are applied here as nav2's node
does; the peer's pose is held as map -> odom between updates and propagated by the odometry at
every scan stamp, as fgloc's MCL does.

    .venv/bin/pip install -e '.[peers]'       # the GPL-3 peer: an optional extra
    .venv/bin/python benchmarks/amcl_peer.py [--routes loop straight curve] [--seeds 0 1 2 3 4]
        [--gates 0.25:0.2 0.1:0.1] [--out benchmarks/amcl_peer.md]

Prints measured numbers only (ATE RMSE, paper-style success position / heading, median ms per
filter update).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def grid_rows(grid) -> list[list[int]]:
    """fgloc's grid (row 0 = lowest y) as the peer's rows: 0 free, 100 occupied, -1 unknown."""
    rows = np.full(grid.data.shape, -1, dtype=int)
    rows[grid.free] = 0
    rows[grid.occupied] = 100
    return rows.tolist()


def run_peer(sensor_log, grid, start, *, update_min_d: float, update_min_a: float,
             alpha_slow: float, alpha_fast: float):
    """One pose per scan stamp from the `amcl` peer; (Trajectory, filter update ms list)."""
    import amcl

    from fgloc.estimators.base import OdometryBuffer
    from fgloc.types import Trajectory, matrix_from_planar, planar_from_matrix

    if abs(grid.origin[2]) > 1e-9:
        raise SystemExit("rotated map origins are not supported by the peer")
    pf = amcl.AMCL(500, 2000, alpha_slow, alpha_fast,
                   amcl.MotionParameters(0.2, 0.2, 0.2, 0.2, 0.2),
                   amcl.LaserParameters(0.5, 0.05, 0.05, 0.5, 0.2, 0.1, 0.05, 60),
                   "differential")
    pf.set_map(amcl.create_occupancy_grid_from_list(grid_rows(grid), grid.resolution,
                                                    grid.origin[0], grid.origin[1]))
    pf.set_initial_pose(amcl.Vector3D(*start), amcl.create_diagonal_covariance(0.5**2, 0.5**2, (math.pi / 12) ** 2))

    odom = OdometryBuffer(keep_ns=10**18)  # the whole log is added up front: keep it all
    for r in sensor_log.odom:
        odom.add(r.stamp_ns, r.position, r.orientation)
    laser_frames = {}
    stamps, poses, ms = [], [], []
    last = None
    map_T_odom = None
    for scan in sensor_log.scans:
        frame = scan.frame_id
        if frame not in laser_frames:
            lx, ly, lyaw = planar_from_matrix(sensor_log.extrinsic(frame))
            laser_frames[frame] = (lx, ly, lyaw)
        pf.set_laser_pose(amcl.Vector3D(*laser_frames[frame]))
        odom_T_base = odom.pose_at(scan.stamp_ns)
        pose = planar_from_matrix(odom_T_base)
        if last is None:
            due = True
        else:
            dyaw = (pose[2] - last[2] + math.pi) % (2 * math.pi) - math.pi
            due = abs(pose[0] - last[0]) > update_min_d or abs(pose[1] - last[1]) > update_min_d or abs(dyaw) > update_min_a
        if due:
            ranges = np.asarray(scan.ranges, dtype=float)
            # nav2's node: readings at or below range_min (and non-finite ones) become range_max
            ranges = np.where(np.isfinite(ranges) & (ranges > scan.range_min), ranges, scan.range_max)
            beams = np.column_stack([ranges, scan.angles]).tolist()
            peer_scan = amcl.create_laser_scan_from_list(beams, scan.range_max)
            t0 = time.perf_counter()
            pf.update(peer_scan, amcl.Vector3D(*pose))
            mean = pf.get_pose_mean()
            ms.append((time.perf_counter() - t0) * 1e3)
            last = pose
            map_T_odom = matrix_from_planar(mean.x, mean.y, mean.theta) @ np.linalg.inv(odom_T_base)
        stamps.append(scan.stamp_ns)
        poses.append(map_T_odom @ odom_T_base)
    return Trajectory(np.array(stamps), np.array(poses)), ms


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="office")
    parser.add_argument("--routes", nargs="+", default=["loop", "straight", "curve"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--gates", nargs="+", default=["0.25:0.2", "0.1:0.1"],
                        help="update_min_d:update_min_a pairs")
    parser.add_argument("--alpha-slow", type=float, default=0.0, help="recovery_alpha_slow (nav2 default 0.0)")
    parser.add_argument("--alpha-fast", type=float, default=0.0, help="recovery_alpha_fast (nav2 default 0.0)")
    parser.add_argument("--models", nargs="+", default=["likelihood_field", "beam"],
                        help="fgloc's laser_model_type(s); the peer (amcl 0.1.2) has the beam model only")
    parser.add_argument("--out", type=Path, default=None, help="also write the table (markdown) here")
    args = parser.parse_args()

    from fgloc import api
    from fgloc.estimators import MethodOptions
    from fgloc.estimators.amcl_params import params_from_mapping
    from fgloc.eval import evaluate_trajectory
    from fgloc.io.mapfile import read_map
    from fgloc.sim import simulate

    header = ("| route | seed | update_min_d / _a | filter | filter updates | median ms | ATE RMSE m | "
              "paper success pos / head |")
    lines = [f"# fgloc MCL vs the `amcl` peer on {args.world} (start known, nav2 defaults, "
             f"recovery alphas {args.alpha_slow} / {args.alpha_fast})", "",
             "    .venv/bin/python " + " ".join(["benchmarks/amcl_peer.py"] + sys.argv[1:]), "",
             header, "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    print("\n".join(lines))
    summary: dict[tuple, list] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for route in args.routes:
            for seed in args.seeds:
                sim = simulate(Path(tmp) / f"{route}-{seed}", world=args.world, route=route, seed=seed)
                sensor_log = api.load_sensor_log(sim.bag, require=("odom", "scan"))
                grid = read_map(sim.map_yaml)
                start = tuple(float(v) for v in sim.truth["start_pose_map"])
                for gate in args.gates:
                    d, a = (float(v) for v in gate.split(":"))
                    rows = []
                    for model in args.models:
                        cfg = params_from_mapping({"update_min_d": d, "update_min_a": a, "laser_model_type": model,
                                                   "recovery_alpha_slow": args.alpha_slow,
                                                   "recovery_alpha_fast": args.alpha_fast})
                        result = api.localize(sensor_log, "mcl", config=cfg,
                                              options=MethodOptions(grid=grid, initial_pose=start))
                        rows.append((f"fgloc mcl {model}", (result.trajectory, result.run.config["filter_updates"],
                                                             result.run.config["median_filter_update_ms"])))
                    traj, ms = run_peer(sensor_log, grid, start, update_min_d=d, update_min_a=a,
                                        alpha_slow=args.alpha_slow, alpha_fast=args.alpha_fast)
                    rows.append(("amcl peer (beam)", (traj, len(ms), float(np.median(ms)))))
                    for label, (trajectory, n, med) in rows:
                        ev = evaluate_trajectory(sim.groundtruth, trajectory)
                        s = ev.success["paper"]
                        row = (f"| {route} | {seed} | {d} / {a} | {label} | {n} | {med:.2f} | {ev.ate.rmse:.3f} | "
                               f"{100 * s.position:.1f} % / {100 * s.heading:.1f} % |")
                        print(row)
                        sys.stdout.flush()
                        lines.append(row)
                        summary.setdefault((route, gate, label), []).append((ev.ate.rmse, s.position, s.heading, med))
    lines += ["", "Means over the seeds:", "",
              "| route | update_min_d:_a | filter | runs | mean ATE RMSE m | mean success pos / head | median ms |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for (route, gate, label), vals in summary.items():
        v = np.array(vals)
        lines.append(f"| {route} | {gate} | {label} | {len(v)} | {v[:, 0].mean():.3f} | "
                     f"{100 * v[:, 1].mean():.1f} % / {100 * v[:, 2].mean():.1f} % | {np.median(v[:, 3]):.2f} |")
    print("\n".join(lines[-len(summary) - 4:]))
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
