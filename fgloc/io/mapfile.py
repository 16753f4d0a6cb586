"""ROS map_server maps: YAML + image, read and written with map_server's semantics.

Reading follows nav2_map_server's loader: the pixel shade s = mean of the channels / 255,
occupancy p = s if `negate` else 1 - s; `trinary`: p > occupied_thresh -> 100, p < free_thresh
-> 0, else -1; `scale`: the same but values in between become rint(100 (p - free) / (occ - free))
and transparent pixels -1; `raw`: the pixel value itself when it is 0..100, else -1. The image's
top row is the grid's highest row. `image` is relative to the YAML's folder.

Writing follows map_saver: `trinary` writes free 254, occupied 0, unknown 205 with
free_thresh 0.196 (so that 205 reads back as unknown); `raw` writes the cell values, unknown 255.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

import numpy as np
import yaml

from fgloc.errors import MapError
from fgloc.io.safeyaml import load_yaml, regular_file
from fgloc.maps.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid

__all__ = ["MAX_MAP_CELLS", "read_map", "read_pgm", "write_map", "write_pgm"]

log = logging.getLogger(__name__)

# 25 M cells: 250 m x 250 m at 5 cm (a large warehouse); the estimators build fields of several
# bytes a cell, so a larger map would cost gigabytes. Checked from the image header, before decoding.
MAX_MAP_CELLS = 25_000_000
MAX_YAML_BYTES = 1_000_000
_MODES = ("trinary", "scale", "raw")
_REQUIRED = ("image", "resolution", "origin", "occupied_thresh", "free_thresh", "negate")


def read_pgm(path: Path, *, max_cells: int = MAX_MAP_CELLS) -> np.ndarray:
    """Read a P2 (ASCII) or P5 (binary) PGM into an H x W array of shades in [0, 1]
    (top image row first)."""
    try:
        size = path.stat().st_size
        if size > max_cells * 8 + 65536:  # an ASCII raster needs at most ~7 bytes a cell
            raise MapError(f"map image of {size} bytes is over the limit for {max_cells} cells", path)
        raw = path.read_bytes()
    except OSError as err:
        raise MapError(f"cannot read map image: {err.strerror}", path) from err
    if raw[:2] not in (b"P2", b"P5"):
        raise MapError("not a PGM image (expected a P2 or P5 header)", path)
    # header: magic, width, height, maxval, separated by whitespace, '#' comments to end of line
    pos, fields = 2, []
    token = re.compile(rb"\s*(?:#[^\n]*\n\s*)*(\d+)")
    for _ in range(3):
        m = token.match(raw, pos)
        if m is None or len(m.group(1)) > 12:
            raise MapError("malformed PGM header", path)
        fields.append(int(m.group(1)))
        pos = m.end()
    width, height, maxval = fields
    if width <= 0 or height <= 0 or not 0 < maxval < 65536:
        raise MapError(f"malformed PGM header: {width} x {height}, maxval {maxval}", path)
    if width * height > max_cells:
        raise MapError(f"map image of {width} x {height} cells is over the limit of {max_cells}", path)
    if raw[:2] == b"P5":
        pos += 1  # exactly one whitespace byte before the raster
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype("u1")
        need = width * height * dtype.itemsize
        if len(raw) - pos < need:
            raise MapError(f"PGM raster is truncated ({len(raw) - pos} of {need} bytes)", path)
        pixels = np.frombuffer(raw, dtype=dtype, count=width * height, offset=pos)
    else:
        body = re.sub(rb"#[^\n]*", b" ", raw[pos:]).split()
        if len(body) < width * height:
            raise MapError(f"PGM raster is truncated ({len(body)} of {width * height} values)", path)
        try:
            pixels = np.array(body[: width * height], dtype=np.int64)
        except ValueError as err:
            raise MapError("PGM raster holds a value that is not a number", path) from err
        if pixels.min() < 0 or pixels.max() > maxval:
            raise MapError(f"PGM raster holds values outside 0..{maxval}", path)
    return pixels.reshape(height, width).astype(float) / maxval


def _read_image(path: Path, max_cells: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Shades (H x W in [0, 1]) and, for images with alpha, the alpha channel in [0, 1]."""
    regular_file(path, MapError, "map image")
    try:
        with open(path, "rb") as fh:
            magic = fh.read(2)
    except OSError as err:
        raise MapError(f"cannot read map image: {err.strerror}", path) from err
    if path.suffix.lower() in (".pgm", ".pnm") or magic in (b"P2", b"P5"):
        return read_pgm(path, max_cells=max_cells), None
    from PIL import Image

    try:
        Image.MAX_IMAGE_PIXELS = max_cells
        with Image.open(path) as img:
            if img.width * img.height > max_cells:
                raise MapError(f"map image of {img.width} x {img.height} cells is over the limit of {max_cells}", path)
            arr = np.asarray(img.convert("RGBA" if "A" in img.getbands() else "RGB"))  # uint8: 3-4 bytes a cell
    except MapError:
        raise
    except Image.DecompressionBombError as err:  # PIL's own header check (at twice MAX_IMAGE_PIXELS)
        raise MapError(f"map image is over the limit of {max_cells} cells ({err.args[0].split('(')[1].split(')')[0]})", path) from err
    except Exception as err:  # PIL raises many types for bad files
        raise MapError(f"cannot decode map image ({err})", path) from err
    shade = arr[:, :, :3].sum(axis=2, dtype=np.uint16) / 765.0  # mean of the channels / 255
    return shade, (arr[:, :, 3] / 255.0 if arr.shape[2] == 4 else None)


def _field(doc: dict, key: str, kind: type, path: Path):
    value = doc[key]
    try:
        if kind is float:
            if isinstance(value, bool):
                raise TypeError
            out = float(value)
            if not np.isfinite(out):
                raise ValueError
            return out
        if kind is int:
            return int(bool(value)) if isinstance(value, bool) else int(value)
        return kind(value)
    except (TypeError, ValueError, OverflowError) as err:  # OverflowError: int(.inf)
        raise MapError(f"map YAML field '{key}' must be a {kind.__name__}, got {value!r}", path) from err


def read_map(yaml_path: str | Path, *, allow_outside: bool = False, max_cells: int = MAX_MAP_CELLS) -> OccupancyGrid:
    """Load a map_server map. The image must lie in the YAML's folder (or below it) unless
    `allow_outside` is set."""
    path = Path(yaml_path)
    doc = load_yaml(path, MapError, "map YAML", max_bytes=MAX_YAML_BYTES)
    if not isinstance(doc, dict):
        raise MapError("map YAML must be a mapping of map_server fields", path)
    missing = [k for k in _REQUIRED if k not in doc]
    if missing:
        raise MapError(f"map YAML lacks required field(s): {', '.join(missing)}", path)

    resolution = _field(doc, "resolution", float, path)
    if resolution <= 0:
        raise MapError(f"map resolution must be positive, got {resolution}", path)
    origin = doc["origin"]
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise MapError(f"map origin must be [x, y, yaw], got {origin!r}", path)
    try:
        origin = tuple(float(v) for v in origin)
    except (TypeError, ValueError) as err:
        raise MapError(f"map origin must be three numbers, got {doc['origin']!r}", path) from err
    if not np.all(np.isfinite(origin)):
        raise MapError(f"map origin must be finite, got {doc['origin']!r}", path)
    occ_th = _field(doc, "occupied_thresh", float, path)
    free_th = _field(doc, "free_thresh", float, path)
    if not 0.0 <= free_th < occ_th <= 1.0:
        raise MapError(f"need 0 <= free_thresh < occupied_thresh <= 1, got {free_th}, {occ_th}", path)
    negate = _field(doc, "negate", int, path)
    mode = str(doc.get("mode", "trinary")).lower()
    if mode not in _MODES:
        raise MapError(f"map mode must be one of {', '.join(_MODES)}, got {doc['mode']!r}", path)
    image = doc["image"]
    if not isinstance(image, str) or not image or "\x00" in image or len(image) > 4096:
        raise MapError(f"map YAML field 'image' must be a file name, got {image!r}", path)

    image_path = Path(image)
    if image_path.is_absolute():
        if not allow_outside:
            raise MapError(f"map image path {image} is absolute; allow it explicitly (--allow-map-outside) to load it", path)
    else:
        image_path = path.parent / image_path
        if not allow_outside:
            root = os.path.realpath(path.parent)
            if os.path.commonpath([root, os.path.realpath(image_path)]) != root:
                raise MapError(f"map image {image} lies outside the YAML's folder (--allow-map-outside loads it)", path)
    if not image_path.is_file():
        raise MapError(f"map image {image} not found", path)

    shade, alpha = _read_image(image_path, max_cells)
    occ = shade if negate else 1.0 - shade
    if mode == "trinary":
        data = np.full(shade.shape, UNKNOWN, dtype=np.int8)
        data[occ > occ_th] = OCCUPIED
        data[occ < free_th] = FREE
    elif mode == "scale":
        data = np.rint((occ - free_th) / (occ_th - free_th) * 100.0).clip(-1, 100).astype(np.int8)
        data[occ > occ_th] = OCCUPIED
        data[occ < free_th] = FREE
        if alpha is not None:
            data[alpha < 1.0] = UNKNOWN
    else:  # raw
        value = np.round(shade * 255.0)
        data = np.where((value >= 0) & (value <= 100), value, UNKNOWN).astype(np.int8)
    return OccupancyGrid(data[::-1].copy(), resolution, origin, occupied_thresh=occ_th, free_thresh=free_th)


def write_pgm(path: Path, pixels: np.ndarray) -> None:
    """Write an H x W uint8 array (top row first) as a binary P5 PGM."""
    pixels = np.asarray(pixels, dtype=np.uint8)
    header = f"P5\n# fgloc\n{pixels.shape[1]} {pixels.shape[0]}\n255\n".encode()
    path.write_bytes(header + pixels.tobytes())


def write_map(grid: OccupancyGrid, yaml_path: str | Path, *, mode: str = "trinary") -> Path:
    """Write `grid` as YAML + PGM (the image beside the YAML, same stem). Both files are
    written to temporary names first and renamed, so a failure leaves no partial map."""
    from fgloc.io.atomic import atomic_path

    if mode not in ("trinary", "raw"):
        raise ValueError("write_map writes 'trinary' or 'raw' maps")
    yaml_path = Path(yaml_path)
    image_path = yaml_path.with_suffix(".pgm")
    data = grid.data[::-1]  # image top row = highest y
    if mode == "trinary":
        pixels = np.full(data.shape, 205, dtype=np.uint8)
        pixels[(data >= 0) & (data <= round(grid.free_thresh * 100))] = 254
        pixels[data >= round(grid.occupied_thresh * 100)] = 0
        free_th, occ_th = 0.196, 0.65
    else:
        pixels = np.where((data >= 0) & (data <= 100), data, 255).astype(np.uint8)
        free_th, occ_th = grid.free_thresh, grid.occupied_thresh
    doc = {
        "image": image_path.name,
        "mode": mode,
        "resolution": float(grid.resolution),
        "origin": [float(v) for v in grid.origin],
        "negate": 0,
        "occupied_thresh": occ_th,
        "free_thresh": free_th,
    }
    with atomic_path(image_path) as tmp_img, atomic_path(yaml_path) as tmp_yaml:
        write_pgm(tmp_img, pixels)
        tmp_yaml.write_text(yaml.safe_dump(doc, sort_keys=False))
    return yaml_path
