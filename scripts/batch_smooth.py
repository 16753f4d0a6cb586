#!/usr/bin/env python3
"""Smooth (or filter) every recording in a folder with one method: one TUM + one JSON per bag.

FOLDER holds ROS1 .bag files, ROS2 bag folders (with metadata.yaml), CARMEN .clf/.log(.gz)
logs, or simulator output folders (their bag/ is used). For each recording NAME it writes
OUTDIR/NAME.tum (EST.cov.csv beside it when the method has a covariance) and OUTDIR/NAME.json:
{"bag", "method", "mode", "timing" (TIMING.json's figures), "config" (the config in effect)}.
A recording that cannot be read or localized is reported on stderr and skipped; the exit code
is 1 when any failed (0 otherwise, 2 on usage errors).

Examples:
    python scripts/batch_smooth.py bags/ --method fg --mode batch --out smoothed/
    python scripts/batch_smooth.py bags/ --method fg --mode batch --map office.yaml \
        --initial-pose 1.5 5.25 0 --out smoothed/
    python scripts/batch_smooth.py bags/ --method ekf --out ekf/ --config rl.yaml
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from fgloc import api
from fgloc.errors import FglocError
from fgloc.estimators import MethodOptions, method_module

LOG_SUFFIXES = (".bag", ".clf", ".log", ".gz")


def recordings(folder: Path) -> list[tuple[str, Path]]:
    """(name, path) of every recording directly in `folder`, sorted by name."""
    found = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith("."):
            continue
        if entry.is_dir():
            if (entry / "metadata.yaml").exists():
                found.append((entry.name, entry))
            elif (entry / "bag" / "metadata.yaml").exists():  # `fgloc simulate` output
                found.append((entry.name, entry / "bag"))
        elif entry.suffix in LOG_SUFFIXES:
            found.append((entry.name.split(".")[0], entry))
    return found


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--method", default="fg")
    ap.add_argument("--mode", choices=("batch", "online"), default="batch")
    ap.add_argument("--map", dest="map_yaml", type=Path, default=None)
    ap.add_argument("--initial-pose", type=float, nargs=3, default=None, metavar=("X", "Y", "YAW"))
    ap.add_argument("--global", dest="global_start", action="store_true")
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if not args.folder.is_dir():
        ap.error(f"{args.folder}: not a folder")
    try:
        module = method_module(args.method)
        cfg = api.load_method_config(args.method, args.config)
        grid = None
        if args.map_yaml is not None and module.MAP != "none":
            from fgloc.io.mapfile import read_map

            grid = read_map(args.map_yaml)
    except (FglocError, ValueError) as err:
        ap.error(str(err))
    bags = recordings(args.folder)
    if not bags:
        ap.error(f"{args.folder}: no recordings (.bag, ROS2 bag folders, .clf/.log)")
    args.out.mkdir(parents=True, exist_ok=True)
    options = MethodOptions(initial_pose=None if args.initial_pose is None else tuple(args.initial_pose),
                            global_start=args.global_start, grid=grid, map_path=args.map_yaml, mode=args.mode)
    failed = 0
    for name, path in bags:
        t0 = time.perf_counter()
        try:
            sensor_log = api.load_sensor_log(path, input_cfg=module.config_input(cfg), require=module.REQUIRES)
            result = api.localize(sensor_log, args.method, config=cfg, options=options)
            api.write_localization(result, args.out / f"{name}.tum")
            doc = {"bag": str(path), "method": args.method, "mode": args.mode,
                   "timing": api.timing_document(result.run), "config": result.run.config}
            (args.out / f"{name}.json").write_text(json.dumps(doc, indent=2, default=str) + "\n")
        except FglocError as err:
            failed += 1
            print(f"batch_smooth: skipped {path}: {err}", file=sys.stderr)
            continue
        except Exception as err:  # noqa: BLE001 - one bad bag must not stop the batch
            failed += 1
            print(f"batch_smooth: skipped {path}: internal error {type(err).__name__}: {err}", file=sys.stderr)
            continue
        print(f"{name}: {len(result.trajectory)} poses -> {args.out / (name + '.tum')} ({time.perf_counter() - t0:.1f} s)")
    print(f"{len(bags) - failed} of {len(bags)} recordings done" + (f", {failed} failed" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
