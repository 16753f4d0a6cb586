"""Factor-graph benchmark on the reserved seeds (never tune on these): registration back ends,
map-based online / batch (ATE, success, per-scan latency, real-time factor), mapless drift, NEES.

    .venv/bin/python benchmarks/graph.py [--seeds 1000-1009] [--routes loop,straight,curve] [--corrected-map]
    .venv/bin/python benchmarks/graph.py --global-start --seeds 1000-1019 --routes loop
    .venv/bin/python benchmarks/graph.py --memory 60 --seeds 1000

`--corrected-map` shifts the bundled map's origin by half a cell (-0.025, -0.025): the simulator
puts walls lying on cell edges into the upper cell, a constant half-cell bias of every map-based
method; this flag shows what the graph does on an unbiased map.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from fgloc.api import localize
from fgloc.estimators import MethodOptions
from fgloc.estimators.graph import load_config
from fgloc.estimators.graph.mapbased import MapGraph
from fgloc.eval import evaluate_trajectory
from fgloc.io.mapfile import read_map
from fgloc.match import BACKENDS, make_matcher, scan_points_in_base
from fgloc.sim import simulate
from fgloc.types import ScanRecord, SensorLog, interpolate_poses, planar_from_matrix, wrap_angle
from settling import settling


def seeds_of(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def nees(gt, traj) -> float:
    truth = planar_from_matrix(interpolate_poses(gt.stamps_ns, gt.poses, traj.stamps_ns))
    est = traj.planar
    e = est - truth
    e[:, 2] = wrap_angle(e[:, 2])
    idx = [0, 1, 5]
    cov = traj.covariance[:, idx][:, :, idx]
    return float(np.mean(np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov), e)))


def nees_bounds(duration_s: float, dof: int = 3) -> tuple[float, float]:
    """95 % bounds of the mean of chi-square(dof) NEES samples over a run: one independent
    sample per second of the run (consecutive smoother estimates share their information)."""
    from scipy.stats import chi2

    n = max(1, int(round(duration_s)))
    return float(chi2.ppf(0.025, dof * n) / n), float(chi2.ppf(0.975, dof * n) / n)


def backends(sim, grid, n_scans: int = 150) -> None:
    rng = np.random.default_rng(0)
    scans = sim.scans[:: max(1, len(sim.scans) // n_scans)]
    truth = planar_from_matrix(interpolate_poses(sim.groundtruth.stamps_ns, sim.groundtruth.poses, [s.stamp_ns for s in scans]))
    guesses = truth + np.column_stack([rng.normal(0, 0.05, (len(scans), 2)), rng.normal(0, 0.03, len(scans))])
    for name in BACKENDS:
        m = make_matcher(name, grid)
        err, ms = [], []
        for s, tr, g in zip(scans, truth, guesses):
            pts = scan_points_in_base(s, sim.extrinsics["laser"], max_points=400)
            t0 = time.perf_counter()
            r = m.match(pts, g)
            ms.append((time.perf_counter() - t0) * 1e3)
            err.append([np.hypot(*(r.pose[:2] - tr[:2])), abs(wrap_angle(r.pose[2] - tr[2]))])
        err = np.array(err)
        print(f"  backend {name:6s} pos RMSE {np.sqrt(np.mean(err[:, 0] ** 2)):.4f} m  yaw RMSE {np.degrees(np.sqrt(np.mean(err[:, 1] ** 2))):.3f} deg  "
              f"median {np.median(ms):.2f} ms  p99 {np.percentile(ms, 99):.2f} ms")


def global_start(world: str, route: str, seeds: list[int], tmp: Path) -> None:
    """`--global`: seconds from the first scan until the error stays below 0.10 m for good."""
    settled = []
    for seed in seeds:
        sim = simulate(tmp / f"global-{route}-{seed}", world=world, route=route, seed=seed)
        grid = read_map(sim.map_yaml)
        maplog = SensorLog("sim", odom=sim.odom, scans=sim.scans, extrinsics=sim.extrinsics)
        r = localize(maplog, "fg", options=MethodOptions(grid=grid, global_start=True))
        _, _, t_ok, t_hand = settling(r.trajectory, sim.groundtruth, r.run.diagnostics)
        settled.append(t_ok)
        print(f"  global {world}/{route} seed {seed}: hand-over {t_hand:.1f} s, error < 0.10 m from {t_ok:.1f} s on", flush=True)
    s = np.asarray(settled)
    print(f"global {world}/{route}: converged within 10 s in {np.mean(s <= 10.0):.0%} of {len(s)} runs, median {np.median(s):.1f} s, max {s.max():.1f} s")


def long_run_records(sim, copies: int):
    """The run fed `copies` times back to back (a loop ends near its start): stamps shifted by
    the run's duration each time, each copy's odometry continued from where the previous one
    ended (odom_T = end_of_previous @ odom_T_copy), scans as they are."""
    import dataclasses

    from fgloc.types import matrix_from_planar, quat_from_matrix

    span = sim.odom[-1].stamp_ns - sim.odom[0].stamp_ns + 50_000_000
    log = SensorLog("sim", odom=sim.odom, scans=sim.scans, extrinsics=sim.extrinsics)
    first = sim.odom[0]
    T0_inv = np.linalg.inv(_odom_matrix(first))
    T_last = _odom_matrix(sim.odom[-1])
    carry = np.eye(4)
    for i in range(copies):
        shift = i * span
        for rec in log.records():
            if hasattr(rec, "position"):
                T = carry @ T0_inv @ _odom_matrix(rec) if i else _odom_matrix(rec)
                rec = dataclasses.replace(rec, stamp_ns=rec.stamp_ns + shift, position=T[:3, 3].copy(), orientation=quat_from_matrix(T))
            else:
                rec = dataclasses.replace(rec, stamp_ns=rec.stamp_ns + shift)
            yield rec
        carry = (carry @ T0_inv @ T_last) if i else T_last


def _odom_matrix(rec) -> np.ndarray:
    from fgloc.types import rotation_from_quat

    T = np.eye(4)
    T[:3, :3] = rotation_from_quat(rec.orientation)
    T[:3, 3] = rec.position
    return T


def memory(world: str, seed: int, minutes: float, tmp: Path) -> None:
    """Online map-based fg over a ~`minutes` run (the loop fed back to back): peak RSS at 1/6
    of the way and at the end (target: end <= 1.1x)."""
    import resource

    sim = simulate(tmp / f"memory-{seed}", world=world, route="loop", seed=seed)
    grid = read_map(sim.map_yaml)
    copies = max(1, int(round(minutes * 60 / sim.truth["duration_s"])))
    est = MapGraph(grid, sim.extrinsics, load_config(None).graph, initial_pose=tuple(sim.truth["start_pose_map"]), mode="online")
    n_scans = copies * len(sim.scans)
    seen, marks, t0 = 0, {}, time.perf_counter()
    for rec in long_run_records(sim, copies):
        out = est.feed(rec)
        if isinstance(rec, ScanRecord):
            seen += 1
            for frac in (1 / 6, 0.5, 1.0):
                if frac not in marks and seen >= frac * n_scans:
                    marks[frac] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        del out
    est.finish()
    d = est.diagnostics()
    sim_min = copies * sim.truth["duration_s"] / 60
    print(f"memory {world}/loop x{copies} ({sim_min:.0f} simulated min, {time.perf_counter() - t0:.0f} s wall): peak RSS "
          f"{marks[1 / 6]:.1f} MB at 1/6, {marks[0.5]:.1f} MB at 1/2, {marks[1.0]:.1f} MB at the end: ratio {marks[1.0] / marks[1 / 6]:.3f}; "
          f"accepted matches {d['accepted'].mean():.1%}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1000-1009")
    ap.add_argument("--routes", default="loop,straight,curve")
    ap.add_argument("--world", default="office")
    ap.add_argument("--corrected-map", action="store_true")
    ap.add_argument("--backends", action="store_true", help="also compare the registration back ends")
    ap.add_argument("--global-start", action="store_true", help="only the --global convergence test (20 runs: --seeds 1000-1019)")
    ap.add_argument("--config", type=Path, default=None, help="fg config YAML (the graph section) for the map-based online and the mapless runs")
    ap.add_argument("--online-only", action="store_true", help="map-based online only (no batch, no mapless): NEES / ATE tuning")
    ap.add_argument("--mapless-only", action="store_true", help="mapless only: drift, ATE, the odometry self-calibration")
    ap.add_argument("--memory", type=float, default=0.0, help="only the memory check: minutes of simulated online run")
    args = ap.parse_args()
    rows = []
    if args.memory:
        with tempfile.TemporaryDirectory() as tmp:
            memory(args.world, seeds_of(args.seeds)[0], args.memory, Path(tmp))
        return
    if args.global_start:
        with tempfile.TemporaryDirectory() as tmp:
            for route in args.routes.split(","):
                global_start(args.world, route, seeds_of(args.seeds), Path(tmp))
        return
    with tempfile.TemporaryDirectory() as tmp:
        for route in args.routes.split(","):
            for seed in seeds_of(args.seeds):
                sim = simulate(Path(tmp) / f"{route}-{seed}", world=args.world, route=route, seed=seed)
                grid = read_map(sim.map_yaml)
                if args.corrected_map:
                    grid.origin = (grid.origin[0] - 0.5 * grid.resolution, grid.origin[1] - 0.5 * grid.resolution, grid.origin[2])
                if args.backends and route == "loop" and seed == seeds_of(args.seeds)[0]:
                    backends(sim, grid)
                log = SensorLog("sim", odom=sim.odom, imu=sim.imu, scans=sim.scans, extrinsics=sim.extrinsics)
                maplog = SensorLog("sim", odom=sim.odom, scans=sim.scans, extrinsics=sim.extrinsics)
                start = tuple(sim.truth["start_pose_map"])
                if args.mapless_only:
                    t0 = time.perf_counter()
                    ml = localize(log, "fg", config=load_config(args.config))
                    wall = time.perf_counter() - t0
                    evm = evaluate_trajectory(sim.groundtruth, ml.trajectory, align_start=True)
                    yaw_err = float(abs(evm.heading_error_deg[-1]))
                    cal = ml.run.config.get("odom_calibration", {})
                    row = dict(route=route, seed=seed, drift=float(evm.position_error_m[-1] / max(sim.truth["path_length_m"], 1e-9)),
                               ate=evm.ate.rmse, final_yaw_deg=yaw_err, rtf=sim.truth["duration_s"] / wall, ang=cal.get("angular_scale", 1.0),
                               ang_true=sim.truth["odometry"]["angular_factor"], yaw_per_m=cal.get("yaw_per_m", 0.0),
                               bg=cal.get("gyro_bias_z", 0.0), bg_true=sim.truth["gyro"]["bias_init_rad_s"][2])
                    rows.append(row)
                    print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
                    continue
                # online, timed per scan update (the odometry feeds are ~20 us each)
                est = MapGraph(grid, sim.extrinsics, load_config(args.config).graph, initial_pose=start, mode="online")
                scan_ms, estimates = [], []
                t0 = time.perf_counter()
                for rec in maplog.records():
                    t1 = time.perf_counter()
                    out = est.feed(rec)
                    if out:
                        scan_ms.append((time.perf_counter() - t1) * 1e3)
                    estimates.extend(out)
                estimates.extend(est.finish())
                wall = time.perf_counter() - t0
                from fgloc.estimators.base import _trajectory

                traj = _trajectory(estimates)
                ev = evaluate_trajectory(sim.groundtruth, traj)
                if args.online_only:
                    lo, hi = nees_bounds(sim.truth["duration_s"])
                    row = dict(route=route, seed=seed, ate=ev.ate.rmse, strict=ev.success["strict"].both, paper=ev.success["paper"].both,
                               med_ms=float(np.median(scan_ms)), p99_ms=float(np.percentile(scan_ms, 99)), rtf=sim.truth["duration_s"] / wall,
                               nees=nees(sim.groundtruth, traj), nees_lo=lo, nees_hi=hi)
                    rows.append(row)
                    print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
                    continue
                t0 = time.perf_counter()
                batch = localize(maplog, "fg", options=MethodOptions(initial_pose=start, grid=grid, mode="batch"))
                batch_s = time.perf_counter() - t0
                evb = evaluate_trajectory(sim.groundtruth, batch.trajectory)
                ml = localize(log, "fg")
                evm = evaluate_trajectory(sim.groundtruth, ml.trajectory, align_start=True)
                row = dict(
                    route=route, seed=seed, ate=ev.ate.rmse, strict=ev.success["strict"].both, paper=ev.success["paper"].both,
                    med_ms=float(np.median(scan_ms)), p99_ms=float(np.percentile(scan_ms, 99)), rtf=sim.truth["duration_s"] / wall,
                    nees=nees(sim.groundtruth, traj), batch_ate=evb.ate.rmse, batch_s=batch_s, batch_nees=nees(sim.groundtruth, batch.trajectory),
                    drift=float(evm.position_error_m[-1] / max(sim.truth["path_length_m"], 1e-9)),
                )
                rows.append(row)
                print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
    for route in args.routes.split(","):
        rs = [r for r in rows if r["route"] == route]
        agg = {k: float(np.mean([r[k] for r in rs])) for k in rs[0] if k not in ("route", "seed")}
        if "p99_ms" in agg:
            agg["p99_ms"] = float(np.max([r["p99_ms"] for r in rs]))
        if "drift" in agg:
            agg["max_drift"] = float(np.max([r["drift"] for r in rs]))
        print(f"{route}: " + " ".join(f"{k}={v:.4g}" for k, v in agg.items()))


if __name__ == "__main__":
    main()
