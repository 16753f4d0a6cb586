"""EST.status.csv: the health status per pose (`stamp,status,reason`, stamp in seconds as in
the TUM), as `fgloc.api.write_status` writes it; a first line `# fgloc tum <id>` names the
trajectory written with it (a status file beside another run's TUM is refused)."""

from __future__ import annotations

import csv
import logging
from pathlib import Path
from typing import Iterable

from fgloc.io.outputs import tum_id
from fgloc.io.tum import parse_stamp

__all__ = ["ID_PREFIX", "read_status", "read_statuses_beside"]

log = logging.getLogger(__name__)


ID_PREFIX = "# fgloc tum "  # the first line of a status file written with a trajectory's id


def read_status(path: str | Path, tum_id: str | None = None) -> list[tuple[int, str, str]]:
    """EST.status.csv -> rows (stamp_ns, status, reason); ValueError naming the line for a
    malformed file, or when `tum_id` is given and the file names another trajectory (it was
    written by another run than the TUM beside it)."""
    path = Path(path)
    rows = []
    with path.open(newline="") as fh:
        first = fh.readline()
        if first.startswith(ID_PREFIX):
            written_with = first[len(ID_PREFIX):].strip()
            if tum_id is not None and written_with != tum_id:
                raise ValueError(f"{path}: written with another trajectory than the TUM beside it (id {written_with}, TUM {tum_id})")
        else:
            fh.seek(0)
        reader = csv.reader(fh)
        header = next(reader, None)
        if header != ["stamp", "status", "reason"]:
            raise ValueError(f"{path}: expected the header stamp,status,reason, got {header!r}")
        for line, fields in enumerate(reader, start=2):
            if not fields:
                continue
            if len(fields) != 3:
                raise ValueError(f"{path}:{line}: expected 3 fields, got {len(fields)}")
            rows.append((parse_stamp(fields[0]), fields[1], fields[2]))
    return rows


def read_statuses_beside(out_dir: str | Path, labels: Iterable[str]) -> dict[str, list[tuple[int, str, str]]]:
    """OUT_DIR/<label>.status.csv of every label that has one (what `fgloc compare` writes
    beside each TUM); a malformed file is skipped with a warning."""
    out: dict[str, list[tuple[int, str, str]]] = {}
    for label in labels:
        path = Path(out_dir) / f"{label}.status.csv"
        if not path.is_file():
            continue
        tum = Path(out_dir) / f"{label}.tum"
        try:
            out[label] = read_status(path, tum_id(tum.read_bytes()) if tum.is_file() else None)
        except (OSError, ValueError) as err:
            log.warning("health status not drawn: %s", err)
    return out
