"""Regenerate the bundled maps (maps/<world>.yaml + .pgm) from the world definitions in
fgloc/sim/world.py. Run from the repository root: `.venv/bin/python scripts/make_worlds.py`."""

from __future__ import annotations

import sys
from pathlib import Path

from fgloc.sim.world import write_bundled_maps


def main(argv: list[str]) -> int:
    out = Path(argv[1]) if len(argv) > 1 else Path(__file__).resolve().parent.parent / "maps"
    for path in write_bundled_maps(out):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
