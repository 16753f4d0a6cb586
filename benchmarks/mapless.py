"""Mapless fg with its default config on data it was not tuned on: robot_localization's real
test bags (final position against RL's expected one, path length against the odometry's), the
four Freiburg logs without IMU (relations error against dead reckoning; full logs), and the
simulator's loop on every world (final error / distance, ATE against the EKF's). Prints a
markdown table per part.

    .venv/bin/python benchmarks/mapless.py [--parts rl,freiburg,sim] [--seeds 1000-1002] [--sensors harsh] [--standstill S]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
RL = DATA / "robot-localization-testbags"
IMU_TF_BAG1 = ["base_link", "imu_link", "0", "-0.3", "0.52", "1.570796327", "0", "-1.570796327"]  # RL's ROS 1 test launch
RL_BAGS = {
    "test2.bag": (["--odom-topic", "/jackal_velocity_controller/odom", "--imu-topic", "/imu/data"], (1.0206, 3.4292, 0.7419), 0.1383),
    "test1.bag": (["--odom-topic", "/husky_velocity_controller/odom", "--imu-topic", "/imu/data", "--static-tf", *IMU_TF_BAG1],
                  (-40.0454, -76.9988, -2.6974), 1.0452),
}
FREIBURG = {"aces": "aces.sort.bag", "intel": "intel.sort.bag", "fr079": "fr079.sort.bag", "mit-csail": "mit-csail.sort.bag"}


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fgloc.cli.main", *map(str, args)], capture_output=True, text=True, cwd=REPO)


def rl_part(tmp: Path) -> None:
    from fgloc.io import read_log
    from fgloc.io.frames import StaticTransform
    from fgloc.io.tum import read_tum

    print("| bag | final error m (RL tolerance) | path fg / odometry m | wall s | warnings |\n|---|---:|---:|---:|---|")
    for name, (args, final, tol) in RL_BAGS.items():
        out = tmp / f"{name}.tum"
        t0 = time.perf_counter()
        res = cli("localize", RL / name, "--method", "fg", *args, "--out", out)
        wall = time.perf_counter() - t0
        assert res.returncode == 0, res.stderr
        traj = read_tum(out)
        err = float(np.linalg.norm(traj.positions[-1] - np.array(final)))
        sl = read_log(RL / name, odom_topic=args[1], imu_topic="/imu/data", require=("odom",),
                      static_tfs=[StaticTransform.from_words(IMU_TF_BAG1)] if "--static-tf" in args else [])
        p = np.array([r.position for r in sl.odom])
        odom_len = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
        warns = "; ".join(line.split(": ", 3)[-1][:90] for line in res.stderr.splitlines() if "warning" in line)
        print(f"| {name} | {err:.4f} ({tol}) | {traj.path_length_m:.2f} / {odom_len:.2f} | {wall:.1f} | {warns} |", flush=True)


def freiburg_part(tmp: Path) -> None:
    import json

    print("| log | fg relations m / deg | odom relations m / deg | exit | fg wall s | fg warnings |\n|---|---:|---:|---:|---:|---|")
    for log, bag in FREIBURG.items():
        folder = DATA / f"freiburg-{log}"
        row = {}
        for method in ("fg", "odom"):
            out = tmp / f"{log}-{method}.tum"
            t0 = time.perf_counter()
            res = cli("localize", folder / bag, "--method", method, "--out", out)
            row[method + "_wall"] = time.perf_counter() - t0
            row[method + "_code"] = res.returncode
            warns = [line.split(": ", 3)[-1][:80] for line in res.stderr.splitlines() if "warning" in line]
            row[method + "_warn"] = "; ".join(warns) or "none"
            if res.returncode != 0:
                row[method] = "failed: " + res.stderr.strip().splitlines()[-1][:80]
                continue
            js = tmp / f"{log}-{method}.json"
            cli("evaluate", "--relations", folder / f"{log}.relations", out, "--json", js)
            doc = json.loads(js.read_text())
            row[method] = f"{doc['translation_m']['mean']:.3f} / {doc['rotation_deg']['mean']:.2f}"
        print(f"| {log} | {row['fg']} | {row['odom']} | {row['fg_code']} | {row['fg_wall']:.1f} | {row['fg_warn']} |", flush=True)


def sim_part(seeds: list[int], sensors: str | None = None, standstill: float | None = None) -> None:
    from fgloc.api import localize
    from fgloc.eval import evaluate_trajectory
    from fgloc.sim import simulate_records
    from fgloc.sim.config import SimConfig
    from fgloc.types import SensorLog

    # --standstill S: a fixed standstill of S before and after the loop and no stops on the way
    # (the harsh profile before it followed the real recordings' stands and stops)
    cfg = None if standstill is None else SimConfig.model_validate(
        {"controller": {"standstill_s": standstill, "standstill_max_s": 0.0, "stops_per_m": 0.0}})

    print("| world | seed | distance m | still start / end s, stops (s) | fg final error % of distance | fg ATE m | EKF ATE m | fg / EKF |\n"
          "|---|---:|---:|---|---:|---:|---:|---:|")
    for world in ("office", "warehouse", "apartment"):
        for seed in seeds:
            sim = simulate_records(world=world, route="loop", seed=seed, sensors=sensors, config=cfg)
            log = SensorLog(f"sim:{world}:{seed}", odom=sim.odom, imu=sim.imu, scans=sim.scans, extrinsics=sim.extrinsics)
            ev = {m: evaluate_trajectory(sim.groundtruth, localize(log, m).trajectory, align_start=True) for m in ("fg", "ekf")}
            dist = sim.truth["path_length_m"]
            st = sim.truth["standstill"]
            stops = ", ".join(f"{x['duration_s']:.1f}" for x in st["stops"]) or "none"
            stills = f"{st['start_s']:.1f} / {st['end_s']:.1f}, {stops}"
            print(f"| {world} | {seed} | {dist:.1f} | {stills} | {100 * ev['fg'].position_error_m[-1] / dist:.2f} | {ev['fg'].ate.rmse:.3f} | "
                  f"{ev['ekf'].ate.rmse:.3f} | {ev['fg'].ate.rmse / ev['ekf'].ate.rmse:.3f} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", default="rl,freiburg,sim")
    ap.add_argument("--seeds", default="1000-1002")
    ap.add_argument("--sensors", default=None, help="the simulator's sensor profile (ideal, default, harsh)")
    ap.add_argument("--standstill", type=float, default=None, help="the simulated standstill before and after each loop, s (default 1)")
    args = ap.parse_args()
    a, _, b = args.seeds.partition("-")
    seeds = list(range(int(a), int(b or a) + 1))
    parts = args.parts.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        if "rl" in parts:
            rl_part(Path(tmp))
        if "freiburg" in parts:
            freiburg_part(Path(tmp))
        if "sim" in parts:
            sim_part(seeds, args.sensors, args.standstill)


if __name__ == "__main__":
    main()
