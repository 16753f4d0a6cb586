"""Benchmarks: every available method on the bundled scenarios and the Freiburg logs, accuracy
and latency side by side, measured in one run. Prints a markdown table and writes it to
benchmarks/results.md (the table the README quotes).

    .venv/bin/python benchmarks/run.py [--quick]

Uses only the public API (fgloc.api, fgloc.eval); seeds 1000-1099 are the reserved benchmark
seeds: nothing is tuned on them.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
FREIBURG = {
    "intel": "freiburg-intel/intel.sort.bag",
    "aces": "freiburg-aces/aces.sort.bag",
    "fr079": "freiburg-fr079/fr079.sort.bag",
    "mit-csail": "freiburg-mit-csail/mit-csail.sort.bag",
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one seed per scenario, office only")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results.md")
    args = parser.parse_args()

    from fgloc import api
    from fgloc.eval import evaluate_relations, evaluate_trajectory
    from fgloc.estimators import available_methods, method_module
    from fgloc.estimators import MethodOptions
    from fgloc.io.mapfile import read_map
    from fgloc.io.relations import read_relations
    from fgloc.sim import simulate
    from fgloc.sim.world import WORLD_NAMES

    rows = ["| data | method | error | ATE RMSE m | median update ms | p99 update ms | wall s | real-time factor |",
            "|---|---|---|---:|---:|---:|---:|---:|"]

    def timing_cells(run) -> str:
        t = run.timing.to_dict()
        return f"{t['median_update_ms']:.3f} | {t['p99_update_ms']:.3f} | {t['wall_s']:.2f} | {t['realtime_factor']:.0f}"

    for name, rel in FREIBURG.items():
        bag = DATA / rel
        if not bag.exists():
            print(f"missing {bag}", file=sys.stderr)
            return 1
        relations = read_relations(bag.with_suffix("").with_suffix(".relations"))
        log = api.load_sensor_log(bag)
        for method in available_methods():
            if method_module(method).MAP == "required":
                continue  # no map of the Freiburg buildings yet
            result = api.localize(log, method)
            ev = evaluate_relations(relations, result.trajectory)
            rows.append(f"| {name} (relations) | {method} | {ev.translation.mean:.3f} m / {ev.rotation_deg.mean:.2f} deg "
                        f"| n/a | {timing_cells(result.run)} |")
            print(rows[-1], flush=True)

    worlds = ["office"] if args.quick else list(WORLD_NAMES)
    seeds = [1000] if args.quick else [1000, 1001, 1002]
    with tempfile.TemporaryDirectory() as tmp:
        for world in worlds:
            for route in ("straight", "curve", "loop"):
                for seed in seeds:
                    sim = simulate(Path(tmp) / f"{world}-{route}-{seed}", world=world, route=route, seed=seed)
                    log = api.load_sensor_log(sim.bag)
                    for method in available_methods():
                        module = method_module(method)
                        grid = read_map(sim.map_yaml) if module.MAP != "none" else None
                        start = tuple(sim.truth["start_pose_map"]) if grid is not None else None
                        options = MethodOptions(grid=grid, initial_pose=start)
                        result = api.localize(log, method, options=options)
                        mapless = module.MAP == "none"
                        ev = evaluate_trajectory(sim.groundtruth, result.trajectory, align_start=mapless)
                        paper = ev.success["paper"]
                        rows.append(
                            f"| {world}/{route} seed {seed} | {method} | success {100 * paper.position:.0f} % pos, "
                            f"{100 * paper.heading:.0f} % head | {ev.ate.rmse:.3f} | {timing_cells(result.run)} |"
                        )
                        print(rows[-1], flush=True)
    text = "\n".join(rows) + "\n"
    args.out.write_text(f"Measured {time.strftime('%Y-%m-%d')} by `benchmarks/run.py`{' --quick' if args.quick else ''}.\n\n" + text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
