"""Method diagnostics the report draws: MCL's particle cloud snapshots from a real run."""

from __future__ import annotations

import numpy as np

from fgloc import api
from fgloc.estimators import MethodOptions
from fgloc.io.mapfile import read_map


def test_mcl_particle_snapshots(tmp_path):
    from fgloc.sim import simulate

    sim = simulate(tmp_path / "straight", world="office", route="straight", seed=3)
    sensor_log = api.load_sensor_log(sim.bag, require=("odom", "scan"))
    options = MethodOptions(initial_pose=tuple(sim.truth["start_pose_map"]), grid=read_map(sim.map_yaml))
    run = api.localize(sensor_log, "mcl", options=options).run
    snapshots = run.diagnostics["particle_snapshots"]
    updates = run.config["filter_updates"]
    assert len(snapshots) == -(-updates // run.diagnostics["snapshot_every"])  # the 1st, 11th, 21st ... update
    stamps = [s["stamp_ns"] for s in snapshots]
    assert stamps == sorted(stamps) and stamps[0] == sensor_log.scans[0].stamp_ns
    for snap in snapshots:
        assert len(snap["x"]) == len(snap["y"]) == len(snap["yaw"]) == len(snap["weight"]) <= 300
        assert snap["particles"] >= len(snap["x"])
    # the last cloud sits around the ground truth at its stamp (the filter tracks on this run)
    last = snapshots[-1]
    i = int(np.searchsorted(sim.groundtruth.stamps_ns, last["stamp_ns"]))
    truth = sim.groundtruth.xy[min(i, len(sim.groundtruth) - 1)]
    assert np.hypot(np.median(last["x"]) - truth[0], np.median(last["y"]) - truth[1]) < 0.3
