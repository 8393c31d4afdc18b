"""The safety check every published path passes, and the guarded planner serve and bench share.

:class:`GuardedPlanner` runs one frame through: calibration -> the planner (learned or classical)
-> the safety check against the **same frame's** :class:`SafetyMap` -> the fallback when the check
fails. serve publishes what it returns; bench times exactly this call, so its end-to-end figure is
serve's pipeline minus serialising and publishing.

**Valid means seen.** A path passes :func:`check_path` only when the robot, from the origin through
every node, stays

1. on the grid: off-grid cells were never seen, so they are never allowed. The grid reaches
   :data:`STANDING_GRID_M` behind the robot, where no frame of a forward camera sees; there only what
   the memory remembers (below) is known;
2. out of every OCCUPIED cell of the frame's costmap (PPG's Algorithm 1, obstacles inflated by the
   body's inscribed disk, see below);
3. on ground the camera saw free in this frame (:func:`seen_ground`): a ground cell counts as seen
   when its point on the ground plane projects into the image onto a pixel that is segmented
   drivable and whose depth puts the surface on the ground plane there (height within the D415's
   noise at that range, range consistent with the cell's), at most of five points of the cell and
   none showing anything else (pixels without depth are tolerated). A cell behind a nearer surface
   (occluded), with no depth, outside the field of view, or above a drop (a kerb, stairs down:
   the surface lies below the plane) is not seen, with one exception: a hole of at most two cells
   that lacks only depth, whose every point is segmented drivable and whose neighbours are all seen
   (:attr:`SeenConfig.fill_hole_cells`, which says what that accepts). The robot's whole footprint
   must be on seen ground (:func:`_traversable`: the seen cells shrunk by the body's inscribed radius,
   ``constrict_m``; the robot's own footprint where it stands and the inflated obstacles count as
   known there);
4. with one exception, the **blind zone**: the ground just ahead of the robot, out of the camera's
   view (outside the depth's view: below the image's lower edge raised by the bottom rows without any
   depth, as a registered D415 stream has, up to 3.5 % of the height, or in the columns at the image's
   sides that lack depth where the blind zone's ground is imaged, up to 10 % of the width each side,
   :attr:`SeenConfig.depth_side_band`; a cell at the view's edge counts when none of its points with
   depth shows anything but drivable ground), no deeper than
   :func:`blind_zone_m` plus the robot's reach (its radius or its body's, whichever is larger; at most
   :data:`MAX_BLIND_ZONE_M`) and no wider than that reach plus the field of view's wedge, and the
   out-of-view ground within one cell beyond that reach of where the robot stands (what its body
   sweeps turning there). The path may cross it (never an occupied cell of it) on its way onto seen
   ground, and may not go back into it once it has reached seen ground. The blind-zone ground was in
   view while the robot drove toward it. With odometry, :mod:`~s2p2_edge.memory` carries what earlier
   frames saw into this one: on cells out of view now, remembered obstacles are obstacles and
   remembered free ground is seen. Without it (or at start-up) the blind zone is an assumption,
   stated here: something low placed there unseen, or ground the chair turned onto in place, is not
   checked;
5. with the wheelchair's whole body on that ground and off every obstacle at every pose it takes
   driving the path (:mod:`~s2p2_edge.footprint`): its 1 m x 0.5 m rectangle grown by the tracking
   contract's margin (0.05 m) and turned up to 10 degrees either way from the path's direction, along
   every segment, and turning in place at the start and at every node from one direction to the next.
   Rules 2 and 3 keep the reference point the body's inscribed radius (half its width plus the margin,
   0.3 m; not Algorithm 1's 0.5 m, which is the paper's for PPG's labels and would close a 1 m doorway)
   from obstacles and unseen ground; this one covers what sticks out of that disk: the front and back
   ends (0.55 m with the margin) and the corners (0.63 m), which sweep the furthest when the chair turns. The ground the
   body sweeps turning in place where it stands now (the disk of that reach) counts as known, the same
   assumption as the blind zone's, except where the memory remembers an obstacle (which is why the grid
   reaches behind the chair: the box it drove past stays on it).

The costmap's obstacles (:data:`SAFETY_COSTMAP`) are PPG's Algorithm 1 without statistical outlier
removal (``sor_k=0``): every obstacle point is kept, so the check sees at least the obstacles
Algorithm 1 sees. Outlier removal is the costliest step of Algorithm 1 (about 20 ms of 22 ms at
320x224 on a 2-core CPU); without it the costmap takes about 3 ms.

The fallback (a PPG planner, A* by default) plans on the check's own traversable cells (seen,
footprint-shrunk, not occupied), so what it returns is what the check accepts.

With ``overlap`` (the default), the safety map is built on a worker thread while the planner
runs: it needs only the frame's depth and the camera mounting, and onnxruntime releases Python's
lock during inference, so on a GPU (a Jetson) the check costs only the segment test at the end.

Frames and units: paths are 25 x 3 metres in the body frame; the check uses their x, y in the
projected body frame, from the robot at the origin through every node.
"""

from __future__ import annotations

import functools
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple, cast

import cv2
import numpy as np

from .body_planner import coarse_allowed, kernel_pad, move_kernels, plan_for_body
from .calibration import MountTracker
from .decode import DecodedPath, nodes_to_path
from .footprint import Footprint, footprint_table, segment_headings, standing_area
from .frame import LABEL_DRIVABLE, Frame
from .geometry import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    Extrinsics,
    GeometryError,
    GridSpec,
    Intrinsics,
    Pose2D,
    camera_to_body,
    pixels_to_points,
    project_body_points,
    projected_to_body,
)
from .planner import ClassicalPlanner, PathPlanner, frame_mounting, processing_frame
from .memory import GroundMemory, Recalled
from .outcomes import Outcome
from .ppg.build import CostmapConfig, build_costmap, disk, inflate_and_constrict
from .ppg.costmap import Costmap
from .ppg.path import resample_path
from .ppg.planners import Planner, make_planner
from .ppg.segmentation import camera_segmentation, segment

#: The check's grid reaches this far behind the robot (metres): beyond the body's reach (its corners, 0.63 m
#: with the contract). No camera frame sees there; with odometry the memory carries onto it what earlier
#: frames saw, so the ground the chair turns on in place is checked against the obstacles it drove past.
STANDING_GRID_M = 1.0
#: The run-time safety costmap: every obstacle point kept (see the module docstring).
#: Its radii are the default footprint's inscribed disk (0.3 m): :func:`build_safety_map` sets them from the
#: footprint it checks. Algorithm 1's own 0.5 m radii are the paper's, for PPG's labels.
SAFETY_COSTMAP = CostmapConfig(
    free_fill="observed",
    sor_k=0,
    constrict_m=Footprint().inscribed_m,
    inflate_m=Footprint().inscribed_m,
    behind_m=STANDING_GRID_M,
)
#: The longest unseen stretch a path may begin with, whatever the mounting says (metres).
MAX_BLIND_ZONE_M = 2.0
#: Sample spacing along a path for the check, as a fraction of a cell.
_STEP_CELLS = 0.25


@dataclass(frozen=True)
class SeenConfig:
    """When the camera counts a ground cell as seen (metres; D415 noise grows with range)."""

    height_tol_m: float = 0.05  # the surface's height above/below the ground plane allowed at 0 m ...
    height_tol_per_m: float = 0.01  # ... plus this per metre of range (depth noise, mounting error)
    range_tol_m: float = 0.25  # the surface's range may differ from the cell's by this ...
    range_tol_rel: float = 0.15  # ... or this fraction of the range, whichever is larger
    samples: int = 5  # points looked at per cell (its centre and four around it) ...
    min_good: int = 3  # ... of which this many must show drivable ground, and none anything else
    #: At most this fraction of the image's rows may count as the depth's bottom band: the bottom rows
    #: where the depth stream sees nothing (fewer than 2 % of a row's pixels with depth), measured on each
    #: frame. A D415's depth registered to its colour image lacks the bottom 3.2-3.3 % of rows (all three
    #: real frames): the colour camera's vertical field of view is the wider. Ground there is as
    #: unobservable as below the image, so it is blind zone; a source without the band has none.
    depth_bottom_band: float = 0.035
    #: At most this fraction of the image's columns, at each side, may count as the depth's side band: the
    #: columns at the left and right edges where fewer than ``side_band_valid`` of the pixels that image the
    #: blind zone's ground (the rows below its far edge, above the bottom band) have depth, measured on each
    #: frame. A D415's depth registered to its colour image lacks 5-9 % of the columns at each side there
    #: (the left imager's band, and the registration's shadow at the right; all three real frames): the
    #: colour camera sees wider than the stereo pair overlaps. Ground imaged only there is as unobservable as
    #: below the image, so it is blind zone where it lies in the blind zone's reach, and never seen; without
    #: the band the blind zone's corridor ended 0.3 m short of the seen ground on each side, and no path could
    #: turn round an obstacle 2 m ahead before reaching it. A source without the band has none.
    depth_side_band: float = 0.1
    side_band_valid: float = 0.5
    #: Holes of at most this many cells (4-connected) that are not seen only for want of depth count as
    #: seen when every neighbour is seen ground or blind zone: every point of the hole is segmented
    #: drivable (the colour image shows ground there) and none with depth shows anything but ground. A
    #: D415 drops pixels everywhere (20 % of the near ground on the real frames), and each such hole
    #: would cost a footprint-sized disk of the traversable map. What this accepts that depth alone
    #: would refuse: a surface of at most about 0.3 x 0.2 m that returns no depth at all (water, glass,
    #: a black or mirror-like object or gap) and that the segmentation calls drivable. With depth-only
    #: segmentation, pixels without depth are never drivable, so nothing is filled.
    #: 0 turns this off.
    fill_hole_cells: int = 2


@dataclass
class SafetyMap:
    """What one frame's paths are checked against (projected body frame, the costmap's grid).

    ``costmap``: Algorithm 1's cells (OCCUPIED is what the check refuses); ``seen``: cells whose
    ground the camera saw free this frame; ``traversable``: seen, shrunk by the body's inscribed radius and not
    occupied (where the robot's reference point may be, its footprint on seen or blind-zone ground);
    ``blind_m``: how deep the blind zone in front of the robot reaches (its radius included).
    """

    costmap: Costmap
    seen: np.ndarray
    traversable: np.ndarray
    blind_m: float
    blind: np.ndarray  # the blind-zone cells (out of view, just ahead)
    footprint: Footprint = Footprint()
    #: The body grid (:attr:`body_grid`, :data:`BODY_SUBDIVISION` finer than the costmap's) padded by the
    #: footprint table's ``pad`` cells: where the chair's body may be (seen ground, blind zone, what it sweeps
    #: turning where it stands; never an obstacle cell) and where obstacles are.
    body_allowed: np.ndarray | None = None
    body_obstacle: np.ndarray | None = None
    #: This frame's own observation, without any memory: (seen, obstacle points (N, 2)); what a memory keeps.
    observed: tuple[np.ndarray, np.ndarray] | None = None

    def __post_init__(self) -> None:
        if self.body_allowed is None:
            obstacle = self.costmap.cells == OCCUPIED
            self.body_allowed, self.body_obstacle = body_masks(
                self.costmap.grid, self.footprint, self.seen | self.blind, obstacle
            )

    @property
    def body_grid(self) -> GridSpec:
        return body_grid(self.grid)

    def with_footprint(self, footprint: Footprint) -> "SafetyMap":
        """This map for another body or tracking contract: its body masks re-padded for that footprint's table,
        and the ground that body sweeps turning where it stands allowed (unless an obstacle is there)."""
        fine = self.body_grid
        old = footprint_table(self.footprint, fine.resolution).pad
        new = footprint_table(footprint, fine.resolution).pad

        def repad(mask: np.ndarray) -> np.ndarray:  # the grid's own cells kept, the padding (off the grid) False
            out = np.zeros((fine.rows + 2 * new, fine.cols + 2 * new), bool)
            out[new : new + fine.rows, new : new + fine.cols] = mask[old : old + fine.rows, old : old + fine.cols]
            return out

        assert self.body_allowed is not None and self.body_obstacle is not None  # set by __post_init__
        blocked = repad(self.body_obstacle)
        allowed = (repad(self.body_allowed) | standing_area(footprint, fine, new)) & ~blocked
        return replace(self, footprint=footprint, body_allowed=allowed, body_obstacle=blocked)

    def turn_in_place_clear(self) -> bool:
        """Whether the chair may turn a full circle where it stands, on its own (a controller's recovery spin,
        not a path): its body (grown by the contract) at every heading touches no obstacle of this map (seen
        now or remembered: the grid reaches :data:`STANDING_GRID_M` behind the chair, so the obstacles it drove
        past are on it). The ground it sweeps is not asked to be seen (behind and beside a forward camera
        nothing is): the standing-area assumption of rule 5, as for a path's turn at its start."""
        fine = self.body_grid
        table = footprint_table(self.footprint, fine.resolution)
        headings = np.arange(0.0, math.tau, self.footprint.bin_width / 2.0)
        points = np.zeros((len(headings), 2))
        assert self.body_obstacle is not None  # set by __post_init__
        return bool(table.clear(~self.body_obstacle, points, headings, fine).all())

    @classmethod
    def from_costmap(cls, costmap: Costmap, footprint: Footprint = Footprint()) -> "SafetyMap":
        """A map whose FREE cells are the seen, traversable ones and which has no blind zone (tests, tools); the
        body may not touch its OCCUPIED cells (which are inflated, so this is stricter than a frame's map)."""
        free = costmap.cells == FREE
        return cls(costmap, free, free.copy(), 0.0, np.zeros_like(free), footprint)

    @property
    def grid(self) -> GridSpec:
        return self.costmap.grid

    @property
    def cells(self) -> np.ndarray:
        return self.costmap.cells

    def planning_costmap(self, margin_m: float = 0.0) -> Costmap:
        """The traversable cells as FREE, obstacles OCCUPIED, the rest UNKNOWN: what the fallback plans on.

        ``margin_m`` > 0 keeps, beyond the blind zone's depth, only the traversable cells at least that far
        inside the traversable area: paths planned there leave room to the check's limits (the blind zone's
        corridor is about as narrow as the robot and stays whole)."""
        cells = np.full(self.grid.shape, UNKNOWN, np.int8)
        free = self.traversable
        if margin_m > 0:
            r = margin_m / self.grid.resolution
            inner = cv2.erode(free.astype(np.uint8), disk(r), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
            free = free & (inner | (self.grid.all_centres()[..., 0] <= self.blind_m))
        cells[free] = FREE
        cells[self.costmap.cells == OCCUPIED] = OCCUPIED
        return Costmap(self.grid, cells)


def blind_zone_m(intrinsics: Intrinsics, mount: Extrinsics, bottom_band: float = 0.0) -> float:
    """How far ahead of the robot the lower edge of the depth's view meets the ground (metres; inf if it
    never does): the image's lower edge, raised by ``bottom_band`` (a fraction of the height without depth)."""
    u = np.array([intrinsics.cx])
    v = np.array([intrinsics.height * (1.0 - bottom_band) - 0.5])
    ray_c = pixels_to_points(u, v, np.ones(1), intrinsics)[0]
    ray_b = mount.rotation @ ray_c
    if ray_b[2] >= -1e-9:
        return math.inf
    t = -mount.height / ray_b[2]
    return float(max(0.0, mount.x + t * ray_b[0]))


#: The chair's body is tested on cells this many times finer than the costmap's (0.05 m for 0.1 m cells): a
#: wall's points fall anywhere in a cell, and at 0.1 m a 1 m doorway would lose up to 0.2 m of its width.
BODY_SUBDIVISION = 2


def body_grid(grid: GridSpec) -> GridSpec:
    """The finer grid, over the same ground, that the chair's body is tested on."""
    k = BODY_SUBDIVISION
    return GridSpec(grid.x_min, grid.y_min, grid.rows * k, grid.cols * k, grid.resolution / k)


def body_masks(
    grid: GridSpec,
    footprint: Footprint,
    ground: np.ndarray,
    obstacle: np.ndarray,
    obstacle_xy: np.ndarray | None = None,
    seen: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The padded masks on :func:`body_grid` that :func:`check_path` tests the chair's body on: where it may be
    (``ground``, and what it sweeps turning in place where it stands now, never an obstacle; off the grid is
    unseen) and the obstacles themselves (for the reason). Obstacles are the cells of ``obstacle`` (the
    costmap's) except where the camera saw the cell's ground (``seen``): there the fine cells the obstacle's
    points ``obstacle_xy`` (projected body frame) fall in, so a cell at an obstacle's edge is not lost whole.
    Without both every ``obstacle`` cell is blocked whole."""
    fine = body_grid(grid)
    k = BODY_SUBDIVISION
    pad = footprint_table(footprint, fine.resolution).pad
    up = lambda m: np.repeat(np.repeat(m, k, axis=0), k, axis=1)  # noqa: E731
    allowed = np.zeros((fine.rows + 2 * pad, fine.cols + 2 * pad), bool)
    allowed[pad:-pad, pad:-pad] = up(ground)
    allowed |= standing_area(footprint, fine, pad)
    blocked = np.zeros_like(allowed)
    fine_points = obstacle_xy is not None and seen is not None
    # (the casts: with fine_points, both are arrays)
    blocked[pad:-pad, pad:-pad] = up(obstacle & ~cast(np.ndarray, seen)) if fine_points else up(obstacle)
    if fine_points and len(cast(np.ndarray, obstacle_xy)):
        rows, cols = fine.to_cells(cast(np.ndarray, obstacle_xy))
        inside = fine.contains(rows, cols)
        blocked[rows[inside] + pad, cols[inside] + pad] = True
    return allowed & ~blocked, blocked


@dataclass(frozen=True)
class _SeenGeometry:
    """What :func:`seen_ground` needs that depends only on the camera, its mounting and the grid: for every
    sample point of every cell that projects into the image, its pixel, its cell, and its ray in the body
    frame per metre of depth (so a frame costs a gather and a few vector operations)."""

    pixel: np.ndarray  # (S,) flat pixel index
    cell: np.ndarray  # (S,) flat cell index
    ray_z: np.ndarray  # (S,) body-frame height change per metre of camera depth
    ray_r: np.ndarray  # (S,) horizontal distance from the camera per metre of camera depth
    r_cell: np.ndarray  # (S,) the sample's horizontal distance from the camera
    height_tol: np.ndarray  # (S,) how far off the ground plane a surface may be and still be the ground
    range_tol: np.ndarray  # (S,)
    in_view: np.ndarray  # (rows, cols) bool: enough of the cell's samples project into the image
    whole_view: np.ndarray  # (rows, cols) bool: all of them do


def bottom_band_rows(depth: np.ndarray, config: SeenConfig = SeenConfig()) -> int:
    """The bottom rows of ``depth`` without depth (< 2 % of each row valid), at most ``config.depth_bottom_band``
    of the height."""
    cap = int(math.floor(config.depth_bottom_band * depth.shape[0]))
    rows = 0
    while rows < cap and np.count_nonzero(depth[-1 - rows] > 0) < 0.02 * depth.shape[1]:
        rows += 1
    return rows


def side_band_cols(
    depth: np.ndarray, top_row: int, bottom_rows: int, config: SeenConfig = SeenConfig()
) -> tuple[int, int]:
    """The columns at the left and right edges of ``depth`` that lack depth where the blind zone's ground is
    imaged (rows ``top_row`` down to above the ``bottom_rows`` of the bottom band): contiguous from each edge,
    fewer than ``config.side_band_valid`` of those rows with depth, at most ``config.depth_side_band`` of the
    width each side."""
    height, width = depth.shape
    top = int(min(max(top_row, 0), height - bottom_rows - 1))
    rows = np.asarray(depth[top : height - bottom_rows])
    if rows.size == 0:
        return 0, 0
    with np.errstate(invalid="ignore"):
        valid = (np.isfinite(rows) & (rows > 0)).mean(axis=0)
    cap = int(math.floor(config.depth_side_band * width))
    sparse = valid < config.side_band_valid

    def run(flags: np.ndarray) -> int:  # leading sparse columns, capped
        dense = np.flatnonzero(~flags[:cap])
        return int(dense[0]) if len(dense) else cap

    return run(sparse), run(sparse[::-1])


def ground_row(intrinsics: Intrinsics, mount: Extrinsics, x_m: float) -> int:
    """The image row where the ground ``x_m`` ahead of the robot (straight ahead) is imaged; the image's height
    when it is not (behind the camera, or below the image)."""
    u, v, _ = project_body_points(np.array([[x_m, 0.0, 0.0]]), mount, intrinsics)
    if not (np.isfinite(v[0]) and np.isfinite(u[0])):
        return intrinsics.height
    return int(min(max(math.floor(v[0]), 0), intrinsics.height))


@functools.lru_cache(maxsize=16)
def _seen_geometry(
    intr: Intrinsics, mount: Extrinsics, grid: GridSpec, config: SeenConfig, band_rows: int = 0
) -> _SeenGeometry:
    res = grid.resolution
    offsets = np.array([[0.0, 0.0], [0.3, 0.3], [0.3, -0.3], [-0.3, 0.3], [-0.3, -0.3]])[: config.samples] * res
    centres = grid.all_centres().reshape(-1, 2)
    n_cells = len(centres)
    pts = (offsets[:, None, :] + centres[None, :, :]).reshape(-1, 2)
    u, v, _ = project_body_points(projected_to_body(pts), mount, intr)
    with np.errstate(invalid="ignore"):
        inside = np.isfinite(u) & (u >= 0) & (u <= intr.width - 1) & (v >= 0) & (v <= intr.height - band_rows - 1)
    ui = np.rint(u[inside]).astype(np.int64)
    vi = np.rint(v[inside]).astype(np.int64)
    ray = camera_to_body(pixels_to_points(ui, vi, np.ones(len(ui)), intr), mount) - mount.translation
    cam = np.array([mount.x, mount.y])
    r_cell = np.hypot(pts[inside, 0] - cam[0], pts[inside, 1] - cam[1])
    cell = np.tile(np.arange(n_cells), len(offsets))[inside]
    in_count = np.bincount(cell, minlength=n_cells)
    in_view = in_count >= config.min_good
    return _SeenGeometry(
        pixel=vi * intr.width + ui,
        cell=cell,
        ray_z=ray[:, 2],
        ray_r=np.hypot(ray[:, 0], ray[:, 1]),
        r_cell=r_cell,
        height_tol=config.height_tol_m + config.height_tol_per_m * r_cell,
        range_tol=np.maximum(config.range_tol_m, config.range_tol_rel * r_cell),
        in_view=in_view.reshape(grid.shape),
        whole_view=(in_count == len(offsets)).reshape(grid.shape),
    )


class SeenCells(NamedTuple):
    """What :func:`seen_ground` finds, as (rows, cols) bool masks."""

    seen: np.ndarray  # the cells whose ground this frame's camera saw free (see the module docstring)
    in_view: np.ndarray  # enough of the cell's points project into the depth's view (above its empty bottom rows)
    whole_view: np.ndarray  # all of them do
    contradicted: np.ndarray  # a point in view with depth shows something other than drivable ground
    undrivable: np.ndarray  # a point in view is not segmented drivable (with or without depth)


def seen_ground(
    frame: Frame,
    label: np.ndarray,
    mount: Extrinsics,
    grid: GridSpec,
    config: SeenConfig = SeenConfig(),
    band_rows: int | None = None,
    band_cols: tuple[int, int] = (0, 0),
) -> SeenCells:
    """Which cells this frame's camera saw free, and which it saw at all (:class:`SeenCells`). ``band_rows``:
    the depth's empty bottom rows (:func:`bottom_band_rows` of the frame when left out); ``band_cols``: its
    sparse left and right columns (:func:`side_band_cols`), out of the depth's view as the bottom band is (a
    point there with depth still counts: it may show ground, or something that is not)."""
    band_rows = bottom_band_rows(frame.depth, config) if band_rows is None else band_rows
    geo = _seen_geometry(frame.intrinsics, mount, grid, config, band_rows)
    in_view, whole_view = geo.in_view, geo.whole_view
    if any(band_cols):
        u = geo.pixel % frame.intrinsics.width
        viewed = (u >= band_cols[0]) & (u < frame.intrinsics.width - band_cols[1])
        count = np.bincount(geo.cell[viewed], minlength=grid.rows * grid.cols).reshape(grid.shape)
        in_view, whole_view = count >= config.min_good, count == config.samples
    d = np.asarray(frame.depth, dtype=np.float64).ravel()[geo.pixel]
    with np.errstate(invalid="ignore"):
        measured = np.isfinite(d) & (d > 0)
        on_ground = (np.abs(mount.height + d * geo.ray_z) <= geo.height_tol) & (
            np.abs(d * geo.ray_r - geo.r_cell) <= geo.range_tol
        )
    drivable = np.asarray(label).ravel()[geo.pixel] == LABEL_DRIVABLE
    good = measured & on_ground & drivable
    bad = measured & ~good  # a surface off the ground (an occluder, a drop) or not drivable
    n_cells = grid.rows * grid.cols
    # Samples without depth (a D415 drops pixels) are tolerated when most of the cell is seen;
    # one sample that sees something other than drivable ground disqualifies the cell.
    n_good = np.bincount(geo.cell[good], minlength=n_cells)
    any_bad = np.bincount(geo.cell[bad], minlength=n_cells) > 0
    any_undrivable = np.bincount(geo.cell[~drivable], minlength=n_cells) > 0
    seen = ((n_good >= config.min_good) & ~any_bad).reshape(grid.shape)
    return SeenCells(seen, in_view, whole_view, any_bad.reshape(grid.shape), any_undrivable.reshape(grid.shape))


def build_safety_map(
    frame: Frame,
    mount: Extrinsics,
    config: CostmapConfig = SAFETY_COSTMAP,
    seen_config: SeenConfig = SeenConfig(),
    footprint: Footprint = Footprint(),
    memory: Recalled | None = None,
    seg_net: Path | None = None,
) -> SafetyMap:
    """The frame's safety map, at processing width, segmented by its own label, else from depth (fused with the
    segmentation network ``seg_net`` when one is given). The
    costmap's disk (constriction and inflation) is the footprint's inscribed disk: the body itself is tested
    at every pose (rule 5), so the disk needs to cover only what the body covers sideways. ``memory``: what
    earlier frames saw (:mod:`s2p2_edge.memory`): on cells out of view now, remembered obstacles are
    obstacles and remembered ground seen free is seen."""
    config = replace(config, constrict_m=footprint.inscribed_m, inflate_m=footprint.inscribed_m)
    small = processing_frame(frame)
    depth: np.ndarray | float  # the segmentation's depth image, then (below) the blind zone's depth in metres
    label, depth = segment(small, camera_segmentation(small, seg_net), mount)
    small = replace(small, depth=depth)
    built = build_costmap(small, label, mount, config)
    assert built.obstacle_xy is not None  # build_costmap sets it
    costmap = built.costmap
    grid = costmap.grid
    band = bottom_band_rows(small.depth, seen_config)
    body = max(config.constrict_m, footprint.reach_m) + grid.resolution  # how far the robot reaches, at most
    depth = min(MAX_BLIND_ZONE_M, blind_zone_m(small.intrinsics, mount, band / small.height) + body)
    sides = side_band_cols(small.depth, ground_row(small.intrinsics, mount, depth), band, seen_config)
    cells = seen_ground(small, label, mount, grid, seen_config, band, sides)
    seen = cells.seen
    centres = grid.all_centres()
    # The blind zone is what the robot drives into before the camera sees it: not wholly in view (a cell
    # at the view's edge is partly out of it), ahead of the robot and no wider than the robot's reach plus
    # the field of view's wedge (not the ground beside the robot).
    wedge = body + centres[..., 0] * math.tan(small.intrinsics.horizontal_fov / 2.0)
    # (A cell partly in view counts when none of its points with depth shows anything but drivable ground.)
    # Beside the robot, out of view, the ground its body may sweep turning near where it stands counts too.
    near = np.hypot(centres[..., 0], centres[..., 1]) <= body + grid.resolution
    ahead = (centres[..., 0] <= depth) & (np.abs(centres[..., 1]) <= wedge)
    out_of_view = ~cells.in_view | (~cells.whole_view & ~cells.contradicted)
    blind = out_of_view & ~seen & (centres[..., 0] >= 0.0) & (ahead | near)
    observed = (seen.copy(), built.obstacle_xy)  # this frame's own: what a memory keeps of it
    obstacle_xy, occupied = built.obstacle_xy, built.occupied_raw
    if memory is not None and memory.frames:
        rows, cols = grid.to_cells(memory.obstacle_xy)
        keep = grid.contains(rows, cols)
        keep[keep] = out_of_view[rows[keep], cols[keep]]  # a cell in view now is judged by what is seen now
        remembered = np.zeros(grid.shape, bool)
        remembered[rows[keep], cols[keep]] = True
        seen = seen | (memory.seen & out_of_view & ~remembered)
        blind &= ~seen & ~remembered
        obstacle_xy = np.concatenate([obstacle_xy, memory.obstacle_xy[keep]])
        occupied = occupied | remembered
        costmap = Costmap(
            grid, inflate_and_constrict(built.free_raw, occupied, grid.resolution, config.constrict_m, config.inflate_m)
        )
    if seen_config.fill_hole_cells > 0:
        holes = cells.in_view & ~cells.contradicted & ~cells.undrivable & ~seen & ~blind
        seen = seen | _small_holes(holes, seen | blind, seen_config.fill_hole_cells)
    allowed, obstacle = body_masks(grid, footprint, seen | blind, occupied, obstacle_xy, seen)
    return SafetyMap(
        costmap,
        seen,
        _traversable(seen | blind, costmap, config.constrict_m),
        float(depth),
        blind,
        footprint,
        allowed,
        obstacle,
        observed,
    )


def _small_holes(candidates: np.ndarray, known: np.ndarray, max_cells: int) -> np.ndarray:
    """The 4-connected components of ``candidates`` of at most ``max_cells`` cells whose 8-neighbourhood ring
    lies entirely on ``known`` cells (inside the grid)."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(candidates.astype(np.uint8), connectivity=4)
    out = np.zeros_like(candidates)
    rows, cols = candidates.shape
    for k in np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] <= max_cells) + 1:
        x, y, w, h = (
            int(stats[k, i]) for i in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT)
        )
        if x == 0 or y == 0 or x + w >= cols or y + h >= rows:
            continue
        window = (slice(y - 1, y + h + 1), slice(x - 1, x + w + 1))
        hole = labels[window] == k
        if known[window][~hole].all():
            out[window] |= hole
    return out


def _traversable(ground: np.ndarray, costmap: Costmap, radius_m: float) -> np.ndarray:
    """Cells whose disk of ``radius_m`` lies on ``ground`` or obstacles (and that are not occupied). The robot's own
    footprint (the disk at the origin, and behind it) counts as ground; the rest of off-grid as unseen."""
    grid = costmap.grid
    centres = grid.all_centres()
    here = np.hypot(centres[..., 0], centres[..., 1]) <= radius_m + grid.resolution  # where the robot stands now
    occupied = costmap.cells == OCCUPIED
    ok = (ground | here) & ~occupied
    r = int(math.ceil(radius_m / grid.resolution))
    if r == 0:
        return ok
    padded = np.zeros((grid.rows + 2 * r, grid.cols + 2 * r), np.uint8)
    # Obstacles are already inflated by the radius (a centre outside them clears them): their cells count as
    # known for the footprint, or the clearance would be counted twice.
    padded[r:-r, r:-r] = ok | occupied
    behind = max(0, int(round(-grid.x_min / grid.resolution)))  # rows of the grid behind the origin
    if behind < r:
        y = grid.y_min + (np.arange(-r, grid.cols + r) + 0.5) * grid.resolution
        padded[: r - behind, np.abs(y) <= radius_m + grid.resolution] = 1  # the robot's own footprint
    eroded = cv2.erode(padded, disk(radius_m / grid.resolution), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return (eroded[r:-r, r:-r] > 0) & ok


def check_path(safety: SafetyMap, nodes: np.ndarray) -> tuple[bool, str]:
    """Whether the path from the robot (the origin) through ``nodes`` (N >= 1; x, y in metres, projected body
    frame) is safe by the rules of the module docstring; the reason when it is not."""
    ok, reason, _ = _check(safety, nodes)
    return ok, reason


def _check(safety: SafetyMap, nodes: np.ndarray) -> tuple[bool, str, float]:
    """:func:`check_path`, and how far along the path (metres from the robot) its first unsafe point lies (0
    when the path is malformed as a whole, inf when it is safe)."""
    pts = np.asarray(nodes, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] < 1 or pts.shape[1] < 2:
        return False, f"the path has the wrong shape {pts.shape}", 0.0
    chain = np.vstack([[0.0, 0.0], pts[:, :2]])
    if not np.isfinite(chain).all():
        return False, "the path has non-finite points", 0.0
    grid = safety.grid
    seg = np.diff(chain, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    if seg_len.sum() > 4.0 * math.hypot(grid.x_max - grid.x_min, grid.y_max - grid.y_min):
        return False, "the path is far longer than the planning window", 0.0
    step = _STEP_CELLS * grid.resolution
    counts = np.maximum(1, np.ceil(seg_len / step).astype(np.int64))
    owner = np.repeat(np.arange(len(seg)), counts)
    frac = (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts) + 1) / counts[owner]
    samples = chain[owner] + seg[owner] * frac[:, None]
    node_arc = np.concatenate([[0.0], np.cumsum(seg_len)])
    arc = node_arc[owner] + seg_len[owner] * frac
    rows, cols = grid.to_cells(samples)
    on_grid = grid.contains(rows, cols)
    where = lambda k: f"segment {int(owner[k]) + 1} at ({samples[k, 0]:.2f}, {samples[k, 1]:.2f})"  # noqa: E731
    reason, first = "", math.inf
    if not on_grid.all():  # the other rules judge the part before the path first leaves the grid
        k = int(np.flatnonzero(~on_grid)[0])
        side = "behind the robot" if samples[k, 0] < grid.x_min else "outside the camera's planning window"
        reason, first = f"{where(k)} lies {side}", float(arc[k])
        if k == 0:
            return False, reason, first
        samples, owner, arc, rows, cols = samples[:k], owner[:k], arc[:k], rows[:k], cols[:k]
        last = int(owner[-1])
        chain, seg, seg_len = chain[: last + 2], seg[: last + 1], seg_len[: last + 1]
    r, c = rows, cols
    occupied = safety.cells[r, c] == OCCUPIED
    ok = safety.traversable[r, c]
    seen = safety.seen[r, c]
    back = np.zeros_like(ok)
    if seen.any():  # from its first point on seen ground on, the path may not go back into the blind zone
        after = np.arange(len(seen)) > int(np.flatnonzero(seen)[0])
        back = after & ~seen & ok
    if not reason and occupied.any():
        k = int(np.flatnonzero(occupied)[0])
        reason = f"{where(k)} crosses an obstacle"
    if not reason and back.any():
        k = int(np.flatnonzero(back)[0])
        reason = f"{where(k)} goes back into the blind zone, which the camera cannot see now"
    if not reason and not ok.all():
        k = int(np.flatnonzero(~ok)[0])
        known = safety.seen[r[k], c[k]] or safety.blind[r[k], c[k]]
        what = (
            "ground too near unseen ground for the robot's footprint"
            if known
            else "unseen ground (the camera did not see it free)"
        )
        reason = f"{where(k)} crosses {what}"
    bad = occupied | back | ~ok
    if bad.any():
        first = min(first, float(arc[np.flatnonzero(bad)[0]]))
    body_reason, body_first = _check_body(safety, chain, seg, seg_len, samples, owner, arc, node_arc)
    reason = reason or body_reason
    return not reason, reason, (min(first, body_first) if reason else math.inf)


def _path_poses(
    chain: np.ndarray,
    seg: np.ndarray,
    seg_len: np.ndarray,
    samples: np.ndarray,
    owner: np.ndarray,
    arc: np.ndarray,
    node_arc: np.ndarray,
    step_rad: float,
    min_len: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The poses the chair takes driving the path as its tracking contract says, and how far along the path
    each lies: ``samples`` along each segment at the segment's heading, and at the start and at every node
    the turn in place from one heading to the next, every ``step_rad`` at most. A segment faces the first
    later node at least ``min_len`` (a grid cell) from its start: a hop shorter than a cell (a planner's hop to
    its start cell's centre, say) gives no direction of its own, while the 25 nodes of a path shorter than
    2.5 m, all closer than a cell, still face the way the path goes. Where no later node lies that far, the
    heading before is kept (the robot faces +x at the start)."""
    heading = segment_headings(chain, min_len)
    points, angles, arcs = [samples], [heading[owner]], [arc]
    before = 0.0
    for i in range(len(seg)):
        turn = math.remainder(heading[i] - before, math.tau)
        n = int(math.ceil(abs(turn) / step_rad))
        if n > 0:
            angles.append(before + turn * np.arange(n + 1) / n)
            points.append(np.repeat(chain[i][None, :], n + 1, axis=0))
            arcs.append(np.full(n + 1, node_arc[i]))
        before = heading[i]
    return np.vstack(points), np.concatenate(angles), np.concatenate(arcs)


def _check_body(
    safety: SafetyMap,
    chain: np.ndarray,
    seg: np.ndarray,
    seg_len: np.ndarray,
    samples: np.ndarray,
    owner: np.ndarray,
    arc: np.ndarray,
    node_arc: np.ndarray,
) -> tuple[str, float]:
    """Rule 5 of the module docstring: why the chair's whole body (its footprint grown by the tracking contract)
    leaves the allowed cells at some pose of the path, and how far along the path the first such pose lies
    ('' and inf when it never does)."""
    fp = safety.footprint
    fine = safety.body_grid
    table = footprint_table(fp, fine.resolution)
    points, heading, where = _path_poses(
        chain, seg, seg_len, samples, owner, arc, node_arc, fp.bin_width / 2.0, safety.grid.resolution
    )
    assert safety.body_allowed is not None and safety.body_obstacle is not None  # set by SafetyMap.__post_init__
    ok = table.clear(safety.body_allowed, points, heading, fine)
    if ok.all():
        return "", math.inf
    k = int(np.flatnonzero(~ok)[0])
    hits_obstacle = not table.clear(~safety.body_obstacle, points[k : k + 1], heading[k : k + 1], fine)[0]
    what = "an obstacle" if hits_obstacle else "ground the camera did not see free"
    return (
        f"the wheelchair's body ({fp.length_m:g} x {fp.width_m:g} m, {fp.margin_m:g} m margin) at "
        f"({points[k, 0]:.2f}, {points[k, 1]:.2f}) facing {math.degrees(heading[k]):.0f} deg would touch "
        f"{what}",
        float(where[~ok].min()),
    )


#: The fallback's attempts, in order: PPG's planner this far inside the traversable cells (metres), where the
#: chair's ends and corners (0.55 and 0.63 m from its centre with the margin) clear more than the 0.3 m disk
#: leaves, then on all of them, then (None) A* for the chair's body.
FALLBACK_ATTEMPTS: tuple[float | None, ...] = (0.2, 0.0, None)
#: A path that fails the check is cut short before its first unsafe point (by :data:`PREFIX_BACKOFF_M`) and
#: published when at least this much of it is left and the cut path passes the check (metres): the chair
#: drives as far as it saw it may and plans again on the next frame.
MIN_PREFIX_M = 0.6
PREFIX_BACKOFF_M = 0.1


def safe_prefix(safety: SafetyMap, points: np.ndarray, first_bad_m: float) -> tuple[np.ndarray, float] | None:
    """The path ``points`` (N, 2 or 3; the robot at the origin before them) cut short before ``first_bad_m`` and
    resampled to as many nodes, with its length, when that passes the check; else None."""
    pts = np.asarray(points, dtype=np.float64)
    chain = np.vstack([np.zeros((1, pts.shape[1])), pts])
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(chain[:, :2], axis=0).T))])
    length = first_bad_m - PREFIX_BACKOFF_M
    for _ in range(3):
        if not (length >= MIN_PREFIX_M):
            return None
        s = np.linspace(length / len(pts), length, len(pts))
        cut = np.stack([np.interp(s, arc, chain[:, k]) for k in range(chain.shape[1])], axis=1)
        ok, _, first = _check(safety, cut)
        if ok:
            return cut.astype(np.asarray(points).dtype), float(length)
        length = min(length, first) - PREFIX_BACKOFF_M
    return None


@dataclass
class GuardedPlan:
    """One frame's outcome: ``path`` is set only when it passed the safety check (``valid``).

    ``source``: whose path it is (``"planner"``, ``"fallback"``; ``""`` with no path); ``shortened``: the path
    was cut short before the point where it first failed the check (:func:`safe_prefix`)."""

    path: DecodedPath | None
    reason: str  # why the planner's path was rejected or there is none; '' for a clean valid path
    timings: dict = field(default_factory=dict)  # seconds per stage
    extrinsics: Extrinsics | None = None
    source: str = ""
    shortened: bool = False
    code: Outcome = Outcome.OK  # the outcome in a word: one of outcomes.VALID exactly when there is a path

    def __post_init__(self) -> None:
        if self.code.valid != (self.path is not None):
            raise ValueError(f"a {'valid' if self.path is not None else 'missing'} path with outcome {self.code}")

    @property
    def valid(self) -> bool:
        return self.path is not None


class GuardedPlanner:
    """A path planner, the safety check on the same frame, and a fallback (a PPG planner or none)."""

    def __init__(
        self,
        planner: PathPlanner,
        fallback: ClassicalPlanner | None = None,
        costmap: CostmapConfig = SAFETY_COSTMAP,
        overlap: bool = True,
        footprint: Footprint = Footprint(),
        memory: GroundMemory | None = None,
        mounts: MountTracker | None = None,
    ) -> None:
        self.planner, self.fallback, self.costmap_config = planner, fallback, costmap
        # the camera's mounting when the planner has none configured and a frame carries none: tracked
        # (s2p2_edge.calibration); without a tracker, fitted to every frame's ground
        self.mounts = mounts
        self.footprint = footprint
        self.memory = memory  # used on frames planned with an odometry pose
        self.last_map: SafetyMap | None = None  # the latest frame's safety map
        # built once here (under a second), not on the first frame: the check's, and the body A*'s
        footprint_table(footprint, costmap.resolution_m / BODY_SUBDIVISION)
        if fallback is not None:
            move_kernels(footprint, costmap.resolution_m)
        # The fallback's search runs on the safety map's traversable cells (see fallback_path).
        self._fallback_search = (
            None
            if fallback is None
            else make_planner(fallback.name, max_start_snap_m=MAX_BLIND_ZONE_M, reachable_goal=True)
        )
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="safety") if overlap else None

    @property
    def name(self) -> str:
        return self.planner.name

    def reset(self) -> None:
        """Forget what earlier frames showed (the last safety map, the memory): the next frame is of another
        place (the simulator's next episode)."""
        self.last_map = None
        if self.memory is not None:
            self.memory.clear()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        if self.mounts is not None:
            self.mounts.close()

    def mounting(self, frame: Frame) -> Extrinsics:
        """The camera mounting to plan ``frame`` with: the planner's configured one, the frame's, else the
        tracker's (or, without one, this frame's ground). A :class:`GeometryError` when there is none."""
        if self.mounts is None or self.planner.extrinsics is not None:
            return frame_mounting(frame, self.planner.extrinsics)
        return self.mounts.mounting(frame)

    def plan(self, frame: Frame, goal: Pose2D, odom: Pose2D | None = None) -> GuardedPlan:
        """Plan on ``frame`` toward ``goal`` (projected body frame) and check the path. ``odom``: the robot's
        odometry pose when the frame was taken; with it (and a memory) the check also uses what earlier frames
        saw, and this frame is remembered."""
        timings: dict = {}
        t = time.perf_counter()
        try:
            mount = self.mounting(frame)
        except GeometryError as err:
            timings["calibration"] = time.perf_counter() - t
            return GuardedPlan(None, f"no camera mounting: {err}", timings, code=Outcome.NO_MOUNTING)
        timings["calibration"] = time.perf_counter() - t

        now = frame.timestamp_ns * 1e-9
        recalled = None
        if self.memory is not None and odom is not None:
            recalled = self.memory.recall(now, odom, self.costmap_config.grid)

        def build() -> tuple[SafetyMap, float]:
            t0 = time.perf_counter()
            return build_safety_map(
                frame,
                mount,
                self.costmap_config,
                footprint=self.footprint,
                memory=recalled,
                seg_net=self.planner.seg_net,
            ), time.perf_counter() - t0

        pending = self._pool.submit(build) if self._pool is not None else None
        path = self.planner.plan_mounted(frame, goal, mount, timings)
        t = time.perf_counter()
        costmap, build_s = pending.result() if pending is not None else build()
        timings["safety_wait" if pending is not None else "safety_costmap"] = time.perf_counter() - t
        if pending is not None:
            timings["safety_costmap"] = build_s  # on the worker, overlapping the planner
        if self.memory is not None and odom is not None and costmap.observed is not None:
            self.memory.remember(now, odom, costmap.grid, *costmap.observed)
        self.last_map = costmap
        return self.check(frame, goal, mount, costmap, path, timings)

    def check(
        self,
        frame: Frame,
        goal: Pose2D,
        mount: Extrinsics,
        costmap: SafetyMap,
        path: DecodedPath,
        timings: dict | None = None,
    ) -> GuardedPlan:
        """The second half of :meth:`plan`: the planner's ``path`` against this frame's ``costmap``, then the
        fallback's, then the longer of their safe prefixes (bench's pipelined run calls it with a costmap built
        on another thread)."""
        timings = {} if timings is None else timings
        if not costmap.seen.any():  # the blind zone is assumed free only beside ground the camera sees
            return GuardedPlan(
                None,
                f"{NO_GROUND}: no ground seen free in this frame (or remembered); the blind "
                "zone ahead is not assumed free without it",
                timings,
                mount,
                code=Outcome.NO_GROUND,
            )
        with _Stage(timings, "safety_check"):
            smooth = simplified(path)
            if smooth is not None and _check(costmap, smooth.points)[0]:
                return GuardedPlan(smooth, "", timings, mount, "planner")
            safe, why, first = _check(costmap, path.points) if path.ok else (False, path.reason, 0.0)
        if safe:
            return GuardedPlan(path, "", timings, mount, "planner")
        reason = f"path rejected: {why}" if path.ok else why
        candidates = [("planner", path, first, f"{self.planner.name} path ")]
        moved = None  # the first safe fallback path to a nearer goal than the one asked for
        # PPG's A* for a point at decreasing margins (fast), then A* for the chair's body (body_planner.py)
        # where none of those reaches the goal safely (close to an obstacle, where the body must turn early).
        attempts = FALLBACK_ATTEMPTS if self.fallback is not None else ()
        for margin in attempts:
            assert self.fallback is not None and self._fallback_search is not None  # attempts is [] without them
            with _Stage(timings, "fallback"):
                backup = (
                    body_fallback_path(costmap, goal)
                    if margin is None
                    else fallback_path(self._fallback_search, costmap, goal, margin)
                )
                safe_b, why_b, first_b = _check(costmap, backup.points) if backup.ok else (False, backup.reason, 0.0)
            note = f" ({backup.reason})" if backup.reason else ""
            if safe_b:
                moved_goal = backup.reason.startswith(GOAL_MOVED)
                found = GuardedPlan(
                    backup,
                    f"{reason}; fallback {self.fallback.name}{note}",
                    timings,
                    mount,
                    "fallback",
                    code=Outcome.GOAL_MOVED if moved_goal else Outcome.FALLBACK,
                )
                if not moved_goal:
                    return found  # to the goal itself
                moved = moved or found  # a smaller margin may reach the goal itself (a doorway)
            else:
                candidates.append(("fallback", backup, first_b, f"fallback {self.fallback.name}{note} "))
        if self.fallback is not None and moved is None:
            reason = f"{reason}; fallback {self.fallback.name}: {why_b}"
        prefix = None
        with _Stage(timings, "safety_check"):
            for source, candidate, first_bad, label in sorted(candidates, key=lambda c: -c[2]):
                if not candidate.ok:
                    continue
                cut = safe_prefix(costmap, candidate.points, first_bad)
                if cut is not None:
                    shortened = DecodedPath(cut[0], True, candidate.reason)
                    prefix = GuardedPlan(
                        shortened,
                        f"{reason}; {label}shortened to {cut[1]:.2f} m",
                        timings,
                        mount,
                        source,
                        True,
                        Outcome.SHORTENED,
                    )
                    break
        # Of a safe path to the nearest reachable ground and the longest safe part of a path to the goal, the
        # one that ends nearer the goal (a path through a doorway cut short where the camera's view ends).
        options = [p for p in (moved, prefix) if p is not None]
        if not options:  # the planner's own failure when it had no path, else every path failed the check
            code = path.code if not path.ok and not path.code.valid else Outcome.UNSAFE
            return GuardedPlan(None, reason, timings, mount, code=code)
        if len(options) == 1:
            return options[0]
        # (both options are valid plans: each has a path)
        return min(
            options,
            key=lambda p: math.hypot(
                cast(DecodedPath, p.path).points[-1, 0] - goal.x, cast(DecodedPath, p.path).points[-1, 1] - goal.y
            ),
        )


#: The reason's start when a frame shows no ground at all (a blinded or failing depth stream): no path.
NO_GROUND = "the camera sees no ground"

#: A planner's path is published straightened within this distance (metres) where that passes the check.
SIMPLIFY_M = 0.04


def simplified(path: DecodedPath, tolerance_m: float = SIMPLIFY_M) -> DecodedPath | None:
    """``path`` (from the robot at the origin) with the wiggles of at most ``tolerance_m`` taken out (Douglas-
    Peucker) and resampled to its 25 nodes; None when it is not ok or that changes nothing. A learned path's
    first nodes lie a few centimetres either side of its line; a hop of 0.1 m with a 4 cm wiggle is a direction
    20-30 degrees off, which the tracking contract would have the chair turn in place to, on every new path."""
    if not path.ok:
        return None
    chain = np.vstack([[0.0, 0.0], path.points[:, :2]])
    kept = cv2.approxPolyDP(chain.astype(np.float32).reshape(-1, 1, 2), tolerance_m, False).reshape(-1, 2)
    # (the path's own points, not their float32 copies)
    kept = chain[np.argmin(np.hypot(*(chain[None, :, :] - kept[:, None, :]).transpose(2, 0, 1)), axis=1)]
    nodes = resample_path(kept)
    if np.abs(nodes - path.points[:, :2]).max() < 1e-6:
        return None
    return DecodedPath(projected_to_body(nodes), True, path.reason)


#: How a fallback path's reason starts when it leads to the nearest reachable ground instead of the goal.
GOAL_MOVED = "goal moved to"


def _plan_body(safety: SafetyMap, goal: Pose2D) -> tuple[np.ndarray | None, bool, str]:
    """:func:`~s2p2_edge.body_planner.plan_for_body` on the safety map's allowed body cells, coarsened to its
    costmap's cells."""
    grid, fp = safety.grid, safety.footprint
    fine_pad = footprint_table(fp, safety.body_grid.resolution).pad
    pad = kernel_pad(fp, grid.resolution)
    assert safety.body_allowed is not None  # set by SafetyMap.__post_init__
    allowed = coarse_allowed(safety.body_allowed, fine_pad, grid, pad, BODY_SUBDIVISION)
    return plan_for_body(allowed, fp, grid, goal)


def body_fallback_path(safety: SafetyMap, goal: Pose2D) -> DecodedPath:
    """A* for the chair's body (:mod:`s2p2_edge.body_planner`) on the safety map's allowed body cells, as 25
    nodes (nudged as :func:`nudge_path` does); a goal the body cannot reach is replaced by the nearest cell it
    can, and the reason says so."""
    cells, moved, why = _plan_body(safety, goal)
    if cells is None:
        return DecodedPath.invalid(f"body A*: {why}", Outcome.NO_PATH)
    path = nodes_to_path(nudge_path(safety, resample_path(cells)))
    if moved:
        end = cells[-1]
        path = DecodedPath(
            path.points,
            path.ok,
            f"{GOAL_MOVED} ({end[0]:.2f}, {end[1]:.2f}), the nearest ground the body can reach",
            path.code,
        )
    return path


def shortcut_path(safety: SafetyMap, points: np.ndarray) -> np.ndarray:
    """A grid path's corners cut wherever the check allows: from each kept point, the farthest later point of
    ``points`` (M, 2; projected body frame, the robot's origin first) that the path so far can run straight to
    and still pass :func:`check_path` on ``safety`` (found by bisection, so a nearer one may be taken where a
    farther one would also pass). A grid path's staircase of 45-degree moves becomes a few straight
    segments, so its resampled nodes no longer cut the staircase's corners (which the body check refuses
    near an obstacle) and the chair turns at a few nodes instead of at every step. Where even the next point
    fails, it is kept as it is: the caller checks the result."""
    pts = np.asarray(points, dtype=np.float64)[:, :2]
    kept, i = [pts[0]], 0
    passes = lambda j: _check(safety, np.array(kept[1:] + [pts[j]]))[0]  # noqa: E731
    while i < len(pts) - 1:
        lo, hi = i + 1, len(pts) - 1  # ``lo`` is taken if nothing farther passes
        if passes(hi):
            lo = hi
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if passes(mid):
                lo = mid
            else:
                hi = mid
        kept.append(pts[lo])
        i = lo
    return np.array(kept)


#: :func:`body_label_path` first straightens a path on this much more tracking margin than the check's
#: (metres), so that a model's small deviations from its label stay inside what the check accepts.
LABEL_ROOM_M = 0.07


def body_label_path(
    safety: SafetyMap, goal: Pose2D, room_m: float = LABEL_ROOM_M
) -> tuple[np.ndarray | None, bool, str]:
    """A path label for the chair's body: A* for the body (:mod:`s2p2_edge.body_planner`) on the safety map's
    allowed cells, straightened by :func:`shortcut_path` (first with ``room_m`` more margin, then with the
    check's own), and kept only when its 25 nodes pass the check. Returns the path (M, 2; projected body
    frame, the robot's origin first), whether the goal was replaced by the nearest cell the body can reach,
    and why not when the path is None. For PPG's ``--safe-labels``: PPG's point planners rarely give a path
    that the body check accepts (a path turning close to an obstacle swings the body's end into it)."""
    cells, moved, why = _plan_body(safety, goal)
    if cells is None:
        return None, moved, f"body A*: {why}"
    fp = safety.footprint
    roomy = safety.with_footprint(replace(fp, margin_m=fp.margin_m + room_m)) if room_m > 0 else None
    reason = ""
    for check_on in (roomy, safety):
        if check_on is None:
            continue
        path = shortcut_path(check_on, cells)
        ok, reason = check_path(safety, resample_path(path))
        if ok:
            return path, moved, ""
    return None, moved, f"body A*'s path fails the check: {reason}"


def fallback_path(search: Planner, safety: SafetyMap, goal: Pose2D, margin_m: float = 0.0) -> DecodedPath:
    """The PPG planner ``search``'s path on the safety map's own traversable cells (``margin_m`` inside them
    beyond the blind zone, :meth:`SafetyMap.planning_costmap`), as 25 nodes.

    Made with ``max_start_snap_m`` = :data:`MAX_BLIND_ZONE_M` and ``reachable_goal`` (as
    :class:`GuardedPlanner` makes it), its start may be snapped across the blind zone (never through an
    obstacle), and a goal in unseen ground or cut off from the robot is replaced by the nearest
    traversable cell the robot can reach: the chair moves toward the goal over what it saw and replans
    as it sees more. The path message keeps the requested goal; the reason says it was shortened."""
    costmap = safety.planning_costmap(margin_m)
    result = search.plan(costmap, (0.0, 0.0), goal)
    if not result.ok:
        return DecodedPath.invalid(f"{search.name}: {result.reason}", result.code)
    path = nodes_to_path(nudge_path(safety, resample_path(result.path)))
    if result.goal_replaced:
        path = DecodedPath(
            path.points,
            path.ok,
            f"{GOAL_MOVED} ({result.goal[0]:.2f}, {result.goal[1]:.2f}), the nearest seen reachable ground",
            path.code,
        )
    return path


#: How far :func:`nudge_path` moves a node across the path at most, and in what steps (metres).
NUDGE_MAX_M = 0.15
NUDGE_STEP_M = 0.00625
#: ... judging the nodes up to this many before and after one where the body does not fit.
NUDGE_SPAN = 6


def nudge_path(safety: SafetyMap, points: np.ndarray) -> np.ndarray:
    """A grid planner's path moved across itself, node by node, to where the chair's body fits best: a grid
    path runs through cell centres, up to half a cell off a doorway's middle, and in a 1 m doorway the body
    needs the middle. Each node (not the robot's start) may move by at most :data:`NUDGE_MAX_M` along the
    path's normal there, and the move may change from node to node by no more than keeps each segment in
    the heading bin of the footprint table it was judged in. Of those moves, a small dynamic programme over
    the nodes takes the one whose body (facing the path's direction) touches the fewest cells it may not,
    summed over the nodes, and among those the one moving least. The check then judges the nudged path as
    any other. (N, 2+) metres in, (N, 2) out."""
    pts = np.asarray(points, dtype=np.float64)[:, :2].copy()
    if len(pts) < 2:
        return pts
    fine = safety.body_grid
    table = footprint_table(safety.footprint, fine.resolution)
    chain = np.vstack([[0.0, 0.0], pts])
    d = np.diff(chain, axis=0)
    step = np.hypot(d[:, 0], d[:, 1])
    heading = np.arctan2(d[:, 1], d[:, 0])  # of the segment ending at each node
    normal = np.stack([-np.sin(heading), np.cos(heading)], axis=1)

    def touched(points, headings, mask, outside):  # cells of ``mask`` the body touches, per pose
        rows, cols = fine.to_cells(points)
        inside = fine.contains(rows, cols)
        out = np.full(len(points), outside, np.int64)
        if inside.any():
            out[inside] = table.count(mask, points[inside], headings[inside], fine)
        return out

    assert safety.body_allowed is not None and safety.body_obstacle is not None  # set by SafetyMap.__post_init__
    forbidden = ~safety.body_allowed
    big = np.iinfo(np.int64).max // 4  # off the grid
    # A nudge helps where the body touches an obstacle beside it (a doorway's jamb), not where it runs into
    # unseen ground ahead (the end of what the camera saw): only nodes near the former are judged at every
    # shift (the rest at none: any shift is as good), which keeps this cheap.
    hits = touched(pts, heading, safety.body_obstacle, 0)
    if not hits.any():
        return pts
    bad = np.flatnonzero(hits > 0)
    active = np.zeros(len(pts), bool)
    k: int | np.integer  # a node index: numpy's in this loop, Python's below
    for k in bad:
        active[max(0, k - NUDGE_SPAN) : k + NUDGE_SPAN + 1] = True
    shifts = np.arange(-NUDGE_MAX_M, NUDGE_MAX_M + NUDGE_STEP_M / 2, NUDGE_STEP_M)
    cand = pts[:, None, :] + shifts[None, :, None] * normal[:, None, :]  # (N, S, 2)
    counts = np.zeros((len(pts), len(shifts)), np.int64)
    act = np.flatnonzero(active)
    counts[act] = touched(cand[act].reshape(-1, 2), np.repeat(heading[act], len(shifts)), forbidden, big).reshape(
        len(act), -1
    )
    best = counts.min(axis=1, keepdims=True)
    # cost: every cell the body touches beyond the best its node can do outweighs any move (metres)
    cost = 10.0 * (counts - best) + np.abs(shifts)[None, :]
    # (N,): how much the shift may change per hop: within 80 % of half a heading bin of turn, so the path's
    # segments keep the heading bin their nodes were judged in
    max_jump = np.tan(0.4 * safety.footprint.bin_width) * step
    total = np.where(np.abs(shifts) <= max_jump[0], cost[0], np.inf)  # the robot's own start does not move
    back = np.zeros((len(pts), len(shifts)), np.int64)
    jump = np.abs(shifts[:, None] - shifts[None, :])  # (from, to)
    for i in range(1, len(pts)):
        reach = np.where(jump <= max_jump[i] + 1e-9, total[:, None], np.inf)  # (from, to)
        back[i] = np.argmin(reach, axis=0)
        total = reach[back[i], np.arange(len(shifts))] + cost[i]
    k = int(np.argmin(total))
    chosen = np.empty(len(pts), np.int64)
    for i in range(len(pts) - 1, -1, -1):
        chosen[i] = k
        k = back[i, k]
    return cand[np.arange(len(pts)), chosen]


class _Stage:
    """Adds the seconds of a with-block to ``timings[name]``."""

    def __init__(self, timings: dict, name: str) -> None:
        self.timings, self.name = timings, name

    def __enter__(self):
        self.t = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.timings[self.name] = self.timings.get(self.name, 0.0) + time.perf_counter() - self.t
        return False
