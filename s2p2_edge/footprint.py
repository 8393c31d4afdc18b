"""The wheelchair's footprint, and the test of it on a grid of cells at any pose along a path.

The footprint is a ``length_m`` x ``width_m`` rectangle centred on the reference point (midway between
the drive wheels, where a differential drive turns in place), x forward, y left (projected body frame,
metres, radians). A path is checked for the footprint grown by ``margin_m`` on every side and turned
by up to ``heading_tol_deg`` either way from the path's direction. That is the **tracking contract** a
motion controller following a published path must keep: its reference point within ``margin_m`` of
the path, its heading within ``heading_tol_deg`` of the path's direction, and turning in place where
the path turns faster than it can follow.

:class:`FootprintTable` precomputes, for every range of headings (``bins`` over [0, pi): the rectangle
is symmetric under a half turn) and every quarter of a cell the reference point may lie in, the cell
offsets the grown, swept footprint can touch. A pose is then tested by gathering its cells. The table
is conservative by construction: a cell is listed when any part of its square meets the footprint for
some reference point in that quarter cell and some heading in the bin widened by the tolerance.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, cast

import cv2
import numpy as np

from .errors import UsageError
from .geometry import GridSpec

#: Fine pixels per cell when rasterising the swept footprint (at most), and the pixel size aimed at (metres).
_FINE = 16
_FINE_PX_M = 0.0065
#: The reference point's position within its cell is quantised into this many parts per axis.
_SUB = 4


@dataclass(frozen=True)
class Footprint:
    """The chair's body and the tracking contract its paths are checked for (metres, degrees)."""

    length_m: float = 1.0
    width_m: float = 0.5
    margin_m: float = 0.05  # the controller keeps the reference point this close to the path ...
    heading_tol_deg: float = 10.0  # ... and its heading this close to the path's direction
    bins: int = 32  # heading ranges over [0, 180) degrees (5.6 deg each: a bin widens the tolerance by half)

    def __post_init__(self) -> None:
        for name in ("length_m", "width_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise UsageError(f"footprint {name} must be finite and > 0, got {value!r}")
        for name in ("margin_m", "heading_tol_deg"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise UsageError(f"footprint {name} must be finite and >= 0, got {value!r}")
        if self.heading_tol_deg > 45.0:
            raise UsageError(f"footprint heading_tol_deg must be at most 45, got {self.heading_tol_deg!r}")
        if not (isinstance(self.bins, int) and 1 <= self.bins <= 64):
            raise UsageError(f"footprint bins must be an integer in [1, 64], got {self.bins!r}")

    @classmethod
    def parse(cls, text: str) -> "Footprint":
        """'LENGTH,WIDTH[,MARGIN]' in metres (the rest of the contract at its defaults); UsageError when bad."""
        try:
            values = [float(v) for v in str(text).split(",")]
        except ValueError:
            values = []
        if len(values) not in (2, 3):
            raise UsageError(f"a footprint is LENGTH,WIDTH[,MARGIN] in metres, e.g. 1.0,0.5; got '{text}'")
        return cls(*cast(list[Any], values))  # 2 or 3 floats (checked above): length, width[, margin]

    @property
    def reach_m(self) -> float:
        """How far the grown footprint reaches from the reference point (what turning in place sweeps)."""
        return math.hypot(self.length_m / 2.0 + self.margin_m, self.width_m / 2.0 + self.margin_m)

    @property
    def inscribed_m(self) -> float:
        """The radius of the largest disk about the reference point inside the grown footprint: what the
        reference point keeps from obstacles and unseen ground sideways (the safety map's disk)."""
        return min(self.length_m, self.width_m) / 2.0 + self.margin_m

    @property
    def bin_width(self) -> float:
        """Radians of heading per bin."""
        return math.pi / self.bins

    def bin_of(self, heading) -> np.ndarray:
        """The bin index of each heading (radians, any range)."""
        h = np.mod(np.asarray(heading, dtype=np.float64), math.pi)
        return np.rint(h / self.bin_width).astype(np.int64) % self.bins

    def corners(self, heading: float = 0.0) -> np.ndarray:
        """(4, 2) corners of the grown footprint at ``heading`` about the reference point (x, y)."""
        hl, hw = self.length_m / 2.0 + self.margin_m, self.width_m / 2.0 + self.margin_m
        c, s = math.cos(heading), math.sin(heading)
        local = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
        return local @ np.array([[c, s], [-s, c]])


#: A hop shorter than this (a costmap cell, metres) gives a path no direction of its own (:func:`segment_headings`).
DIRECTION_HOP_M = 0.1


def segment_headings(chain: np.ndarray, min_len: float = DIRECTION_HOP_M, start: float = 0.0) -> np.ndarray:
    """The direction (radians) of each segment of the polyline ``chain`` (N >= 1, 2+) under the tracking
    contract: toward the first later point at least ``min_len`` (a grid cell) from the segment's start. A hop
    shorter than that (a grid planner's hop to its start cell's centre) gives no direction of its own, while
    the 25 nodes of a path shorter than 25 cells, all closer than a cell, still face the way the path goes.
    Where no later point lies that far, the heading before is kept (``start`` before the first segment).
    (N - 1,); the safety check tests the body at these headings and a controller keeps to them."""
    pts = np.asarray(chain, dtype=np.float64)[:, :2]
    n = len(pts) - 1
    heading = np.zeros(max(n, 0))
    if n <= 0:
        return heading
    ahead = np.hypot(pts[None, :, 0] - pts[:-1, None, 0], pts[None, :, 1] - pts[:-1, None, 1])  # (n, n + 1)
    far = (np.arange(n + 1)[None, :] > np.arange(n)[:, None]) & (ahead >= min_len)
    first = np.where(far.any(axis=1), far.argmax(axis=1), -1)
    last = start
    for i in range(n):
        j = int(first[i])
        if j > 0:
            last = math.atan2(pts[j, 1] - pts[i, 1], pts[j, 0] - pts[i, 0])
        heading[i] = last
    return heading


@dataclass(frozen=True)
class FootprintTable:
    """Cell offsets per (heading bin, quarter cell); see the module docstring."""

    footprint: Footprint
    resolution: float
    pad: int  # the largest offset, in cells: a grid padded by this many cells holds every footprint
    offsets: np.ndarray  # (bins * _SUB * _SUB, M, 2) int64 (d_row, d_col); short lists padded with their first offset
    # the offsets as flat indices into a padded grid of a given width (columns), made on first use per width;
    # every table its own (not shared by dataclasses.replace), and the offsets read-only, so it cannot go stale
    _flat: dict = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        self.offsets.setflags(write=False)
        object.__setattr__(self, "_flat", {})

    def index(
        self, points: np.ndarray, heading: np.ndarray, grid: GridSpec
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, table index) of poses ``points`` (S, 2) at ``heading`` (S,) on ``grid``."""
        fx = (points[:, 0] - grid.x_min) / grid.resolution
        fy = (points[:, 1] - grid.y_min) / grid.resolution
        rows, cols = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
        a = np.minimum((fx - rows) * _SUB, _SUB - 1).astype(np.int64)
        b = np.minimum((fy - cols) * _SUB, _SUB - 1).astype(np.int64)
        return rows, cols, (self.footprint.bin_of(heading) * _SUB + a) * _SUB + b

    def _cells(self, mask_padded: np.ndarray, points: np.ndarray, heading: np.ndarray, grid: GridSpec) -> np.ndarray:
        """(S, M): ``mask_padded`` at the cells each pose's grown footprint can touch (one gather from the flat
        mask: the checks run this for every pose of every path)."""
        rows, cols, idx = self.index(points, heading, grid)
        width = mask_padded.shape[1]
        flat = self._flat.get(width)
        if flat is None:  # a race makes it twice, alike: harmless
            flat = self._flat[width] = self.offsets[..., 0] * width + self.offsets[..., 1]
        base = (rows + self.pad) * width + (cols + self.pad)
        return np.ravel(mask_padded).take(base[:, None] + flat[idx])

    def clear(self, allowed_padded: np.ndarray, points: np.ndarray, heading: np.ndarray, grid: GridSpec) -> np.ndarray:
        """(S,) bool: whether each pose's grown footprint lies on allowed cells. ``allowed_padded`` is the
        grid's allowed mask padded by :attr:`pad` cells on every side; poses must lie on the grid."""
        return cast(np.ndarray, self._cells(allowed_padded, points, heading, grid).all(axis=1))

    def count(self, mask_padded: np.ndarray, points: np.ndarray, heading: np.ndarray, grid: GridSpec) -> np.ndarray:
        """(S,) int: how many cells of ``mask_padded`` (padded as for :meth:`clear`) each pose's grown footprint
        can touch; poses must lie on the grid."""
        return self._cells(mask_padded, points, heading, grid).sum(axis=1)


@functools.lru_cache(maxsize=8)
def footprint_table(footprint: Footprint, resolution: float) -> FootprintTable:
    """The offsets table for ``footprint`` on cells of ``resolution`` metres (computed once, cached)."""
    if not (math.isfinite(resolution) and resolution > 0):
        raise UsageError(f"resolution must be finite and > 0, got {resolution!r}")
    n = int(math.ceil(footprint.reach_m / resolution)) + 2
    fine_px = max(4, min(_FINE, int(math.ceil(resolution / _FINE_PX_M))))  # raster pixels per cell
    size = (2 * n + 1) * fine_px
    px = resolution / fine_px  # metres per fine pixel
    half = footprint.bin_width / 2.0 + math.radians(footprint.heading_tol_deg)
    # Consecutive rotated rectangles 2 degrees apart leave between them at most a sagitta of
    # reach * (1 - cos 1 deg), 0.1 mm at the chair's 0.63 m: far below the raster's dilation by a pixel.
    steps = max(2, int(math.ceil(2.0 * half / math.radians(2.0))) + 1)
    quarter = resolution / _SUB
    lists = []
    for k in range(footprint.bins):
        shapes = [
            footprint.corners(float(h))
            for h in np.linspace(k * footprint.bin_width - half, k * footprint.bin_width + half, steps)
        ]
        for a in range(_SUB):
            for b in range(_SUB):
                # The reference point anywhere in [a, a+1] x [b, b+1] quarters of the centre cell, whose
                # corner is at fine pixel (n * fine_px, n * fine_px).
                lo = np.array([a * quarter, b * quarter])
                box = lo + np.array([[0, 0], [quarter, 0], [quarter, quarter], [0, quarter]])
                fine: np.ndarray = np.zeros((size, size), np.uint8)
                for shape in shapes:
                    hull = (shape[:, None, :] + box[None, :, :]).reshape(-1, 2)
                    pix = hull / px + n * fine_px  # (x, y) -> fine (row, col)
                    pts = cv2.convexHull(np.rint(pix[:, ::-1] * 16).astype(np.int32))  # cv2 wants (col, row)
                    cv2.fillConvexPoly(fine, pts, 1, lineType=cv2.LINE_8, shift=4)
                fine = cv2.dilate(fine, np.ones((3, 3), np.uint8))  # rasterisation's own half pixel
                touched = fine.reshape(2 * n + 1, fine_px, 2 * n + 1, fine_px).max(axis=(1, 3)) > 0
                di, dj = np.nonzero(touched)
                lists.append(np.stack([di - n, dj - n], axis=1))
    width = max(len(x) for x in lists)
    offsets = np.zeros((len(lists), width, 2), np.int64)
    for i, x in enumerate(lists):
        offsets[i, : len(x)] = x
        offsets[i, len(x) :] = x[0]
    return FootprintTable(footprint, float(resolution), n, offsets)


@functools.lru_cache(maxsize=8)
def standing_area(footprint: Footprint, grid: GridSpec, pad: int) -> np.ndarray:
    """(rows + 2 pad, cols + 2 pad) bool on the padded grid: the ground around the chair where it stands that
    no forward camera sees but that its body may cover: every cell whose square comes within the grown
    footprint's reach plus one cell of the reference point (the origin) and lies behind it (centre x < 0),
    and what turning in place sweeps (reach plus a quarter cell's diagonal), in front of it as well. Computed
    once per footprint and grid (read-only)."""
    res = grid.resolution
    cx = grid.x_min + (np.arange(-pad, grid.rows + pad) + 0.5) * res
    cy = grid.y_min + (np.arange(-pad, grid.cols + pad) + 0.5) * res
    dx = np.maximum(np.abs(cx) - res / 2.0, 0.0)[:, None]
    dy = np.maximum(np.abs(cy) - res / 2.0, 0.0)[None, :]
    dist = np.hypot(dx, dy)
    behind = (cx < 0.0)[:, None] & (dist <= footprint.reach_m + res)
    area = behind | (dist <= footprint.reach_m + math.sqrt(2.0) * res / _SUB)
    area.flags.writeable = False  # cached: one per (footprint, grid), shared by every frame
    return area
