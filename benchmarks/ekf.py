"""EKF speed and heading drift: per-update latency (median, p99) and per filter-cycle latency,
on simulated runs (reserved seeds 1000-1099, default planar config) and on robot_localization's
test2.bag with its test configuration. Prints the measured numbers.

    .venv/bin/python benchmarks/ekf.py [--seeds N]

An "update" is one `feed(record)` call (odometry, IMU or scan record), as fgloc's TIMING.json
counts it; a "cycle" is one run of the filter at `frequency` (all measurements queued up to
that time: predict + correct each), the unit the paper's "about 10 ms per cycle" measures.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fgloc import api  # noqa: E402
from fgloc.estimators import ekf, run_estimator  # noqa: E402
from fgloc.estimators import MethodOptions  # noqa: E402

BAG2 = REPO.parent / "shared" / "data" / "robot-localization-testbags" / "test2.bag"
BAG2_PARAMS = {
    "frequency": 50.0, "sensor_timeout": 0.1, "two_d_mode": False, "world_frame": "odom",
    "odom0": "/jackal_velocity_controller/odom", "imu0": "/imu/data",
    "odom0_config": [False] * 6 + [True, True, True, False, False, True] + [False] * 3,
    "imu0_config": [False] * 3 + [True] * 3 + [False] * 3 + [True] * 6,
    "imu0_remove_gravitational_acceleration": True,
    "process_noise_covariance": [0.03, 0.03, 0.04, 0.03, 0.03, 0.06, 0.025, 0.025, 0.05, 0.002, 0.002, 0.004, 0.01, 0.01, 0.01],
    "initial_estimate_covariance": [1e-9] * 15,
}


def timed_run(sensor_log, cfg) -> dict:
    est = ekf.build(sensor_log, cfg, MethodOptions())
    node = est.node
    cycle_ms: list[float] = []
    inner = node.cycle

    def cycle(now_ns: int) -> None:
        t0 = time.perf_counter()
        inner(now_ns)
        cycle_ms.append((time.perf_counter() - t0) * 1e3)

    node.cycle = cycle  # type: ignore[method-assign]
    run = run_estimator(est, sensor_log.records())
    t = run.timing.to_dict()
    c = np.asarray(cycle_ms)
    return {
        "updates": t["updates"], "median_update_ms": t["median_update_ms"], "p99_update_ms": t["p99_update_ms"],
        "cycles": len(c), "median_cycle_ms": float(np.median(c)), "p99_cycle_ms": float(np.percentile(c, 99)),
        "wall_s": t["wall_s"], "trajectory": run.trajectory,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="reserved seeds 1000.. per route (default 3)")
    args = parser.parse_args()
    from fgloc.eval import evaluate_trajectory
    from fgloc.estimators.rl_params import parse_rl_params
    from fgloc.sim import simulate_records
    from fgloc.types import SensorLog

    print("| run | updates | update median / p99 ms | cycles | cycle median / p99 ms | heading err odom / ekf deg |")
    print("|---|---|---|---|---|---|")
    for route in ("straight", "curve", "loop"):
        for seed in range(1000, 1000 + args.seeds):
            sim = simulate_records(world="office", route=route, seed=seed)
            log = SensorLog(source=f"sim:{route}:{seed}", odom=sim.odom, imu=sim.imu, scans=sim.scans, extrinsics=sim.extrinsics)
            r = timed_run(log, ekf.default_config())
            h_ekf = float(np.mean(np.abs(evaluate_trajectory(sim.groundtruth, r["trajectory"], align_start=True).heading_error_deg)))
            h_odo = float(np.mean(np.abs(evaluate_trajectory(sim.groundtruth, api.localize(log, "odom").trajectory, align_start=True).heading_error_deg)))
            print(f"| office {route} {seed} | {r['updates']} | {r['median_update_ms']:.3f} / {r['p99_update_ms']:.3f} | "
                  f"{r['cycles']} | {r['median_cycle_ms']:.3f} / {r['p99_cycle_ms']:.3f} | {h_odo:.2f} / {h_ekf:.2f} |", flush=True)
    if BAG2.exists():
        cfg = parse_rl_params(BAG2_PARAMS, "bag2 test parameters")
        log = api.load_sensor_log(BAG2, input_cfg=ekf.config_input(cfg))
        r = timed_run(log, cfg)
        final = r["trajectory"].positions[-1]
        err = float(np.linalg.norm(final - np.array([1.0206, 3.4292, 0.7419])))
        print(f"| RL test2.bag | {r['updates']} | {r['median_update_ms']:.3f} / {r['p99_update_ms']:.3f} | "
              f"{r['cycles']} | {r['median_cycle_ms']:.3f} / {r['p99_cycle_ms']:.3f} | final error {err:.4f} m (tol 0.1383) |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
