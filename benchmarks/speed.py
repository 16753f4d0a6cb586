"""Map-based fg's CPU cost per scan, broken down by step, and fg / MCL per-scan in one process.

    PYTHONPATH=. .venv/bin/python benchmarks/speed.py harsh [--world office --route loop --seed 500] [--repeat 2] [--keyframes K]
    PYTHONPATH=. .venv/bin/python benchmarks/speed.py demo [--sim DIR]   # DIR: `fgloc simulate DIR --world office --route loop --seed 0`
    PYTHONPATH=. .venv/bin/python benchmarks/speed.py floor   # the smoother update and one scan match alone

`harsh`: the harsh-sensor run of benchmarks/harsh.py (start known), fg online and MCL with
per-scan updates (configs/nav2_amcl_per_scan.yaml) on the same records, each run once timed
plainly, then fg once more with every step's CPU time recorded. `demo`: the demo bag, EKF and fg
online (plain, then broken down), and fg with `graph.use_imu: false`.

Times are CPU time of this process (time.process_time, not wall time: the machine is shared):
the runner's per-scan cycle (fgloc.estimators.base.run_estimator, everything fed between two
scans) with its clock set to process_time. The breakdown wraps each step's function with a
timer that subtracts the steps it calls (exclusive times); its overhead is a few microseconds
per wrapped call, so its total lies somewhat above the plain run's. Results: benchmarks/speed.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import time
import types
from collections import defaultdict
from pathlib import Path

import numpy as np

from harsh import MOVING  # benchmarks/harsh.py's motion: 1 s stands, no stops

REPO = Path(__file__).resolve().parents[1]
PER_SCAN = REPO / "configs" / "nav2_amcl_per_scan.yaml"


class Sections:
    """Exclusive CPU time per named section (a stack: a section's time excludes the sections it calls)."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[list] = []  # [name, start, time of children]

    def wrap(self, name: str, fn):
        clock = time.process_time

        def timed(*args, **kwargs):
            self._stack.append([name, clock(), 0.0])
            try:
                return fn(*args, **kwargs)
            finally:
                _, t0, child = self._stack.pop()
                dt = clock() - t0
                self.total[name] += dt - child
                self.calls[name] += 1
                if self._stack:
                    self._stack[-1][2] += dt
        return timed


class _TimedSmoother:
    """The fixed-lag smoother with its update, estimate and marginal timed."""

    def __init__(self, inner, sections: Sections) -> None:
        self._inner = inner
        self.update = sections.wrap("smoother update", inner.update)
        self.calculateEstimatePose2 = sections.wrap("smoother estimate", inner.calculateEstimatePose2)
        self.calculateEstimateVector = sections.wrap("smoother estimate", inner.calculateEstimateVector)
        self.marginalCovariance = sections.wrap("smoother marginal covariance", inner.marginalCovariance)

    def __getattr__(self, name):
        return getattr(self._inner, name)


SECTIONS = {  # module or class path -> {attribute: section}
    "fgloc.estimators.graph.mapbased:MapGraph": {"feed": "feed (odometry buffer, queue)", "_process": "process (rest)",
                                                 "_doubt_of": "supervisor", "_evidence": "supervisor", "_act": "supervisor",
                                                 "_new_evidence": "hypotheses", "_propose": "candidate search", "_record": "output"},
    "fgloc.estimators.graph.mapbased": {"scan_points_in_base": "scan points", "fits_beyond_gate": "gate doubt", "step": "supervisor",
                                        "status": "supervisor", "cov6_from_pose2": "output", "matrix_from_planar": "output"},
    "fgloc.estimators.base:OdometryBuffer": {"pose_at": "odometry lookup", "add": "feed (odometry buffer, queue)"},
    "fgloc.estimators.graph.hypotheses:HypothesisSet": {n: "hypotheses" for n in ("propagate", "track", "observe", "prune", "propose", "leader", "rivals")},
    "fgloc.estimators.graph.dead_reckoning:DeadReckoning": {"step": "hypotheses"},
    "fgloc.estimators.graph.tracker:Tracker": {"step": "tracker (rest)", "_match": "gate", "_judge": "gate", "_partial": "gate",
                                               "_local_search": "local search", "_mapped": "lidar odometry", "_unmapped": "lidar odometry",
                                               "_bridge": "lidar odometry", "_offmap": "tracker (rest)"},
    "fgloc.estimators.graph.tracker": {"scan_to_map_factor": "factors", "odom_between_pose2": "factors", "pose_prior_pose2": "factors",
                                       "odom_sigmas": "factors", "cov3_world": "factors", "pose2_from_matrix": "factors", "carried": "factors"},
    "fgloc.match.field:FieldMatcher": {"match": "scan match"},
    "fgloc.estimators.graph.lidar_odom:LidarOdometry": {"insert": "lidar odometry", "register": "lidar odometry"},
    "fgloc.estimators.graph.imu_link:ImuLink": {"add": "gyro: add sample", "gyro_between": "gyro: between", "predict": "gyro: predict",
                                                "add_factors": "gyro: factors", "observe": "gyro: monitor", "update_bias": "gyro: bias"},
    "fgloc.estimators.graph.odom_scale:OdomScale": {"observe": "odometry scale", "apply": "odometry scale"},
    "fgloc.estimators.graph.time_offset:TimeOffset": {"track": "time offset", "add_gyro": "time offset"},
    "fgloc.estimators.graph.backends:OnlineBackend": {"add": "output", "put": "output"},
}


@contextlib.contextmanager
def instrumented(sections: Sections):
    """Every step of SECTIONS wrapped by `sections` (and the smoother behind a timed proxy)."""
    import importlib

    from fgloc.estimators.graph import tracker as tracker_mod

    saved = []
    for path, attrs in SECTIONS.items():
        mod, _, cls = path.partition(":")
        owner = importlib.import_module(mod)
        if cls:
            owner = getattr(owner, cls)
        for attr, name in attrs.items():
            fn = owner.__dict__[attr] if cls else getattr(owner, attr)
            saved.append((owner, attr, fn))
            setattr(owner, attr, sections.wrap(name, fn))
    make = tracker_mod.make_smoother
    saved.append((tracker_mod, "make_smoother", make))
    tracker_mod.make_smoother = lambda *a, **k: _TimedSmoother(make(*a, **k), sections)
    try:
        yield sections
    finally:
        for owner, attr, fn in reversed(saved):
            setattr(owner, attr, fn)


@contextlib.contextmanager
def cpu_clock():
    """The runner's per-update clock set to this process's CPU time."""
    from fgloc.estimators import base

    saved = base.time
    base.time = types.SimpleNamespace(perf_counter=time.process_time)
    try:
        yield
    finally:
        base.time = saved


def run(log, method: str, config, options):
    """(result, per-scan CPU ms array, CPU s of the whole call, CPU s of the preprocessing)."""
    from fgloc import api
    from fgloc.estimators import method_module

    c0 = time.process_time()
    api.prepare_log(log, method_module(method), config, options)  # deskew alone, for its cost (localize repeats it)
    prep = time.process_time() - c0
    with cpu_clock():
        c0 = time.process_time()
        r = api.localize(log, method, config=config, options=options)
        cpu = time.process_time() - c0
    return r, np.asarray(r.run.timing.update_ms), cpu, prep


def breakdown(log, method: str, config, options) -> tuple[Sections, int, float]:
    """(sections, scans, CPU s) of one instrumented run."""
    from fgloc import api

    s = Sections()
    with instrumented(s):
        c0 = time.process_time()
        r = api.localize(log, method, config=config, options=options)
        cpu = time.process_time() - c0
    return s, len(r.run.timing.update_ms), cpu


def wrapper_cost_s() -> float:
    """CPU s a wrapped call adds (timed around an empty function, one level deep): it lands in
    the caller's section, so the "(rest)" rows hold about calls x this of it."""
    s = Sections()
    outer, inner = s.wrap("outer", lambda f: [f() for _ in range(20000)]), s.wrap("inner", lambda: None)
    c0 = time.process_time()
    outer(inner)
    with_wrap = time.process_time() - c0
    c0 = time.process_time()
    [(lambda: None)() for _ in range(20000)]
    return (with_wrap - (time.process_time() - c0)) / 20000


def print_breakdown(label: str, s: Sections, scans: int, cpu: float, prep: float) -> None:
    tot = sum(s.total.values())
    calls = sum(s.calls.values())
    print(f"\n{label}: breakdown, {scans} scans, {1e3 * cpu / scans:.3f} ms CPU per scan instrumented "
          f"({1e3 * tot / scans:.3f} ms in the wrapped steps, of which about {1e3 * calls * wrapper_cost_s() / scans:.3f} ms "
          f"is the timers' own cost in the callers' rows, {calls / scans:.0f} wrapped calls per scan); "
          f"deskew before the estimator {1e3 * prep / scans:.3f} ms per scan")
    print("| step | ms per scan | share % | calls per scan |")
    print("|---|---:|---:|---:|")
    for name, t in sorted(s.total.items(), key=lambda kv: -kv[1]):
        print(f"| {name} | {1e3 * t / scans:.3f} | {100 * t / tot:.1f} | {s.calls[name] / scans:.2f} |")


def harsh(world: str, route: str, seed: int, repeat: int, keyframes: int = 1) -> None:
    from fgloc.estimators import MethodOptions
    from fgloc.eval import evaluate_trajectory
    from fgloc.method_config import load_method_config
    from fgloc.sim import SimConfig, get_world, simulate_records, world_map
    from fgloc.sim.faults import sensor_log

    w = get_world(world)
    sim = simulate_records(world=w, route=route, seed=seed, sensors="harsh", config=SimConfig.model_validate(MOVING))
    grid = world_map(w)
    log = sensor_log(sim, f"{world}/{route}/{seed}")
    start = tuple(float(v) for v in sim.truth["start_pose_map"])
    fg_cfg, mcl_cfg = load_method_config("fg", None), load_method_config("mcl", PER_SCAN)
    fg_opt = MethodOptions(initial_pose=start, grid=grid, mode="online")
    mcl_opt = MethodOptions(initial_pose=start, grid=grid)
    runs = [("fg", "fg", fg_cfg, fg_opt), ("mcl-perscan", "mcl", mcl_cfg, mcl_opt)]
    if keyframes > 1:
        kf_cfg = load_method_config("fg", None)
        kf_cfg.graph.keyframe_every = keyframes
        runs.append((f"fg-keyframe{keyframes}", "fg", kf_cfg, fg_opt))
    med = defaultdict(list)
    for i in range(repeat):  # interleaved, so all see the same load
        for label, method, cfg, opt in runs:
            r, ms, cpu, prep = run(log, method, cfg, opt)
            ate = evaluate_trajectory(sim.groundtruth, r.trajectory).ate.rmse
            med[label].append(float(np.median(ms)))
            print(f"{world}/{route}/{seed} {label} (pass {i + 1}): ATE {ate:.4f} m, CPU per scan median {np.median(ms):.3f} ms, "
                  f"mean {ms.mean():.3f} ms, p99 {np.percentile(ms, 99):.3f} ms, {len(ms)} scans, CPU {cpu:.2f} s "
                  f"(deskew {prep:.2f} s)", flush=True)
    for label in [r[0] for r in runs if r[1] == "fg"]:
        ratios = [a / b for a, b in zip(med[label], med["mcl-perscan"])]
        print(f"{label} / mcl-perscan median CPU per scan: {', '.join(f'{x:.3f}' for x in ratios)} (passes), "
              f"median {np.median(ratios):.3f}x", flush=True)
    s, scans, cpu = breakdown(log, "fg", fg_cfg, fg_opt)
    print_breakdown(f"fg {world}/{route}/{seed}", s, scans, cpu, prep)


def demo(sim: Path | None) -> None:
    from fgloc.api import load_sensor_log
    from fgloc.estimators import MethodOptions
    from fgloc.eval import evaluate_trajectory
    from fgloc.io.mapfile import read_map
    from fgloc.io.tum import read_tum
    from fgloc.method_config import load_method_config

    if sim is None or not (sim / "bag").exists():
        sim = sim or Path("/tmp/fgloc-speed-demo")
        subprocess.run([sys.executable, "-m", "fgloc.cli.main", "simulate", str(sim), "--world", "office", "--route", "loop",
                        "--seed", "0"], check=True)
    start = tuple(json.load(open(sim / "truth.json"))["start_pose_map"])
    grid, gt = read_map(sim / "map.yaml"), read_tum(sim / "groundtruth.tum")
    log = load_sensor_log(sim / "bag")
    fg_cfg = load_method_config("fg", None)
    noimu = load_method_config("fg", None)
    noimu.graph.use_imu = False
    fg_opt = MethodOptions(initial_pose=start, grid=grid, map_path=sim / "map.yaml", mode="online")
    cpu_of = {}
    for label, method, cfg, opt in (("ekf", "ekf", None, MethodOptions(initial_pose=start)), ("fg-online", "fg", fg_cfg, fg_opt),
                                    ("fg-online use_imu false", "fg", noimu, fg_opt)):
        if cfg is None:
            cfg = load_method_config(method, None)
        r, ms, cpu, prep = run(log, method, cfg, opt)
        ate = evaluate_trajectory(gt, r.trajectory).ate.rmse
        cpu_of[label] = cpu
        print(f"demo {label}: ATE {ate:.4f} m, CPU {cpu:.2f} s" + (f" ({cpu / cpu_of['ekf']:.3f} of the EKF's)" if label != "ekf" else "")
              + f", per scan cycle median {np.median(ms):.3f} ms", flush=True)
    s, scans, cpu = breakdown(log, "fg", fg_cfg, fg_opt)
    print_breakdown("fg demo", s, scans, cpu, prep)


def floor(n: int = 600) -> None:
    """What one scan costs at least with this design, each part alone on the harsh office loop's
    records: the fixed-lag smoother's update (the tracker's factors of one scan: odometry
    between, scan prior, gyro yaw factor; 2 s lag, the default ISAM2 parameters) with its
    estimate and marginal, and one scan match (200 points, from the truth plus a small error)."""
    import gtsam

    from fgloc.estimators.graph.backends import make_smoother
    from fgloc.estimators.graph.config import GraphConfig
    from fgloc.estimators.graph.factors import odom_between_pose2, scan_to_map_factor
    from fgloc.estimators.graph.imu_link import GyroStep, yaw_factor
    from fgloc.estimators.graph.keys import B, X
    from fgloc.match import make_matcher, scan_points_in_base
    from fgloc.match.search import shared_field
    from fgloc.method_config import load_method_config
    from fgloc.sim import SimConfig, get_world, simulate_records, world_map
    from fgloc.sim.faults import sensor_log
    from fgloc.types import interpolate_poses, planar_from_matrix

    cfg = GraphConfig()
    sm = make_smoother("incremental", cfg.lag_s)
    rng = np.random.default_rng(0)
    cov = np.diag([1e-4, 1e-4, 1e-5])
    build = upd = est = 0.0
    last = gtsam.Pose2()
    for k in range(n):
        c0 = time.process_time()
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        truth = gtsam.Pose2(0.04 * k, 0.0, 0.01 * k)
        if k == 0:
            g.add(gtsam.PriorFactorPose2(X(0), truth, gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1, 0.1, 0.05]))))
            v.insert(B(0), np.array([0.0]))
            g.add(gtsam.PriorFactorVector(B(0), np.array([0.0]), gtsam.noiseModel.Isotropic.Sigma(1, 0.01)))
        else:
            d = gtsam.Pose2(0.04, 0.0, 0.01)
            g.add(odom_between_pose2(X(k - 1), X(k), d, cfg.odom))
            g.add(yaw_factor(X(k - 1), X(k), B(0), last, last.compose(d), 0.0, GyroStep(0.01, 0.1, 0.001)))
        z = np.array([truth.x(), truth.y(), truth.theta()]) + rng.normal(0, 0.005, 3)
        g.add(scan_to_map_factor(X(k), z, cov, 1.345))
        v.insert(X(k), gtsam.Pose2(*z))
        st = gtsam.FixedLagSmootherKeyTimestampMap()
        st.insert((X(k), 0.1 * k))
        st.insert((B(0), 0.1 * k))
        c1 = time.process_time()
        sm.update(g, v, st)
        c2 = time.process_time()
        last = sm.calculateEstimatePose2(X(k))
        sm.marginalCovariance(X(k))
        c3 = time.process_time()
        if k >= 100:  # the window full
            build, upd, est = build + c1 - c0, upd + c2 - c1, est + c3 - c2
    m = n - 100
    print(f"smoother, per scan: factors built {1e3 * build / m:.3f} ms, ISAM2 fixed-lag update {1e3 * upd / m:.3f} ms, "
          f"estimate + marginal {1e3 * est / m:.3f} ms")
    for every in (2, 3, 5):
        one, kth = _keyframe_cost(cfg, every, n)
        print(f"keyframes: the smoother updated on every {every}th scan with the factors since: {1e3 * kth:.3f} ms per scan "
              f"(update, estimate, marginal) against {1e3 * one:.3f} ms on every scan, interleaved in one loop: {kth / one:.2f}x")
    w = get_world("office")
    sim = simulate_records(world=w, route="loop", seed=500, sensors="harsh", config=SimConfig.model_validate(MOVING))
    log = sensor_log(sim, "office/loop/500")
    mc = load_method_config("fg", None).graph.match
    matcher = make_matcher(mc.backend, world_map(w), max_distance_m=mc.max_distance_m, huber_m=mc.huber_m,
                           covariance_scale=mc.covariance_scale, min_eigenvalue=mc.min_eigenvalue, iterations=mc.iterations,
                           beam_correlation=mc.beam_correlation, sandwich=mc.sandwich, huber_curvature=mc.huber_curvature,
                           redescend=(mc.redescend_m, mc.redescend_per_m), floor_sigma=(mc.floor_sigma_m, mc.floor_sigma_rad),
                           field=shared_field(world_map(w)))
    scans = log.scans[100:400]
    truth = interpolate_poses(sim.groundtruth.stamps_ns, sim.groundtruth.poses, np.array([s.stamp_ns for s in scans]))
    ext = log.extrinsic(scans[0].frame_id)
    pts = [scan_points_in_base(s, ext, max_points=mc.max_points) for s in scans]
    guesses = [planar_from_matrix(T) + rng.normal(0, [0.01, 0.01, 0.003]) for T in truth]
    c0 = time.process_time()
    its = [matcher.match(p, g).iterations for p, g in zip(pts, guesses)]
    c1 = time.process_time()
    print(f"scan match ({mc.max_points} points, {np.mean(its):.1f} Gauss-Newton steps on average): {1e3 * (c1 - c0) / len(pts):.3f} ms")


def _keyframe_cost(cfg, every: int, n: int) -> tuple[float, float]:
    """CPU s per scan of two smoothers fed the same factors (odometry between and scan prior per
    scan), one updated on every scan, one on every `every`-th scan, alternating scan by scan so
    both see the same load."""
    import gtsam

    from fgloc.estimators.graph.backends import make_smoother
    from fgloc.estimators.graph.factors import odom_between_pose2, scan_to_map_factor
    from fgloc.estimators.graph.keys import X

    rng = np.random.default_rng(1)
    cov = np.diag([1e-4, 1e-4, 1e-5])
    a, b = make_smoother("incremental", cfg.lag_s), make_smoother("incremental", cfg.lag_s)
    pend = (gtsam.NonlinearFactorGraph(), gtsam.Values(), gtsam.FixedLagSmootherKeyTimestampMap())
    ta = tb = 0.0
    for k in range(n):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        truth = gtsam.Pose2(0.04 * k, 0.0, 0.01 * k)
        if k == 0:
            g.add(gtsam.PriorFactorPose2(X(0), truth, gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1, 0.1, 0.05]))))
        else:
            g.add(odom_between_pose2(X(k - 1), X(k), gtsam.Pose2(0.04, 0.0, 0.01), cfg.odom))
        z = np.array([truth.x(), truth.y(), truth.theta()]) + rng.normal(0, 0.005, 3)
        g.add(scan_to_map_factor(X(k), z, cov, 1.345))
        v.insert(X(k), gtsam.Pose2(*z))
        st = gtsam.FixedLagSmootherKeyTimestampMap()
        st.insert((X(k), 0.1 * k))
        c0 = time.process_time()
        a.update(g, v, st)
        a.calculateEstimatePose2(X(k))
        a.marginalCovariance(X(k))
        c1 = time.process_time()
        pend[0].push_back(g)
        pend[1].insert(v)
        pend[2].insert((X(k), 0.1 * k))
        if k % every == 0:
            b.update(*pend)
            b.calculateEstimatePose2(X(k))
            b.marginalCovariance(X(k))
            pend = (gtsam.NonlinearFactorGraph(), gtsam.Values(), gtsam.FixedLagSmootherKeyTimestampMap())
        c2 = time.process_time()
        if k >= 100:
            ta, tb = ta + c1 - c0, tb + c2 - c1
    return ta / (n - 100), tb / (n - 100)


def main(argv=None) -> int:
    import fgloc

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    h = sub.add_parser("harsh")
    h.add_argument("--world", default="office")
    h.add_argument("--route", default="loop")
    h.add_argument("--seed", type=int, default=500)
    h.add_argument("--repeat", type=int, default=2, help="plain fg / MCL passes (interleaved)")
    h.add_argument("--keyframes", type=int, default=1, help="also fg with graph.keyframe_every this (> 1)")
    d = sub.add_parser("demo")
    d.add_argument("--sim", type=Path)
    sub.add_parser("floor")
    args = ap.parse_args(argv)
    print(f"fgloc from {Path(fgloc.__file__).parent}", flush=True)
    if args.what == "harsh":
        harsh(args.world, args.route, args.seed, args.repeat, args.keyframes)
    elif args.what == "floor":
        floor()
    else:
        demo(args.sim)
    return 0


if __name__ == "__main__":
    sys.exit(main())
