"""Per-scan trace of fg on a log's second half (benchmarks/offmap.py's run, instrumented): the
tracker's outcome (reason, fitness, gate chi2, failures, off-map distance, carried by lidar
odometry, local search, the lidar registration's fitness and chi2, position sigma, match pose),
the supervisor's decision (action, event, mode before and after) and where an untracked output
pose came from, one line per output pose, plus the numbers of benchmarks/offmap.py.

    CFG=configs/fg_offmap.yaml OFFMAP_OUT=DIR python benchmarks/offmap_trace.py LOG TAG
    LIMIT_S=600 ...   (only the first 600 s of the second half, scored on the relations inside)
    START_S=930 INIT=x,y,yaw ...  (start 930 s into the second half at that pose; LIMIT_S counts from there)
    FULL=MAPDIR ...   (the whole log on MAPDIR/LOG.yaml, as benchmarks/freiburg.py runs it)

Writes OUT/LOG-TAG.txt and OUT/LOG-TAG.npz (relations, errors, output poses, covariances).
Monkeypatches Tracker.step / _bridge and MapGraph._act / _untracked_pose / _process: a
diagnostic, not a benchmark."""
import json
import os
import sys
import time
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parent))
import offmap as o
import numpy as np
from mapping import BAGS, DATA, STATIC_TF
from fgloc.api import load_sensor_log, localize, load_method_config
from fgloc.estimators import MethodOptions
from fgloc.eval import evaluate_relations
from fgloc.io.relations import read_relations
from fgloc.estimators.graph import tracker as T, mapbased as MB
name = sys.argv[1]; tag = sys.argv[2]
cfgfile = os.environ.get("CFG")
rec = {}
cur = {}
orig_step, orig_bridge = T.Tracker.step, T.Tracker._bridge
orig_act, orig_unt = MB.MapGraph._act, MB.MapGraph._untracked_pose
def bridge(self, pts, delta, q):
    b = orig_bridge(self, pts, delta, q); cur["b"] = b; return b
def step(self, pts, odom_T, stamp_ns, *, confirmed):
    out = orig_step(self, pts, odom_T, stamp_ns, confirmed=confirmed)
    b = cur.get("b")
    c = out.covariance
    cur["o"] = dict(r=out.reason, fit=round(out.fitness, 3), chi2=round(out.chi2, 1), fail=out.failures, off=out.offmap_m, car=out.carried,
                    loc=out.local_search, bfit=None if b is None else round(b.fitness, 3), bchi2=None if b is None else round(b.chi2, 1),
                    sd=round(float(np.sqrt(c[0, 0] + c[1, 1])), 3), mp=[round(float(v), 2) for v in out.match_pose])
    return out
def act(self, decision, stamp_ns, odom_T):
    cur["a"] = (decision.action.name, None if decision.event is None else decision.event.name, self.state.mode.name, decision.state.mode.name)
    return orig_act(self, decision, stamp_ns, odom_T)
def unt(self, pose, odom_T):
    p = orig_unt(self, pose, odom_T)
    if pose is not None:
        src = "start"
    elif getattr(self, "carry", None) is not None and self.carry.active:
        src = "carried-lidar" if self.carry.lidar_ok else "carried-wheels"
    elif self._dead is not None and self._dead[0] is not None:
        dead = MB.carried(self._dead[0], self._dead[1], odom_T)
        src = "dead" if np.allclose(p[0], dead) else "leader-near-dead"
    else:
        src = "leader/filter"
    cur["u"] = src
    return p
T.Tracker.step, T.Tracker._bridge = step, bridge
MB.MapGraph._act, MB.MapGraph._untracked_pose = act, unt
orig_proc = MB.MapGraph._process
def proc(self, scan):
    cur.clear()
    out = orig_proc(self, scan)
    cur["n"] = len(self.hyps)
    rec[scan.stamp_ns] = {k: v for k, v in cur.items() if k != "b"}
    return out
MB.MapGraph._process = proc
bag = DATA / BAGS[name]
log = load_sensor_log(bag, static_tf_words=[STATIC_TF[name]] if name in STATIC_TF else [], require=("odom", "scan"))
stamps = np.array([s.stamp_ns for s in log.scans])
split_ns = int(round(o.SPLIT_S[name] * 1e9)) if name in o.SPLIT_S else int((stamps[0] + stamps[-1]) // 2)
if os.environ.get("FULL"):  # the whole log on the map of the whole log (benchmarks/freiburg.py's run)
    import freiburg
    from fgloc.io.mapfile import read_map
    second = log
    map_path = Path(os.environ["FULL"]) / f"{name}.yaml"
    grid = read_map(map_path)
    start = freiburg.start_pose(log)
    rel = read_relations(bag.parent / f"{name}.relations")
else:
    first, second = o.split_log(log, split_ns)
    grid, map_path, last = o.map_first_half(name, first)
    start = o.carried_to(last, first, second)
    rel = o.relations_after(read_relations(bag.parent / f"{name}.relations"), split_ns)
if os.environ.get("START_S"):  # start START_S seconds into the run at INIT="x,y,yaw" (a pose an earlier trace put out there)
    t_start = int(second.scans[0].stamp_ns + float(os.environ["START_S"]) * 1e9)
    _, second = o.split_log(second, t_start)
    start = np.array([float(v) for v in os.environ["INIT"].split(",")])
    keep = (rel.t1_ns >= second.scans[0].stamp_ns) & (rel.t2_ns >= second.scans[0].stamp_ns)
    from fgloc.io.relations import Relations
    rel = Relations(rel.t1_ns[keep], rel.t2_ns[keep], rel.poses[keep], rel.source)
if os.environ.get("LIMIT_S"):  # only the first LIMIT_S seconds of the run (scored on the relations inside them)
    end = int(second.scans[0].stamp_ns + float(os.environ["LIMIT_S"]) * 1e9)
    _, second = o.split_log(second, second.scans[0].stamp_ns)
    second, _ = o.split_log(second, end)
    keep = (rel.t1_ns < end) & (rel.t2_ns < end)
    from fgloc.io.relations import Relations
    rel = Relations(rel.t1_ns[keep], rel.t2_ns[keep], rel.poses[keep], rel.source)
config = load_method_config("fg", cfgfile) if cfgfile else None
t0 = time.perf_counter()
r = localize(second, "fg", config=config, options=MethodOptions(initial_pose=tuple(float(v) for v in start), grid=grid, map_path=map_path))
wall = time.perf_counter() - t0
ev = evaluate_relations(rel, r.trajectory)
e = ev.translation_error_m
st = [s for _, s, _ in r.run.status]
lost = float(np.mean([s == "lost" for s in st])); deg = float(np.mean([s == "degraded" for s in st]))
print(f"{name} {tag}: not-ok {100*float(np.mean([x != 'ok' for x in st])):.1f}% trans {ev.translation.mean:.4f} mean {np.mean(e):.4f} median {np.median(e):.4f} >0.5 {100*np.mean(e>0.5):.1f}% lost {100*lost:.1f}% deg {100*deg:.1f}% jump {o.max_jump(r.trajectory, second):.2f} wall {wall:.0f}s")
print(r.run.config["stats"], flush=True)
out = str(o.OUT / f"{name}-{tag}")
with open(out + ".txt", "w") as f:
    t00 = r.trajectory.stamps_ns[0]
    for i, (s, stt, why) in enumerate(r.run.status):
        p = r.trajectory.planar[i]
        f.write(f"{i:5d} {(s-t00)*1e-9:8.2f} {stt:8s} {p[0]:7.2f} {p[1]:7.2f} {p[2]:6.2f} {json.dumps(rec.get(s))} | {why[:100]}\n")
np.savez(out + ".npz", t1=rel.t1_ns, t2=rel.t2_ns, err=np.asarray(e), stamps=r.trajectory.stamps_ns, planar=r.trajectory.planar, cov=r.trajectory.covariance)
