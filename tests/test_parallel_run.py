"""How `make test` runs the suite in parallel (tests/conftest.py): xdist workers pin the native
thread pools to one thread and GTSAM still works so pinned; the heaviest modules are taken
first and every module's tests stay together."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import conftest

# In a child: OpenBLAS's thread count (numpy's bundled library) and a two-pose GTSAM problem.
CHILD = r"""
import ctypes, glob, os
import numpy as np
lib = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "libscipy_openblas*.so"))[0]
blas = ctypes.CDLL(lib)
get = getattr(blas, "scipy_openblas_get_num_threads64_", None) or blas.scipy_openblas_get_num_threads
import gtsam
graph = gtsam.NonlinearFactorGraph()
noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1, 0.1, 0.05]))
graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(0, 0, 0), noise))
graph.add(gtsam.BetweenFactorPose2(0, 1, gtsam.Pose2(1.0, 0.5, 0.3), noise))
init = gtsam.Values()
init.insert(0, gtsam.Pose2(0.2, -0.1, 0.1))
init.insert(1, gtsam.Pose2(0.5, 0.9, -0.2))
x = gtsam.LevenbergMarquardtOptimizer(graph, init).optimize().atPose2(1)
print(get(), x.x(), x.y(), x.theta())
"""


def _openblas_threads_here() -> int:
    import ctypes
    import glob

    import numpy as np

    lib = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "libscipy_openblas*.so"))[0]
    blas = ctypes.CDLL(lib)
    get = getattr(blas, "scipy_openblas_get_num_threads64_", None) or blas.scipy_openblas_get_num_threads
    return int(get())


def test_single_thread_env_pins_openblas_and_gtsam_still_solves():
    env = conftest.single_thread_env({k: v for k, v in os.environ.items() if k not in conftest.THREAD_VARS})
    assert all(env[var] == "1" for var in conftest.THREAD_VARS)
    done = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    threads, x, y, theta = done.stdout.split()
    assert int(threads) == 1
    assert abs(float(x) - 1.0) < 1e-6 and abs(float(y) - 0.5) < 1e-6 and abs(float(theta) - 0.3) < 1e-6
    # a value the caller set is kept
    assert conftest.single_thread_env({"OMP_NUM_THREADS": "3"})["OMP_NUM_THREADS"] == "3"


def test_an_xdist_worker_runs_openblas_single_threaded():
    """Under `make test` (xdist) this worker inherited the pinned environment: one OpenBLAS
    thread; run without xdist, OpenBLAS has what the shell asked for (default: one per core)."""
    if "PYTEST_XDIST_WORKER" in os.environ:
        assert all(os.environ.get(var) == "1" for var in conftest.THREAD_VARS)
        assert _openblas_threads_here() == 1
    else:
        cores = len(os.sched_getaffinity(0))
        assert _openblas_threads_here() == min(int(os.environ.get("OPENBLAS_NUM_THREADS", cores)), cores)


def test_heavy_modules_first_and_each_module_kept_together():
    tests = Path(conftest.__file__).parent
    assert all((tests / name).is_file() for name in conftest.HEAVY_MODULES)  # a renamed module is caught
    names = ["test_a.py", "test_a.py", conftest.HEAVY_MODULES[1], "test_b.py", conftest.HEAVY_MODULES[0],
             conftest.HEAVY_MODULES[1], "test_a.py"]
    items = [SimpleNamespace(path=tests / name, n=i) for i, name in enumerate(names)]
    conftest.pytest_collection_modifyitems(None, None, items)
    assert [item.n for item in items] == [4, 2, 5, 0, 1, 3, 6]
