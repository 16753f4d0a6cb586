"""How fast a run from a global start settles, against the ground truth (benchmarks/graph.py
--global-start and benchmarks/redesign_check.py global use it)."""

from __future__ import annotations

import numpy as np

from fgloc.types import interpolate_poses, planar_from_matrix


def settling(tr, groundtruth, diagnostics: dict, limit_m: float = 0.10):
    """(position errors, seconds from the first pose, the time from which every error stays below
    limit_m (inf: never), the hand-over time of the graph to its first candidate (inf: none))."""
    truth = planar_from_matrix(interpolate_poses(groundtruth.stamps_ns, groundtruth.poses, tr.stamps_ns))
    err = np.hypot(*(tr.planar[:, :2] - truth[:, :2]).T)
    t = (tr.stamps_ns - tr.stamps_ns[0]) * 1e-9
    bad = np.nonzero(err >= limit_m)[0]
    t_ok = 0.0 if not len(bad) else (float(t[bad[-1] + 1]) if bad[-1] + 1 < len(t) else np.inf)
    conv = diagnostics["converged_stamp_ns"]
    t_hand = (conv[0] - tr.stamps_ns[0]) * 1e-9 if len(conv) else np.inf
    return err, t, t_ok, t_hand
