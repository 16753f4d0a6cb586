"""TUM trajectories (`stamp x y z qx qy qz qw`) and the `EST.cov.csv` covariance files.

Stamps are decimal seconds in the text and integer nanoseconds in memory: they are parsed and
printed as decimal strings, never rounded through float64 (which cannot hold ns at 1e9 s).
"""

from __future__ import annotations

import hashlib
import logging
import math
import sys
from array import array
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Iterator

import numpy as np

from fgloc.errors import TrajectoryError
from fgloc.io.atomic import atomic_path, atomic_remove
from fgloc.types import Trajectory, quat_from_matrix, rotation_from_quat

__all__ = [
    "cov_path_for",
    "data_lines",
    "format_stamp",
    "parse_stamp",
    "read_covariance",
    "read_tum",
    "tum_text",
    "write_covariance",
    "write_tum",
]

log = logging.getLogger(__name__)

MAX_STAMP_S = 9_000_000_000  # int64 nanoseconds end at 9.22e9 s (year 2262)
MAX_POSITION_M = 1e7  # a position beyond 10 000 km is no robot's: a corrupt or hostile value
MAX_TEXT_BYTES = 512_000_000  # a TUM, covariance or relations file larger than this is refused


def parse_stamp(text: str) -> int:
    """Decimal seconds ('976052857.337012', '1.5e9') to integer nanoseconds, exactly."""
    try:
        value = Decimal(text)
    except InvalidOperation as err:
        raise ValueError(f"not a time stamp: {text!r}") from err
    if not value.is_finite():
        raise ValueError(f"not a finite time stamp: {text!r}")
    if value.adjusted() > 9 or abs(value) >= MAX_STAMP_S:  # checked before scaling: '1e999999999'
        raise ValueError(f"time stamp out of range (|t| < {MAX_STAMP_S} s): {text[:40]!r}")
    return int((value * 1_000_000_000).to_integral_value())


def format_stamp(stamp_ns: int) -> str:
    """Integer nanoseconds to decimal seconds with 9 decimals ('-0.5' stays '-0.500000000')."""
    stamp_ns = int(stamp_ns)
    sign = "-" if stamp_ns < 0 else ""
    sec, ns = divmod(abs(stamp_ns), 1_000_000_000)
    return f"{sign}{sec}.{ns:09d}"


def data_lines(path: Path) -> list[tuple[int, list[str]]]:
    """(line number, fields) of the non-empty, non-comment lines of a text file (commas count
    as spaces); TrajectoryError naming the file when it cannot be read."""
    try:
        if path.stat().st_size > MAX_TEXT_BYTES:
            raise TrajectoryError(f"file is over {MAX_TEXT_BYTES} bytes", path)
        text = path.read_text()
    except FileNotFoundError as err:
        raise TrajectoryError("file not found", path) from err
    except (OSError, UnicodeDecodeError) as err:
        raise TrajectoryError(f"cannot read file ({err})", path) from err
    rows = []
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if line and not line.startswith("#"):
            rows.append((number, line.replace(",", " ").split()))
    return rows


def _tum_rows(path: Path, digest) -> Iterator[tuple[int, list[str]]]:
    """(line number, fields) of a TUM file, streamed line by line (the digest sees every byte)."""
    try:
        if path.stat().st_size > MAX_TEXT_BYTES:
            raise TrajectoryError(f"file is over {MAX_TEXT_BYTES} bytes", path)
        if not path.is_file():
            raise TrajectoryError("not a regular file (a folder, FIFO or device)", path)
        with open(path, "rb") as fh:
            for number, raw in enumerate(fh, 1):
                digest.update(raw)
                line = raw.decode().strip()
                if line and not line.startswith("#"):
                    yield number, line.replace(",", " ").split()
    except FileNotFoundError as err:
        raise TrajectoryError("file not found", path) from err
    except (OSError, UnicodeDecodeError) as err:
        raise TrajectoryError(f"cannot read file ({err})", path) from err


_BATCH = 4096  # rows converted at once (numpy parses and checks a batch in C)


def _fast_stamp(text: str) -> int:
    """'976052857.337012' -> ns without Decimal for the usual form; parse_stamp otherwise."""
    sec, dot, frac = text.partition(".")
    if sec.isdigit() and len(sec) <= 10 and (not frac or (frac.isdigit() and len(frac) <= 9)):
        return int(sec) * 1_000_000_000 + (int(frac.ljust(9, "0")) if frac else 0) if int(sec) < MAX_STAMP_S else parse_stamp(text)
    return parse_stamp(text)


def _add_rows(batch: list[tuple[int, list[str]]], stamps: array, values: array, path: Path) -> None:
    """Check a batch of TUM rows and append them; TrajectoryError naming the first bad line."""
    if not batch:
        return
    for number, fields in batch:
        if len(fields) != 8:
            raise TrajectoryError(f"line {number}: expected 8 fields (t x y z qx qy qz qw), got {len(fields)}", path)
    try:
        rows = np.array([fields[1:] for _, fields in batch], dtype=float)
    except ValueError:
        rows = None
    if rows is None:  # find the line that is not numbers
        for number, fields in batch:
            try:
                [float(v) for v in fields[1:]]
            except ValueError as err:
                raise TrajectoryError(f"line {number}: {err}", path) from err
    with np.errstate(over="ignore", invalid="ignore"):
        finite = np.isfinite(rows).all(axis=1)
        near = (np.abs(rows[:, :3]) <= MAX_POSITION_M).all(axis=1)
        norm = np.linalg.norm(np.clip(rows[:, 3:], -1e150, 1e150), axis=1)
    bad = ~finite | ~near | ~((norm > 1e-9) & (norm < 1e9))
    if bad.any():
        i = int(np.argmax(bad))
        number = batch[i][0]
        if not finite[i]:
            raise TrajectoryError(f"line {number}: pose holds NaN or inf", path)
        if not near[i]:
            raise TrajectoryError(f"line {number}: position beyond {MAX_POSITION_M:g} m", path)
        raise TrajectoryError(f"line {number}: quaternion is zero or not normalizable (norm {norm[i]:.3g})", path)
    for number, fields in batch:
        try:
            stamps.append(_fast_stamp(fields[0]))
        except ValueError as err:
            raise TrajectoryError(f"line {number}: {err}", path) from err
    values.frombytes(rows.tobytes())


def read_tum(path: str | Path, *, with_covariance: bool = True) -> Trajectory:
    """Read a TUM file; the covariance file beside it (`NAME.cov.csv`) is read too when present
    and written with this TUM (its id line names the TUM's digest; a covariance of another run
    is ignored with a warning).

    Rows are sorted by stamp; a duplicate stamp keeps its first row (a warning is logged).
    The file is streamed: memory is the arrays, about 300 bytes a pose at the peak."""
    path = Path(path)
    digest = hashlib.sha256()
    stamps, values = array("q"), array("d")
    batch: list[tuple[int, list[str]]] = []
    for row in _tum_rows(path, digest):
        batch.append(row)
        if len(batch) == _BATCH:
            _add_rows(batch, stamps, values, path)
            batch = []
    _add_rows(batch, stamps, values, path)
    if not stamps:
        raise TrajectoryError("no poses in file", path)
    stamps_ns = np.frombuffer(stamps, dtype=np.int64)
    values = np.frombuffer(values, dtype=float).reshape(-1, 7)
    if not np.all(np.diff(stamps_ns) > 0):  # (no copies for the usual, sorted file)
        order = np.argsort(stamps_ns, kind="stable")
        stamps_ns, values = stamps_ns[order], values[order]
        keep = np.concatenate([[True], np.diff(stamps_ns) > 0])
        if not keep.all():
            log.warning("%s: %d duplicate stamp(s) dropped", path, int((~keep).sum()))
        stamps_ns, values = stamps_ns[keep], values[keep]
    poses = _matrices(values)
    cov = None
    cov_file = cov_path_for(path)
    if with_covariance and cov_file.is_file():
        cov = _matching_covariance(cov_file, digest.hexdigest()[:16], stamps_ns)
    return Trajectory(stamps_ns, poses, cov)


def _matrices(values: np.ndarray) -> np.ndarray:
    """n x 7 (x y z qx qy qz qw) -> n x 4 x 4, vectorised."""
    poses = np.zeros((len(values), 4, 4))
    poses[:, :3, :3] = rotation_from_quat(values[:, 3:])
    poses[:, :3, 3] = values[:, :3]
    poses[:, 3, 3] = 1.0
    return poses


def _matching_covariance(cov_file: Path, tum_digest: str, stamps_ns: np.ndarray) -> np.ndarray | None:
    """The covariance beside a TUM, when it was written with that TUM (or carries no id)."""
    from fgloc.io.outputs import sidecar_id

    try:
        with open(cov_file, "rb") as fh:
            head = fh.read(4096).decode(errors="replace")
    except OSError as err:
        raise TrajectoryError(f"cannot read file ({err})", cov_file) from err
    written_with = sidecar_id(head)
    if written_with is not None and written_with != tum_digest:
        log.warning("%s: covariance written with another trajectory than %s (another run's file); ignored",
                    cov_file, cov_file.name.replace(".cov.csv", ".tum"))
        return None
    return read_covariance(cov_file, stamps_ns)


def tum_text(trajectory: Trajectory) -> str:
    quats = quat_from_matrix(trajectory.poses) if len(trajectory) else np.zeros((0, 4))
    return "".join(
        f"{format_stamp(t)} {p[0, 3]:.9f} {p[1, 3]:.9f} {p[2, 3]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n"
        for t, p, q in zip(trajectory.stamps_ns, trajectory.poses, quats)
    )


def write_tum(trajectory: Trajectory, path: str | Path, *, write_cov: bool = True) -> Path:
    """Write a TUM file atomically (`-`: to standard output); the covariance, when the
    trajectory has one, goes to `NAME.cov.csv` beside it, with the TUM's id."""
    from fgloc.io.outputs import is_stdout, sidecar_line

    text = tum_text(trajectory)
    if is_stdout(path):
        sys.stdout.write(text)
        sys.stdout.flush()
        return Path(path)
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    if write_cov:
        if trajectory.covariance is not None:
            write_covariance(trajectory, cov_path_for(path), id_line=sidecar_line(text))
        elif cov_path_for(path).is_file():  # a previous run's covariance would be read with this TUM
            atomic_remove(cov_path_for(path))
    return path


def cov_path_for(tum_path: str | Path) -> Path:
    """EST.tum -> EST.cov.csv."""
    p = Path(tum_path)
    return p.with_name(p.stem + ".cov.csv")


def write_covariance(trajectory: Trajectory, path: str | Path, *, id_line: str = "") -> Path:
    """`stamp, c00, c01, ..., c55` (6 x 6 of x y z roll pitch yaw, row-major), with a header
    (after `id_line`, the comment naming the TUM it belongs to)."""
    assert trajectory.covariance is not None
    header = "stamp," + ",".join(f"c{i}{j}" for i in range(6) for j in range(6)) + "\n"
    rows = [
        format_stamp(t) + "," + ",".join(f"{v:.9g}" for v in c.reshape(-1)) + "\n"
        for t, c in zip(trajectory.stamps_ns, trajectory.covariance)
    ]
    with atomic_path(path) as tmp:
        tmp.write_text(id_line + header + "".join(rows))
    return Path(path)


def read_covariance(path: str | Path, stamps_ns: np.ndarray | None = None) -> np.ndarray:
    """Read `EST.cov.csv` (n x 6 x 6). With `stamps_ns`, the rows must be those stamps."""
    path = Path(path)
    stamps, covs = [], []
    for number, fields in data_lines(path):
        if fields[0] == "stamp":
            continue
        if len(fields) != 37:
            raise TrajectoryError(f"line {number}: expected a stamp and 36 values, got {len(fields)} fields", path)
        try:
            stamps.append(parse_stamp(fields[0]))
            covs.append([float(v) for v in fields[1:]])
        except ValueError as err:
            raise TrajectoryError(f"line {number}: {err}", path) from err
        if not np.all(np.isfinite(covs[-1])):
            raise TrajectoryError(f"line {number}: covariance holds NaN or inf", path)
    cov = np.asarray(covs, dtype=float).reshape(-1, 6, 6)
    if stamps_ns is not None:
        index = {t: i for i, t in enumerate(stamps)}
        missing = [t for t in stamps_ns if int(t) not in index]
        if missing:
            raise TrajectoryError(f"covariance missing for {len(missing)} of the trajectory's stamps", path)
        cov = cov[[index[int(t)] for t in stamps_ns]]
    return cov
