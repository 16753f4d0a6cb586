#!/usr/bin/env python3
"""The paper-style study: N seeded simulated straight and curved runs, every method on each.

A run succeeds when its final estimate is within the bound (the paper's trials: drive to a
point, compare). Reported per route and method: success counts of position and heading at the
paper-style (0.10 m, 5 deg) and strict (0.05 m, 2 deg) bounds over the runs kept after Grubbs
screening of the final errors (the removed count is reported), each with a Wilson score 95 %
interval; mean final errors; median update time. Writes OUT/study.md (table), OUT/study.png
(error against time and per-run final error, all methods), OUT/study.json (every run).

Runs on all local cores by default; on a Dask cluster with --cluster tcp://scheduler:8786
(pip install "fgloc[cluster]"; start `dask scheduler` and `dask worker tcp://scheduler:8786`
on the machines, each with fgloc installed).

Examples:
    python scripts/study.py --out study-out                      # N = 20, seeds 0..19
    python scripts/study.py --n 5 --methods odom,ekf --workers 1  # serial
    python scripts/study.py --n 100 --benchmark --cluster tcp://head:8786
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from fgloc.errors import FglocError
from fgloc.study import (
    RunSpec, markdown_table, plot_study, progress_printer, run_specs, study_seeds, summarize, validate_variants, variants_from,
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20, help="runs per route (default 20)")
    ap.add_argument("--routes", default="straight,curve")
    ap.add_argument("--world", default="office")
    ap.add_argument("--methods", default="odom,ekf,mcl,fg-online", help="method labels, comma-separated")
    ap.add_argument("--seed-start", type=int, default=0, help="first seed (1000-1099 need --benchmark)")
    ap.add_argument("--benchmark", action="store_true", help="use the reserved benchmark seeds 1000..")
    ap.add_argument("--workers", type=int, default=None, help="local processes (default all cores; 1 = serial)")
    ap.add_argument("--cluster", default=None, help="Dask scheduler address, e.g. tcp://scheduler:8786")
    ap.add_argument("--out", type=Path, default=Path("study-out"))
    args = ap.parse_args(argv)
    try:
        seeds = study_seeds(args.n, start=args.seed_start, benchmark=args.benchmark)
    except ValueError as err:
        ap.error(str(err))
    variants = variants_from(m.strip() for m in args.methods.split(",") if m.strip())
    try:
        validate_variants(variants)
    except (FglocError, ValueError) as err:
        ap.error(str(err))
    specs = [RunSpec(args.world, route, seed, variants) for route in args.routes.split(",") for seed in seeds]
    t0 = time.perf_counter()
    outcomes = run_specs(specs, workers=args.workers, cluster=args.cluster, on_done=progress_printer())
    wall = time.perf_counter() - t0
    summaries = summarize(outcomes)
    table = markdown_table(summaries)
    args.out.mkdir(parents=True, exist_ok=True)
    plot_study(outcomes, args.out / "study.png")
    where = f"cluster {args.cluster}" if args.cluster else f"{args.workers or 'all'} local workers"
    header = (f"# Study: {args.world}, routes {args.routes}, {args.n} runs each, seeds {seeds[0]}..{seeds[-1]}\n\n"
              f"Success = final estimate within the bound, over the runs kept after Grubbs screening "
              f"(alpha 0.05) of the final position and heading errors; [Wilson 95 % interval]. "
              f"Wall time {wall:.1f} s on {where}.\n\n![study](study.png)\n\n")
    (args.out / "study.md").write_text(header + table)
    (args.out / "study.json").write_text(json.dumps(
        {"seeds": seeds, "wall_s": wall, "summary": [s.to_dict() for s in summaries],
         "runs": [o.to_dict() for o in outcomes]}, indent=1) + "\n")
    print(table)
    print(f"{len(specs)} runs in {wall:.1f} s -> {args.out}/study.md, study.png, study.json")
    failed = [o for o in outcomes if o.error]
    for o in failed:
        print(f"failed: {o.label} {o.route} seed {o.seed}: {o.error}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
