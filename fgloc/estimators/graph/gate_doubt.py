"""The doubt a well-fitting map match beyond the innovation gate raises.

The gate (graph/tracker.py) rejects a match that disagrees with the prediction beyond
match.gate_chi2. That protects the graph from a wrong local minimum, but when the pose itself has
drifted (carried by lidar and wheel odometry across a stretch the map does not cover, where
nothing corrected it) the correct match is the one beyond the gate, and a tracker that keeps
rejecting it keeps the drift. The gate cannot tell the two apart; the scan likelihood the
hypothesis set uses can, accumulated over the drive. So such a match does not move the pose: it
raises a doubt and enters the hypothesis set as a candidate at the matched pose, and the
supervisor's likelihood-ratio rule decides (graph/supervisor.py).

    why = fits_beyond_gate(outcome, score, floor)   # "" or the doubt in words
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from fgloc.estimators.graph.hypotheses import near

__all__ = ["fits_beyond_gate"]


def fits_beyond_gate(outcome, score: Callable[[np.ndarray], float], floor: float) -> str:
    """Why the tracked pose is in doubt because of this scan's map match ("" if it is not): the
    tracker rejected the match by the gate (outcome.reason "gate"), the matched pose is a pose of
    its own (not one hypothesis with the tracked pose, hypotheses.near), it fits the scan at all
    (its mean log-likelihood per beam `score(pose)` at least `floor`) and better than the
    tracked pose does."""
    if outcome is None or outcome.reason != "gate" or near(outcome.match_pose, outcome.pose):
        return ""
    s_match = score(outcome.match_pose)
    if not (s_match >= floor and s_match > score(outcome.pose)):
        return ""
    d = math.hypot(outcome.match_pose[0] - outcome.pose[0], outcome.match_pose[1] - outcome.pose[1])
    return f"a map match {d:.2f} m away fits better, beyond the gate (chi2 {outcome.chi2:.0f})"
