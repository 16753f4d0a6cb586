"""The kidnap oracle's scoring (benchmarks/kidnap_oracle.py PathScorer) on fabricated rooms: a
rigid copy of the true path that the room's symmetry makes a look-alike is never beaten, one that
an asymmetric feature tells apart is, and a copy a centimetre off the truth is not beaten (each
copy gets its best fixed start offset). No bag, no simulator run."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from kidnap_oracle import PathScorer  # noqa: E402

from fgloc.estimators.graph.config import RecoveryConfig  # noqa: E402
from fgloc.maps.field import DistanceField  # noqa: E402
from fgloc.maps.grid import OccupancyGrid  # noqa: E402

RES = 0.05
W, H = 10.0, 4.0  # room, metres


def room(pillar: bool) -> OccupancyGrid:
    data = np.zeros((int(H / RES) + 2, int(W / RES) + 2), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    if pillar:  # a 0.4 m pillar near the room's right end, off the centre line: breaks the 180-degree symmetry
        data[int(2.8 / RES):int(3.2 / RES), int(8.6 / RES):int(9.0 / RES)] = 100
    return OccupancyGrid(data, RES, (-RES, -RES, 0.0))


def scan(grid: OccupancyGrid, pose, beams: int = 360, max_m: float = 12.0) -> np.ndarray:
    """Returns (base_link) of a noise-free lidar at `pose`: each beam marched to the first occupied cell."""
    occ = grid.occupied
    ang = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    r = np.arange(0.02, max_m, 0.01)
    wx = pose[0] + np.cos(pose[2] + ang)[:, None] * r[None, :]
    wy = pose[1] + np.sin(pose[2] + ang)[:, None] * r[None, :]
    rc = grid.world_to_cell(np.stack([wx.ravel(), wy.ravel()], axis=1))
    ok = grid.inside(rc)
    hit = np.zeros(len(rc), dtype=bool)
    hit[ok] = occ[rc[ok, 0], rc[ok, 1]]
    hit = hit.reshape(beams, len(r))
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
    keep = first >= 0
    rr = r[first[keep]]
    return np.stack([rr * np.cos(ang[keep]), rr * np.sin(ang[keep])], axis=1)


def drive(grid: OccupancyGrid) -> PathScorer:
    """The robot drives 5 m along the room's centre line towards its right end, 0.1 m a scan."""
    truth = np.array([[2.0 + 0.1 * k, 2.0, 0.0] for k in range(51)])
    pts = [scan(grid, p) for p in truth]
    return PathScorer(DistanceField(grid, max_distance_m=2.0), RecoveryConfig(), truth, 0.5 * np.arange(len(truth)),
                      pts, [np.zeros(2)] * len(truth))


def mirror(p) -> np.ndarray:
    """The pose the room's 180-degree turn about its centre maps `p` to."""
    return np.array([W - p[0], H - p[1], p[2] + math.pi])


def test_a_symmetric_rooms_mirrored_path_is_never_beaten():
    s = drive(room(pillar=False))
    idx = s.evidence
    assert len(idx) >= 20  # 0.1 m a scan: half the scans are new evidence (2 sigma_m = 0.2 m)
    (lead,) = s.leads([mirror(s.truth[0])], idx)
    assert np.abs(lead).max() < 0.2  # the two paths see the same room
    assert s.oracle_time([lead], idx) is None


def test_an_asymmetric_feature_tells_the_mirrored_path_apart():
    s = drive(room(pillar=True))
    idx = s.evidence
    lead_far, lead_mirror = s.leads([np.array([6.0, 2.0, math.pi]), mirror(s.truth[0])], idx)
    assert lead_far[3] >= 3 * s.rec.ratio  # a copy that sees the walls at other distances is beaten within a few scans
    assert lead_mirror[-1] >= s.rec.ratio  # the pillar: the truth sees it, the mirrored copy does not
    t = s.oracle_time([lead_far, lead_mirror], idx)
    assert t is not None and t <= s.t_s[idx[-1]]


def test_a_copy_a_centimetre_off_is_not_beaten():
    s = drive(room(pillar=True))
    (lead,) = s.leads([s.truth[0] + np.array([0.01, -0.01, math.radians(0.1)])], s.evidence)
    assert lead.max() < s.rec.ratio
