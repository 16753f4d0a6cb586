"""Shared fixtures: the data folder (found from the repository root, never the working
directory; a missing folder fails the tests, it does not skip them) and CLI runners."""

from __future__ import annotations

import subprocess
import sys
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
