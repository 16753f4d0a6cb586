"""What the comparison report shows, computed: the headline (best method and ratios), the
methods' agreement, per-method health and latency, the diagnostics summary, versions, all in
one JSON-ready document (`report_results`, written as results.json). The report
(`fgloc.eval.report`) only draws and prints this document."""

from __future__ import annotations

import importlib
import logging
import math
import platform
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

import numpy as np

import fgloc
from fgloc.eval.agreement import pairwise_agreement
from fgloc.eval.health import Status, method_health
from fgloc.eval.latency import LatencySeries
from fgloc.eval.metrics import TrajectoryEvaluation
from fgloc.eval.relations import RelationsEvaluation
from fgloc.types import Trajectory

__all__ = ["diagnostics_summary", "headline", "report_origin_ns", "report_results", "scan_matches_of", "versions"]

log = logging.getLogger(__name__)


def versions() -> dict[str, str]:
    """Versions of fgloc, Python, numpy and gtsam (if importable)."""
    out = {"fgloc": fgloc.__version__, "python": platform.python_version(), "numpy": np.__version__}
    for name in ("gtsam", "scipy", "matplotlib"):
        try:
            module = importlib.import_module(name)
            version = getattr(module, "__version__", None)
            if version is None:  # gtsam's wheel has no __version__: ask the installed distribution
                from importlib.metadata import PackageNotFoundError, version as dist_version

                try:
                    version = dist_version(name)
                except PackageNotFoundError:
                    version = "unknown"
            out[name] = str(version)
        except Exception:  # noqa: BLE001 - an optional module may fail to import in many ways
            out[name] = "not importable"
    return out


def _json_ready(value: Any) -> Any:
    """NaN / inf -> None, numpy scalars -> Python, recursively (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def headline(evaluations: Mapping[str, Mapping[str, Any]]) -> dict[str, Any] | None:
    """The best method by ATE RMSE and every method's ATE as a multiple of the best one's
    (from the evaluations' to_dict())."""
    ate = {name: d["ate_m"]["rmse"] for name, d in evaluations.items() if d["ate_m"]["rmse"] is not None
           and math.isfinite(d["ate_m"]["rmse"])}
    if not ate:
        return None
    best = min(ate, key=ate.get)
    ratios = {name: (value / ate[best] if ate[best] > 0 else None) for name, value in ate.items() if name != best}
    return {"best": best, "ate_rmse_m": ate[best], "ratio_to_best": ratios}


def scan_matches_of(diagnostics: Mapping[str, Any]) -> dict[str, np.ndarray] | None:
    """The factor graph's scan matches as equal-length arrays (stamp_ns, x, y, yaw, accepted,
    reason, fitness): the diagnostics' own arrays (MapGraph.diagnostics() layout), or under
    `scan_matches` as a list of records or a dict of arrays, the pose as x / y / yaw or as `pose`
    (n x 3); None when the method has none."""
    raw = diagnostics.get("scan_matches")
    if raw is None and {"x", "y", "accepted"} <= set(diagnostics):  # the graph's own layout: arrays at the top
        n = len(diagnostics["x"])
        raw = {k: v for k, v in diagnostics.items() if hasattr(v, "__len__") and not isinstance(v, str) and len(v) == n}
    if raw is None or not len(raw):
        return None
    if isinstance(raw, Mapping):
        cols = {k: np.asarray(v) for k, v in raw.items()}
    else:
        keys = {k for r in raw for k in r}
        cols = {k: np.asarray([r.get(k) for r in raw]) for k in keys}
    if "pose" in cols and "x" not in cols:
        pose = np.asarray(cols.pop("pose"), float).reshape(-1, 3)
        cols["x"], cols["y"], cols["yaw"] = pose[:, 0], pose[:, 1], pose[:, 2]
    if not {"x", "y", "accepted"} <= set(cols):
        log.warning("scan_matches without x / y / accepted: not drawn")
        return None
    if "reason" in cols:
        cols["reason"] = np.asarray(["" if r is None else str(r) for r in cols["reason"]], dtype=object)
    if "stamp_ns" not in cols:
        cols["stamp_ns"] = np.arange(len(cols["x"]), dtype=np.int64) * 10**8
    return cols


def diagnostics_summary(diagnostics: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Per method: how many particle snapshots, scan matches accepted / rejected (by reason)."""
    out: dict[str, Any] = {}
    for name, diag in diagnostics.items():
        summary: dict[str, Any] = {}
        if diag.get("particle_snapshots"):
            summary["particle_snapshots"] = len(diag["particle_snapshots"])
        matches = scan_matches_of(diag)
        if matches is not None:
            ok = np.asarray(matches["accepted"], bool)
            reasons: dict[str, int] = {}
            for r in matches.get("reason", np.full(len(ok), "rejected", dtype=object))[~ok]:
                reasons[str(r) or "unknown"] = reasons.get(str(r) or "unknown", 0) + 1
            summary["scan_matches"] = {"total": int(len(ok)), "accepted": int(ok.sum()), "rejected": int((~ok).sum()),
                                       "rejected_by_reason": reasons}
        if summary:
            out[name] = summary
    return out


def report_origin_ns(groundtruth: Trajectory | None, estimates: Mapping[str, Trajectory]) -> int:
    """Times in the report count from the first ground-truth pose, else the first estimate."""
    starts = [int(t.stamps_ns[0]) for t in estimates.values() if len(t)]
    if groundtruth is not None and len(groundtruth):
        return int(groundtruth.stamps_ns[0])
    return min(starts) if starts else 0


def report_results(
    *,
    title: str,
    groundtruth: Trajectory | None,
    estimates: Mapping[str, Trajectory],
    evaluations: Mapping[str, TrajectoryEvaluation],
    relations: Mapping[str, RelationsEvaluation] | None,
    config: Mapping[str, Any],
    timings: Mapping[str, Mapping[str, Any]] | None,
    diagnostics: Mapping[str, Mapping[str, Any]],
    statuses: Mapping[str, Status],
    latencies: Mapping[str, LatencySeries] | None = None,
) -> dict[str, Any]:
    """The report's document (strict JSON: NaN / inf as null)."""
    origin_ns = report_origin_ns(groundtruth, estimates)
    eval_dicts = {name: ev.to_dict() for name, ev in evaluations.items()}
    agreement = pairwise_agreement(estimates) if len(estimates) > 1 else {}
    doc = {
        "title": title,
        "generated": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "versions": versions(),
        "headline": headline(eval_dicts),
        "config": dict(config),
        "evaluations": eval_dicts,
        "relations": {name: ev.to_dict() for name, ev in (relations or {}).items()},
        "timings": dict(timings or {}),
        "agreement": {a: {b: ag.to_dict() for b, ag in row.items()} for a, row in agreement.items()},
        "estimates": {name: {"poses": len(t), "duration_s": t.duration_s, "path_length_m": t.path_length_m,
                             "covariance": t.covariance is not None}
                      for name, t in estimates.items()},
        "diagnostics": diagnostics_summary(diagnostics),
        "health": {"origin_stamp_ns": origin_ns, "methods": method_health(estimates, statuses, origin_ns)},
    }
    if latencies:
        doc["latency"] = {name: series.to_dict() for name, series in latencies.items()}
    return _json_ready(doc)
