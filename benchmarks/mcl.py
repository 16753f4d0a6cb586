"""MCL (nav2 AMCL after fgloc.estimators.mcl) latency and accuracy on a simulated office loop.

Per filter update (motion + likelihood field + KLD resampling + cluster statistics) median and
p99 milliseconds, with the particle count fixed (min_particles = max_particles = N) at 500 and
2000, and with nav2's adaptive defaults (500..2000); accuracy of each run too.

    .venv/bin/python benchmarks/mcl.py [--seed 1000] [--particles 500 2000]

Seeds 1000-1099 are the reserved benchmark seeds: nothing is tuned on them. Prints measured
numbers only. The paper's MCL took about 40 ms per run.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--world", default="office")
    parser.add_argument("--route", default="loop")
    parser.add_argument("--particles", type=int, nargs="+", default=[500, 2000])
    args = parser.parse_args()

    from fgloc import api
    from fgloc.estimators import MethodOptions
    from fgloc.estimators.amcl_params import params_from_mapping
    from fgloc.eval import evaluate_trajectory
    from fgloc.io.mapfile import read_map
    from fgloc.sim import simulate

    with tempfile.TemporaryDirectory() as tmp:
        sim = simulate(Path(tmp) / "run", world=args.world, route=args.route, seed=args.seed)
        sensor_log = api.load_sensor_log(sim.bag, require=("odom", "scan"))
        grid = read_map(sim.map_yaml)
        options = MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=grid)
        rows = [("nav2 defaults (500..2000, KLD)", {})]
        rows += [(f"{n} particles fixed", {"min_particles": n, "max_particles": n}) for n in args.particles]
        print(f"# MCL on {args.world}/{args.route} seed {args.seed} ({len(sensor_log.scans)} scans, "
              f"{sim.truth['path_length_m']:.1f} m), max_beams 60, likelihood field")
        print("| particles | filter updates | median ms | p99 ms | mean particles | ATE RMSE m | paper success pos / head |")
        print("| --- | --- | --- | --- | --- | --- | --- |")
        for label, overrides in rows:
            cfg = params_from_mapping(overrides)
            result = api.localize(sensor_log, "mcl", config=cfg, options=options)
            c = result.run.config
            ev = evaluate_trajectory(sim.groundtruth, result.trajectory)
            s = ev.success["paper"]
            print(f"| {label} | {c['filter_updates']} | {c['median_filter_update_ms']:.2f} | "
                  f"{c['p99_filter_update_ms']:.2f} | {c['mean_particles']:.0f} | {ev.ate.rmse:.3f} | "
                  f"{100 * s.position:.1f} % / {100 * s.heading:.1f} % |")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
