"""Limits applied to a bag before and while rosbags reads it.

- The files of a bag must be regular files (a FIFO as `.db3` or `.bag` would block forever, a
  device never end); a ROS 2 bag's `metadata.yaml` is parsed here first, through
  fgloc.io.safeyaml's size, alias, nesting and expanded-node limits (rosbags' own YAML loader
  has none).
- Compressed data is inflated with a cap: a ROS 1 chunk (bz2, lz4), a ROS 2 message (zstd,
  message mode) or an MCAP chunk (zstd, lz4) that would inflate past MAX_INFLATED_BYTES is
  refused while it is decompressed, before the memory is taken. rosbags calls its
  decompressors through module-level tables; `install_caps` puts capped ones in them.
- A ROS 2 bag compressed per file (`compression_mode: file`) is inflated by rosbags into a
  temporary file: it is refused once it inflates past FILE_RATIO times its compressed size
  (at least MAX_INFLATED_BYTES), before the disk fills.
"""

from __future__ import annotations

import bz2
import os
import stat
from pathlib import Path

from fgloc.errors import BagError
from fgloc.io.safeyaml import load_yaml, regular_file

__all__ = ["MAX_INFLATED_BYTES", "check_bag_files", "install_caps", "inflate_bz2", "inflate_lz4", "inflate_zstd"]

# A ROS 1 chunk holds ~768 KB of messages (rosbag's default) plus at most one large message,
# and fgloc refuses messages over fgloc.io.rosbag.MAX_MESSAGE_BYTES (8 MB): 64 MB is far above
# any real chunk, and far below what a compression bomb asks for.
MAX_INFLATED_BYTES = 64_000_000
_STEP = 1 << 20
# sqlite storage of sensor messages compresses by 2-10x; a compression bomb by 1000x and more
FILE_RATIO = 50


class InflateError(ValueError):
    """Compressed data that inflates past the cap."""


def _too_big(cap: int) -> InflateError:
    return InflateError(f"compressed data inflates to more than {cap} bytes (a compression bomb or a corrupt bag)")


def _inflate(data: bytes, cap: int, decompressor, unfinished: str) -> bytes:
    """Decompress `data` (one or more concatenated streams) with `decompressor()` objects of
    the bz2 / zstd kind (decompress(data, max_length), eof, needs_input, unused_data), never
    holding more than `cap` + 1 bytes of output."""
    out, total, rest = [], 0, bytes(data)
    while rest:
        dec = decompressor()
        chunk = dec.decompress(rest, max_length=cap + 1 - total)
        while True:
            total += len(chunk)
            out.append(chunk)
            if total > cap:
                raise _too_big(cap)
            if dec.eof or dec.needs_input:
                break
            chunk = dec.decompress(b"", max_length=cap + 1 - total)
        if not dec.eof:
            raise OSError(unfinished)
        rest = dec.unused_data
    return b"".join(out)


def inflate_bz2(data: bytes, cap: int | None = None) -> bytes:
    """bz2.decompress with a cap on the output (multi-stream data as bz2.decompress reads it)."""
    return _inflate(data, MAX_INFLATED_BYTES if cap is None else cap, bz2.BZ2Decompressor,
                    "compressed data ended before the end-of-stream marker")


def inflate_zstd(data: bytes, cap: int | None = None) -> bytes:
    """zstd decompression with a cap on the output (concatenated frames as one)."""
    try:
        from compression import zstd
    except ImportError:
        from backports import zstd
    return _inflate(data, MAX_INFLATED_BYTES if cap is None else cap, zstd.ZstdDecompressor,
                    "compressed data ended before the end of its frame")


def inflate_lz4(data: bytes, cap: int | None = None) -> bytes:
    import lz4.frame

    cap = MAX_INFLATED_BYTES if cap is None else cap
    dec = lz4.frame.LZ4FrameDecompressor()
    out, total = [], 0
    rest = bytes(data)
    while True:
        chunk = dec.decompress(rest, max_length=_STEP)
        rest = b""
        total += len(chunk)
        out.append(chunk)
        if total > cap:
            raise _too_big(cap)
        if dec.eof or (not chunk and dec.needs_input):
            break
    return b"".join(out)


_installed = False


class _CappedStream:
    """A decompressing reader that raises InflateError past `cap` bytes read."""

    def __init__(self, stream, cap: int) -> None:
        self.stream, self.cap, self.total = stream, cap, 0

    def read(self, size: int = -1) -> bytes:
        want = self.cap + 1 - self.total if size is None or size < 0 else min(size, self.cap + 1 - self.total)
        data = self.stream.read(max(want, 1))
        self.total += len(data)
        if self.total > self.cap:
            raise _too_big(self.cap)
        return data

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.stream.close()


def install_caps() -> None:
    """Put the capped decompressors into rosbags' tables (once; idempotent)."""
    global _installed
    if _installed:
        return
    import rosbags.rosbag1.reader as r1
    import rosbags.rosbag2.reader as r2

    r1.decompressors["bz2"] = inflate_bz2
    r1.decompressors["lz4"] = inflate_lz4

    class _Zstd:  # rosbag2's message mode calls `zstd.decompress`; file mode streams `zstd.open` to disk
        decompress = staticmethod(inflate_zstd)

        @staticmethod
        def open(fileobj, mode="rb", **kwargs):
            size = os.fstat(fileobj.fileno()).st_size if hasattr(fileobj, "fileno") else 0
            return _CappedStream(_real_zstd.open(fileobj, mode, **kwargs), max(MAX_INFLATED_BYTES, FILE_RATIO * size))

        def __getattr__(self, name):
            return getattr(_real_zstd, name)

    _real_zstd = r2.zstd
    r2.zstd = _Zstd()
    try:
        import rosbags.rosbag2.storage_mcap as mcap

        mcap.DECOMPRESSORS["zstd"] = lambda data, size: inflate_zstd(data, min(MAX_INFLATED_BYTES, max(int(size), 0)))
        mcap.DECOMPRESSORS["lz4"] = lambda data, size: inflate_lz4(data, min(MAX_INFLATED_BYTES, max(int(size), 0)))
    except (ImportError, AttributeError):
        pass
    _installed = True


def check_bag_files(path: Path) -> None:
    """BagError unless the bag's files are regular files and a ROS 2 bag's metadata.yaml is
    within the YAML limits. `path` is a ROS 1 .bag, a ROS 2 bag folder, or its storage file."""
    if path.is_dir():
        meta = path / "metadata.yaml"
        if meta.exists() or meta.is_symlink():
            try:
                regular_file(meta, BagError, "metadata.yaml")
                doc = load_yaml(meta, BagError, "metadata.yaml")
            except BagError as err:
                raise BagError(f"cannot open bag: {str(err).removeprefix(f'{meta}: ')}", path) from err
            info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
            if not isinstance(info, dict):
                raise BagError("cannot open bag: metadata.yaml has no rosbag2_bagfile_information mapping", path)
            names = info.get("relative_file_paths") or []
            if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                raise BagError("cannot open bag: metadata.yaml's relative_file_paths must be a list of file names", path)
        for child in path.iterdir():
            if child.suffix in (".db3", ".mcap", ".zstd"):
                mode = child.stat().st_mode if child.exists() else stat.S_IFREG
                if not stat.S_ISREG(mode):
                    regular_file(child, BagError, "bag storage file")
        return
    regular_file(path, BagError, "bag")
    if path.suffix in (".db3", ".mcap"):
        check_bag_files(path.parent)
