"""TUM and EST.cov.csv: stamps round-trip to the nanosecond at 1e9 s, covariance beside."""

from __future__ import annotations

import numpy as np
import pytest

from fgloc.errors import TrajectoryError
from fgloc.io.tum import format_stamp, parse_stamp, read_tum, write_tum
from fgloc.types import Trajectory


def test_stamps_are_exact_integers():
    assert parse_stamp("976052857.337530017") == 976052857337530017
    assert parse_stamp("1.5e9") == 1_500_000_000 * 10**9
    assert parse_stamp("-0.5") == -500_000_000
    assert format_stamp(976052857337530017) == "976052857.337530017"
    assert format_stamp(-500_000_000) == "-0.500000000"
    # float64 would lose these: 1e9 s + 1 ns
    assert parse_stamp(format_stamp(1_000_000_000_000_000_001)) == 1_000_000_000_000_000_001


def test_round_trip_with_covariance(tmp_path):
    rng = np.random.default_rng(0)
    stamps = 1_700_000_000 * 10**9 + np.cumsum(rng.integers(1, 10**8, 50))
    traj = Trajectory.from_planar(stamps, rng.normal(size=(50, 3)), covariance=np.tile(np.diag(rng.random(6)), (50, 1, 1)))
    write_tum(traj, tmp_path / "est.tum")
    assert (tmp_path / "est.cov.csv").is_file()
    back = read_tum(tmp_path / "est.tum")
    assert np.array_equal(back.stamps_ns, stamps)
    assert np.abs(back.poses - traj.poses).max() < 1e-8
    assert np.abs(back.covariance - traj.covariance).max() < 1e-8 * traj.covariance.max()


def test_sorts_and_drops_duplicates(tmp_path):
    path = tmp_path / "t.tum"
    path.write_text("# comment\n2.0 1 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n2.0 5 0 0 0 0 0 1\n")
    traj = read_tum(path)
    assert traj.stamps_ns.tolist() == [10**9, 2 * 10**9]
    assert traj.positions[1, 0] == 1.0  # the first row with a duplicate stamp is kept


@pytest.mark.parametrize(
    "text, message",
    [
        ("1.0 0 0 0 0 0 0\n", "line 1: expected 8 fields"),
        ("1.0 0 0 nan 0 0 0 1\n", "line 1: pose holds NaN"),
        ("x 0 0 0 0 0 0 1\n", "line 1: not a time stamp"),
        ("1.0 0 0 0 0 0 0 0\n", "quaternion is zero"),
        ("# only a comment\n", "no poses"),
    ],
)
def test_malformed_files_name_the_line(tmp_path, text, message):
    path = tmp_path / "bad.tum"
    path.write_text(text)
    with pytest.raises(TrajectoryError, match=message) as err:
        read_tum(path)
    assert str(path) in str(err.value)


def test_a_stale_covariance_file_is_removed(tmp_path):
    stamps = np.arange(3) * 10**9
    with_cov = Trajectory.from_planar(stamps, np.zeros((3, 3)), covariance=np.tile(np.eye(6), (3, 1, 1)))
    write_tum(with_cov, tmp_path / "est.tum")
    write_tum(Trajectory.from_planar(stamps[:2], np.zeros((2, 3))), tmp_path / "est.tum")
    assert not (tmp_path / "est.cov.csv").exists()
    assert read_tum(tmp_path / "est.tum").covariance is None
