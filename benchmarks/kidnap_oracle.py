"""When could a kidnapped robot be told where it is, in principle? An oracle bound per trial.

    benchmarks/kidnap_oracle.py --world warehouse --seeds 100-139 [--fg] [--max-points 0] [--json OUT]

For one randomised kidnapping trial (scripts/faults.py `kidnap_trial`, the same simulated run):
the scans after the set-down, the true trajectory, and every pose the map makes a look-alike of
the truth. A look-alike is a rigid copy of the whole true path elsewhere on the map (the robot
driving the same motion from another start): candidate starts come from a whole-map scan search
(fgloc.match.search.GlobalSearch, a finer lattice than fg's) on the scans of the first seconds,
each refined by scan matching and carried back to the set-down moment by the true relative
motion. Each hypothesis (the truth and every look-alike) is scored with fg's own scan likelihood
(`scan_log_likelihood`, recovery.sigma_m / p_rand / p_through), on the scans fg counts as
evidence (returns moved >= 2 sigma_m since the last counted one, by the true motion), and is
given its best fixed offset of the start pose (a generalised likelihood ratio: a grid of
+-9 cm and +-0.9 deg, then a finer one around the best, so a look-alike is not beaten by the
inaccuracy of its proposal). The oracle time is the first evidence scan at which the truth leads
every look-alike by recovery.ratio: no method using this likelihood and this test, given perfect
odometry and every candidate, can take the true pose earlier.

Per-beam evidence is not independent and odometry is not perfect, so a real method is slower;
the bound says whether a trial is (a) physically ambiguous for longer than 15 s or (b) could be
told in time (then fg's slowness is an algorithmic loss). `--fg` also runs fg on the trial and
prints its recovery time; `--max-points 200` thins the scans as fg's likelihood does
(match.max_points; 0: every beam).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fgloc.types import interpolate_poses, planar_from_matrix, wrap_angle  # noqa: E402

NS = 1_000_000_000
PREFILTER, PREFILTER_SCANS = 4.0, 4  # log-likelihood lead of the truth over the first evidence scans that rules a copy out


def _compose(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2])])


def _between(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    d = np.asarray(b[:2]) - np.asarray(a[:2])
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap_angle(b[2] - a[2])])


def _offsets(step_m: float, step_deg: float, n: int, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(n^3 x 3) start-pose offsets (body frame of the start): a cube of n steps a side around `centre`."""
    k = np.arange(n) - (n - 1) / 2
    dx, dy, dt = np.meshgrid(k * step_m, k * step_m, np.radians(k * step_deg), indexing="ij")
    return np.stack([dx.ravel(), dy.ravel(), dt.ravel()], axis=1) + np.asarray(centre)


class PathScorer:
    """Rigid copies of a true path scored by fg's scan likelihood (module docstring): `truth`
    (k x 3 poses at the scans), `t_s` (k scan times, s), `pts` / `origins` (each scan's returns
    and beam origin in base_link), `rec` (fg's recovery config: sigma_m, p_rand, p_through, ratio)."""

    def __init__(self, field, rec, truth: np.ndarray, t_s: np.ndarray, pts: list, origins: list) -> None:
        self.field, self.rec = field, rec
        self.truth, self.t_s = np.asarray(truth, float), np.asarray(t_s, float)
        self.pts, self.origins = pts, origins
        self.evidence = self._evidence_scans()

    def _evidence_scans(self) -> list[int]:
        """Indices of the scans fg would count as new evidence (MapGraph._new_evidence, true motion)."""
        out, last = [], None
        for k, p in enumerate(self.truth):
            if last is not None:
                d = _between(self.truth[last], p)
                mean_r = float(np.mean(np.linalg.norm(self.pts[k] - self.origins[k], axis=1))) if len(self.pts[k]) else 0.0
                if math.hypot(d[0], d[1]) + abs(d[2]) * mean_r < 2.0 * self.rec.sigma_m:
                    continue
            out.append(k)
            last = k
        return out

    def _score_rows(self, start: np.ndarray, offsets: np.ndarray, idx: list[int]) -> np.ndarray:
        """(len(idx) x len(offsets)) mean log-likelihood per beam of each evidence scan at the
        rigid copy of the true path starting at start (+) each offset. The see-through term is
        taken at the unperturbed copy (it changes little over a few centimetres)."""
        r = self.rec
        out = np.empty((len(idx), len(offsets)))
        starts = np.array([_compose(start, o) for o in offsets])
        for row, k in enumerate(idx):
            rel = _between(self.truth[0], self.truth[k])
            pts = self.pts[k]
            c0 = _compose(start, rel)
            cc, ss = math.cos(c0[2]), math.sin(c0[2])
            R0 = np.array([[cc, -ss], [ss, cc]])
            through = self.field.see_through(R0 @ self.origins[k] + c0[:2], pts @ R0.T + c0[:2])
            poses = np.array([_compose(s, rel) for s in starts])  # m x 3
            c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
            wx = c[:, None] * pts[None, :, 0] - s[:, None] * pts[None, :, 1] + poses[:, :1]
            wy = s[:, None] * pts[None, :, 0] + c[:, None] * pts[None, :, 1] + poses[:, 1:2]
            d = self.field.distance(np.stack([wx.ravel(), wy.ravel()], axis=1)).reshape(len(poses), len(pts))
            like = (1 - r.p_rand) * np.exp(-0.5 * (d / r.sigma_m) ** 2) + r.p_rand
            like = np.where(through[None, :], r.p_through, like)
            out[row] = np.log(like).mean(axis=1)
        return out

    def cumulative(self, start: np.ndarray, idx: list[int]) -> np.ndarray:
        """The best (over a fixed start offset) summed log-likelihood after each evidence scan."""
        coarse = _offsets(0.03, 0.3, 5)
        rows = self._score_rows(start, coarse, idx)
        best = coarse[int(np.argmax(rows.sum(axis=0)))]
        fine = _offsets(0.01, 0.1, 5, best)
        rows2 = self._score_rows(start, fine, idx)
        return np.maximum(np.cumsum(rows, axis=0).max(axis=1), np.cumsum(rows2, axis=0).max(axis=1))

    def leads(self, cands: list, idx: list[int]) -> list[np.ndarray]:
        """The truth's lead over each copy (starts at the first scan) after each evidence scan of
        `idx`. The copies are followed scan by scan on the coarse offset grid; one the truth
        leads by PREFILTER even at its best offset is beaten for good (its lead is +inf after);
        the others get the finer offsets too."""
        truth = self.cumulative(self.truth[0], idx)
        coarse = _offsets(0.03, 0.3, 5)
        head = np.cumsum(self._score_rows(self.truth[0], coarse, idx), axis=0).max(axis=1)
        out = {i: np.full(len(idx), np.inf) for i in range(len(cands))}
        sums = {i: np.zeros(len(coarse)) for i in range(len(cands))}
        for j0 in range(0, len(idx), PREFILTER_SCANS):
            part = idx[j0:j0 + PREFILTER_SCANS]
            for i in list(sums):
                cum = np.cumsum(self._score_rows(cands[i], coarse, part), axis=0) + sums[i]
                sums[i] = cum[-1]
                out[i][j0:j0 + len(part)] = head[j0:j0 + len(part)] - cum.max(axis=1)
                if out[i][j0 + len(part) - 1] >= PREFILTER:
                    del sums[i]
        return [truth - self.cumulative(c, idx) if i in sums else out[i] for i, c in enumerate(cands)]

    def oracle_time(self, leads: list[np.ndarray], idx: list[int]) -> float | None:
        """The first evidence scan time (s) at which the truth leads every copy by rec.ratio."""
        if not leads:
            return float(self.t_s[idx[0]]) if idx else None
        hit = np.flatnonzero(np.min(np.stack(leads), axis=0) >= self.rec.ratio)
        return float(self.t_s[idx[hit[0]]]) if len(hit) else None


class Oracle(PathScorer):
    """One randomised kidnap trial (scripts/faults.py kidnap_trial): its scans after the set-down,
    the true path, and its look-alikes on the world's map."""

    def __init__(self, world: str, seed: int, *, max_points: int = 0, search_s: float = 2.0) -> None:
        from fgloc.estimators import method_module
        from fgloc.estimators.graph.mapbased import MapGraph
        from fgloc.match import scan_points_in_base
        from fgloc.sim import simulate_records
        from fgloc.sim.faults import kidnap_trial_run
        from fgloc.sim.world import get_world, world_map

        self.world, self.seed, self.search_s = world, seed, search_s
        base = simulate_records(world=world, route="loop", seed=seed)
        self.sim = sim = kidnap_trial_run(base, seed)
        self.grid = world_map(get_world(world))
        cfg = method_module("fg").load_config(None).graph
        self.graph = MapGraph(self.grid, dict(sim.extrinsics), cfg, initial_pose=sim.truth["start_pose_map"], mode="online")
        down_ns = int(sim.groundtruth.stamps_ns[0]) + int(round(sim.truth["faults"][-1]["end_s"] * NS))
        scans = [s for s in sim.scans if s.stamp_ns >= down_ns]
        stamps = np.array([s.stamp_ns for s in scans], dtype=np.int64)
        truth = np.array([planar_from_matrix(T) for T in interpolate_poses(sim.groundtruth.stamps_ns, sim.groundtruth.poses, stamps)])
        pts, origins, self.full = [], [], []
        for s in scans:
            ext = sim.extrinsics.get(s.frame_id, np.eye(4)) if s.frame_id else np.eye(4)
            pts.append(scan_points_in_base(s, ext, max_points=max_points or None))
            self.full.append(scan_points_in_base(s, ext, max_points=cfg.match.max_points))  # what fg's searches see
            origins.append(ext[:2, 3])
        super().__init__(self.graph.field, cfg.recovery, truth, (stamps - down_ns) / NS, pts, origins)

    def lookalikes(self, top: int = 40) -> list[np.ndarray]:
        """Start poses (at the set-down) of the rigid copies of the true path that fit the first
        scans: a whole-map search on a scan every second of the first `search_s` s, each best pose
        refined by fg's own proposal refinement and carried back by the true motion."""
        from fgloc.match.search import GlobalSearch

        g = GlobalSearch(self.field, yaw_step_rad=math.radians(2.5), max_positions=8000)
        starts: list[np.ndarray] = []
        picks = sorted({int(np.searchsorted(self.t_s, t)) for t in np.arange(0.0, self.search_s + 1e-9, 1.0)})
        for k in picks:
            if k >= len(self.pts):
                continue
            pts, origin = self.full[k], self.origins[k]
            for seed in g.search(pts, top, separation_m=0.7):
                found = self.graph._refine(pts, origin, seed, 2 * g.step_m, 0.05, math.radians(4.0))
                if found is None:
                    continue
                start = _compose(found, _between(self.truth[k], self.truth[0]))  # carried back to the set-down
                if not any(_close(start, q) for q in starts):
                    starts.append(start)
        return starts

    def run(self, horizon_s: float = 20.0) -> dict:
        idx = [k for k in self.evidence if self.t_s[k] <= horizon_s]
        cands = [c for c in self.lookalikes() if not _near_truth(c, self.truth[0])]
        leads = self.leads(cands, idx)
        per = list(zip(cands, leads))
        t = self.t_s[idx]
        worst = np.min(np.stack(leads), axis=0) if leads else np.full(len(idx), np.inf)  # over the closest look-alike
        at15 = worst[t <= 15.0]
        j15 = max(0, int(np.searchsorted(t, 15.0, side="right")) - 1)
        rivals = sorted(per, key=lambda p: float(p[1][j15]))[:3]
        return {"world": self.world, "seed": self.seed, "oracle_s": self.oracle_time(leads, idx), "lookalikes": len(cands),
                "evidence_scans": len(idx), "lead_at_15s": float(at15[-1]) if len(at15) else None,
                "set_down": [round(float(v), 2) for v in self.truth[0]],
                "closest": [{"start": [round(float(v), 2) for v in p[0]],
                             "from_truth_m": round(float(np.hypot(*(p[0][:2] - self.truth[0][:2]))), 2),
                             "turn_deg": round(math.degrees(wrap_angle(p[0][2] - self.truth[0][2])), 1),
                             "lead_at_15s": round(float(p[1][j15]), 3),
                             "beaten_s": _first(t, p[1], self.rec.ratio)} for p in rivals]}



def _first(t, lead, ratio):
    hit = np.flatnonzero(lead >= ratio)
    return round(float(t[hit[0]]), 2) if len(hit) else None


def _close(a, b, m: float = 0.3, deg: float = 5.0) -> bool:
    return math.hypot(a[0] - b[0], a[1] - b[1]) <= m and abs(wrap_angle(a[2] - b[2])) <= math.radians(deg)


def _near_truth(c, truth) -> bool:
    """A copy within fg's success radius of the truth is the truth (recovered means < 0.10 m;
    the hypothesis set merges poses within 0.5 m / 10 deg)."""
    return _close(c, truth, 0.5, 10.0)


def fg_recovery(world: str, seed: int) -> dict:
    sys.path.insert(0, str(REPO / "scripts"))
    from faults import kidnap_trial

    s = kidnap_trial((world, "loop", seed, "fg", {}, True))
    return {"fg_recovery_s": s["recovery_s"], "confident_wrong": s["confident_wrong"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="warehouse")
    ap.add_argument("--seeds", default="100-109", help="e.g. 100-109,131")
    ap.add_argument("--max-points", type=int, default=0, help="beams per scan in the likelihood (0: all; fg uses match.max_points)")
    ap.add_argument("--horizon-s", type=float, default=20.0)
    ap.add_argument("--fg", action="store_true", help="also run fg on each trial")
    ap.add_argument("--json", type=Path, help="append one JSON line per trial")
    a = ap.parse_args(argv)
    logging.disable(logging.WARNING)
    seeds = []
    for part in a.seeds.split(","):
        lo, _, hi = part.partition("-")
        seeds += [s for s in range(int(lo), int(hi or lo) + 1) if s not in seeds]
    for seed in seeds:
        t = time.time()
        out = Oracle(a.world, seed, max_points=a.max_points).run(a.horizon_s)
        out["max_points"] = a.max_points
        out["wall_s"] = round(time.time() - t, 1)
        if a.fg:
            out.update(fg_recovery(a.world, seed))
        print(json.dumps(out), flush=True)
        if a.json:
            with a.json.open("a") as f:
                f.write(json.dumps(out) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
