"""The exception hierarchy: one root, one subclass per subsystem.

Every message names the file it is about and says what was expected, so the CLI can print it
as the single line a user sees (DESIGN.md, "Errors and exit codes").
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "BagError",
    "ConfigError",
    "DataError",
    "FglocError",
    "MapError",
    "OutputError",
    "TrajectoryError",
    "config_error",
]


class FglocError(Exception):
    """A handled error: bad input or missing data (exit code 1)."""

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        self.path = None if path is None else Path(path)
        super().__init__(f"{path}: {message}" if path is not None else message)


class BagError(FglocError):
    """A bag or log that cannot be opened, read to its end, or has none of the needed topics."""


class MapError(FglocError):
    """A map YAML or image that is missing, malformed, of the wrong size or over the limit."""


class ConfigError(FglocError):
    """A config file with unknown keys, wrong types, or an impossible value."""


class TrajectoryError(FglocError):
    """A TUM, covariance or relations file that cannot be parsed."""


class OutputError(FglocError):
    """An output that cannot be written, or that would overwrite an input or another output."""


class DataError(FglocError):
    """Data that parsed but cannot be used (no overlap in time, a missing extrinsic, ...)."""


def config_error(err, path: str | Path | None) -> ConfigError:
    """A pydantic ValidationError as one ConfigError line: the first problem's dotted key and
    what is wrong with it ("unknown key" for extra keys), and how many more there are."""
    first = err.errors()[0]
    where = ".".join(str(p) for p in first["loc"])
    what = "unknown key" if first["type"] == "extra_forbidden" else first["msg"]
    more = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return ConfigError(f"{where}: {what}{more}", path)
