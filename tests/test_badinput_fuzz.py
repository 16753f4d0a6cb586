"""Fuzzing the readers: every input ends in a successful read or a FglocError (never another
exception, never a hang). Mutations start from small valid files: a ROS1 bag (bagtools), ROS2
bags (sqlite3, mcap, and their metadata.yaml), CARMEN logs (plain and gzip), TUM, covariance,
relations, map YAML and PGM, and fgloc config.

The normal suite runs a few examples each; `FGLOC_FUZZ_EXAMPLES=N` (the `make fuzz` target)
runs N per target. Found inputs are kept in hypothesis's database (.hypothesis/) and replayed.
"""

from __future__ import annotations

import gzip
import os
import shutil
import time
from pathlib import Path

import pytest
from badinput_tools import T0, mutate, ros2_bag, storage_file, tiny_records
from bagtools import simple_log, write_ros1
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fgloc.errors import FglocError

EXAMPLES = int(os.environ.get("FGLOC_FUZZ_EXAMPLES", "12"))
MAX_SECONDS_PER_INPUT = 10.0  # a "hang": a reader must finish (or fail) well within this
FUZZ = settings(
    max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES <= 12, database=None if EXAMPLES <= 12 else settings.default.database,
    suppress_health_check=list(HealthCheck),
)

edits = st.lists(st.tuples(st.floats(0, 0.9999), st.integers(0, 255)), max_size=12)
truncation = st.none() | st.integers(0, 4000)
insertion = st.none() | st.tuples(st.floats(0, 1), st.binary(max_size=64))


def ends_well(read, *args, **kwargs) -> None:
    """`read(*args)` returns or raises FglocError, in bounded time."""
    start = time.monotonic()
    try:
        read(*args, **kwargs)
    except FglocError as err:
        text = str(err)
        assert "\n" not in text, text  # one line for the CLI
    assert time.monotonic() - start < MAX_SECONDS_PER_INPUT


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    root = tmp_path_factory.mktemp("seeds")
    ros1 = write_ros1(root / "seed.bag", simple_log(n=6)).read_bytes()
    result = tiny_records(n_odom=8)
    sqlite = ros2_bag(root / "sqlite", result)
    mcap = ros2_bag(root / "mcap", result, storage="mcap")
    return {"root": root, "ros1": ros1, "sqlite": sqlite, "mcap": mcap}


def _read_log(path):
    from fgloc.io import read_log

    return read_log(path, require=())


@FUZZ
@given(edits=edits, cut=truncation, ins=insertion)
def test_fuzz_ros1_bag(seeds, tmp_path_factory, edits, cut, ins):
    path = tmp_path_factory.mktemp("ros1") / "f.bag"
    data = mutate(seeds["ros1"], edits, cut, ins)
    if cut is None or cut >= 13:  # keep the magic most of the time so the parser is reached
        data = b"#ROSBAG V2.0\n" + data[13:]
    path.write_bytes(data)
    ends_well(_read_log, path)


@pytest.mark.parametrize("storage", ["sqlite", "mcap"])
@FUZZ
@given(edits=edits, cut=st.none() | st.integers(0, 20000), ins=insertion, meta_edits=st.lists(st.tuples(st.floats(0, 0.9999), st.sampled_from(b" :-\n0123456789abz[]{}&*!'\"\t#")), max_size=3))
def test_fuzz_ros2_bag(seeds, tmp_path_factory, storage, edits, cut, ins, meta_edits):
    bag = tmp_path_factory.mktemp("ros2") / "bag"
    shutil.copytree(seeds[storage], bag)
    store = storage_file(bag)
    store.write_bytes(mutate(store.read_bytes(), edits, cut, ins))
    meta = bag / "metadata.yaml"
    meta.write_bytes(mutate(meta.read_bytes(), meta_edits))
    ends_well(_read_log, bag)


NUMBERS = st.sampled_from(["nan", "inf", "-inf", "1e308", "-1e308", "1e999999999", "0", "-1", "99999999999999999999", "0x10", "", "1.5", "abc", "1_0", "-0", "\x00", "9e9"])

CARMEN_SEED = (
    "# CARMEN log\n"
    "PARAM robot_front_laser_max 80\n"
    "ODOM 0.0 0.0 0.0 0.1 0.0 0.0 1000.0 host 0.0\n"
    "FLASER 5 1.0 2.0 3.0 2.0 1.0 0.1 0.0 0.0 0.0 0.0 0.0 1000.05 host 0.0\n"
    "ODOM 0.1 0.0 0.01 0.1 0.0 0.0 1000.1 host 0.1\n"
    "ROBOTLASER1 0 -1.5708 3.1416 0.7854 80.0 0.01 0 5 1.0 2.0 3.0 2.0 1.0 0 0.1 0.0 0.0 0.1 0.0 0.0 0.1 0.0 0 0 0 1000.15 host 0.15\n"
    "ODOM 0.2 0.0 0.02 0.1 0.0 0.0 1000.2 host 0.2\n"
)


def mutate_words(text: str, draws) -> str:
    """Replace, drop or duplicate words of a text at drawn positions."""
    words = [line.split(" ") for line in text.splitlines()]
    for (li, wi, action, value) in draws:
        line = words[li % len(words)]
        i = wi % len(line)
        if action == 0:
            line[i] = value
        elif action == 1 and len(line) > 1:
            del line[i]
        else:
            line.insert(i, value)
    return "\n".join(" ".join(w) for w in words) + "\n"


word_edits = st.lists(st.tuples(st.integers(0, 50), st.integers(0, 50), st.integers(0, 2), NUMBERS | st.text(max_size=6)), max_size=8)


@FUZZ
@given(draws=word_edits, gz=st.booleans(), cut=st.none() | st.integers(0, 400), raw=st.none() | st.binary(max_size=300))
def test_fuzz_carmen(tmp_path_factory, draws, gz, cut, raw):
    from fgloc.io.carmen import read_carmen

    data = raw if raw is not None else mutate_words(CARMEN_SEED, draws).encode("utf-8", "surrogatepass")
    if gz:
        data = gzip.compress(data)
    if cut is not None:
        data = data[:cut]
    path = tmp_path_factory.mktemp("carmen") / ("f.clf.gz" if gz else "f.clf")
    path.write_bytes(data)
    ends_well(read_carmen, path)


TUM_SEED = "1.0 0 0 0 0 0 0 1\n1.5 0.5 0 0 0 0 0.1 0.995\n2.0 1 0 0 0 0 0 1\n"
REL_SEED = "1.0 1.5 0.5 0 0 0 0 0.1\n1.5 2.0 0.5 0 0 0 0 0\n"


@FUZZ
@given(draws=word_edits, cov=st.booleans())
def test_fuzz_tum_and_covariance(tmp_path_factory, draws, cov):
    from fgloc.io.tum import read_tum

    root = tmp_path_factory.mktemp("tum")
    (root / "est.tum").write_text(mutate_words(TUM_SEED, draws) if not cov else TUM_SEED, errors="surrogatepass")
    if cov:
        row = ",".join(["0"] * 36)
        text = "stamp," + ",".join(f"c{i}" for i in range(36)) + "\n" + "".join(f"{t},{row}\n" for t in ("1.0", "1.5", "2.0"))
        (root / "est.cov.csv").write_text(mutate_words(text.replace(",", " "), draws).replace(" ", ","), errors="surrogatepass")
    ends_well(read_tum, root / "est.tum")


@FUZZ
@given(draws=word_edits)
def test_fuzz_relations(tmp_path_factory, draws):
    from fgloc.io.relations import read_relations

    path = tmp_path_factory.mktemp("rel") / "f.relations"
    path.write_text(mutate_words(REL_SEED, draws), errors="surrogatepass")
    ends_well(read_relations, path)


MAP_SEED = "image: m.pgm\nresolution: 0.05\norigin: [-1.0, -2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n"
PGM_SEED = b"P5\n# c\n4 3\n255\n" + bytes([0, 254, 205, 0] * 3)
YAML_TOKENS = st.sampled_from(["nan", ".nan", ".inf", "-.inf", "1e400", "-0.05", "[]", "{}", "~", "[1, 2]", "&a [*a]", "!!python/object:os.system", "../m.pgm", "/etc/passwd", "'m\\x00.pgm'", "true", "0x1F", "m.png", "[[[[[[[[[[1]]]]]]]]]]"])


@FUZZ
@given(draws=st.lists(st.tuples(st.integers(0, 10), st.integers(0, 5), st.integers(0, 2), YAML_TOKENS | NUMBERS), max_size=5),
       pgm_edits=edits, pgm_cut=st.none() | st.integers(0, 40), header=st.none() | st.sampled_from([b"P5 99999999 99999999 255\n", b"P5 " + b"9" * 40 + b" 1 255\n", b"P2\n4 3\n255\n" + b"1 " * 12, b"P5\n" + b"#" * 5000 + b"\n4 3\n255\n", b"P5 4 3 70000\n", b"P2 4 3 255 -1 -1 -1 -1 -1 -1 -1 -1 -1 -1 -1 -1"]))
def test_fuzz_map(tmp_path_factory, draws, pgm_edits, pgm_cut, header):
    from fgloc.io.mapfile import read_map

    root = tmp_path_factory.mktemp("map")
    (root / "m.yaml").write_text(mutate_words(MAP_SEED, draws), errors="surrogatepass")
    pgm = header if header is not None else mutate(PGM_SEED, pgm_edits, pgm_cut)
    (root / "m.pgm").write_bytes(pgm)
    ends_well(read_map, root / "m.yaml")


CONFIG_SEED = "input:\n  scan_topic: /scan\n  static_tfs: [[base_link, laser, 0.1, 0, 0, 0, 0, 0]]\nodom:\n  initial_pose: [1.0, 2.0, 0.5]\n  interpolation: linear\n"


@FUZZ
@given(draws=st.lists(st.tuples(st.integers(0, 10), st.integers(0, 10), st.integers(0, 2), YAML_TOKENS | NUMBERS), max_size=5))
def test_fuzz_fgloc_config(tmp_path_factory, draws):
    from fgloc.config import load_config

    path = tmp_path_factory.mktemp("cfg") / "c.yaml"
    path.write_text(mutate_words(CONFIG_SEED, draws), errors="surrogatepass")
    ends_well(load_config, path)
