"""Two real robots we did not tune on (`../shared/data/drl-crob-lab/`, see its SOURCE.md).

    .venv/bin/python benchmarks/drl.py [agv] [guardian]      (default: both; results.md-style tables on stdout)
    .venv/bin/python benchmarks/drl.py guardian-fg           (guardian, fg's rows only)
    DRL_FG_CONFIG=configs/fg_offmap.yaml ...                 (fg's config, e.g. lidar odometry on)
    DRL_OUT=/tmp/drl ...                                      (scratch folder: maps, TUMs)

agv: the industrial AGV (`jarvis_circular_path_fast.bag`, wheel odometry only on /tf), on its
given cropped 10 mm map, from the launch files' initial pose; every method is scored against the
beacon ground truth (`/pose_ground_truth`, put into the map frame as SOURCE.md says: pose_map =
inv(C) * pose_gt, the sample belongs to the scan stamped 0.078 s later, its reference point
1.5 cm behind base_footprint). Rows: dead reckoning, the EKF (odometry only: the bag has no IMU),
MCL with nav2's defaults and with per-scan updates (update_min_d = update_min_a = 0), fg online and
batch; fg and MCL also with the lag `fgloc calibrate --lag` finds applied (`--calib`), and fg
with the distance field unpadded (the map's border counted as misfit, as before the margin).

guardian: the tracked skid-steer robot, two runs in one lab, no ground truth. Each run on the
given map (`maps/lab_slam.yaml`) from the launch files' initial pose; then the map `fgloc map`
builds from guardian_3 and guardian_controller_2 localized on it (started at the launch pose
expressed in the mapper's frame, which is guardian_3's start). Reported: the share of poses per
status, re-arms, and the distance between fg's poses on the two maps and to MCL's (what can be
checked without ground truth).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

from fgloc import api
from fgloc.estimators import MethodOptions
from fgloc.eval import evaluate_trajectory
from fgloc.io.mapfile import read_map
from fgloc.types import Trajectory, interpolate_poses, matrix_from_planar, planar_from_matrix

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "drl-crob-lab"
OUT = Path(os.environ.get("DRL_OUT", "/tmp/fgloc-drl"))

AGV_BAG = DATA / "jarvis_circular_path_fast.bag"
AGV_MAP = DATA / "maps" / "i-108_10mm.yaml"
AGV_SCAN = "/driver_laser_navigation/laser_scan"
AGV_START = (14.937, 6.079, 3.110)  # the launch files' initial pose
BEACON_IN_MAP = (-14.4949, -3.8102, 0.0318)  # C of SOURCE.md: pose_map = inv(C) * pose_gt
# the ground-truth sample belongs to the scan stamped this much later: SOURCE.md's 0.078 s is for
# scans matched as if instantaneous (mid-sweep poses); deskewed scans give the pose at the stamp,
# half a sweep (0.0625 s) earlier, hence the dataset's launch files' 0.135 s
GT_DELAY_S = 0.135
GT_REFERENCE_BEHIND_M = 0.015  # the beacon system's reference point behind base_footprint

GUARDIAN_MAP = DATA / "maps" / "lab_slam.yaml"
GUARDIAN_STARTS = {"guardian_3": (-1.34, -0.98, -0.06), "guardian_controller_2": (-3.35, -1.12, -0.04)}


def agv_groundtruth() -> Trajectory:
    """base_footprint in the map frame at the ground-truth samples' scan time."""
    from fgloc.io.bagposes import read_pose_topic

    beacon = read_pose_topic(AGV_BAG, "/pose_ground_truth")
    C_inv = np.linalg.inv(matrix_from_planar(*BEACON_IN_MAP))
    ref = matrix_from_planar(GT_REFERENCE_BEHIND_M, 0.0, 0.0)
    poses = [matrix_from_planar(*planar_from_matrix(C_inv @ T @ ref)) for T in beacon.poses]
    return Trajectory(beacon.stamps_ns + int(GT_DELAY_S * 1e9), np.stack(poses))


def mcl_config(per_scan: bool):
    cfg = api.load_method_config("mcl", None)
    return cfg.model_copy(update={"update_min_d": 0.0, "update_min_a": 0.0}) if per_scan else cfg


def run(sensor_log, method: str, *, grid=None, map_path=None, start=None, mode=None, config=None, calibration=None) -> dict:
    if method == "fg" and config is None and os.environ.get("DRL_FG_CONFIG"):
        config = api.load_method_config("fg", os.environ["DRL_FG_CONFIG"])
    t0 = time.perf_counter()
    res = api.localize(sensor_log, method, config=config, options=MethodOptions(
        initial_pose=start, grid=grid, map_path=map_path, mode=mode, calibration=calibration))
    wall = time.perf_counter() - t0
    status = [s for _, s, _ in res.run.status]
    stats = res.run.config.get("stats", {})
    return {
        "trajectory": res.trajectory, "wall_s": wall,
        "median_ms": res.run.timing.to_dict()["median_update_ms"],
        "ok": float(np.mean([s == "ok" for s in status])) if status else None,
        "lost": float(np.mean([s == "lost" for s in status])) if status else None,
        "degraded": float(np.mean([s == "degraded" for s in status])) if status else None,
        "rearms": stats.get("rearms"),
    }


def unpadded_field():
    """A context in which fg's matcher reads the distance field without the unknown margin
    (points beyond the map's border are misfits): the behaviour before the margin."""
    import contextlib

    import fgloc.match.field as mf

    @contextlib.contextmanager
    def ctx():
        original = mf.DistanceField

        def plain(grid, max_distance_m=2.0, *, margin_m=0.0):
            return original(grid, max_distance_m=max_distance_m)

        mf.DistanceField = plain
        try:
            yield
        finally:
            mf.DistanceField = original

    return ctx()


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def agv() -> list[str]:
    from fgloc.calib import Calibration, TimingCalibration
    from fgloc.calib.lag import estimate_scan_odom_lag

    gt = agv_groundtruth()
    log = api.load_sensor_log(AGV_BAG, scan_topic=AGV_SCAN, require=("odom", "scan"))
    grid = read_map(AGV_MAP)
    lag = estimate_scan_odom_lag(log)
    calib = Calibration(timing=TimingCalibration(scan_odom_lag_s=round(lag.lag_s, 4)))
    print(f"agv: {len(log.scans)} scans, odometry from {log.topics['odom']}, lag {lag.lag_s:+.3f} s (+- {lag.sigma_s:.3f}, {lag.pairs} pairs)", flush=True)
    rows = [
        ("odom (dead reckoning)", "odom", {}),
        ("ekf (odometry only)", "ekf", {}),
        ("mcl, nav2 defaults", "mcl", {"config": mcl_config(False), "grid": grid}),
        ("mcl, per-scan updates", "mcl", {"config": mcl_config(True), "grid": grid}),
        ("mcl, nav2 defaults, lag applied", "mcl", {"config": mcl_config(False), "grid": grid, "calibration": calib}),
        ("mcl, per-scan updates, lag applied", "mcl", {"config": mcl_config(True), "grid": grid, "calibration": calib}),
        ("fg online", "fg", {"grid": grid, "mode": "online"}),
        ("fg batch", "fg", {"grid": grid, "mode": "batch"}),
        ("fg online, lag applied", "fg", {"grid": grid, "mode": "online", "calibration": calib}),
        ("fg batch, lag applied", "fg", {"grid": grid, "mode": "batch", "calibration": calib}),
        ("fg online, border counted as misfit (no margin)", "fg-unpadded", {"grid": grid, "mode": "online"}),
    ]
    lines = [
        f"AGV `jarvis_circular_path_fast.bag` on `i-108_10mm.yaml` (given, cropped), {gt.duration_s:.1f} s, from {AGV_START}; "
        f"ground truth {len(gt)} beacon poses; lag found by `fgloc calibrate --lag`: {lag.lag_s:+.3f} s",
        "",
        "| method | ATE RMSE m | mean m | max m | heading RMSE deg | status ok % | re-arms | median ms per update |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for label, method, kw in rows:
        if method == "fg-unpadded":
            with unpadded_field():
                r = run(log, "fg", start=AGV_START, map_path=AGV_MAP, **kw)
        else:
            r = run(log, method, start=AGV_START, map_path=AGV_MAP if "grid" in kw else None, **kw)
        ev = evaluate_trajectory(gt, r["trajectory"])
        h_rmse = float(np.sqrt(np.mean(ev.heading_error_deg**2)))
        line = (f"| {label} | {ev.ate.rmse:.4f} | {ev.ate.mean:.4f} | {ev.ate.max:.4f} | {h_rmse:.2f} | {_pct(r['ok'] if 'grid' in kw else None)} "
                f"| {r['rearms'] if r['rearms'] is not None else '-'} | {r['median_ms']:.2f} |")
        print(line, flush=True)
        lines.append(line)
    return lines


def _distance(a: Trajectory, b: Trajectory) -> np.ndarray:
    """Position distance of a's poses to b's at a's stamps (b interpolated)."""
    inside = (a.stamps_ns >= b.stamps_ns[0]) & (a.stamps_ns <= b.stamps_ns[-1])
    pb = interpolate_poses(b.stamps_ns, b.poses, a.stamps_ns[inside])
    return np.linalg.norm(a.poses[inside, :2, 3] - pb[:, :2, 3], axis=1)


def _rigid_fit(a: Trajectory, b: Trajectory) -> np.ndarray:
    """The planar rigid transform T (4 x 4) that best puts a's positions onto b's at a's stamps
    (b interpolated): least squares, Kabsch in 2-D."""
    inside = (a.stamps_ns >= b.stamps_ns[0]) & (a.stamps_ns <= b.stamps_ns[-1])
    p = a.poses[inside, :2, 3]
    q = interpolate_poses(b.stamps_ns, b.poses, a.stamps_ns[inside])[:, :2, 3]
    pm, qm = p.mean(axis=0), q.mean(axis=0)
    H = (p - pm).T @ (q - qm)
    yaw = np.arctan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
    c, s = np.cos(yaw), np.sin(yaw)
    t = qm - np.array([[c, -s], [s, c]]) @ pm
    return matrix_from_planar(t[0], t[1], yaw)


def guardian(fg_only: bool = False) -> list[str]:
    """The guardian tables (module docstring); `fg_only`: fg's rows alone (the others do not
    depend on fg's code: `benchmarks/drl.py guardian-fg`)."""
    from fgloc.api import map_bag

    OUT.mkdir(parents=True, exist_ok=True)
    given = read_map(GUARDIAN_MAP)
    logs = {name: api.load_sensor_log(DATA / f"{name}.bag", scan_topic="/scan", require=("odom", "scan")) for name in GUARDIAN_STARTS}
    lines = [
        "Guardian (tracked skid-steer), no ground truth: status shares, and each method's distance to fg's poses on the given map",
        "",
        "| run | map | method | ok % | degraded % | lost % | re-arms | median ms | to fg on the given map, median / p95 m |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    fg_given = {}
    for name, start in GUARDIAN_STARTS.items():
        res = {}
        for label, method, kw in (("fg online", "fg", {"mode": "online", "grid": given, "map_path": GUARDIAN_MAP}),
                                  ("odom (dead reckoning)", "odom", {}), ("ekf (odometry only)", "ekf", {}),
                                  ("mcl, nav2 defaults", "mcl", {"config": mcl_config(False), "grid": given, "map_path": GUARDIAN_MAP}),
                                  ("mcl, per-scan updates", "mcl", {"config": mcl_config(True), "grid": given, "map_path": GUARDIAN_MAP})):
            if fg_only and method != "fg":
                continue
            res[label] = run(logs[name], method, start=start, **kw)
        fg_given[name] = res["fg online"]["trajectory"]
        for label, r in res.items():
            d = _distance(r["trajectory"], fg_given[name])
            agree = "" if label == "fg online" else f"{np.median(d):.3f} / {np.percentile(d, 95):.3f}"
            shares = "| - | - | - " if r["ok"] is None or "mcl" not in label and "fg" not in label else f"| {_pct(r['ok'])} | {_pct(r['degraded'])} | {_pct(r['lost'])} "
            line = (f"| {name} | lab_slam (given) | {label} {shares}"
                    f"| {r['rearms'] if r['rearms'] is not None else '-'} | {r['median_ms']:.2f} | {agree} |")
            print(line, flush=True)
            lines.append(line)
    # map from one run, localize the other
    own_yaml = OUT / "guardian_3.yaml"
    t0 = time.perf_counter()
    built = map_bag(DATA / "guardian_3.bag", own_yaml, sensor_log=logs["guardian_3"], show_progress=False)
    print(f"fgloc map guardian_3: {built.grid.width} x {built.grid.height} cells, {built.n_loop_closures} loop closures, "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    own = read_map(own_yaml)
    # the mapper's frame in the lab map: the rigid fit of the mapper's trajectory of guardian_3
    # onto fg's on the given map (the launch files' start poses are only approximate)
    A = _rigid_fit(built.trajectory, fg_given["guardian_3"])
    A_launch = matrix_from_planar(*GUARDIAN_STARTS["guardian_3"])
    dx, dy, dyaw = planar_from_matrix(np.linalg.inv(A_launch) @ A)
    print(f"mapper frame vs the launch pose of guardian_3: {np.hypot(dx, dy):.3f} m, {np.degrees(dyaw):.2f} deg", flush=True)
    first = fg_given["guardian_controller_2"].poses[0]  # the start, as fg on the given map has it
    start = tuple(float(v) for v in planar_from_matrix(np.linalg.inv(A) @ first))
    track = np.linalg.inv(A) @ fg_given["guardian_controller_2"].poses  # the run's poses in the mapper's frame
    rc = own.world_to_cell(track[:, :2, 3])
    inside = own.inside(rc)
    known_free = np.zeros(len(rc), dtype=bool)
    known_free[inside] = own.free[rc[inside, 0], rc[inside, 1]]
    unknown = 1.0 - float(np.mean(known_free))
    lines += ["", f"(fgloc map of guardian_3: {built.grid.width} x {built.grid.height} cells at {built.grid.resolution} m, "
              f"{built.n_loop_closures} loop closures; its frame fitted onto the lab map by fg's guardian_3 trajectory; "
              f"{100 * unknown:.1f} % of guardian_controller_2's poses (fg on the given map) stand on cells it does not know free)", ""]
    for label, method, kw in (("mcl, per-scan updates", "mcl", {"config": mcl_config(True)}), ("fg online", "fg", {"mode": "online"}))[int(fg_only):]:
        r = run(logs["guardian_controller_2"], method, grid=own, map_path=own_yaml, start=start, **kw)
        traj = r["trajectory"]
        in_lab = Trajectory(traj.stamps_ns, A @ traj.poses)
        d = _distance(in_lab, fg_given["guardian_controller_2"])
        line = (f"| guardian_controller_2 | fgloc map of guardian_3 | {label} | {_pct(r['ok'])} | {_pct(r['degraded'])} | {_pct(r['lost'])} "
                f"| {r['rearms'] if r['rearms'] is not None else '-'} | {r['median_ms']:.2f} | {np.median(d):.3f} / {np.percentile(d, 95):.3f} |")
        print(line, flush=True)
        lines.append(line)
    return lines


def main(parts: list[str]) -> None:
    out = []
    for part in parts or ["agv", "guardian"]:
        out += {"agv": agv, "guardian": guardian, "guardian-fg": lambda: guardian(fg_only=True)}[part]() + [""]
    print("\n".join(out))


if __name__ == "__main__":
    main(sys.argv[1:])
