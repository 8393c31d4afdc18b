"""Algorithm 1 of S2P2: a costmap in the projected body frame from labelled depth.

1. Back-project the drivable and obstacle pixels (geometry) except flying pixels at depth
   edges (an addition to the paper, see ``flying_pixel_rel``), drop statistical outliers
   (Rusu et al. 2008: a point whose mean distance to its k nearest neighbours exceeds
   mean + alpha * std over the cloud), transform into the projected body frame.
2. Start from an all-UNKNOWN grid (0.1 m cells, 10 m ahead, +-5 m by default).
3. Set the convex hull of each connected drivable region FREE; cells where points
   labelled *other* (road, grass) outnumber drivable ones are kept out of it, so a hull
   never declares a road drivable.
4. Set the convex hull of each obstacle cluster OCCUPIED. One hull over all obstacle
   points would close the free space between two obstacles, so obstacles are clustered
   (connected cells, gaps up to ``cluster_gap_m`` bridged) and each cluster is further
   cut into ``hull_tile_m`` tiles before hulling: an L-shaped wall corner then fills
   at most one tile of the room in front of it rather than the whole triangle.
5. Constrict the free area and inflate the occupied area by the robot's radius (0.5 m
   each by default, for a 1 m x 0.5 m wheelchair), so planners treat the robot as a point.

Everything is vectorised (numpy, OpenCV, scipy's k-d tree); no per-point Python loops.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import cast

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..frame import LABEL_DRIVABLE, LABEL_OBSTACLE, LABEL_OTHER, Frame
from ..geometry import FREE, OCCUPIED, UNKNOWN, Extrinsics, GridSpec, camera_to_body, depth_to_point_cloud
from .costmap import Costmap


@dataclass(frozen=True)
class CostmapConfig:
    forward_m: float = 10.0
    side_m: float = 5.0
    #: The grid also reaches this far behind the robot (the camera sees nothing there; the safety check's
    #: memory carries what earlier frames saw onto it, see s2p2_edge.safety). PPG's labels: 0, the paper's.
    behind_m: float = 0.0
    resolution_m: float = 0.1
    constrict_m: float = 0.5  # free area shrinks by this (robot radius)
    inflate_m: float = 0.5  # occupied area grows by this (robot radius)
    sor_k: int = 8  # statistical outlier removal: neighbours ...
    sor_alpha: float = 2.0  # ... and the std multiplier; sor_k = 0 turns it off
    stride: int = 2  # use every stride-th pixel in both directions
    #: Drop "flying pixels", the depth a stereo camera interpolates across an object's edge (they
    #: draw streaks along the viewing rays behind obstacles): pixels whose depth differs from the
    #: median of their 5x5 neighbourhood by more than this fraction. 0 turns it off.
    flying_pixel_rel: float = 0.03
    obstacle_max_height_m: float = 1.8  # obstacle points above this cannot hit the wheelchair
    cluster_gap_m: float = 0.2
    min_cluster_points: int = 3  # obstacle clusters with fewer points are depth noise at object edges
    hull_tile_m: float = 1.0
    min_points_per_cell: int = 1
    #: 'hull' (the paper: convex hulls of the drivable regions, which also declares occluded floor
    #: free) or 'observed' (only cells where drivable points landed, gaps of one cell closed):
    #: conservative, for run-time safety checks.
    free_fill: str = "hull"

    def __post_init__(self) -> None:
        if self.free_fill not in ("hull", "observed"):
            raise ValueError(f"free_fill must be 'hull' or 'observed', got {self.free_fill!r}")

    @property
    def grid(self) -> GridSpec:
        return GridSpec.ahead(
            forward=self.forward_m, side=self.side_m, resolution=self.resolution_m, behind=self.behind_m
        )


@dataclass
class CostmapBuild:
    """A built costmap with what went into it (per-cell point counts feed the RCM baseline)."""

    costmap: Costmap
    drivable_counts: np.ndarray  # (rows, cols) int32: drivable points per cell (after outlier removal)
    obstacle_counts: np.ndarray  # (rows, cols) int32: obstacle points per cell
    other_counts: np.ndarray  # (rows, cols) int32: points labelled other on the ground
    free_raw: np.ndarray  # (rows, cols) bool: the free hulls before constriction (step 3)
    occupied_raw: np.ndarray  # (rows, cols) bool: the obstacle hulls before inflation (step 4)
    obstacle_xy: np.ndarray | None = None  # (N, 2): the obstacle points on the grid (projected body frame)
    points_in: int = 0
    outliers: int = 0
    timings: dict = field(default_factory=dict)


def build_costmap(
    frame: Frame,
    label: np.ndarray,
    extrinsics: Extrinsics,
    config: CostmapConfig = CostmapConfig(),
    depth: np.ndarray | None = None,
) -> CostmapBuild:
    """Algorithm 1 on one frame with its segmentation ``label`` and camera ``extrinsics``; ``depth`` in place of
    the frame's (a segmentation's, :class:`~s2p2_edge.ppg.segmentation.Segmented`)."""
    t0 = time.perf_counter()
    grid = config.grid
    depth = frame.depth if depth is None else depth
    labelled = (label == LABEL_DRIVABLE) | (label == LABEL_OBSTACLE) | (label == LABEL_OTHER)
    if config.flying_pixel_rel > 0:
        labelled &= ~flying_pixels(depth, config.flying_pixel_rel)
    cloud = depth_to_point_cloud(depth, frame.intrinsics, mask=labelled, stride=config.stride)
    classes = label[cloud.v, cloud.u]
    t1 = time.perf_counter()

    keep = statistical_outliers(cloud.points, config.sor_k, config.sor_alpha)
    t2 = time.perf_counter()

    body = camera_to_body(cloud.points[keep], extrinsics)
    classes = classes[keep]
    rows, cols = grid.to_cells(body[:, :2])
    inside = grid.contains(rows, cols)
    low = body[:, 2] <= config.obstacle_max_height_m
    counts = {}
    for name, cls, extra in (
        ("drivable", LABEL_DRIVABLE, None),
        ("obstacle", LABEL_OBSTACLE, low),
        ("other", LABEL_OTHER, np.abs(body[:, 2]) < 0.15),
    ):
        sel = inside & (classes == cls)
        if extra is not None:
            sel &= extra
        counts[name] = (
            np.bincount(rows[sel] * grid.cols + cols[sel], minlength=grid.rows * grid.cols)
            .reshape(grid.shape)
            .astype(np.int32)
        )
    t3 = time.perf_counter()

    obstacle_sel = inside & (classes == LABEL_OBSTACLE) & low
    drivable = counts["drivable"] >= config.min_points_per_cell
    if config.free_fill == "hull":
        free = _hull_fill(drivable, gap_cells=1, tile_cells=0)
    else:
        free = cv2.morphologyEx(drivable.astype(np.uint8), cv2.MORPH_CLOSE, disk(1)).astype(bool)
    free &= ~(counts["other"] > counts["drivable"])
    occupied = _hull_fill(
        counts["obstacle"] >= config.min_points_per_cell,
        gap_cells=int(round(config.cluster_gap_m / grid.resolution)),
        tile_cells=max(1, int(round(config.hull_tile_m / grid.resolution))),
        weights=counts["obstacle"],
        min_weight=config.min_cluster_points,
    )
    t4 = time.perf_counter()

    cells = inflate_and_constrict(free, occupied, grid.resolution, config.constrict_m, config.inflate_m)
    t5 = time.perf_counter()
    return CostmapBuild(
        costmap=Costmap(grid, cells),
        drivable_counts=counts["drivable"],
        obstacle_counts=counts["obstacle"],
        other_counts=counts["other"],
        free_raw=free,
        occupied_raw=occupied,
        obstacle_xy=body[obstacle_sel, :2],
        points_in=len(cloud),
        outliers=int((~keep).sum()),
        timings={
            "point_cloud": t1 - t0,
            "outlier_removal": t2 - t1,
            "projection": t3 - t2,
            "hulls": t4 - t3,
            "inflation": t5 - t4,
        },
    )


def flying_pixels(depth: np.ndarray, rel: float, floor: float = 0.0) -> np.ndarray:
    """Pixels whose inverse depth strays from its 5x5 median by more than ``rel`` of it (edge interpolation).

    In inverse depth (disparity) every plane is linear in the pixel coordinates, so the median of a plane's
    patch is its centre's value, however steeply the plane is seen: a wall or a box's side at a grazing angle
    keeps its points, and only pixels between two surfaces (or isolated in a hole) stray. ``floor``: an
    inverse depth (1/m) below which a deviation is the camera's noise, never a flying pixel."""
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    with np.errstate(divide="ignore"):
        inverse = np.where(depth > 0, np.float32(1.0) / depth, np.float32(0.0)).astype(np.float32)
    median = cv2.medianBlur(inverse, 5)
    return (depth > 0) & (np.abs(inverse - median) > np.maximum(rel * np.maximum(median, inverse), floor))


def statistical_outliers(points: np.ndarray, k: int, alpha: float) -> np.ndarray:
    """Mask of points to keep: mean distance to the k nearest neighbours <= mean + alpha * std."""
    n = len(points)
    if k <= 0 or n <= k:
        return np.ones(n, dtype=bool)
    dist, _ = cKDTree(points).query(points, k=k + 1)  # the first neighbour is the point itself
    mean_d = dist[:, 1:].mean(axis=1)
    return mean_d <= mean_d.mean() + alpha * mean_d.std()


def disk(radius_cells: float) -> np.ndarray:
    r = int(np.ceil(radius_cells))
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return (x * x + y * y <= radius_cells * radius_cells + 1e-9).astype(np.uint8)


def inflate_and_constrict(
    free: np.ndarray, occupied: np.ndarray, resolution: float, constrict_m: float, inflate_m: float
) -> np.ndarray:
    """FREE / OCCUPIED / UNKNOWN cells after shrinking ``free`` and growing ``occupied`` by disks.

    Outside the grid counts as not free, so free space also keeps its distance from the
    grid's edges, beyond which nothing is known.
    """
    free_u8: np.ndarray = free.astype(np.uint8)
    if constrict_m > 0:
        free_u8 = cv2.erode(free_u8, disk(constrict_m / resolution), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    occ_u8: np.ndarray = occupied.astype(np.uint8)
    if inflate_m > 0:
        occ_u8 = cv2.dilate(occ_u8, disk(inflate_m / resolution))
    cells = np.full(free.shape, UNKNOWN, dtype=np.int8)
    cells[free_u8 > 0] = FREE
    cells[occ_u8 > 0] = OCCUPIED
    return cells


def _hull_fill(
    mask: np.ndarray, gap_cells: int, tile_cells: int, weights: np.ndarray | None = None, min_weight: int = 0
) -> np.ndarray:
    """Fill the convex hull of each connected group of cells (optionally cut into square tiles).

    With ``weights`` (points per cell), connected groups holding fewer than ``min_weight``
    points are dropped before hulling.
    """
    out = np.zeros(mask.shape, dtype=np.uint8)
    if not mask.any():
        return out.astype(bool)
    joined = cv2.dilate(mask.astype(np.uint8), disk(gap_cells)) if gap_cells > 0 else mask.astype(np.uint8)
    n, components = cast("tuple[int, np.ndarray]", cv2.connectedComponents(joined, connectivity=8))  # int32 labels
    if weights is not None and min_weight > 0:
        totals = np.bincount(components[mask], weights=weights[mask], minlength=n)
        mask = mask & (totals[components] >= min_weight)
    r, c = np.nonzero(mask)
    group = components[r, c].astype(np.int64)
    if tile_cells > 0:
        tiles_per_row = mask.shape[1] // tile_cells + 1
        group = (
            group * (mask.shape[0] // tile_cells + 1) * tiles_per_row
            + (r // tile_cells) * tiles_per_row
            + c // tile_cells
        )
    order = np.argsort(group, kind="stable")
    group, r, c = group[order], r[order], c[order]
    starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
    ends = np.r_[starts[1:], len(group)]
    pts = np.stack([c, r], axis=1).astype(np.int32)  # OpenCV points are (x = col, y = row)
    for s, e in zip(starts, ends):
        if e - s >= 3:
            cv2.fillConvexPoly(out, cv2.convexHull(pts[s:e]), 1)
        else:
            out[r[s:e], c[s:e]] = 1
    out[mask] = 1
    return out.astype(bool)


def truth_costmap(occupancy: np.ndarray, grid: GridSpec, config: CostmapConfig = CostmapConfig()) -> Costmap:
    """The ground-truth costmap: true occupancy inflated by the robot's radius, as Algorithm 1 inflates."""
    occupied = occupancy == OCCUPIED
    cells = inflate_and_constrict(~occupied, occupied, grid.resolution, 0.0, config.inflate_m)
    return Costmap(grid, cells)
