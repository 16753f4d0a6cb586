"""The harsh-sensor benchmark (issue 17): fg online against fgloc's MCL in two configurations, on
the simulator's `harsh` sensor profile, every world x route x the reserved seeds, start known.

    .venv/bin/python benchmarks/harsh.py [--worlds office,...] [--routes straight,curve,loop]
        [--seeds 501-505] [--rows ROWS.jsonl] [--out benchmarks/harsh.md]

Seeds 501-505 are the benchmark's reserved seeds (the grid's default): nothing is tuned on them
(seed 500, reserved too, was the before / after check of earlier changes and is no longer in the grid). Worlds: the three
benchmark worlds, the fault suite's `corridor` (a 44 m bare corridor) and `floor-1`, an office
floor generated from layout seed 1 (fgloc.sim.procedural) that no code was tuned on.

Methods, all on the same records of each run (the start pose from the simulator's truth):
- `fg`: the factor graph, online, scans deskewed (the default preprocessing);
- `fg-noscale`: the same without the online odometry scale (`graph.odom_scale.enabled: false`);
- `fg-nodeskew`: the same with the swept scans used as if instantaneous (`--no-deskew`);
- `fg-instant`: fg on the same run simulated with an instantaneous lidar (`lidar.sweep: false`;
  every other random number is the same), the reference for the cost of the sweep;
- `mcl-nav2`: fgloc's MCL with nav2 AMCL's default parameters;
- `mcl-perscan`: the same with update_min_d = update_min_a = 0 (configs/nav2_amcl_per_scan.yaml):
  a filter update on every scan, MCL's best.

Per run: ATE RMSE, paper-style (0.10 m, 5 deg) and strict (0.05 m, 2 deg) success of position
and heading together, the std of the position error along the true heading (along-track) and
across it (cross-track), the median time per scan cycle. Rows are appended to ROWS.jsonl as
each run finishes (a cut-off run keeps what it measured; `--report-only` makes the tables from
the rows file alone). The tables go to benchmarks/harsh.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
WORLDS = ("office", "warehouse", "apartment", "corridor", "floor-1")
ROUTES = ("straight", "curve", "loop")
METHODS = ("fg", "fg-noscale", "fg-nodeskew", "fg-instant", "mcl-nav2", "mcl-perscan")
RESERVED_SEEDS = range(500, 506)
GRID_SEEDS = "501-505"
PER_SCAN = REPO / "configs" / "nav2_amcl_per_scan.yaml"


def seeds_of(text: str, dev: bool = False) -> list[int]:
    """Seeds "A-B" or "A": the reserved ones, or with `dev` only non-reserved ones (development
    runs, never reported as the benchmark)."""
    a, _, b = text.partition("-")
    seeds = list(range(int(a), int(b or a) + 1))
    if dev:
        if any(s in RESERVED_SEEDS for s in seeds):
            raise SystemExit(f"--dev seeds must not be reserved ({RESERVED_SEEDS.start}-{RESERVED_SEEDS.stop - 1}), got {text}")
        return seeds
    if any(s not in RESERVED_SEEDS for s in seeds):
        raise SystemExit(f"the harsh benchmark's seeds are {RESERVED_SEEDS.start}-{RESERVED_SEEDS.stop - 1}, got {text}")
    return seeds


def track_errors(groundtruth, trajectory) -> tuple[float, float]:
    """Std of the position error along the true heading and across it (m), over every estimate
    inside the ground truth's span."""
    from fgloc.types import interpolate_poses

    s = trajectory.stamps_ns
    keep = (s >= groundtruth.stamps_ns[0]) & (s <= groundtruth.stamps_ns[-1])
    gt = interpolate_poses(groundtruth.stamps_ns, groundtruth.poses, s[keep])
    e = trajectory.poses[keep, :2, 3] - gt[:, :2, 3]  # m x 2
    heading = np.arctan2(gt[:, 1, 0], gt[:, 0, 0])
    along = e[:, 0] * np.cos(heading) + e[:, 1] * np.sin(heading)
    cross = -e[:, 0] * np.sin(heading) + e[:, 1] * np.cos(heading)
    return float(np.std(along)), float(np.std(cross))


# The map-based comparison keeps the robot moving: a 1 s stand before and after the route and no
# stops on the way. The harsh profile otherwise stands and stops as real recordings do
# (benchmarks/standstill_real.md); poses at rest are easy for every method and would dilute the
# error statistics of the motion this benchmark is about. `--stops` uses the profile's own.
MOVING = {"controller": {"standstill_s": 1.0, "standstill_max_s": 0.0, "stops_per_m": 0.0}}


def run_scenario(world: str, route: str, seed: int, methods: list[str], *, moved: bool = False,
                 fg_config: Path | None = None, stops: bool = False) -> list[dict]:
    """One harsh run (and its instantaneous-lidar twin when fg-instant is asked), every method.
    `moved`: the moved-furniture variant (fgloc.sim.faults.furniture_moved: the map drawn with the
    world's furniture where the world file puts it, the run after every piece moved 0.8 m and 3
    new pieces appeared near the route); its rows name the world WORLD+moved (no fg-instant).
    `fg_config`: a YAML for every fg method (e.g. configs/fg_redescend.yaml)."""
    from fgloc import api
    from fgloc.estimators import MethodOptions, method_module
    from fgloc.method_config import load_method_config
    from fgloc.eval import evaluate_trajectory
    from fgloc.sim import SimConfig, get_world, simulate_records, world_map
    from fgloc.sim.faults import furniture_moved, sensor_log

    w = get_world(world)
    motion = {} if stops else MOVING
    if moved:
        sim, grid = furniture_moved(w, route, seed, sensors="harsh", config=SimConfig.model_validate(motion))
        methods = [m for m in methods if m != "fg-instant"]
    else:
        grid = world_map(w)
        sim = simulate_records(world=w, route=route, seed=seed, sensors="harsh", config=SimConfig.model_validate(motion))
    start = tuple(float(v) for v in sim.truth["start_pose_map"])
    world_label = f"{world}+moved" if moved else world
    logs = {"harsh": sensor_log(sim, f"{world_label}/{route}/{seed}")}
    if "fg-instant" in methods:
        instant = simulate_records(world=w, route=route, seed=seed, sensors="harsh",
                                   config=SimConfig.model_validate({**motion, "lidar": {"sweep": False}}))
        logs["instant"] = sensor_log(instant, f"{world}/{route}/{seed}/instant")
    rows = []
    for label in methods:
        name = "mcl" if label.startswith("mcl") else "fg"
        config = load_method_config(name, PER_SCAN if label == "mcl-perscan" else (fg_config if name == "fg" else None))
        if label == "fg-noscale":
            config.graph.odom_scale.enabled = False
        options = MethodOptions(initial_pose=start, grid=grid, mode="online" if name == "fg" else None,
                                deskew=label != "fg-nodeskew")
        result = api.localize(logs["instant" if label == "fg-instant" else "harsh"], name, config=config, options=options)
        ev = evaluate_trajectory(sim.groundtruth, result.trajectory)
        along, cross = track_errors(sim.groundtruth, result.trajectory)
        timing = api.timing_document(result.run)
        own = timing.get("method", {})
        rows.append({
            "world": world_label, "route": route, "seed": seed, "method": label,
            "ate_m": ev.ate.rmse, "strict": ev.success["strict"].both, "paper": ev.success["paper"].both,
            "heading_mean_deg": ev.heading.mean, "along_std_m": along, "cross_std_m": cross,
            "median_ms": timing["median_update_ms"], "p99_ms": timing["p99_update_ms"],
            "filter_median_ms": own.get("median_filter_update_ms"), "wall_s": timing["wall_s"],
        })
    return rows


def _agg(rows: list[dict]) -> dict:
    pick = lambda k: [r[k] for r in rows if r.get(k) is not None]  # noqa: E731
    return {
        "runs": len(rows), "ate_m": float(np.mean(pick("ate_m"))), "ate_max": float(np.max(pick("ate_m"))),
        "paper": float(np.mean(pick("paper"))), "strict": float(np.mean(pick("strict"))),
        "along": float(np.sqrt(np.mean(np.square(pick("along_std_m"))))),
        "cross": float(np.sqrt(np.mean(np.square(pick("cross_std_m"))))),
        "heading": float(np.mean(pick("heading_mean_deg"))), "median_ms": float(np.median(pick("median_ms"))),
    }


def in_world(row: dict, world: str) -> bool:
    """The row belongs to `world` ("all": every world of the grid, not the moved-furniture variant)."""
    return row["world"] == world or (world == "all" and not row["world"].endswith("+moved"))


def tables(rows: list[dict]) -> str:
    methods = [m for m in METHODS if any(r["method"] == m for r in rows)]
    worlds = [w for w in dict.fromkeys(r["world"] for r in rows)]
    head = ("| world | method | runs | ATE RMSE m (mean) | worst run m | paper % | strict % | along-track std m | "
            "cross-track std m | along / cross | mean abs heading deg | median ms / scan |")
    rule = "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    out = ["### Every run (mean over routes and seeds per world; track stds as RMS over runs)", "", head, rule]

    def line(world: str, m: str, a: dict) -> str:
        return (f"| {world} | {m} | {a['runs']} | {a['ate_m']:.4f} | {a['ate_max']:.4f} | {100 * a['paper']:.1f} | "
                f"{100 * a['strict']:.1f} | {a['along']:.4f} | {a['cross']:.4f} | {a['along'] / max(a['cross'], 1e-12):.2f} | "
                f"{a['heading']:.3f} | {a['median_ms']:.2f} |")

    for world in worlds + ["all"]:
        for m in methods:
            sel = [r for r in rows if r["method"] == m and in_world(r, world)]
            if sel:
                out.append(line(world, m, _agg(sel)))
    out.append("")
    # ratios run by run: the same records for fg and MCL
    out += ["### fg against MCL and the cost of the sweep (ratios of means over the same runs)", "",
            "| world | fg ATE / mcl-perscan ATE | fg ATE / mcl-nav2 ATE | fg median ms / mcl-perscan median ms | "
            "fg (deskewed, swept) ATE / fg-instant ATE | fg-nodeskew ATE / fg-instant ATE |", "|---|---:|---:|---:|---:|---:|"]

    def ratio(world: str, a: str, b: str, key: str = "ate_m") -> str:
        def runs(m: str) -> dict:
            return {(r["world"], r["route"], r["seed"]): r[key] for r in rows if r["method"] == m and in_world(r, world)}

        ra, rb = runs(a), runs(b)
        common = sorted(set(ra) & set(rb))
        va, vb = [ra[k] for k in common], [rb[k] for k in common]
        if not common:
            return "n/a"
        fa, fb = (np.median(va), np.median(vb)) if key == "median_ms" else (np.mean(va), np.mean(vb))
        return f"{fa / fb:.2f}"

    for world in worlds + ["all"]:
        out.append(f"| {world} | {ratio(world, 'fg', 'mcl-perscan')} | {ratio(world, 'fg', 'mcl-nav2')} | "
                   f"{ratio(world, 'fg', 'mcl-perscan', 'median_ms')} | {ratio(world, 'fg', 'fg-instant')} | "
                   f"{ratio(world, 'fg-nodeskew', 'fg-instant')} |")
    out.append("")
    out += ["### Per world and route (mean over seeds)", "",
            "| world / route | method | runs | ATE m | paper % | strict % | along std m | cross std m | median ms |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for world in worlds:
        for route in ROUTES:
            for m in methods:
                sel = [r for r in rows if (r["world"], r["route"], r["method"]) == (world, route, m)]
                if sel:
                    a = _agg(sel)
                    out.append(f"| {world}/{route} | {m} | {a['runs']} | {a['ate_m']:.4f} | {100 * a['paper']:.1f} | "
                               f"{100 * a['strict']:.1f} | {a['along']:.4f} | {a['cross']:.4f} | {a['median_ms']:.2f} |")
    return "\n".join(out) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", default=",".join(WORLDS))
    parser.add_argument("--routes", default=",".join(ROUTES))
    parser.add_argument("--seeds", default=GRID_SEEDS)
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--rows", type=Path, default=Path("/tmp/fgloc-harsh-rows.jsonl"),
                        help="every run's measurements, appended as they finish; runs already there are skipped")
    parser.add_argument("--report-only", action="store_true", help="only make the tables from --rows")
    parser.add_argument("--moved", action="store_true",
                        help="run the moved-furniture variant of the worlds (rows named WORLD+moved) instead of the grid")
    parser.add_argument("--fg-config", type=Path, default=None, help="a config YAML for fg (every fg method)")
    parser.add_argument("--stops", action="store_true",
                        help="simulate the harsh profile's own stands and stops (default: 1 s stands, no stops)")
    parser.add_argument("--dev", action="store_true", help="development runs on non-reserved seeds (e.g. --seeds 510-512)")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "harsh.md")
    args = parser.parse_args()
    seeds, methods = seeds_of(args.seeds, args.dev), args.methods.split(",")
    done = [json.loads(line) for line in args.rows.read_text().splitlines() if line.strip()] if args.rows.exists() else []
    t0 = time.perf_counter()
    if not args.report_only:
        order = [(w, r, s) for s in seeds for w in args.worlds.split(",") for r in args.routes.split(",")]  # seed by seed: a cut-off run covers every world
        for world, route, seed in order:
            label = f"{world}+moved" if args.moved else world
            if any((r["world"], r["route"], r["seed"]) == (label, route, seed) for r in done):
                continue
            rows = run_scenario(world, route, seed, methods, moved=args.moved, fg_config=args.fg_config,
                                stops=args.stops)
            with args.rows.open("a") as f:
                f.writelines(json.dumps(r) + "\n" for r in rows)
            done += rows
            for r in rows:
                print(f"{world}/{route} seed {seed} {r['method']:12s} ATE {r['ate_m']:.4f} m  paper {100 * r['paper']:5.1f} %  "
                      f"strict {100 * r['strict']:5.1f} %  along {r['along_std_m']:.4f}  cross {r['cross_std_m']:.4f}  "
                      f"median {r['median_ms']:.2f} ms", flush=True)
    from fgloc.eval.results import versions

    env = versions()
    runs = sorted({(r["world"], r["route"], r["seed"]) for r in done})
    head = (f"Measured {time.strftime('%Y-%m-%d')} by `benchmarks/harsh.py {' '.join(sys.argv[1:])}` "
            f"({time.perf_counter() - t0:.0f} s this call): {len(runs)} runs, sensor profile `harsh`, start pose from the "
            f"truth; fgloc {env['fgloc']}, gtsam {env['gtsam']}, numpy {env['numpy']}. Times in-process on a shared "
            "2-core machine (one worker, nice).\n\n")
    text = tables(done)
    print(text)
    args.out.write_text(head + text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
