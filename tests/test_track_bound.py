"""benchmarks/track_bound.py: the Fisher information of a scan's ranges about the pose, on
geometry whose answer is known in closed form."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from track_bound import scan_information  # noqa: E402

from fgloc.sim.config import LidarConfig  # noqa: E402


def _square(half: float) -> np.ndarray:
    c = [(-half, -half), (half, -half), (half, half), (-half, half)]
    return np.array([[*c[i], *c[(i + 1) % 4]] for i in range(4)], float)


def test_square_room_centre_is_isotropic_and_matches_the_closed_form():
    """At the centre of a square room, no dropouts and a constant range sigma s: a beam at angle
    a to its wall's normal n has dr/dp = -n / cos a, so the trace of the position block is the
    sum over beams of 1 / (s cos a)^2, and by symmetry the x and y blocks are equal."""
    lidar = LidarConfig(noise_const_m=0.01, noise_rel=0.0, dropout=0.0, beams=720)
    seg = _square(2.0)
    angles = -np.pi + 2 * np.pi / lidar.beams * np.arange(lidar.beams)
    info = scan_information(np.zeros(3), (0.0, 0.0, 0.0), angles, seg, np.ones(len(seg), bool), np.zeros((0, 3)), lidar)
    assert info[0, 0] == pytest.approx(info[1, 1], rel=1e-6)
    assert abs(info[0, 1]) < 1e-6 * info[0, 0]
    a = (angles + np.pi / 4) % (np.pi / 2) - np.pi / 4  # each beam's bearing to the normal of the wall it hits
    assert info[0, 0] + info[1, 1] == pytest.approx(np.sum(1.0 / np.cos(a) ** 2) / 0.01**2, rel=1e-6)


def test_corridor_leaves_the_along_direction_without_information():
    """Two parallel walls and no end walls within range: no information along them, across
    them the same as the closed form; a mapped=False wall counts nothing."""
    lidar = LidarConfig(noise_const_m=0.005, noise_rel=0.0, dropout=0.1, beams=400)
    seg = np.array([[-100.0, -1.0, 100.0, -1.0], [-100.0, 1.0, 100.0, 1.0]])
    angles = -np.pi + 2 * np.pi / lidar.beams * np.arange(lidar.beams)
    info = scan_information(np.array([0.0, 0.3, 0.2]), (0.05, 0.0, np.pi), angles, seg, np.ones(2, bool), np.zeros((0, 3)), lidar)
    assert abs(info[0, 0]) < 1e-9 * info[1, 1]
    assert info[1, 1] > 0.5 * 0.9 * lidar.beams / 0.005**2  # every beam that hits (within 12 m) fixes y, most by more than 1 / s^2
    one = scan_information(np.array([0.0, 0.3, 0.2]), (0.05, 0.0, np.pi), angles, seg, np.array([True, False]), np.zeros((0, 3)), lidar)
    assert one[1, 1] < 0.6 * info[1, 1]
