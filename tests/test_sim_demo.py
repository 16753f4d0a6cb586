"""The demo run (`fgloc simulate OUT --world office --route loop --seed 0`) stays fast."""

from __future__ import annotations

import time

import numpy as np

from fgloc.sim import simulate


def test_demo_simulation_is_fast_and_complete(tmp_path):
    # CPU seconds, not wall: under `make test` the other worker (or other users) share the cores
    start = time.process_time()
    res = simulate(tmp_path / "demo", world="office", route="loop", seed=0)
    cpu = time.process_time() - start
    assert cpu < 40.0, f"demo simulation took {cpu:.1f} CPU s"  # measured ~6.5 s on the 2-core box
    duration = res.groundtruth.duration_s
    assert 140.0 < duration < 240.0
    assert abs(len(res.scans) - duration * 10) <= 2
    assert abs(len(res.imu) - duration * 100) <= 2 and abs(len(res.odom) - duration * 20) <= 2
    # each scan sees the walls: most beams are returns
    valid = np.mean([np.isfinite(s.ranges).mean() for s in res.scans])
    assert 0.9 < valid < 0.975
