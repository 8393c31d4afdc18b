"""From network outputs to paths: the E3RS path mask rebuilt into 25 nodes with depth (the paper's
"extrinsic 3-D reconstruction"), and I3RS nodes lifted to 3-D.

Both give a :class:`DecodedPath`: 25 points in metres in the body frame (z from the ground
plane), a validity flag and a reason when invalid.

E3RS: the pixels marked as path are back-projected with their depth (the ground ray where
depth has a hole), points standing more than ``max_height_m`` above the ground are dropped
(the mask lies on an obstacle there), the rest are rasterised on a 0.1 m grid in the
projected body frame, and the path is the cheapest route through those cells from the cell
nearest the robot to the cell nearest the goal, where a cell costs more the closer it is to
the band's edge, so the route follows the band's centre line. It is resampled to 25 nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from .outcomes import Outcome
from .geometry import (
    Extrinsics,
    GridSpec,
    Intrinsics,
    Pose2D,
    camera_to_body,
    depth_to_point_cloud,
    ground_under_pixels,
    projected_to_body,
)
from .ppg.path import resample_path

N_POINTS = 25


@dataclass
class DecodedPath:
    points: np.ndarray  # (25, 3) metres, body frame (NaN when not ok)
    ok: bool
    reason: str = ""
    code: Outcome = Outcome.OK  # why not ok, typed (the reason in a word)

    def __post_init__(self) -> None:
        if self.ok != (self.code is Outcome.OK):
            raise ValueError(f"a path with ok={self.ok} cannot have the outcome {self.code}")

    @property
    def nodes(self) -> np.ndarray:
        """(25, 2) projected-body-frame nodes."""
        return self.points[:, :2]

    @classmethod
    def invalid(cls, reason: str, code: Outcome = Outcome.MODEL_OUTPUT_INVALID) -> "DecodedPath":
        return cls(np.full((N_POINTS, 3), np.nan), False, reason, code)


def nodes_to_path(nodes: np.ndarray) -> DecodedPath:
    """I3RS output (25, 2) metres -> a DecodedPath on the ground plane (z = 0)."""
    nodes = np.asarray(nodes, dtype=np.float64)
    if nodes.shape != (N_POINTS, 2):
        return DecodedPath.invalid(f"expected {N_POINTS} x 2 nodes, got {nodes.shape}")
    if not np.all(np.isfinite(nodes)):
        return DecodedPath.invalid("the model produced non-finite nodes")
    return DecodedPath(projected_to_body(nodes), True)


def mask_to_path(
    mask: np.ndarray,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    extrinsics: Extrinsics,
    goal: Pose2D,
    grid: GridSpec | None = None,
    max_height_m: float = 0.3,
    max_start_gap_m: float = 3.0,
    centre_weight: float = 2.0,
) -> DecodedPath:
    """E3RS: a binary (H, W) path mask (and the frame's depth in metres) -> 25 nodes (see the module docstring)."""
    grid = grid or GridSpec.ahead()
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return DecodedPath.invalid("the path mask is empty")
    cloud = depth_to_point_cloud(depth, intrinsics, mask=mask)
    body = camera_to_body(cloud.points, extrinsics)
    on_ground = np.abs(body[:, 2]) <= max_height_m
    pts = body[on_ground, :2]
    holes = mask.copy()
    holes[cloud.v, cloud.u] = False  # mask pixels without depth: use where their ray meets the ground
    if holes.any():
        ground, gdepth = ground_under_pixels(intrinsics, extrinsics)
        pts = np.vstack([pts, ground[holes & (gdepth > 0)]])
    rows, cols = grid.to_cells(pts)
    inside = grid.contains(rows, cols)
    band: np.ndarray = np.zeros(grid.shape, dtype=np.uint8)
    band[rows[inside], cols[inside]] = 1
    band = cv2.morphologyEx(band, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    if not band.any():
        return DecodedPath.invalid("no path pixel lies on the ground in front of the robot")

    cells = np.argwhere(band > 0)
    centres = grid.cell_centres(cells[:, 0], cells[:, 1])
    reach = np.hypot(centres[:, 0], centres[:, 1])
    if reach.min() > max_start_gap_m:
        return DecodedPath.invalid(f"the path mask starts {reach.min():.1f} m ahead, beyond {max_start_gap_m} m")
    # enter the band at its centre line: the most central cell among those nearest the robot
    dt = cv2.distanceTransform(np.pad(band, 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
    near = np.flatnonzero(reach <= reach.min() + 0.3)
    start_i = int(near[np.argmax(dt[cells[near, 0], cells[near, 1]])])
    route = _centre_route(band, cells, dt, start_i, np.array([goal.x, goal.y]), centres, centre_weight)
    if route is None:
        return DecodedPath.invalid("the path mask does not connect the robot to the goal")
    path = np.vstack([[0.0, 0.0], centres[route]])
    return DecodedPath(projected_to_body(resample_path(path)), True)


def _centre_route(
    band: np.ndarray,
    cells: np.ndarray,
    dt: np.ndarray,
    start: int,
    goal_xy: np.ndarray,
    centres: np.ndarray,
    centre_weight: float,
) -> list[int] | None:
    """Cheapest 8-connected route through band cells (``dt``: distance to the band's edge, in cells),
    from ``start`` to the reachable cell nearest the goal."""
    index = -np.ones(band.shape, dtype=np.int64)
    index[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
    penalty = 1.0 + centre_weight * (1.0 - dt[cells[:, 0], cells[:, 1]] / max(float(dt.max()), 1e-9))
    src, dst, w = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r2, c2 = cells[:, 0] + dr, cells[:, 1] + dc
        ok = (r2 >= 0) & (r2 < band.shape[0]) & (c2 >= 0) & (c2 < band.shape[1])
        j = np.full(len(cells), -1)
        j[ok] = index[r2[ok], c2[ok]]
        ok &= j >= 0
        a, b = np.flatnonzero(ok), j[ok]
        step = np.hypot(dr, dc) * 0.5 * (penalty[a] + penalty[b])
        src += [a, b]
        dst += [b, a]
        w += [step, step]
    n = len(cells)
    graph = coo_matrix((np.concatenate(w), (np.concatenate(src), np.concatenate(dst))), shape=(n, n)).tocsr()
    dist, pred = dijkstra(graph, indices=start, return_predecessors=True)
    reachable = np.flatnonzero(np.isfinite(dist))
    target = int(reachable[np.argmin(np.hypot(*(centres[reachable] - goal_xy).T))])
    route = [target]
    while route[-1] != start:
        prev = int(pred[route[-1]])
        if prev < 0:
            return None
        route.append(prev)
    return route[::-1]
