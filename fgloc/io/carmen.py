"""CARMEN text logs (`.clf`, `.log`, optionally gzip'd): FLASER, ROBOTLASER1 and ODOM lines.

- `FLASER n r_1..r_n x y theta odom_x odom_y odom_theta ipc_ts host logger_ts`: front laser,
  180 deg field of view, with the laser pose (x, y, theta) and the odometry pose at the scan.
  The beam spacing follows CARMEN's guess from the count: 181 / 361 beams span 180 deg,
  180 / 360 beams are 1 / 0.5 deg apart (a 179 / 179.5 deg span).
- `ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode n r_1..r_n
  m e_1..e_m laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv fwd side turn
  ipc_ts host logger_ts`: a laser with its own geometry.
- `ODOM x y theta tv rv accel ipc_ts host logger_ts`.
Stamps are the IPC timestamps. When a log has no ODOM lines, odometry comes from the odometry
poses in the laser lines (one per scan). The laser extrinsic is the laser pose in the robot
frame, from the first laser line.
"""

from __future__ import annotations

import gzip
import io
import logging
import math
import zlib
from pathlib import Path

import numpy as np

from fgloc.errors import BagError
from fgloc.io.safeyaml import regular_file
from fgloc.io.tidy import MAX_SCAN_BEAMS, tidy_stream
from fgloc.io.tum import parse_stamp
from fgloc.types import OdomRecord, ScanRecord, SensorLog, matrix_from_planar

__all__ = ["flaser_geometry", "read_carmen"]

log = logging.getLogger(__name__)

MAX_LINE_CHARS = 2_000_000  # a ROBOTLASER1 line of MAX_SCAN_BEAMS ranges and remissions fits
MAX_GZIP_RATIO = 20  # real text logs inflate 4-5x (radish, Freiburg); past this many times is refused while it inflates
FLASER_MAX_RANGE_M = 80.0  # readings above this (81.83, 81.91 in the Freiburg logs) are no-returns
_ZERO6 = np.zeros((6, 6))


def flaser_geometry(n: int) -> tuple[float, float]:
    """(angle_min, angle_increment) of an n-beam FLASER scan, centred on the laser's x axis."""
    if n in (180, 360, 720):
        increment = math.pi / n
    else:
        increment = math.pi / max(n - 1, 1)
    return -0.5 * increment * (n - 1), increment


def _odom(stamp_ns: int, x: float, y: float, theta: float, tv: float = 0.0, rv: float = 0.0) -> OdomRecord:
    return OdomRecord(
        stamp_ns=stamp_ns,
        position=np.array([x, y, 0.0]),
        orientation=np.array([0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)]),
        linear_velocity=np.array([tv, 0.0, 0.0]),
        angular_velocity=np.array([0.0, 0.0, rv]),
        pose_covariance=_ZERO6,
        twist_covariance=_ZERO6,
    )


class _Capped(io.RawIOBase):
    """A binary stream that raises BagError once more than `cap` bytes were read from it."""

    def __init__(self, raw, cap: int, path: Path) -> None:
        self._raw, self._cap, self._path, self._count = raw, cap, path, 0

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = self._raw.readinto(buffer)
        self._count += n or 0
        if self._count > self._cap:
            raise BagError(f"gzip'd log inflates past {self._cap} bytes ({MAX_GZIP_RATIO}x its size): "
                           "a compression bomb, not a CARMEN log", self._path)
        return n

    def close(self) -> None:
        self._raw.close()
        super().close()


def _open_text(path: Path):
    """The log as text; a gzip'd log is inflated as it is read, at most MAX_GZIP_RATIO times
    its compressed size (text logs compress 3-10x; memory follows the inflated size, about 25 bytes a byte of ODOM lines)."""
    with open(path, "rb") as fh:
        magic = fh.read(2)
    if magic == b"\x1f\x8b":
        cap = MAX_GZIP_RATIO * path.stat().st_size + 1_000_000
        return io.TextIOWrapper(io.BufferedReader(_Capped(gzip.open(path, "rb"), cap, path)), errors="replace")
    return open(path, "rt", errors="replace")


def read_carmen(path: str | Path) -> SensorLog:
    """Read a CARMEN log into a SensorLog (scans in frame `laser`, odometry odom -> base_link)."""
    path = Path(path)
    if not path.exists():
        raise BagError("log not found", path)
    regular_file(path, BagError, "log")  # a FIFO or device would block or never end
    scans: list[ScanRecord] = []
    odom_lines: list[OdomRecord] = []
    odom_from_laser: list[OdomRecord] = []
    laser_in_base: np.ndarray | None = None
    bad = 0
    try:
        with _open_text(path) as fh, np.errstate(over="ignore"):  # 1e308 -> float32 inf: a no-return
            for number, line in enumerate(iter(lambda: fh.readline(MAX_LINE_CHARS + 1), ""), 1):
                if len(line) > MAX_LINE_CHARS:
                    raise BagError(f"line {number} is over {MAX_LINE_CHARS} characters: not a CARMEN log", path)
                words = line.split()
                if not words or words[0].startswith("#"):
                    continue
                kind = words[0]
                try:
                    if kind == "FLASER":
                        n = int(words[1])
                        if n < 0 or len(words) < 2 + n + 7:
                            raise ValueError("too few fields")
                        ranges = np.array(words[2 : 2 + n], dtype=np.float32)
                        lx, ly, lth, ox, oy, oth = (float(v) for v in words[2 + n : 8 + n])
                        stamp = parse_stamp(words[8 + n])
                        angle_min, increment = flaser_geometry(n)
                        max_range = FLASER_MAX_RANGE_M
                    elif kind == "ROBOTLASER1":
                        angle_min, _fov, increment, max_range = (float(v) for v in words[2:6])
                        n = int(words[8])
                        ranges = np.array(words[9 : 9 + n], dtype=np.float32)
                        m = int(words[9 + n])
                        tail = words[10 + n + m :]
                        if n < 0 or m < 0 or len(tail) < 12:
                            raise ValueError("too few fields")
                        lx, ly, lth, ox, oy, oth = (float(v) for v in tail[:6])
                        stamp = parse_stamp(tail[11])
                    elif kind == "ODOM":
                        if len(words) < 8:
                            raise ValueError("too few fields")
                        x, y, th, tv, rv = (float(v) for v in words[1:6])
                        odom_lines.append(_odom(parse_stamp(words[7]), x, y, th, tv, rv))
                        continue
                    else:
                        continue  # PARAM, SYNC, NEFF, TRUEPOS, ...: not needed
                except (ValueError, IndexError):  # ValueError includes a stamp out of range
                    bad += 1
                    if bad == 1:
                        log.debug("%s: line %d unreadable", path, number)
                    continue
                if n > MAX_SCAN_BEAMS:
                    raise BagError(f"line {number}: a scan of {n} beams, over the limit of {MAX_SCAN_BEAMS}", path)
                scans.append(
                    ScanRecord(stamp, angle_min, increment, 0.0, max_range, ranges, frame_id="laser")
                )
                odom_from_laser.append(_odom(stamp, ox, oy, oth))
                if laser_in_base is None:
                    laser_in_base = np.linalg.inv(matrix_from_planar(ox, oy, oth)) @ matrix_from_planar(lx, ly, lth)
    except (OSError, EOFError, zlib.error) as err:  # gzip.BadGzipFile is an OSError
        raise BagError(f"cannot read log to its end ({type(err).__name__}: {err})", path) from err
    if not scans and not odom_lines:
        raise BagError("no FLASER, ROBOTLASER1 or ODOM lines: not a CARMEN log", path)
    sensor_log = SensorLog(source=str(path), topics={"scan": "FLASER", "odom": "ODOM" if odom_lines else "FLASER"})
    if bad:
        sensor_log.warn("unreadable log lines skipped", bad)
    sensor_log.scans = tidy_stream(scans, "laser lines", sensor_log)
    sensor_log.odom = tidy_stream(odom_lines or odom_from_laser, "odometry", sensor_log)
    if laser_in_base is not None:
        # planar offsets below a micrometre are round-off of the log's 6-digit poses
        laser_in_base[np.abs(laser_in_base) < 1e-6] = 0.0
        sensor_log.extrinsics["laser"] = laser_in_base
    return sensor_log
