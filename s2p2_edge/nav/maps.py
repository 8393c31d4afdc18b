"""Whole-world occupancy maps for the global planner: from the synthetic world or ROS map files.

Frames and units: an :class:`OccupancyMap` lies in the **world frame** (x, y on the
ground, z up; metres). Its ``grid`` is a ``geometry.GridSpec`` exactly as in the rest
of the project: cell (row i, col j) covers x in [x_min + i res, x_min + (i+1) res) and
y in [y_min + j res, y_min + (j+1) res), i.e. **rows run along world x, columns along
world y**. Cells are ``geometry.FREE`` / ``OCCUPIED`` / ``UNKNOWN`` (int8).

ROS map files (the ``map_server`` format, ROS 1 and Nav2): a YAML file with

* ``image``: the image file, relative to the YAML file's folder (or absolute);
* ``resolution``: metres per pixel;
* ``origin``: ``[x, y, yaw]``, the pose of the image's **bottom-left pixel** (the corner
  of that pixel) in the world. Image columns run along world +x, image rows *downward*
  run along world -y; so image pixel (row r, col c) of an H-row image is our cell
  (i = c, j = H - 1 - r): ``cells = image[::-1, :].T``. A yaw other than 0 is refused
  (ROS documents that much of its own stack ignores it);
* ``negate`` (default 0), ``occupied_thresh`` (default 0.65), ``free_thresh`` (default
  0.196) and ``mode`` (default ``trinary``).

Pixel semantics, as ``map_server`` documents them. A pixel's value v is the mean of its
colour channels (alpha excluded), 0..255. Modes:

* ``trinary``: p = (255 - v) / 255, or v / 255 with ``negate``; p > occupied_thresh ->
  OCCUPIED, p < free_thresh -> FREE, otherwise UNKNOWN;
* ``scale``: as trinary, and any pixel that is not fully opaque (alpha < 255) is UNKNOWN.
  ROS would give the pixels between the thresholds a graded cost 1..99; this project's
  maps hold three values only, so they are UNKNOWN (never traversable: the conservative
  reading);
* ``raw``: v is the occupancy itself (8-bit images only, ``negate`` ignored): v in
  0..100 is compared with the thresholds as p = v / 100 (so 0 is FREE and 100 is
  OCCUPIED), and anything above 100 (255, i.e. -1) is UNKNOWN.

A bare ``.png`` / ``.pgm`` image (no YAML) is read in trinary mode with the default
thresholds; its resolution must then be given, its origin (bottom-left pixel corner,
world metres) defaults to (0, 0).

:func:`save_ros_map` writes YAML + PGM in trinary mode (0 occupied, 254 free, 205
unknown), which :func:`load_map` reads back exactly. Every problem with a map file
(missing, unreadable, corrupt, malformed) raises :class:`~s2p2_edge.errors.UsageError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from ..errors import UsageError
from ..geometry import FREE, OCCUPIED, UNKNOWN, GridSpec
from ..ppg.build import inflate_and_constrict
from ..ppg.costmap import Costmap

#: map_server's usual thresholds (what ROS's map_saver writes).
DEFAULT_OCCUPIED_THRESH = 0.65
DEFAULT_FREE_THRESH = 0.196
MODES = ("trinary", "scale", "raw")
IMAGE_SUFFIXES = (".png", ".pgm")
YAML_SUFFIXES = (".yaml", ".yml")

#: Pixel values that save_ros_map writes (what ROS's map_saver writes in trinary mode).
PGM_OCCUPIED, PGM_FREE, PGM_UNKNOWN = 0, 254, 205


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """A world-frame occupancy grid: ``cells[row, col]`` with rows along world x, columns along y.

    ``cells`` is stored as a read-only int8 copy holding only FREE / OCCUPIED / UNKNOWN.
    Maps compare (and hash) by identity, so a planner can cache per map object.
    """

    grid: GridSpec
    cells: np.ndarray

    def __post_init__(self) -> None:
        cells = np.asarray(self.cells)
        if cells.shape != self.grid.shape:
            raise UsageError(f"map cells are {cells.shape} but the grid is {self.grid.shape}")
        if not np.isin(cells, (FREE, OCCUPIED, UNKNOWN)).all():
            raise UsageError(f"map cells must be FREE ({FREE}), OCCUPIED ({OCCUPIED}) or UNKNOWN ({UNKNOWN})")
        if not (self.grid.resolution > 0 and math.isfinite(self.grid.resolution)):
            raise UsageError(f"map resolution must be positive, got {self.grid.resolution}")
        cells = cells.astype(np.int8, copy=True)
        cells.setflags(write=False)
        object.__setattr__(self, "cells", cells)

    @classmethod
    def from_world(cls, world, resolution: float = 0.05) -> "OccupancyMap":
        """The synthetic ``world``'s whole-world occupancy (``World.occupancy_map``), world frame."""
        world_map = world.occupancy_map(resolution)
        return cls(world_map.grid, world_map.data)

    @property
    def resolution(self) -> float:
        return self.grid.resolution

    @property
    def origin(self) -> tuple[float, float]:
        """World (x, y) of the corner of cell (0, 0), metres."""
        return self.grid.x_min, self.grid.y_min

    def free_area_m2(self) -> float:
        """Area of the FREE cells in square metres."""
        return float(np.count_nonzero(self.cells == FREE)) * self.grid.resolution**2

    def lookup(self, points_w: np.ndarray) -> np.ndarray:
        """Cell values at (N, 2) world points (metres); UNKNOWN off the map."""
        rows, cols = self.grid.to_cells(np.atleast_2d(points_w))
        inside = self.grid.contains(rows, cols)
        out = np.full(rows.shape, UNKNOWN, dtype=np.int8)
        out[inside] = self.cells[rows[inside], cols[inside]]
        return out

    def to_costmap(self, inflate_m: float) -> Costmap:
        """A ppg ``Costmap`` on the same world-frame grid for a point robot.

        OCCUPIED grows by a disk of ``inflate_m`` metres (the robot's radius), as the PPG
        inflates; UNKNOWN stays UNKNOWN (never traversable); FREE is not constricted. Off
        the grid counts as not traversable for the planners.
        """
        if not (inflate_m >= 0 and math.isfinite(inflate_m)):
            raise UsageError(f"inflate_m must be finite and >= 0, got {inflate_m}")
        cells = inflate_and_constrict(
            self.cells == FREE, self.cells == OCCUPIED, self.grid.resolution, 0.0, float(inflate_m)
        )
        return Costmap(self.grid, cells)


# --------------------------------------------------------------------------- loading


def load_map(
    path: str | Path, resolution: float | None = None, origin: tuple[float, float] = (0.0, 0.0)
) -> OccupancyMap:
    """Read a ROS map (``.yaml`` + image) or a bare ``.png`` / ``.pgm`` image (see the module docstring).

    ``resolution`` (metres per pixel) and ``origin`` (world x, y of the bottom-left pixel's
    corner) apply to a bare image only, which needs ``resolution``; a YAML file's own
    values are used for a ROS map. Raises ``UsageError`` for any problem with the files.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in YAML_SUFFIXES + IMAGE_SUFFIXES:
        raise UsageError(
            f"map file {path}: unknown format {path.suffix!r}; expected a ROS map "
            f"YAML file (.yaml) or an image (.png, .pgm)"
        )
    if not path.is_file():
        raise UsageError(f"map file not found: {path}")
    if suffix in YAML_SUFFIXES:
        return _load_ros_yaml(path)
    if resolution is None:
        raise UsageError(f"map image {path} has no YAML file, so its resolution (metres per pixel) must be given")
    res = _positive(resolution, "resolution", path)
    ox, oy, _ = _origin(origin, path)
    cells = image_to_cells(
        _read_image(path, path), "trinary", False, DEFAULT_OCCUPIED_THRESH, DEFAULT_FREE_THRESH, path
    )
    return _map_from_image_cells(cells, ox, oy, res)


def _load_ros_yaml(path: Path) -> OccupancyMap:
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as err:
        raise UsageError(f"cannot read map file {path}: {err.strerror}") from None
    except UnicodeDecodeError:
        raise UsageError(f"map file {path} is not a text (YAML) file") from None
    except yaml.YAMLError as err:
        raise UsageError(f"map file {path} is not valid YAML: {str(err).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise UsageError(f"map file {path} must hold a YAML mapping with the keys image, resolution and origin")
    for key in ("image", "resolution", "origin"):
        if key not in data:
            raise UsageError(
                f"map file {path} lacks the key {key!r} (ROS map_server needs image, resolution and origin)"
            )
    if not isinstance(data["image"], str) or not data["image"]:
        raise UsageError(f"map file {path}: 'image' must be a file name, got {data['image']!r}")
    res = _positive(data["resolution"], "resolution", path)
    ox, oy, yaw = _origin(data["origin"], path)
    if abs(yaw) > 1e-9:
        raise UsageError(
            f"map file {path}: origin yaw {yaw:g} rad is not supported; only unrotated maps "
            f"(yaw 0) can be used (ROS itself ignores the yaw in most places); set it to 0 "
            f"or rotate the image"
        )
    mode = data.get("mode", "trinary")
    if mode not in MODES:
        raise UsageError(f"map file {path}: mode must be one of {', '.join(MODES)}, got {mode!r}")
    negate = data.get("negate", 0)
    if negate not in (0, 1):  # True / False and 1.0 / 0.0 compare equal to 1 / 0
        raise UsageError(f"map file {path}: negate must be 0 or 1, got {negate!r}")
    occ = _fraction(data.get("occupied_thresh", DEFAULT_OCCUPIED_THRESH), "occupied_thresh", path)
    free = _fraction(data.get("free_thresh", DEFAULT_FREE_THRESH), "free_thresh", path)
    if not free <= occ:
        raise UsageError(f"map file {path}: free_thresh ({free:g}) must not exceed occupied_thresh ({occ:g})")
    image_path = Path(data["image"])
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    if not image_path.is_file():
        raise UsageError(f"map image not found: {image_path} (named by {path})")
    cells = image_to_cells(_read_image(image_path, path), mode, bool(negate), occ, free, image_path)
    return _map_from_image_cells(cells, ox, oy, res)


def _read_image(image_path: Path, named_by: Path) -> np.ndarray:
    """The image as stored (grey, BGR or BGRA; 8 or 16 bit); UsageError when unreadable or corrupt."""
    try:
        raw = np.fromfile(image_path, dtype=np.uint8)
    except OSError as err:
        raise UsageError(f"cannot read map image {image_path}: {err.strerror}") from None
    image = None
    if raw.size:
        try:
            image = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED)
        except cv2.error:
            image = None
    if image is None or image.size == 0:
        where = "" if image_path == named_by else f" (named by {named_by})"
        raise UsageError(f"map image {image_path}{where} is empty, corrupt or not a PNG/PGM image")
    return image


def image_to_cells(
    image: np.ndarray, mode: str, negate: bool, occupied_thresh: float, free_thresh: float, source: Path | str = "image"
) -> np.ndarray:
    """Image pixels -> FREE / OCCUPIED / UNKNOWN in image layout (row 0 at the top), per the module docstring."""
    img = np.asarray(image)
    if img.dtype == np.uint8:
        scale = 1.0
    elif img.dtype == np.uint16 and mode != "raw":
        scale = 255.0 / 65535.0
    else:
        raise UsageError(
            f"map image {source}: unsupported pixel type {img.dtype} for mode {mode} "
            f"(expected 8-bit{'' if mode == 'raw' else ' or 16-bit'} pixels)"
        )
    alpha = None
    if img.ndim == 2:
        value = img.astype(np.float64)
    elif img.ndim == 3 and img.shape[2] in (2, 3, 4):
        colour = 1 if img.shape[2] == 2 else 3
        value = img[..., :colour].astype(np.float64).mean(axis=2)
        if img.shape[2] in (2, 4):
            alpha = img[..., -1]
    else:
        raise UsageError(f"map image {source}: unsupported image shape {img.shape}")
    value *= scale
    cells = np.full(value.shape, UNKNOWN, dtype=np.int8)
    if mode == "raw":
        v = np.rint(value)
        p = v / 100.0
        valid = v <= 100
        cells[valid & (p > occupied_thresh)] = OCCUPIED
        cells[valid & (p < free_thresh)] = FREE
        return cells
    p = value / 255.0 if negate else (255.0 - value) / 255.0
    cells[p > occupied_thresh] = OCCUPIED
    cells[p < free_thresh] = FREE
    if mode == "scale" and alpha is not None:
        cells[alpha < np.iinfo(alpha.dtype).max] = UNKNOWN
    return cells


def _map_from_image_cells(image_cells: np.ndarray, ox: float, oy: float, res: float) -> OccupancyMap:
    """Image layout (row 0 at the top, bottom-left pixel at the origin) -> our rows-along-x layout."""
    height, width = image_cells.shape
    cells = np.ascontiguousarray(image_cells[::-1, :].T)
    return OccupancyMap(GridSpec(x_min=ox, y_min=oy, rows=width, cols=height, resolution=res), cells)


def _positive(value, name: str, path: Path) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise UsageError(f"map {path}: {name} must be a number, got {value!r}") from None
    if not (out > 0 and math.isfinite(out)):
        raise UsageError(f"map {path}: {name} must be positive and finite, got {value!r}")
    return out


def _fraction(value, name: str, path: Path) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise UsageError(f"map file {path}: {name} must be a number, got {value!r}") from None
    if not 0.0 <= out <= 1.0:
        raise UsageError(f"map file {path}: {name} must lie in [0, 1], got {value!r}")
    return out


def _origin(value, path: Path) -> tuple[float, float, float]:
    """(x, y, yaw) from an [x, y] or [x, y, yaw] sequence."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) not in (2, 3):
        raise UsageError(f"map {path}: origin must be [x, y, yaw] (metres, metres, radians), got {value!r}")
    try:
        vals = [float(v) for v in value]
    except (TypeError, ValueError):
        raise UsageError(f"map {path}: origin must hold numbers, got {value!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise UsageError(f"map {path}: origin must be finite, got {value!r}")
    return vals[0], vals[1], (vals[2] if len(vals) == 3 else 0.0)


# --------------------------------------------------------------------------- saving


def save_ros_map(occupancy_map: OccupancyMap, yaml_path: str | Path) -> tuple[Path, Path]:
    """Write ``occupancy_map`` as a ROS map: ``yaml_path`` and a PGM beside it (same stem).

    Trinary mode, negate 0, thresholds 0.65 / 0.196; pixels 0 = occupied, 254 = free,
    205 = unknown; origin = the grid's (x_min, y_min, 0). Returns (yaml path, image path).
    """
    yaml_path = Path(yaml_path)
    if yaml_path.suffix.lower() not in YAML_SUFFIXES:
        raise UsageError(f"a ROS map file must end in .yaml, got {yaml_path}")
    image_path = yaml_path.with_suffix(".pgm")
    cells = occupancy_map.cells
    pixels = np.full(cells.shape, PGM_UNKNOWN, dtype=np.uint8)
    pixels[cells == OCCUPIED] = PGM_OCCUPIED
    pixels[cells == FREE] = PGM_FREE
    image = np.ascontiguousarray(pixels.T[::-1, :])  # the inverse of image[::-1, :].T
    ok, encoded = cv2.imencode(".pgm", image)
    if not ok:
        raise UsageError(f"cannot encode the map as PGM for {image_path}")
    grid = occupancy_map.grid
    meta = {
        "image": image_path.name,
        "mode": "trinary",
        "resolution": float(grid.resolution),
        "origin": [float(grid.x_min), float(grid.y_min), 0.0],
        "negate": 0,
        "occupied_thresh": DEFAULT_OCCUPIED_THRESH,
        "free_thresh": DEFAULT_FREE_THRESH,
    }
    try:
        yaml_path.parent.mkdir(parents=True, exist_ok=True)
        image_path.write_bytes(encoded.tobytes())
        yaml_path.write_text(yaml.safe_dump(meta, sort_keys=False))
    except OSError as err:
        raise UsageError(f"cannot write the map {yaml_path}: {err.strerror}") from None
    return yaml_path, image_path
