"""One harsh run (fg's defaults, start known, the benchmark's motion): the status of every pose
where it changes (and every 20th pose while the error is > 0.3 m), estimate against truth, and
the reason the status gives; then fg's counters and the ATE.

    PYTHONPATH=. python benchmarks/harsh_trace.py WORLD ROUTE SEED
"""
import sys, json, time
import numpy as np
sys.path.insert(0, "benchmarks")
import harsh
from fgloc import api
from fgloc.estimators import MethodOptions
from fgloc.method_config import load_method_config
from fgloc.sim import SimConfig, get_world, simulate_records, world_map
from fgloc.sim.faults import sensor_log
from fgloc.types import interpolate_poses, planar_from_matrix

world, route, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
w = get_world(world)
sim = simulate_records(world=w, route=route, seed=seed, sensors="harsh", config=SimConfig.model_validate(harsh.MOVING))
grid = world_map(w)
start = tuple(float(v) for v in sim.truth["start_pose_map"])
log = sensor_log(sim, f"{world}/{route}/{seed}")
cfg = load_method_config("fg", None)
t0 = time.process_time()
r = api.localize(log, "fg", config=cfg, options=MethodOptions(initial_pose=start, grid=grid, mode="online"))
print("cpu", time.process_time() - t0, flush=True)
T = r.trajectory
truth = planar_from_matrix(interpolate_poses(sim.groundtruth.stamps_ns, sim.groundtruth.poses, T.stamps_ns))
est = T.planar
err = np.hypot(*(est[:, :2] - truth[:, :2]).T)
dyaw = np.degrees(np.angle(np.exp(1j * (est[:, 2] - truth[:, 2]))))
t00 = T.stamps_ns[0]
print(r.run.config["stats"])
prev = None
for i, (s, stt, why) in enumerate(r.run.status):
    key = (stt, why[:60])
    if key != prev or err[i] > 0.3 and (i % 20 == 0):
        print(f"{i:5d} {(s-t00)*1e-9:7.2f} {stt:8s} est {est[i,0]:6.2f} {est[i,1]:6.2f} {np.degrees(est[i,2]):7.1f} true {truth[i,0]:6.2f} {truth[i,1]:6.2f} {np.degrees(truth[i,2]):7.1f} err {err[i]:.3f} dyaw {dyaw[i]:6.1f} | {why[:110]}")
    prev = key
print("ATE", float(np.sqrt(np.mean(err**2))), "first >0.5 m at", (T.stamps_ns[np.argmax(err > 0.5)] - t00) * 1e-9 if (err > 0.5).any() else None)
