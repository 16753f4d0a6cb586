"""What the IMU buys map-based fg (issue 16): the fault suite's lidar blackout and slip burst
(and the clean run), and both at once (the slip inside the blackout: not in the suite), on several seeds, fg with its IMU against fg with graph.use_imu off, on the
same records. The whole suite, once per world, is `scripts/faults.py --methods fg-noimu,fg`.

    .venv/bin/python benchmarks/faults_imu.py [--worlds office] [--sensors default,harsh] [--seeds 2-6]

Per run: the max position error from the fault's start to the recovery (scripts/faults.py's
measure, fgloc.sim.faults.score_run), the mean over that stretch, and the run's ATE; rows go
to stdout as markdown, with the number of runs where fg with IMU is better / worse by more
than 1 mm in max error.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", default="office")
    ap.add_argument("--sensors", default="default,harsh")
    ap.add_argument("--seeds", default="2-6")
    ap.add_argument("--route", default="loop")
    a = ap.parse_args(argv)
    logging.disable(logging.WARNING)
    from faults import run_method
    from fgloc.sim import faults as F
    from fgloc.sim import simulate_records
    from fgloc.sim.world import get_world, world_map

    lo, _, hi = a.seeds.partition("-")
    seeds = range(int(lo), int(hi or lo) + 1)
    print("| world | sensors | seed | fault | max err m without IMU | with IMU | mean err m without | with | ATE m without | with |")
    print("|---|---|---:|---|---:|---:|---:|---:|---:|---:|")
    tally: dict[str, list[int]] = {}
    t0 = time.time()
    for world in a.worlds.split(","):
        grid = world_map(get_world(world))
        for sensors in a.sensors.split(","):
            for seed in seeds:
                base = simulate_records(world=world, route=a.route, seed=seed, sensors=sensors)
                runs = {"none": base, "lidar blackout 5 s @40 s": F.lidar_blackout(base, 40.0, 5.0),
                        "slip burst x1.5 3 s @40 s": F.slip_burst(base, 40.0, 3.0, 1.5),
                        "blackout 5 s + slip x1.5 3 s @40 s": F.lidar_blackout(F.slip_burst(base, 40.0, 3.0, 1.5), 40.0, 5.0)}
                for fault, sim in runs.items():
                    s = {label: F.score_run(run_method(sim, label, grid), sim) for label in ("fg-noimu", "fg")}
                    n, w = s["fg-noimu"], s["fg"]
                    t = tally.setdefault(fault, [0, 0, 0])
                    t[0 if w["max_err_m"] < n["max_err_m"] - 1e-3 else (1 if w["max_err_m"] > n["max_err_m"] + 1e-3 else 2)] += 1
                    print(f"| {world} | {sensors} | {seed} | {fault} | {n['max_err_m']:.3f} | {w['max_err_m']:.3f} | {n['mean_err_m']:.3f} "
                          f"| {w['mean_err_m']:.3f} | {n['ate_m']:.3f} | {w['ate_m']:.3f} |", flush=True)
    print()
    for fault, (better, worse, same) in tally.items():
        print(f"- {fault}: with IMU better in {better}, worse in {worse}, within 1 mm in {same} runs (max err)")
    print(f"\n({time.time() - t0:.0f} s wall)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
