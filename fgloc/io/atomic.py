"""Atomic output: write to a temporary file beside the target, rename on success.

The target is the file a path resolves to: a symlink is followed and its target replaced (the
link stays), and a FIFO or a character device (a pipe, /dev/stdout, a terminal) is written
through, never replaced by a regular file. `atomic_batch` groups several outputs of one run
so that either all of them appear or none does (an interrupt or an error before the end leaves
the earlier files as they were).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import stat
import tempfile
import threading
from pathlib import Path
from typing import Iterator

from fgloc.errors import OutputError

__all__ = ["atomic_batch", "atomic_path", "atomic_remove", "is_special", "resolve_target", "signals_held"]

_local = threading.local()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def resolve_target(target: str | Path) -> Path:
    """The path a write to `target` lands on: symlinks followed (a dangling link: the file it
    names), else `target` itself."""
    target = Path(target)
    if target.is_symlink():
        return Path(os.path.realpath(target))
    return target


def is_special(path: str | Path) -> bool:
    """A FIFO or character device: written through, never replaced."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return stat.S_ISFIFO(mode) or stat.S_ISCHR(mode)


def _batch() -> list | None:
    stack = getattr(_local, "batches", None)
    return stack[-1] if stack else None


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """SIGINT / SIGTERM held back while a batch is renamed (they are delivered after)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _commit(tmp: Path, target: Path, special: bool) -> None:
    if special:
        with open(tmp, "rb") as src, open(target, "wb") as dst:
            shutil.copyfileobj(src, dst)
        tmp.unlink()
    else:
        os.replace(tmp, target)


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path; on normal exit its content replaces `target` (through a symlink,
    into a FIFO or device), on an exception it is removed and `target` is left as it was.
    Inside `atomic_batch`, the replacement waits for the end of the batch."""
    special = is_special(target)  # os.stat follows links: /dev/stdout -> /proc/self/fd/1 -> a pipe
    real = Path(target) if special else resolve_target(target)
    try:
        if special:
            fd, name = tempfile.mkstemp(prefix=".fgloc.", suffix=".tmp")
        else:
            real.parent.mkdir(parents=True, exist_ok=True)
            fd, name = tempfile.mkstemp(prefix=f".{real.name}.", suffix=".tmp", dir=real.parent)
    except OSError as err:
        raise OutputError(f"cannot write output: {err.strerror}", target) from err
    os.close(fd)
    tmp = Path(name)
    os.chmod(tmp, 0o666 & ~_umask())
    batch = _batch()
    try:
        try:
            yield tmp
            if batch is not None:
                batch.append(("write", tmp, real, special))
                tmp = None
            else:
                _commit(tmp, real, special)
        except OSError as err:
            raise OutputError(f"cannot write output: {err.strerror or err}", target) from err
    finally:
        if tmp is not None and tmp.exists():
            tmp.unlink()


def atomic_remove(path: str | Path) -> None:
    """Remove `path` (if it is a file); inside `atomic_batch`, when the batch completes."""
    batch = _batch()
    if batch is not None:
        batch.append(("remove", None, Path(path), False))
    elif Path(path).is_file():
        Path(path).unlink()


@contextlib.contextmanager
def atomic_batch() -> Iterator[None]:
    """Every atomic_path / atomic_remove inside takes effect together at the end, or not at all."""
    stack = getattr(_local, "batches", None)
    if stack is None:
        stack = _local.batches = []
    ops: list = []
    stack.append(ops)
    try:
        yield
    except BaseException:
        for kind, tmp, _, _ in ops:
            if kind == "write" and tmp.exists():
                tmp.unlink()
        raise
    finally:
        stack.pop()
    try:
        with signals_held():
            for kind, tmp, real, special in ops:
                if kind == "write":
                    _commit(tmp, real, special)
                elif real.is_file():
                    real.unlink()
    except OSError as err:
        for kind, tmp, _, _ in ops:
            if kind == "write" and tmp.exists():
                tmp.unlink()
        raise OutputError(f"cannot write output: {err.strerror or err}", getattr(err, "filename", None)) from err
