"""The output policy of every command, in one place.

A command declares what it reads and what it writes (`check_outputs`), before it does any work:
- an output may not resolve to an input of the same command (the same path after symlinks, the
  same inode through a hard link, or a path inside an input folder such as a ROS 2 bag) nor to
  another output (`--timing` equal to `--out`, a sidecar equal to another output);
- an output file's folder must exist and be writable (a missing folder is an error: a typo is
  not silently turned into a new folder tree); an existing folder is not a file output;
- an existing symlink is followed (its target is replaced, the link kept), a FIFO or character
  device is written through (fgloc.io.atomic), a block device or socket is refused;
- `-` is standard output, where the command supports it.
Folders a command creates (`simulate DIR`, `compare --out DIR`) are replaced only when empty or
an earlier output of the same command (`claim_folder`): a folder holding a user's files is
never deleted. Sidecars (EST.cov.csv, EST.status.csv, TIMING.json) carry the digest of the TUM
they were written with (`tum_id`), checked when they are read back.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import tempfile
from pathlib import Path
from typing import Iterable, Mapping

from fgloc.errors import OutputError

__all__ = ["MARKER", "STDOUT", "check_outputs", "claim_folder", "is_stdout", "map_image_of", "publish_folder", "tum_id"]

STDOUT = "-"
MARKER = ".fgloc-output"  # written into the folders fgloc creates: {"command": ...}
ID_PREFIX = "# fgloc tum "  # the comment line of a sidecar that names its TUM's digest


def is_stdout(path: str | Path | None) -> bool:
    return path is not None and str(path) == STDOUT


def tum_id(text: str | bytes) -> str:
    """The id of a written trajectory: the first 16 hex digits of its TUM text's SHA-256."""
    data = text.encode() if isinstance(text, str) else text
    return hashlib.sha256(data).hexdigest()[:16]


def _real(path: Path) -> str:
    return os.path.realpath(path)


def _same(a: Path, b: Path) -> bool:
    if _real(a) == _real(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _inside(path: Path, folder: Path) -> bool:
    root, p = _real(folder), _real(path)
    return p != root and os.path.commonpath([root, p]) == root


def map_image_of(yaml_path: str | Path | None) -> Path | None:
    """The image a map YAML names (resolved against its folder), or None when it cannot be told
    (read_map reports a broken YAML itself)."""
    if yaml_path is None:
        return None
    try:
        from fgloc.errors import MapError
        from fgloc.io.safeyaml import load_yaml

        doc = load_yaml(yaml_path, MapError, "map YAML")
        image = doc.get("image") if isinstance(doc, dict) else None
        if isinstance(image, str) and image and "\x00" not in image:
            return Path(yaml_path).parent / image
    except Exception:  # noqa: BLE001 - read_map gives the error with its reason
        return None
    return None


def _check_file_output(label: str, path: Path) -> None:
    if path.is_dir():
        raise OutputError(f"{label} is a folder; give a file name", path)
    try:
        mode = os.stat(path).st_mode  # through symlinks: /dev/stdout is a pipe or a terminal
    except OSError:
        mode = None
    if mode is not None and (stat.S_ISFIFO(mode) or stat.S_ISCHR(mode)):
        return  # written through (fgloc.io.atomic)
    real = Path(_real(path)) if path.is_symlink() else path
    if real.is_dir():
        raise OutputError(f"{label} is a symlink to a folder; give a file name", path)
    if real.exists():
        mode = os.stat(real).st_mode
        if stat.S_ISBLK(mode) or stat.S_ISSOCK(mode):
            raise OutputError(f"{label} is a {'block device' if stat.S_ISBLK(mode) else 'socket'}; refusing to write it", path)
        if stat.S_ISFIFO(mode) or stat.S_ISCHR(mode):
            return  # written through (fgloc.io.atomic)
    parent = real.parent
    if not parent.exists():
        raise OutputError(f"{label}: folder {parent} does not exist (create it first)", path)
    if not parent.is_dir():
        raise OutputError(f"{label}: {parent} is not a folder", path)
    try:  # what a write needs: a file created beside the target (read-only or pseudo file systems fail here)
        fd, name = tempfile.mkstemp(prefix=f".{real.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(name)
    except OSError as err:
        raise OutputError(f"{label} cannot be written (creating a file in {parent} failed: {err.strerror})", path) from err


def check_outputs(
    inputs: Mapping[str, str | Path | None | Iterable[str | Path]],
    outputs: Mapping[str, str | Path | None],
    folders: Mapping[str, str | Path | None] = {},
) -> None:
    """OutputError (one line, naming the path) when an output would overwrite an input or
    another output, cannot be written, or is not a place a file can go. `inputs` map a label to
    a path (or several); `outputs` to the files written, `folders` to the folders written."""
    ins: list[tuple[str, Path]] = []
    for label, value in inputs.items():
        if value is None:
            continue
        for p in [value] if isinstance(value, (str, Path)) else value:
            if p is not None and not is_stdout(p):
                ins.append((label, Path(p)))
    outs = [(label, Path(p), "file") for label, p in outputs.items() if p is not None and not is_stdout(p)]
    outs += [(label, Path(p), "folder") for label, p in folders.items() if p is not None]
    for i, (label, path, kind) in enumerate(outs):
        for in_label, in_path in ins:
            if not in_path.exists():
                continue
            if _same(path, in_path):
                raise OutputError(f"{label} is the {in_label} ({in_path}); refusing to overwrite an input", path)
            if in_path.is_dir() and _inside(path, in_path):
                raise OutputError(f"{label} lies inside the {in_label} folder ({in_path}); refusing to write into an input", path)
            if kind == "folder" and _inside(in_path, path):
                raise OutputError(f"{label} holds the {in_label} ({in_path}); refusing to replace a folder holding an input", path)
        for other_label, other, _ in outs[:i]:
            if _real(other) == _real(path) or (path.exists() and other.exists() and _same(path, other)):
                raise OutputError(f"{label} and {other_label} are the same file; give each output its own name", path)
        if kind == "file":
            _check_file_output(label, path)
        elif path.exists() and not path.is_dir():
            raise OutputError(f"{label} exists and is not a folder", path)
        elif not path.exists() and not Path(_real(path)).parent.is_dir():
            raise OutputError(f"{label}: folder {Path(_real(path)).parent} does not exist", path)


def _marker_command(folder: Path) -> str | None:
    try:
        doc = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return doc.get("command") if isinstance(doc, dict) else None


def claim_folder(folder: str | Path, command: str, *, replace: bool = True, legacy=None) -> None:
    """Check that `command` may (re)create `folder`: it does not exist, is empty, or (with
    `replace`) is an earlier output of the same command (its marker file, or `legacy(folder)`
    for outputs written before markers existed). OutputError otherwise: a folder holding
    anything else is never deleted."""
    folder = Path(folder)
    if folder.is_symlink() or (folder.exists() and not folder.is_dir()):
        raise OutputError("output exists and is not a folder", folder)
    if folder.exists() and _real(folder) in (_real(Path.cwd()), _real(Path.home()), "/"):
        raise OutputError("refusing to replace the working folder, the home folder or /; name a new folder", folder)
    if not folder.exists() or not any(folder.iterdir()):
        return
    ours = _marker_command(folder) == command or (legacy is not None and legacy(folder))
    if not ours:
        raise OutputError(f"folder exists and is not empty: it holds files that `fgloc {command}` did not write; "
                          "remove them or choose another folder", folder)
    if not replace:
        raise OutputError(f"folder holds an earlier `fgloc {command}` output (pass --overwrite to replace it)", folder)


def publish_folder(tmp: Path, folder: Path, command: str, *, marker: bool = True) -> None:
    """Mark `tmp` as `command`'s output (unless its own files mark it) and move it to `folder`
    (claimed first), replacing an earlier output there whole: no file of the earlier run is
    left beside the new ones."""
    folder = Path(os.path.abspath(folder))
    if marker:
        (tmp / MARKER).write_text(json.dumps({"command": command}) + "\n")
    os.chmod(tmp, 0o777 & ~_umask())
    from fgloc.io.atomic import signals_held

    old = None
    with signals_held():  # an interrupt between the two renames would leave neither folder in place
        if folder.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{folder.name}.old.", dir=folder.parent))
            os.rmdir(old)
            os.replace(folder, old)
        try:
            os.replace(tmp, folder)
        except OSError:
            if old is not None:
                os.replace(old, folder)
            raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def sidecar_line(tum_text: str) -> str:
    """The comment line a sidecar carries: the id of the TUM it belongs to."""
    return f"{ID_PREFIX}{tum_id(tum_text)}\n"


def sidecar_id(text: str) -> str | None:
    """The TUM id a sidecar names (None for a sidecar without one: written by hand or before ids)."""
    for line in text.splitlines()[:3]:
        if line.startswith(ID_PREFIX):
            return line[len(ID_PREFIX):].strip()
    return None
