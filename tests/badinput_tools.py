"""Helpers for the bad-input suite: small sensor logs as records, written as ROS2 bags, byte
mutation, and running the CLI in-process (one interpreter: fast) with its exit code and output."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from conftest import CliResult

from fgloc.io.mapfile import write_pgm
from fgloc.types import ImuRecord, OdomRecord, ScanRecord, matrix_from_xyz_rpy

S = 1_000_000_000
T0 = 1_700_000_000 * S


def cli(*args) -> CliResult:
    """`fgloc ARGS` through fgloc.cli.main.main in this process."""
    from fgloc.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return CliResult(code, out.getvalue(), err.getvalue())


def odom_record(t: int, x: float, y: float = 0.0, yaw: float = 0.0, v: float = 0.5) -> OdomRecord:
    return OdomRecord(
        t, np.array([x, y, 0.0]), np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]),
        np.array([v, 0.0, 0.0]), np.zeros(3), np.diag([1e-3] * 6), np.diag([1e-3] * 6),
    )


def tiny_records(n_odom: int = 20, dt: int = S // 20):
    """A robot driving along x at 0.5 m/s: odometry, IMU and 8-beam scans, as a write_bag result."""
    odom = [odom_record(T0 + i * dt, 0.5 * i * dt / S) for i in range(n_odom)]
    imu = [ImuRecord(T0 + i * dt + dt // 2, np.zeros(3), np.array([0.0, 0.0, 9.81])) for i in range(n_odom)]
    scans = [
        ScanRecord(T0 + i * dt + dt // 3, -np.pi / 2, np.pi / 7, 0.1, 10.0, np.linspace(1, 3, 8).astype(np.float32))
        for i in range(0, n_odom, 2)
    ]
    return SimpleNamespace(
        odom=odom, imu=imu, scans=scans,
        extrinsics={"laser": matrix_from_xyz_rpy(0.1, 0, 0, 0, 0, 0), "imu_link": np.eye(4)},
        groundtruth=SimpleNamespace(stamps_ns=[T0]),
    )


def ros2_bag(path: Path, result, *, storage: str = "sqlite3", topics=None) -> Path:
    from fgloc.sim.scenario import write_bag

    return write_bag(Path(path), result, storage=storage, topics=topics)


def storage_file(bag: Path) -> Path:
    return next(p for p in Path(bag).iterdir() if p.suffix in (".db3", ".mcap"))


def mutate(data: bytes, edits, truncate: int | None = None, insert: tuple[int, bytes] | None = None) -> bytes:
    """Overwrite bytes at (position fraction in [0, 1), value) pairs, then optionally insert and truncate."""
    buf = bytearray(data)
    for frac, value in edits:
        if buf:
            buf[min(int(frac * len(buf)), len(buf) - 1)] = value
    if insert is not None:
        at = int(insert[0] * len(buf))
        buf[at:at] = insert[1]
    if truncate is not None:
        del buf[truncate:]
    return bytes(buf)


# a 6 x 6 m map_server map (60 x 60 cells of `shade`, walls on the border) in `folder`
MAP_YAML = "image: m.pgm\nresolution: 0.1\norigin: [-1.0, -3.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


def map_files(folder: Path, shade: int = 254) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    img = np.full((60, 60), shade, np.uint8)
    img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = 0
    write_pgm(folder / "m.pgm", img)
    (folder / "m.yaml").write_text(MAP_YAML)
    return folder / "m.yaml"
