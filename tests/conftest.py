"""Shared fixtures: the data folder (found from the repository root, never the working
directory; a missing folder fails the tests, it does not skip them) and CLI runners."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def data_file(*parts: str) -> Path:
    path = DATA.joinpath(*parts)
    assert path.exists(), f"shared data missing: {path} (tests read ../shared/data from the repository root)"
    return path


@dataclass
class CliResult:
    code: int
    stdout: str
    stderr: str


def run_cli(*args: str | Path, cwd: Path | None = None) -> CliResult:
    """`fgloc ARGS` in a subprocess (the real console entry point)."""
    proc = subprocess.run(
        [sys.executable, "-m", "fgloc.cli.main", *map(str, args)],
        capture_output=True, text=True, cwd=cwd or REPO, timeout=600,
    )
    return CliResult(proc.returncode, proc.stdout, proc.stderr)


def assert_one_line_error(result: CliResult, path: str | Path, *, code: int = 1) -> None:
    """Exit code, a single stderr line naming `path`, and no traceback."""
    assert result.code == code, (result.code, result.stderr)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert str(path) in lines[0] or Path(path).name in lines[0], lines[0]


@pytest.fixture(scope="session")
def office_loop(tmp_path_factory):
    """The demo run, simulated once per session: office world, loop route, seed 0."""
    from fgloc.sim import simulate

    out = tmp_path_factory.mktemp("sim") / "office-loop"
    return simulate(out, world="office", route="loop", seed=0)


# ---------------------------------------------------------------- running in parallel (make test)
# `make test` runs pytest-xdist with two workers, whole modules per worker (--dist loadfile) so a
# module-scoped fixture is computed once, taken in the order below (--no-loadscope-reorder):
# the most expensive modules first, so the two longest never queue behind each other and the
# last modules a worker takes are short ones (longest-first list scheduling). The order is
# estimated from the suite's slowest tests (--durations, idle 2-core machine: the fault suite
# ~95 s of setup, the office map ~90 s, test_graph's dozen 20-25 s runs); a module not listed
# runs after these, in collection order. A stale list only costs balance.
HEAVY_MODULES = (
    "test_graph.py",
    "test_mapping.py",
    "test_faults.py",
    "test_mcl.py",
    "test_ekf_bag1.py",
    "test_drl_agv.py",
    "test_map_base_frame.py",
    "test_time_offset.py",
    "test_cli_frictions.py",
    "test_demo.py",
    "test_calib_lag.py",
)

# Native thread pools an xdist worker pins to one thread: two workers on two cores must not
# each start a pool per core (numpy/scipy's OpenBLAS, MKL, OpenMP in Open3D). GTSAM's wheel is
# built without TBB (libgtsam links no libtbb), so it runs single-threaded regardless.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")


def single_thread_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """`env` (default os.environ) with every THREAD_VARS entry it does not set set to 1."""
    out = dict(os.environ if env is None else env)
    for var in THREAD_VARS:
        out.setdefault(var, "1")
    return out


# -x (--maxfail) under xdist: the controller stops handing out modules after the failure, but a
# worker runs the module it was given to its end. So the controller also writes a stop file the
# workers look for after every test: on it they stop as pytest itself does (session.shouldstop).
STOP_FILE_VAR = "FGLOC_XDIST_STOP_FILE"


def pytest_configure(config):
    # In the xdist controller (-n N), before the workers are spawned: they inherit os.environ.
    if getattr(config.option, "numprocesses", None) and "PYTEST_XDIST_WORKER" not in os.environ:
        os.environ.update(single_thread_env())
        if config.option.maxfail:
            os.environ[STOP_FILE_VAR] = str(Path(tempfile.mkdtemp(prefix="fgloc-xdist-")) / "stop")
            config.stash[_FAILURES] = 0


_FAILURES = pytest.StashKey[int]()


def pytest_unconfigure(config):
    if _FAILURES in config.stash:
        stop = Path(os.environ.pop(STOP_FILE_VAR))
        stop.unlink(missing_ok=True)
        stop.parent.rmdir()


def pytest_runtest_logreport(report):
    """In the controller: count failures (every phase, as pytest does) and, at --maxfail,
    write the stop file."""
    config = _CONFIG.get("config")
    if config is None or _FAILURES not in config.stash or not report.failed:
        return
    config.stash[_FAILURES] += 1
    if config.stash[_FAILURES] >= config.option.maxfail:
        Path(os.environ[STOP_FILE_VAR]).touch()


def pytest_runtest_logfinish(nodeid, location):
    """In a worker: stop after this test when another worker reached --maxfail."""
    stop = os.environ.get(STOP_FILE_VAR)
    session = _CONFIG.get("session")
    if stop and session is not None and "PYTEST_XDIST_WORKER" in os.environ and os.path.exists(stop):
        session.shouldstop = "another worker reached --maxfail"


_CONFIG: dict = {}


def pytest_sessionstart(session):
    _CONFIG["config"], _CONFIG["session"] = session.config, session


def pytest_collection_modifyitems(session, config, items):
    """Modules in HEAVY_MODULES first, in that order; every module's tests stay together and in
    their own order (a stable sort on the module's rank)."""
    rank = {name: i for i, name in enumerate(HEAVY_MODULES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def _cpu_seconds() -> float:
    """CPU seconds of this process plus its finished, waited-for children (CLI subprocesses)."""
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With FGLOC_TEST_CPU=FILE, appends one JSON line per test: its CPU and wall seconds
    (setup + call + teardown, children included) and outcome, so the suite's cost can be
    measured on a loaded machine where wall times lie; each xdist worker appends to
    FILE.<worker id> (FILE.main without xdist)."""
    log = os.environ.get("FGLOC_TEST_CPU")
    if not log:
        yield
        return
    cpu0, wall0 = _cpu_seconds(), time.perf_counter()
    yield
    reports = [getattr(item, f"_fgloc_{when}", None) for when in ("setup", "call", "teardown")]
    failed = any(r is not None and r.failed for r in reports)
    row = {"test": item.nodeid, "cpu_s": round(_cpu_seconds() - cpu0, 3),
           "wall_s": round(time.perf_counter() - wall0, 3), "failed": failed}
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(f"{log}.{worker}", "a", encoding="utf-8") as fh:
        fh.write(json.dumps(row) + "\n")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    if os.environ.get("FGLOC_TEST_CPU"):
        setattr(item, f"_fgloc_{call.when}", outcome.get_result())
