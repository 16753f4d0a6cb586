#!/usr/bin/env python3
"""A parameter sweep: one method over a grid of config values, on seeded simulated runs.

Each grid point is a variant of the method with config overrides (dotted keys in the method's
--config format: nav2 AMCL names for mcl, `graph.match.*` etc. for fg); all variants run on
the same simulated runs. Prints one row per grid point: mean ATE, mean final error, the share
of estimates within the paper / strict bounds, median and p99 update time.

Examples:
    python scripts/sweep.py --method mcl --param max_particles=200,500,2000 --seeds 0-4
    python scripts/sweep.py --method fg-online --param graph.match.max_points=100,200,400 \
        --param graph.match.backend=field,icp --routes straight,curve --seeds 0-9
    python scripts/sweep.py ... --cluster tcp://scheduler:8786
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

from fgloc.errors import FglocError
from fgloc.study import RunSpec, Variant, check_seeds, parse_overrides, progress_printer, run_specs, validate_variants


def seeds_of(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="mcl", help="method label: mcl, ekf, fg-online, fg-batch, ...")
    ap.add_argument("--param", action="append", default=[], metavar="KEY=V1,V2,...",
                    help="a grid axis (repeatable; the grid is their product)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a fixed override")
    ap.add_argument("--routes", default="straight,curve")
    ap.add_argument("--world", default="office")
    ap.add_argument("--seeds", default="0-4", help="e.g. 0-4 or 0,3,7 (1000-1099 need --benchmark)")
    ap.add_argument("--benchmark", action="store_true")
    ap.add_argument("--workers", type=int, default=None, help="local processes (default all cores; 1 = serial)")
    ap.add_argument("--cluster", default=None, help="Dask scheduler address, e.g. tcp://scheduler:8786")
    ap.add_argument("--json", type=Path, default=None, help="write every run as JSON")
    args = ap.parse_args(argv)
    try:
        seeds = check_seeds(seeds_of(args.seeds), benchmark=args.benchmark)
        fixed = parse_overrides(args.set)
        axes = []
        for word in args.param:
            key, sep, values = word.partition("=")
            if not sep:
                raise ValueError(f"--param {word!r} is not KEY=V1,V2,...")
            axes.append([pair for v in values.split(",") for pair in parse_overrides([f"{key}={v}"])])
    except ValueError as err:
        ap.error(str(err))
    grid = list(itertools.product(*axes)) if axes else [()]
    variants = tuple(
        Variant(args.method + ("[" + ",".join(f"{k}={v}" for k, v in point) + "]" if point else ""), fixed + tuple(point))
        for point in grid
    )
    try:
        validate_variants(variants)
    except (FglocError, ValueError) as err:
        ap.error(str(err))
    specs = [RunSpec(args.world, route, seed, variants) for route in args.routes.split(",") for seed in seeds]
    outcomes = run_specs(specs, workers=args.workers, cluster=args.cluster, on_done=progress_printer())
    print(f"{'variant':<48} {'runs':>4} {'ATE m':>7} {'final m':>8} {'paper':>6} {'strict':>6} {'med ms':>7} {'p99 ms':>7}")
    for variant in variants:
        runs = [o for o in outcomes if o.label == variant.label and o.error is None]
        failed = sum(1 for o in outcomes if o.label == variant.label and o.error)
        if not runs:
            print(f"{variant.label:<48} all {failed} runs failed")
            continue
        mean = lambda xs: float(np.mean(xs))  # noqa: E731
        print(f"{variant.label:<48} {len(runs):>4} {mean([o.mean_position_error_m for o in runs]):7.3f} "
              f"{mean([o.final_position_error_m for o in runs]):8.3f} "
              f"{100 * mean([o.share['paper']['both'] for o in runs]):5.1f}% {100 * mean([o.share['strict']['both'] for o in runs]):5.1f}% "
              f"{mean([o.median_update_ms for o in runs]):7.2f} {mean([o.p99_update_ms for o in runs]):7.2f}"
              + (f"  ({failed} failed)" if failed else ""))
    if args.json is not None:
        args.json.write_text(json.dumps([o.to_dict() for o in outcomes], indent=1) + "\n")
    errors = [o for o in outcomes if o.error]
    for o in errors:
        print(f"failed: {o.label} {o.route} seed {o.seed}: {o.error}", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
