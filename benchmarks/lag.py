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


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--worlds", default="office")
    p.add_argument("--routes", default="loop")
    p.add_argument("--seeds", default="500")
    p.add_argument("--extra-lag", type=float, default=0.0)
    p.add_argument("--no-imu", action="store_true")
    p.add_argument("--rows", default=None, help="append every row (JSON lines) to this file")
    a = p.parse_args()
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
