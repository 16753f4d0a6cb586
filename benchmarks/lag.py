"""The scans' time offset estimated online (graph/time_offset.py, `graph.time_offset`): fg with
the estimate applied against fg without it, on the harsh simulator (its scans are stamped 10 ms
after their first beam, its odometry 4 ms after the counts were read, its IMU on time), with an
extra scan stamp offset when asked (`--extra-lag 0.1`: the fault suite's "scan stamps +0.1 s").

    PYTHONPATH=$PWD nice -n 10 .venv/bin/python benchmarks/lag.py --worlds office --routes loop --seeds 500,503

Per run: the lags estimated (scan behind odometry, scan behind gyro) at 30 s and at the end,
with their sigma, against the simulator's truth; fg's ATE, along / cross-track std and the mean
along-track error with and without; and the ATE of the same output restamped by the gyro lag
estimate (what the outputs would score if they were stamped in the IMU's clock, the clock of the
simulator's ground truth: not what fgloc puts out, which keeps the scan stamps).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def along_cross(groundtruth, trajectory, shift_ns: int = 0) -> tuple[float, float, float, float]:
    """(ATE RMSE, along std, cross std, along mean) of `trajectory` with its stamps moved by -shift_ns."""
    from fgloc.types import interpolate_poses

    s = trajectory.stamps_ns - shift_ns
    keep = (s >= groundtruth.stamps_ns[0]) & (s <= groundtruth.stamps_ns[-1])
    gt = interpolate_poses(groundtruth.stamps_ns, groundtruth.poses, s[keep])
    e = trajectory.poses[keep, :2, 3] - gt[:, :2, 3]
    heading = np.arctan2(gt[:, 1, 0], gt[:, 0, 0])
    along = e[:, 0] * np.cos(heading) + e[:, 1] * np.sin(heading)
    cross = -e[:, 0] * np.sin(heading) + e[:, 1] * np.cos(heading)
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))), float(np.std(along)), float(np.std(cross)), float(np.mean(along))


def run(world: str, route: str, seed: int, extra_lag: float, use_imu: bool) -> list[dict]:
    from fgloc import api
    from fgloc.estimators import MethodOptions
    from fgloc.method_config import load_method_config
    from fgloc.sim import get_world, simulate_records, world_map
    from fgloc.sim.faults import sensor_log, time_offset

    w = get_world(world)
    grid = world_map(w)
    sim = simulate_records(world=w, route=route, seed=seed, sensors="harsh")
    if extra_lag:
        sim = time_offset(sim, "scan", extra_lag)
    st = sim.truth["stamps"]
    true_odom = st["lidar"]["lag_s"] - st["odometry"]["lag_s"] + extra_lag
    true_imu = st["lidar"]["lag_s"] + extra_lag
    start = tuple(float(v) for v in sim.truth["start_pose_map"])
    log = sensor_log(sim, f"{world}/{route}/{seed}")
    rows = []
    for on, clock in ((False, "scan"), (True, "scan"), (True, "odometry")):
        cfg = load_method_config("fg", None)
        cfg.graph.time_offset.enabled = on
        cfg.graph.time_offset.output_clock = clock
        cfg.graph.use_imu = use_imu
        t = time.time()
        result = api.localize(log, "fg", config=cfg, options=MethodOptions(initial_pose=start, grid=grid, mode="online"))
        wall = time.time() - t
        ate, along, cross, along_mean = along_cross(sim.groundtruth, result.trajectory)
        row = {"world": world, "route": route, "seed": seed, "extra_lag_s": extra_lag, "imu": use_imu, "time_offset": on, "output_clock": clock,
               "ate_m": ate, "along_std_m": along, "cross_std_m": cross, "along_mean_m": along_mean, "wall_s": wall,
               "true_odom_lag_s": true_odom, "true_imu_lag_s": true_imu}
        if on:
            d = result.run.diagnostics
            stamps = (np.asarray(d["stamp_ns"]) - d["stamp_ns"][0]) * 1e-9
            i30 = int(np.searchsorted(stamps, 30.0)) if stamps[-1] > 30.0 else len(stamps) - 1
            summ = result.run.config["time_offset"]
            row.update({"odom_lag_30s": float(d["lag_odom_s"][i30]), "odom_lag_end": summ["odometry"]["lag_s"],
                        "odom_sigma_end": summ["odometry"]["sigma_s"], "odom_updates": summ["odometry"]["updates"],
                        "odom_rejected": summ["odometry"]["rejected"]})
            if "imu" in summ:
                row.update({"imu_lag_30s": float(d["lag_imu_s"][i30]), "imu_lag_end": summ["imu"]["lag_s"], "imu_sigma_end": summ["imu"]["sigma_s"],
                            "imu_updates": summ["imu"]["updates"], "imu_rejected": summ["imu"]["rejected"]})
                row["ate_restamped_m"] = along_cross(sim.groundtruth, result.trajectory, int(round(summ["imu"]["lag_s"] * 1e9)))[0]
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def agv() -> list[dict]:
    """The real AGV bag (benchmarks/drl.py's): the online estimate against `fgloc calibrate
    --lag`'s offline one, fg's ATE with / without, on the scan clock (drl.py's ground truth,
    shifted by the launch files' 0.135 s onto the scans' stamps) and, for output_clock
    "odometry", against the beacon poses at their own stamps."""
    import drl
    from fgloc import api
    from fgloc.calib import Calibration, TimingCalibration
    from fgloc.calib.lag import estimate_scan_odom_lag
    from fgloc.estimators import MethodOptions
    from fgloc.eval import evaluate_trajectory
    from fgloc.types import Trajectory

    gt = drl.agv_groundtruth()
    gt_own = Trajectory(gt.stamps_ns - int(drl.GT_DELAY_S * 1e9), gt.poses)
    log = api.load_sensor_log(drl.AGV_BAG, scan_topic=drl.AGV_SCAN, require=("odom", "scan"))
    grid = drl.read_map(drl.AGV_MAP)
    lag = estimate_scan_odom_lag(log)
    calib = Calibration(timing=TimingCalibration(scan_odom_lag_s=round(lag.lag_s, 4), lag_sigma_s=round(lag.sigma_s, 4)))
    print(f"agv: offline lag {lag.lag_s:+.4f} s +- {lag.sigma_s:.4f}", flush=True)
    rows = []
    for label, on, clock, cal in (("off", False, "scan", None), ("off, --calib", False, "scan", calib), ("on", True, "scan", None),
                                  ("on, --calib prior", True, "scan", calib), ("on, output_clock odometry", True, "odometry", None)):
        cfg = api.load_method_config("fg", None)
        cfg.graph.time_offset.enabled = on
        cfg.graph.time_offset.output_clock = clock
        res = api.localize(log, "fg", config=cfg, options=MethodOptions(initial_pose=drl.AGV_START, grid=grid, map_path=drl.AGV_MAP,
                                                                       mode="online", calibration=cal))
        ev = evaluate_trajectory(gt_own if clock == "odometry" else gt, res.trajectory)
        status = [st for _, st, _ in res.run.status]
        row = {"bag": "agv", "label": label, "ate_m": ev.ate.rmse, "max_m": ev.ate.max, "ok": float(np.mean([st == "ok" for st in status])),
               "median_ms": res.run.timing.to_dict()["median_update_ms"], "offline_lag_s": lag.lag_s, "offline_sigma_s": lag.sigma_s}
        if on:
            summ = res.run.config["time_offset"]
            row.update({"lag_s": summ["odometry"]["lag_s"], "sigma_s": summ["odometry"]["sigma_s"], "updates": summ["odometry"]["updates"],
                        "rejected": summ["odometry"]["rejected"]})
            d = res.run.diagnostics
            t = (np.asarray(d["stamp_ns"]) - d["stamp_ns"][0]) * 1e-9
            row["lag_at_s"] = {str(s): float(d["lag_odom_s"][min(int(np.searchsorted(t, s)), len(t) - 1)]) for s in (5, 10, 15, 20)}
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def freiburg(name: str) -> dict:
    """A Freiburg log (benchmarks/freiburg.py's run of fg online): the online estimate beside
    `fgloc calibrate --lag`'s offline one on the same log, and the relations score."""
    import freiburg as fb
    from fgloc.calib.lag import estimate_scan_odom_lag
    from fgloc.estimators import MethodOptions
    from fgloc import api

    log = fb.load_log(name)
    t = time.time()
    off = estimate_scan_odom_lag(log)
    print(f"{name}: offline lag {off.lag_s:+.4f} s +- {off.sigma_s:.4f} ({off.pairs} pairs, {time.time() - t:.0f} s)", flush=True)
    start = tuple(float(v) for v in fb.start_pose(log))
    map_path = fb.map_for(name)
    cfg = api.load_method_config("fg", None)
    cfg.graph.time_offset.enabled = True
    res = api.localize(log, "fg", config=cfg, options=MethodOptions(initial_pose=start, grid=fb.read_map(map_path), map_path=map_path, mode="online"))
    ev = fb.evaluate_relations(fb.read_relations((fb.DATA / fb.BAGS[name]).parent / f"{name}.relations"), res.trajectory)
    d = res.run.diagnostics
    tt = (np.asarray(d["stamp_ns"]) - d["stamp_ns"][0]) * 1e-9
    summ = res.run.config["time_offset"]["odometry"]
    row = {"log": name, "offline_lag_s": off.lag_s, "offline_sigma_s": off.sigma_s, "lag_s": summ["lag_s"], "sigma_s": summ["sigma_s"],
           "updates": summ["updates"], "rejected": summ["rejected"], "trans_mean_m": ev.translation.mean, "rot_mean_deg": ev.rotation_deg.mean,
           "lag_at_s": {str(x): float(d["lag_odom_s"][min(int(np.searchsorted(tt, x)), len(tt) - 1)]) for x in (10, 30, 60, 120, 300)}}
    print(json.dumps(row), flush=True)
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--worlds", default="office")
    p.add_argument("--routes", default="loop")
    p.add_argument("--seeds", default="500")
    p.add_argument("--extra-lag", type=float, default=0.0)
    p.add_argument("--no-imu", action="store_true")
    p.add_argument("--rows", default=None, help="append every row (JSON lines) to this file")
    p.add_argument("--agv", action="store_true", help="the real AGV bag instead of the simulator")
    p.add_argument("--freiburg", default=None, help="a Freiburg log (benchmarks/freiburg.py) instead of the simulator")
    a = p.parse_args()
    if a.freiburg:
        freiburg(a.freiburg)
        return 0
    if a.agv:
        for row in agv():
            if a.rows:
                with open(a.rows, "a") as f:
                    f.write(json.dumps(row) + "\n")
        return 0
    for world in a.worlds.split(","):
        for route in a.routes.split(","):
            for seed in map(int, a.seeds.split(",")):
                for row in run(world, route, seed, a.extra_lag, not a.no_imu):
                    if a.rows:
                        with open(a.rows, "a") as f:
                            f.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
