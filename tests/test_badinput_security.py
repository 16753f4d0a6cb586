"""Security of inputs (issue 7, item 4) and the map / config cases of the bad-input suite:
YAML only through safe loading (with alias and nesting limits), no pickle or eval, map images
confined to the YAML's folder, size limits on images, scans and files."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from badinput_tools import cli
from bagtools import simple_log, write_ros1
from conftest import REPO, assert_one_line_error

from fgloc.errors import ConfigError, MapError
from fgloc.io.mapfile import read_map, write_pgm

MAP = "image: {image}\nresolution: {res}\norigin: [{ox}, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


def map_dir(tmp_path: Path, **fields) -> Path:
    values = {"image": "m.pgm", "res": "0.05", "ox": "0.0", **fields}
    write_pgm(tmp_path / "m.pgm", np.full((4, 5), 254, np.uint8))
    (tmp_path / "m.yaml").write_text(MAP.format(**values))
    return tmp_path / "m.yaml"


def test_no_unsafe_yaml_pickle_or_eval_in_the_code_base():
    unsafe = re.compile(r"yaml\.(load|unsafe_load|full_load)\(|yaml\.(Unsafe|Full)?Loader\b|\bpickle\b|\bmarshal\b|\beval\(|\bexec\(|allow_pickle=True|torch\.load")
    hits = []
    for path in sorted((REPO / "fgloc").rglob("*.py")):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if unsafe.search(line) and "safe_load" not in line:
                hits.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert hits == []


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"image": "../outside.pgm"}, "outside the YAML's folder"),
        ({"image": "/etc/passwd"}, "is absolute"),
        ({"image": "sub/../../outside.pgm"}, "outside the YAML's folder"),
        ({"image": '"m\\0.pgm"'}, "must be a file name"),
        ({"image": "gone.pgm"}, "not found"),
        ({"res": "-0.05"}, "must be positive"),
        ({"res": ".nan"}, "resolution"),
        ({"res": ".inf"}, "resolution"),
        ({"ox": ".nan"}, "origin"),
        ({"ox": "1e400"}, "origin"),
        ({"image": "!!python/object/apply:os.system ['true']"}, "not valid YAML"),
    ],
)
def test_bad_map_yaml_through_the_cli(tmp_path, fields, message):
    (tmp_path / "outside.pgm").write_bytes(b"P5 1 1 255\n\x00")
    root = tmp_path / "maps"
    root.mkdir()
    yaml_path = map_dir(root, **fields)
    bag = write_ros1(tmp_path / "g.bag", simple_log(n=5))
    out = tmp_path / "est.tum"
    res = cli("localize", bag, "--method", "mcl", "--map", yaml_path, "--initial-pose", "0", "0", "0", "--out", out)
    assert_one_line_error(res, yaml_path)
    assert message in res.stderr and not out.exists()


def test_outside_images_load_when_allowed(tmp_path):
    (tmp_path / "outside.pgm").write_bytes(b"P5 1 1 255\n\x00")
    root = tmp_path / "maps"
    root.mkdir()
    grid = read_map(map_dir(root, image="../outside.pgm"), allow_outside=True)
    assert grid.data.shape == (1, 1)
    link = root / "link.pgm"
    link.symlink_to(tmp_path / "outside.pgm")  # a symlink out of the folder is outside too
    with pytest.raises(MapError, match="outside the YAML's folder"):
        read_map(map_dir(root, image="link.pgm"))


@pytest.mark.parametrize("command", ["localize", "compare"])
def test_allow_map_outside_flag(tmp_path, command):
    """--allow-map-outside (localize and compare) loads an image outside the YAML's folder;
    without it the same map is one line naming the YAML and the flag, and no output."""
    write_pgm(tmp_path / "outside.pgm", np.full((40, 60), 254, np.uint8))
    root = tmp_path / "maps"
    root.mkdir()
    yaml_path = map_dir(root, image="../outside.pgm")
    bag = write_ros1(tmp_path / "g.bag", simple_log(n=5))
    if command == "localize":
        out = tmp_path / "est.tum"
        args = ["localize", bag, "--method", "mcl", "--map", yaml_path, "--initial-pose", "0.5", "1", "0", "--out", out]
    else:
        out = tmp_path / "report"
        args = ["compare", bag, "--methods", "odom", "--map", yaml_path, "--out", out]
    refused = cli(*args)
    assert_one_line_error(refused, yaml_path)
    assert "outside the YAML's folder" in refused.stderr and "--allow-map-outside" in refused.stderr
    assert not out.exists()
    allowed = cli(*args, "--allow-map-outside")
    assert allowed.code == 0, allowed.stderr
    if command == "localize":
        assert len(out.read_text().splitlines()) == 5
    else:
        assert "map: 60 x 40 cells" in (out / "index.html").read_text()


@pytest.mark.parametrize("missing", ["image", "resolution", "origin", "occupied_thresh", "free_thresh", "negate"])
def test_map_yaml_missing_fields(tmp_path, missing):
    path = map_dir(tmp_path)
    text = "".join(line + "\n" for line in path.read_text().splitlines() if not line.startswith(missing + ":"))
    path.write_text(text)
    with pytest.raises(MapError, match=f"lacks required field.*{missing}"):
        read_map(path)


@pytest.mark.parametrize(
    "image, message",
    [
        (b"P5 99999999 99999999 255\n", "over the limit"),
        (b"P5 " + b"9" * 40 + b" 1 255\n", "malformed PGM header"),
        (b"P5\n" + b"# comment\n" * 100000 + b"4 3\n255\n", "truncated"),
        (b"P5 5 4 255\n\x00\x00", "truncated"),
        (b"\x89PNG\r\n\x1a\n" + b"\x00" * 40, "not a PGM image"),  # a PNG named .pgm: mismatched
        (b"P2 5 4 255\n" + b"300 " * 20, "outside 0..255"),
        (b"", "not a PGM image"),
    ],
)
def test_bad_map_image(tmp_path, image, message):
    path = map_dir(tmp_path)
    (tmp_path / "m.pgm").write_bytes(image)
    with pytest.raises(MapError, match=message):
        read_map(path)


def test_image_size_limit_before_reading(tmp_path):
    path = map_dir(tmp_path)
    with pytest.raises(MapError, match="over the limit"):
        read_map(path, max_cells=10)  # 5 x 4 = 20 cells
    (tmp_path / "m.pgm").write_bytes(b"P5 2 2 255\n" + bytes(100_000))  # a file far larger than its cells
    with pytest.raises(MapError, match="bytes is over the limit"):
        read_map(path, max_cells=4)


BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{c}: &{c} [{', '.join(['*' + p] * 20)}]\n" for p, c in zip("abcdefgh", "bcdefghi")
)


@pytest.mark.parametrize("text, message", [
    (BOMB, "more than"),  # the expanded-node limit (200 000) or the alias limit (100), whichever is hit first
    ("input: " + "[" * 500 + "]" * 500 + "\n", "nested deeper than 64"),
    ("odom: !!python/object/apply:os.system ['true']\n", "not valid YAML"),
    ("input:\n  scan_topic: 3\n", "input.scan_topic"),
    ("odom:\n  initial_pose: [.nan, 0, 0]\n", "finite number"),
    ("odom:\n  initial_pose: [1, 2]\n", "odom.initial_pose"),
    ("graph: {}\n", "graph: unknown key"),
    ("\xff\xfe", "not UTF-8"),
])
def test_bad_fgloc_config(tmp_path, text, message):
    cfg = tmp_path / "c.yaml"
    cfg.write_bytes(text.encode("latin-1") if text.startswith("\xff") else text.encode())
    bag = write_ros1(tmp_path / "g.bag", simple_log(n=5))
    out = tmp_path / "est.tum"
    res = cli("localize", bag, "--method", "odom", "--config", cfg, "--out", out)
    assert_one_line_error(res, cfg)
    assert message in res.stderr and not out.exists()


def test_map_yaml_bomb(tmp_path):
    path = map_dir(tmp_path)
    path.write_text(path.read_text() + BOMB)
    with pytest.raises(MapError, match="aliases"):
        read_map(path)


@pytest.mark.parametrize("method, text, message", [
    ("ekf", "ekf_filter_node:\n  ros__parameters:\n    frequency: fast\n", "frequency"),
    ("ekf", "ekf_filter_node:\n  ros__parameters:\n    frequency: .nan\n", "frequency"),
    ("ekf", "ekf_filter_node:\n  ros__parameters:\n    frequency: -5\n", "frequency"),
    ("ekf", "- 1\n- 2\n", ""),
    ("mcl", "amcl:\n  ros__parameters:\n    max_partcles: 500\n", "max_partcles: unknown key"),
    ("mcl", "amcl:\n  ros__parameters:\n    max_particles: many\n", "max_particles"),
    ("mcl", "amcl:\n  ros__parameters:\n    laser_z_hit: .nan\n", "z_hit"),
    ("mcl", "amcl: 3\n", ""),
    ("fg", "graph:\n  bogus: 1\n", "bogus: unknown key"),
])
def test_bad_method_config(tmp_path, method, text, message):
    from fgloc.io.mapfile import write_map
    from fgloc.maps.grid import OccupancyGrid

    cfg = tmp_path / "c.yaml"
    cfg.write_text(text)
    write_map(OccupancyGrid(np.zeros((20, 20), np.int8), 0.1, (-1.0, -1.0, 0.0)), tmp_path / "map.yaml")
    bag = write_ros1(tmp_path / "g.bag", simple_log(n=5))
    out = tmp_path / "est.tum"
    args = ["--map", tmp_path / "map.yaml", "--initial-pose", "0", "0", "0"] if method in ("mcl", "fg") else []
    res = cli("localize", bag, "--method", method, "--config", cfg, "--out", out, *args)
    lines = [line for line in res.stderr.splitlines() if line.strip() and "is not used by" not in line]
    assert res.code == 1 and len(lines) == 1 and str(cfg) in lines[0] and message in lines[0], res.stderr
    assert not out.exists()


@pytest.mark.parametrize("method", ["ekf", "mcl"])
def test_deep_yaml_in_method_config(tmp_path, method):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("amcl: " + "[" * 3000 + "]" * 3000 + "\n")
    bag = write_ros1(tmp_path / "g.bag", simple_log(n=5))
    extra = ["--map", REPO / "maps" / "office.yaml", "--initial-pose", "0", "0", "0"] if method == "mcl" else []
    res = cli("localize", bag, "--method", method, "--config", cfg, "--out", tmp_path / "o.tum", *extra)
    assert res.code == 1 and len(res.stderr.strip().splitlines()) == 1 and str(cfg) in res.stderr, res.stderr


def test_config_errors_are_config_errors(tmp_path):
    from fgloc.config import load_config

    (tmp_path / "d").mkdir()
    with pytest.raises(ConfigError, match="is a folder"):
        load_config(tmp_path / "d")


@pytest.mark.parametrize("negate", [".inf", ".nan", "[1]"])
def test_map_negate_not_a_number(tmp_path, negate):
    """Found by the fuzzer: `negate: .inf` raised OverflowError (an internal error)."""
    path = map_dir(tmp_path)
    path.write_text(path.read_text().replace("negate: 0", f"negate: {negate}"))
    with pytest.raises(MapError, match="negate"):
        read_map(path)
