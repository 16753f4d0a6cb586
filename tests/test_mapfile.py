"""map_server maps: a hand-made fixture loads to hand-computed cells (negate, scale, trinary,
raw, non-zero origin yaw, P2 and P5), maps round-trip exactly, bad maps fail with one message."""

from __future__ import annotations

import numpy as np
import pytest

from fgloc.errors import MapError
from fgloc.io.mapfile import read_map, write_map
from fgloc.maps.grid import OccupancyGrid

PIXELS = [[0, 100, 255], [200, 50, 128]]  # top image row first


def write_fixture(folder, *, magic="P5", mode="scale", negate=1, extra=""):
    folder.mkdir(parents=True, exist_ok=True)
    if magic == "P5":
        (folder / "m.pgm").write_bytes(b"P5\n# hand-made\n3 2\n255\n" + bytes(sum(PIXELS, [])))
    else:
        rows = "\n".join(" ".join(str(v) for v in row) for row in PIXELS)
        (folder / "m.pgm").write_text(f"P2\n# hand-made\n3 2\n255\n{rows}\n")
    (folder / "m.yaml").write_text(
        f"image: m.pgm\nmode: {mode}\nresolution: 0.5\norigin: [1.0, 2.0, 1.5707963267948966]\n"
        f"negate: {negate}\noccupied_thresh: 0.65\nfree_thresh: 0.2\n{extra}"
    )
    return folder / "m.yaml"


@pytest.mark.parametrize("magic", ["P5", "P2"])
def test_scale_negate_fixture(tmp_path, magic):
    grid = read_map(write_fixture(tmp_path, magic=magic))
    # negate: occ = v / 255; 100 -> rint((0.3922 - 0.2) / 0.45 * 100) = 43, 128 -> 67
    assert grid.data.tolist() == [[100, 0, 67], [0, 43, 100]]  # row 0 = bottom image row
    assert grid.resolution == 0.5 and grid.origin == (1.0, 2.0, 1.5707963267948966)


@pytest.mark.parametrize("magic", ["P5", "P2"])
def test_trinary_fixture(tmp_path, magic):
    grid = read_map(write_fixture(tmp_path, magic=magic, mode="trinary", negate=0))
    # occ = 1 - v / 255: 0 -> 1.0 occupied, 255 -> 0 free, 100 / 200 / 128 -> unknown, 50 -> 0.80 occupied
    assert grid.data.tolist() == [[-1, 100, -1], [100, -1, 0]]


def test_raw_fixture(tmp_path):
    grid = read_map(write_fixture(tmp_path, mode="raw", negate=0))
    assert grid.data.tolist() == [[-1, 50, -1], [0, 100, -1]]


def test_origin_yaw_places_cells(tmp_path):
    grid = read_map(write_fixture(tmp_path))
    # cell (row 0, col 1): centre (0.75, 0.25) in the grid, rotated by +90 deg, plus the origin
    assert np.allclose(grid.cell_to_world([[0, 1]]), [[0.75, 2.75]])
    assert grid.world_to_cell([[0.75, 2.75]]).tolist() == [[0, 1]]
    assert grid.value_at([[0.75, 2.75], [100.0, 100.0]]).tolist() == [0, -1]


@pytest.mark.parametrize("mode", ["trinary", "raw"])
def test_round_trip_is_exact(tmp_path, mode):
    rng = np.random.default_rng(1)
    values = [-1, 0, 100] if mode == "trinary" else list(range(-1, 101))
    grid = OccupancyGrid(rng.choice(values, size=(37, 53)), 0.05, (-3.25, 4.5, 0.3))
    write_map(grid, tmp_path / "out.yaml", mode=mode)
    back = read_map(tmp_path / "out.yaml")
    assert back == grid
    assert np.array_equal(back.data, grid.data)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: (d / "m.yaml").write_text("image: m.pgm\nresolution: 0.5\n"), "lacks required field"),
        (lambda d: (d / "m.yaml").write_text((d / "m.yaml").read_text().replace("resolution: 0.5", "resolution: -0.5")), "resolution must be positive"),
        (lambda d: (d / "m.pgm").unlink(), "not found"),
        (lambda d: (d / "m.pgm").write_bytes(b"P5\n3 2\n255\n" + bytes(4)), "truncated"),
        (lambda d: (d / "m.pgm").write_bytes(b"P5\n100000 100000\n255\n" + bytes(4)), "over the limit"),
        (lambda d: (d / "m.pgm").write_bytes(b"GIF89a"), "not a PGM image"),
        (lambda d: (d / "m.yaml").write_text((d / "m.yaml").read_text().replace("image: m.pgm", "image: ../m.pgm")), "outside the YAML's folder"),
        (lambda d: (d / "m.yaml").write_text((d / "m.yaml").read_text().replace("mode: scale", "mode: fancy")), "map mode must be"),
        (lambda d: (d / "m.yaml").write_text((d / "m.yaml").read_text().replace("origin: [1.0, 2.0, 1.5707963267948966]", "origin: [1.0, 2.0]")), "origin must be"),
        (lambda d: (d / "m.yaml").write_text("image: [oops\n"), "not valid YAML"),
        (lambda d: (d / "m.yaml").write_text((d / "m.yaml").read_text().replace("free_thresh: 0.2", "free_thresh: 0.9")), "free_thresh < occupied_thresh"),
    ],
)
def test_bad_maps_raise_one_message(tmp_path, edit, message):
    folder = tmp_path / "map"
    write_fixture(folder)
    (tmp_path / "m.pgm").write_bytes((folder / "m.pgm").read_bytes())  # a valid image outside the folder
    edit(folder)
    with pytest.raises(MapError, match=message) as err:
        read_map(folder / "m.yaml")
    assert "m.yaml" in str(err.value) or "m.pgm" in str(err.value)


def test_bundled_maps_load():
    from conftest import REPO

    names = sorted(p.stem for p in (REPO / "maps").glob("*.yaml"))
    assert "office" in names and len(names) >= 3
    for name in names:
        grid = read_map(REPO / "maps" / f"{name}.yaml")
        assert grid.occupied.sum() > 100 and grid.free.sum() > 1000, name
