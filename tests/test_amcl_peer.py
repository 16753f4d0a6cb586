"""benchmarks/amcl_peer.py: the map handed to the `amcl` peer (optional extra `peers`) and a peer
run that tracks a short simulated drive."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from fgloc.maps.grid import OccupancyGrid

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import amcl_peer  # noqa: E402


def test_grid_rows_keep_row_zero_lowest_y_and_map_values():
    data = np.array([[0, 100, -1], [10, 90, 50]], dtype=np.int8)  # row 0 = lowest y
    rows = amcl_peer.grid_rows(OccupancyGrid(data, 0.1))
    assert rows == [[0, 100, -1], [0, 100, -1]]  # free <= 19.6 %, occupied >= 65 %, else unknown


@pytest.mark.skipif(importlib.util.find_spec("amcl") is None, reason="the `amcl` peer is not installed")
def test_peer_tracks_a_straight_drive(tmp_path):
    from fgloc import api
    from fgloc.eval import evaluate_trajectory
    from fgloc.io.mapfile import read_map
    from fgloc.sim import simulate

    sim = simulate(tmp_path / "run", world="office", route="straight", seed=3)
    log = api.load_sensor_log(sim.bag, require=("odom", "scan"))
    traj, ms = amcl_peer.run_peer(log, read_map(sim.map_yaml), tuple(sim.truth["start_pose_map"]),
                                  update_min_d=0.25, update_min_a=0.2, alpha_slow=0.0, alpha_fast=0.0)
    assert len(traj) == len(log.scans) and len(ms) > 5
    assert evaluate_trajectory(sim.groundtruth, traj).ate.rmse < 0.3
