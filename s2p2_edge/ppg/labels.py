"""The binary path label L_P and goal label L_G: planned path and goal projected into the image.

Both are ground footprints of the wheelchair (1 m long, 0.5 m wide by default) drawn
where the camera sees the ground: L_P is the band of the wheelchair's width swept along
the path from the robot through its 25 nodes, L_G the wheelchair's rectangle at the goal
pose, so its orientation shows. A pixel is marked when its viewing ray meets the ground
inside the footprint and no nearer surface hides that ground point (when depth says so).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry import Extrinsics, Intrinsics, Pose2D, ground_under_pixels


#: Resolution of the ground raster the path band is drawn on (the label's only quantisation).
_BAND_RESOLUTION_M = 0.01


@dataclass(frozen=True)
class Footprint:
    length_m: float = 1.0
    width_m: float = 0.5


class LabelProjector:
    """Draws labels for one camera (intrinsics + extrinsics); the per-pixel ground points are computed once."""

    def __init__(
        self,
        intrinsics: Intrinsics,
        extrinsics: Extrinsics,
        footprint: Footprint = Footprint(),
        occlusion_tolerance: float = 0.05,
    ) -> None:
        self.intrinsics, self.extrinsics, self.footprint = intrinsics, extrinsics, footprint
        self.ground, self.ground_depth = ground_under_pixels(intrinsics, extrinsics)
        self._sees_ground = self.ground_depth > 0
        self._tolerance = occlusion_tolerance

    def visible(self, depth: np.ndarray | None) -> np.ndarray:
        """Pixels whose ray reaches the ground, unless depth shows a nearer surface in the way."""
        if depth is None:
            return self._sees_ground
        occluded = (depth > 0) & (depth < self.ground_depth * (1.0 - self._tolerance))
        return self._sees_ground & ~occluded

    def path_label(self, path: np.ndarray, depth: np.ndarray | None = None, start=(0.0, 0.0)) -> np.ndarray:
        """(H, W) uint8 0/1: the ground swept by the wheelchair's width along start -> path nodes."""
        pts = np.vstack([np.asarray(start, dtype=np.float64)[None, :2], np.asarray(path, dtype=np.float64)[:, :2]])
        half = self.footprint.width_m / 2.0
        lo, hi = pts.min(axis=0) - half, pts.max(axis=0) + half
        g = self.ground
        near = (
            self.visible(depth)
            & (g[..., 0] >= lo[0])
            & (g[..., 0] <= hi[0])
            & (g[..., 1] >= lo[1])
            & (g[..., 1] <= hi[1])
        )  # only pixels in the path's bounding box can be on it
        # Draw the band (round joins and caps, i.e. distance <= half width) on a fine ground raster
        # over the bounding box, then look every candidate pixel's ground point up in it.
        res = _BAND_RESOLUTION_M
        size = np.ceil((hi - lo) / res).astype(int) + 1
        canvas = np.zeros((size[0], size[1]), dtype=np.uint8)  # rows along x, cols along y
        poly = np.round((pts - lo) / res)[:, ::-1].astype(np.int32)  # OpenCV points are (col, row)
        cv2.polylines(canvas, [poly], False, 1, thickness=max(1, int(round(2 * half / res))), lineType=cv2.LINE_8)
        cells = np.floor((g[near] - lo) / res).astype(np.int64)
        cells = np.minimum(cells, size - 1)
        out = np.zeros(near.shape, dtype=np.uint8)
        out[near] = canvas[cells[:, 0], cells[:, 1]]
        return out

    def goal_label(self, goal: Pose2D, depth: np.ndarray | None = None) -> np.ndarray:
        """(H, W) uint8 0/1: the wheelchair's footprint rectangle centred on the goal pose."""
        vis = self.visible(depth)
        reach = np.hypot(self.footprint.length_m, self.footprint.width_m) / 2.0
        vis &= np.hypot(self.ground[..., 0] - goal.x, self.ground[..., 1] - goal.y) <= reach
        local = goal.to_local(self.ground[vis])
        inside = (np.abs(local[:, 0]) <= self.footprint.length_m / 2.0) & (
            np.abs(local[:, 1]) <= self.footprint.width_m / 2.0
        )
        out = np.zeros(vis.shape, dtype=np.uint8)
        out[vis] = inside
        return out
