"""Costmaps in the projected body frame (S2P2 Algorithm 1).

A :class:`Costmap` is an occupancy grid (``geometry.GridSpec``, 0.1 m cells by
default) whose cells are ``geometry.FREE``, ``OCCUPIED`` or ``UNKNOWN``. After
:func:`build_costmap` the free area has been constricted and the occupied area
inflated by the robot's radius, so a planner may treat the robot as a point:
**only FREE cells are traversable**; unknown cells never are.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry import FREE, OCCUPIED, UNKNOWN, GridSpec


@dataclass
class Costmap:
    grid: GridSpec
    cells: np.ndarray  # (rows, cols) int8: FREE / OCCUPIED / UNKNOWN

    def __post_init__(self) -> None:
        if self.cells.shape != self.grid.shape:
            raise ValueError(f"cells are {self.cells.shape} but the grid is {self.grid.shape}")
        self.cells = np.asarray(self.cells, dtype=np.int8)

    @classmethod
    def filled(cls, grid: GridSpec, value: int = UNKNOWN) -> "Costmap":
        return cls(grid, np.full(grid.shape, value, dtype=np.int8))

    @property
    def traversable(self) -> np.ndarray:
        """Boolean (rows, cols): where the robot's reference point may be."""
        return self.cells == FREE

    @property
    def occupied(self) -> np.ndarray:
        return self.cells == OCCUPIED

    def traversable_at(self, points: np.ndarray) -> np.ndarray:
        """Whether each (N, 2) projected-body point lies in a traversable cell (off the grid: no)."""
        rows, cols = self.grid.to_cells(np.atleast_2d(points))
        inside = self.grid.contains(rows, cols)
        out = np.zeros(rows.shape, dtype=bool)
        out[inside] = self.traversable[rows[inside], cols[inside]]
        return out

    def clearance(self) -> np.ndarray:
        """(rows, cols) float32 signed distance in metres from each cell centre to the occupied area's edge:
        positive outside it (how far the nearest OCCUPIED cell is), negative inside (how far the nearest
        cell that is not). Cells count by their centres; with no occupied cell, every cell is as far as
        the grid's diagonal."""
        occupied = self.occupied
        res = self.grid.resolution
        if not occupied.any():
            return np.full(self.grid.shape, np.hypot(*self.grid.shape) * res, dtype=np.float32)
        outside = cv2.distanceTransform((~occupied).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        inside = cv2.distanceTransform(np.pad(occupied, 1).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[
            1:-1, 1:-1
        ]
        # a cell next to the edge is one cell (centre to centre) from it: half a cell from the edge itself
        return (np.where(occupied, 0.5 - inside, outside - 0.5) * res).astype(np.float32)

    def with_margin(self, margin_m: float) -> "Costmap":
        """This costmap with its FREE cells nearer than ``margin_m`` (metres, cell centre to the occupied
        area's edge, :meth:`clearance`) to an OCCUPIED cell made UNKNOWN: a planner on it keeps that much
        room beyond the inflation by the robot's radius, where a shortest path would run along its edge."""
        if not margin_m > 0:
            return self
        cells = self.cells.copy()
        cells[(cells == FREE) & (self.clearance() < margin_m)] = UNKNOWN
        return Costmap(self.grid, cells)

    def free_fraction(self) -> float:
        return float(self.traversable.mean())
