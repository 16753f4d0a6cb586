"""YAML from user files: safe loading only, with limits on size, aliases and nesting.

`yaml.safe_load` builds no Python objects beyond plain data, but a small file can still expand
(aliases of aliases: a "billion laughs" that validators then walk) or nest deep enough to
overflow the recursion limit. `load_yaml` refuses both with the caller's error type.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

import yaml

from fgloc.errors import FglocError

__all__ = ["MAX_YAML_ALIASES", "MAX_YAML_BYTES", "MAX_YAML_DEPTH", "MAX_YAML_NODES", "load_yaml", "parse_yaml_text", "regular_file"]

MAX_YAML_BYTES = 1_000_000
MAX_YAML_ALIASES = 100  # `*anchor` references; a parameter file needs a handful at most
MAX_YAML_DEPTH = 64  # nesting of mappings and sequences
MAX_YAML_NODES = 200_000  # scalars and collections once aliases are expanded; a parameter file has hundreds


def _check_events(text: str) -> None:
    """Walk the parser's events: aliases, nesting, and the node count of the document as it
    would be expanded (an alias counts the nodes of what it names, so a small file of nested
    aliases, which the alias count alone lets through, is refused before anything walks it)."""
    aliases = depth = 0
    sizes: dict[str, int] = {}  # anchor -> expanded node count
    stack: list[list] = [[None, 0]]  # [anchor, nodes so far] per open collection
    for event in yaml.parse(text, Loader=yaml.SafeLoader):
        if isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_YAML_ALIASES:
                raise ValueError(f"more than {MAX_YAML_ALIASES} aliases")
            stack[-1][1] += sizes.get(event.anchor, 1)
        elif isinstance(event, yaml.ScalarEvent):
            stack[-1][1] += 1
            if event.anchor is not None:
                sizes[event.anchor] = 1
        elif isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_YAML_DEPTH:
                raise ValueError(f"nested deeper than {MAX_YAML_DEPTH} levels")
            stack.append([event.anchor, 1])
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1
            anchor, size = stack.pop()
            if anchor is not None:
                sizes[anchor] = size
            stack[-1][1] += size
        else:
            continue
        if stack[-1][1] > MAX_YAML_NODES or (len(stack) > 1 and sum(n for _, n in stack) > MAX_YAML_NODES):
            raise ValueError(f"expands to more than {MAX_YAML_NODES} nodes (aliases of aliases)")


def parse_yaml_text(text: str) -> Any:
    """A YAML string (a command-line value) under the same limits as a file; ValueError when
    it is over them or not YAML."""
    if len(text) > MAX_YAML_BYTES:
        raise ValueError(f"over {MAX_YAML_BYTES} characters")
    try:
        _check_events(text)
        return yaml.safe_load(text)
    except (yaml.YAMLError, RecursionError) as err:
        raise ValueError(f"not valid YAML: {text[:60]!r}") from err


def regular_file(path: Path, error: type[FglocError], what: str) -> None:
    """`error` unless `path` is a regular file (a FIFO or device would block or never end)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError as err:
        raise error(f"{what} not found", path) from err
    except OSError as err:
        raise error(f"cannot read {what}: {err.strerror}", path) from err
    if stat.S_ISDIR(mode):
        raise error(f"{what} is a folder, not a file", path)
    if not stat.S_ISREG(mode):
        kind = "a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file"
        raise error(f"{what} is {kind}, not a regular file", path)


def load_yaml(path: str | Path, error: type[FglocError], what: str = "YAML file", *, max_bytes: int = MAX_YAML_BYTES) -> Any:
    """The document in `path` (None for an empty file); `error(message, path)` when the file is
    missing, unreadable, over `max_bytes`, not YAML, or over the alias or nesting limits."""
    path = Path(path)
    regular_file(path, error, what)
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise error(f"{what} is over {max_bytes} bytes", path)
        with open(path, "rb") as fh:
            text = fh.read(max_bytes + 1).decode("utf-8")
    except FileNotFoundError as err:
        raise error(f"{what} not found", path) from err
    except IsADirectoryError as err:
        raise error(f"{what} is a folder, not a file", path) from err
    except OSError as err:
        raise error(f"cannot read {what}: {err.strerror}", path) from err
    except UnicodeDecodeError as err:
        raise error(f"{what} is not UTF-8 text", path) from err
    try:
        _check_events(text)
        return yaml.safe_load(text)
    except (ValueError, OverflowError) as err:  # our limits, and bad timestamps and the like
        raise error(f"{what} refused: {err}", path) from err
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise error(f"{what} is not valid YAML{where}", path) from err
    except RecursionError as err:
        raise error(f"{what} is nested too deeply", path) from err
