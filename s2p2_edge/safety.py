"""The safety check every published path passes, and the guarded planner serve and bench share.

:class:`GuardedPlanner` runs one frame through: calibration -> the planner (learned or classical)
-> the safety check against the **same frame's** :class:`SafetyMap` -> the fallback when the check
fails. serve publishes what it returns; bench times exactly this call, so its end-to-end figure is
serve's pipeline minus serialising and publishing.

**Valid means seen.** A path passes :func:`check_path` only when the robot, from the origin through
every node, stays

1. on the grid, in front of the robot (``x >= 0``): off-grid cells and cells behind the robot were
   never seen by a forward camera, so they are never allowed;
2. out of every OCCUPIED cell of the frame's costmap (PPG's Algorithm 1, obstacles inflated by the
   robot's radius, see below);
3. on ground the camera saw free in this frame (:func:`seen_ground`): a ground cell counts as seen
   when its point on the ground plane projects into the image onto a pixel that is segmented
   drivable and whose depth puts the surface on the ground plane there (height within the D415's
   noise at that range, range consistent with the cell's), at most of five points of the cell and
   none showing anything else (pixels without depth are tolerated). A cell behind a nearer surface
   (occluded), with no depth, outside the field of view, or above a drop (a kerb, stairs down:
   the surface lies below the plane) is not seen, with one exception: a hole of at most two cells
   that lacks only depth, whose every point is segmented drivable and whose neighbours are all seen
   (:attr:`SeenConfig.fill_hole_cells`, which says what that accepts). The robot's whole footprint
   must be on seen ground (:func:`_traversable`: the seen cells shrunk by the robot's radius,
   ``constrict_m``; the robot's own footprint where it stands and the inflated obstacles count as
   known there);
4. with one exception, the **blind zone**: the ground just ahead of the robot, out of the camera's
   view (below the lower edge of the depth's view: the image's, raised by the bottom rows without any
   depth, as a registered D415 stream has, up to 3.5 % of the height), no deeper than
   :func:`blind_zone_m` plus the robot's radius (at most :data:`MAX_BLIND_ZONE_M`) and no wider than
   the robot plus the field of view's wedge. The path may cross it (never an occupied cell of it) on
   its way onto seen ground, and may not go back into it once it has reached seen ground. The
   blind-zone ground was in view while the robot drove toward it; until serve remembers it (the camera-perception issue), that is an assumption, stated
   here: something low placed there after the camera last saw it, or ground the chair turned onto in
   place, is not checked.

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
from dataclasses import dataclass, field

import cv2
import numpy as np

from .decode import DecodedPath, nodes_to_path
from .frame import LABEL_DRIVABLE, Frame
from .geometry import (FREE, OCCUPIED, UNKNOWN, Extrinsics, GeometryError, GridSpec, Intrinsics, Pose2D,
                       camera_to_body, pixels_to_points, project_body_points, projected_to_body)
from .planner import ClassicalPlanner, PathPlanner, frame_mounting, processing_frame
from .ppg.build import CostmapConfig, build_costmap, disk
from .ppg.costmap import Costmap
from .ppg.path import resample_path
from .ppg.planners import Planner, make_planner
from .ppg.segmentation import SegmentationConfig, segment

#: The run-time safety costmap: every obstacle point kept (see the module docstring).
SAFETY_COSTMAP = CostmapConfig(free_fill="observed", sor_k=0)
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
    #: Holes of at most this many cells (4-connected) that are not seen only for want of depth count as
    #: seen when every neighbour is seen ground or blind zone: every point of the hole is segmented
    #: drivable (the colour image shows ground there) and none with depth shows anything but ground. A
    #: D415 drops pixels everywhere (20 % of the near ground on the real frames), and each such hole
    #: would cost a footprint-sized disk of the traversable map. What this accepts that depth alone
    #: would refuse: a surface of at most about 0.3 x 0.2 m that returns no depth at all (water, glass,
    #: a black or mirror-like object or gap) and that the segmentation calls drivable. With depth-only
    #: (geometric) segmentation, pixels without depth are never drivable, so nothing is filled.
    #: 0 turns this off.
    fill_hole_cells: int = 2


@dataclass
class SafetyMap:
    """What one frame's paths are checked against (projected body frame, the costmap's grid).

    ``costmap``: Algorithm 1's cells (OCCUPIED is what the check refuses); ``seen``: cells whose
    ground the camera saw free this frame; ``traversable``: seen, shrunk by the robot's radius and not
    occupied (where the robot's reference point may be, its footprint on seen or blind-zone ground);
    ``blind_m``: how deep the blind zone in front of the robot reaches (its radius included).
    """

    costmap: Costmap
    seen: np.ndarray
    traversable: np.ndarray
    blind_m: float
    blind: np.ndarray  # the blind-zone cells (out of view, just ahead)

    @classmethod
    def from_costmap(cls, costmap: Costmap) -> "SafetyMap":
        """A map whose FREE cells are the seen, traversable ones and which has no blind zone (tests, tools)."""
        free = costmap.cells == FREE
        return cls(costmap, free, free.copy(), 0.0, np.zeros_like(free))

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


def bottom_band_rows(depth: np.ndarray, config: SeenConfig = SeenConfig()) -> int:
    """The bottom rows of ``depth`` without depth (< 2 % of each row valid), at most ``config.depth_bottom_band``
    of the height."""
    cap = int(math.floor(config.depth_bottom_band * depth.shape[0]))
    rows = 0
    while rows < cap and np.count_nonzero(depth[-1 - rows] > 0) < 0.02 * depth.shape[1]:
        rows += 1
    return rows


@functools.lru_cache(maxsize=16)
def _seen_geometry(intr: Intrinsics, mount: Extrinsics, grid: GridSpec, config: SeenConfig,
                   band_rows: int = 0) -> _SeenGeometry:
    res = grid.resolution
    offsets = np.array([[0.0, 0.0], [0.3, 0.3], [0.3, -0.3], [-0.3, 0.3], [-0.3, -0.3]])[:config.samples] * res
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
    in_view = np.bincount(cell, minlength=n_cells) >= config.min_good
    return _SeenGeometry(pixel=vi * intr.width + ui, cell=cell, ray_z=ray[:, 2], ray_r=np.hypot(ray[:, 0], ray[:, 1]),
                         r_cell=r_cell, height_tol=config.height_tol_m + config.height_tol_per_m * r_cell,
                         range_tol=np.maximum(config.range_tol_m, config.range_tol_rel * r_cell),
                         in_view=in_view.reshape(grid.shape))


def seen_ground(frame: Frame, label: np.ndarray, mount: Extrinsics, grid: GridSpec,
                config: SeenConfig = SeenConfig(), band_rows: int | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three (rows, cols) bool masks: the cells whose ground this frame's camera saw free (see the module
    docstring); the cells in the depth's view (enough of their points project into it, above the depth's
    empty bottom rows); and those of them whose every point is segmented drivable and, where it has depth,
    lies on the ground: the candidates for :attr:`SeenConfig.fill_hole_cells`. ``band_rows``: the depth's
    empty bottom rows (:func:`bottom_band_rows` of the frame when left out)."""
    band_rows = bottom_band_rows(frame.depth, config) if band_rows is None else band_rows
    geo = _seen_geometry(frame.intrinsics, mount, grid, config, band_rows)
    d = np.asarray(frame.depth, dtype=np.float64).ravel()[geo.pixel]
    with np.errstate(invalid="ignore"):
        measured = np.isfinite(d) & (d > 0)
        on_ground = (np.abs(mount.height + d * geo.ray_z) <= geo.height_tol) & \
            (np.abs(d * geo.ray_r - geo.r_cell) <= geo.range_tol)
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
    return seen, geo.in_view, geo.in_view & ~(any_bad | any_undrivable).reshape(grid.shape)


def build_safety_map(frame: Frame, mount: Extrinsics, config: CostmapConfig = SAFETY_COSTMAP,
                     seen_config: SeenConfig = SeenConfig()) -> SafetyMap:
    """The frame's safety map, at processing width, segmented by its own label, else from depth alone."""
    small = processing_frame(frame)
    origin = "label" if small.label is not None else "geometric"
    label = segment(small, SegmentationConfig(origin=origin), mount)
    costmap = build_costmap(small, label, mount, config).costmap
    grid = costmap.grid
    band = bottom_band_rows(small.depth, seen_config)
    seen, in_view, clear = seen_ground(small, label, mount, grid, seen_config, band)
    depth = min(MAX_BLIND_ZONE_M, blind_zone_m(small.intrinsics, mount, band / small.height)
                + config.constrict_m + grid.resolution)
    centres = grid.all_centres()
    # The blind zone is what the robot drives into before the camera sees it: out of view, ahead of the robot
    # and no wider than the robot plus the field of view's wedge (not the ground beside the robot).
    wedge = config.constrict_m + grid.resolution + centres[..., 0] * math.tan(small.intrinsics.horizontal_fov / 2.0)
    blind = ~in_view & (centres[..., 0] >= 0.0) & (centres[..., 0] <= depth) & (np.abs(centres[..., 1]) <= wedge)
    if seen_config.fill_hole_cells > 0:
        seen = seen | _small_holes(clear & ~seen, seen | blind, seen_config.fill_hole_cells)
    return SafetyMap(costmap, seen, _traversable(seen | blind, costmap, config.constrict_m), float(depth), blind)


def _small_holes(candidates: np.ndarray, known: np.ndarray, max_cells: int) -> np.ndarray:
    """The 4-connected components of ``candidates`` of at most ``max_cells`` cells whose 8-neighbourhood ring
    lies entirely on ``known`` cells (inside the grid)."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(candidates.astype(np.uint8), connectivity=4)
    out = np.zeros_like(candidates)
    rows, cols = candidates.shape
    for k in np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] <= max_cells) + 1:
        x, y, w, h = (int(stats[k, i]) for i in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                                  cv2.CC_STAT_HEIGHT))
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
        padded[:r - behind, np.abs(y) <= radius_m + grid.resolution] = 1  # the robot's own footprint
    eroded = cv2.erode(padded, disk(radius_m / grid.resolution), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return (eroded[r:-r, r:-r] > 0) & ok


def check_path(safety: SafetyMap, nodes: np.ndarray) -> tuple[bool, str]:
    """Whether the path from the robot (the origin) through ``nodes`` (N >= 1; x, y in metres, projected body
    frame) is safe by the rules of the module docstring; the reason when it is not."""
    pts = np.asarray(nodes, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] < 1 or pts.shape[1] < 2:
        return False, f"the path has the wrong shape {pts.shape}"
    chain = np.vstack([[0.0, 0.0], pts[:, :2]])
    if not np.isfinite(chain).all():
        return False, "the path has non-finite points"
    grid = safety.grid
    seg = np.diff(chain, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    if seg_len.sum() > 4.0 * math.hypot(grid.x_max - grid.x_min, grid.y_max - grid.y_min):
        return False, "the path is far longer than the planning window"
    step = _STEP_CELLS * grid.resolution
    counts = np.maximum(1, np.ceil(seg_len / step).astype(np.int64))
    owner = np.repeat(np.arange(len(seg)), counts)
    frac = (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts) + 1) / counts[owner]
    samples = chain[owner] + seg[owner] * frac[:, None]
    arc = np.concatenate([[0.0], np.cumsum(seg_len)])[owner] + seg_len[owner] * frac
    rows, cols = grid.to_cells(samples)
    on_grid = grid.contains(rows, cols)
    where = lambda k: f"segment {int(owner[k]) + 1} at ({samples[k, 0]:.2f}, {samples[k, 1]:.2f})"  # noqa: E731
    if not on_grid.all():
        k = int(np.flatnonzero(~on_grid)[0])
        side = "behind the robot" if samples[k, 0] < grid.x_min else "outside the camera's planning window"
        return False, f"{where(k)} lies {side}"
    r, c = rows, cols
    occupied = safety.cells[r, c] == OCCUPIED
    if occupied.any():
        k = int(np.flatnonzero(occupied)[0])
        return False, f"{where(k)} crosses an obstacle"
    ok = safety.traversable[r, c]
    seen = safety.seen[r, c]
    if seen.any():  # from its first point on seen ground on, the path may not go back into the blind zone
        after = np.arange(len(seen)) > int(np.flatnonzero(seen)[0])
        back = after & ~seen & ok
        if back.any():
            k = int(np.flatnonzero(back)[0])
            return False, f"{where(k)} goes back into the blind zone, which the camera cannot see now"
    if not ok.all():
        k = int(np.flatnonzero(~ok)[0])
        known = safety.seen[r[k], c[k]] or safety.blind[r[k], c[k]]
        what = "ground too near unseen ground for the robot's footprint" if known else \
            "unseen ground (the camera did not see it free)"
        return False, f"{where(k)} crosses {what}"
    return True, ""


@dataclass
class GuardedPlan:
    """One frame's outcome: ``path`` is set only when it passed the safety check (``valid``)."""

    path: DecodedPath | None
    reason: str  # why the planner's path was rejected or there is none; '' for a clean valid path
    timings: dict = field(default_factory=dict)  # seconds per stage
    extrinsics: Extrinsics | None = None

    @property
    def valid(self) -> bool:
        return self.path is not None


class GuardedPlanner:
    """A path planner, the safety check on the same frame, and a fallback (a PPG planner or none)."""

    def __init__(self, planner: PathPlanner, fallback: ClassicalPlanner | None = None,
                 costmap: CostmapConfig = SAFETY_COSTMAP, overlap: bool = True) -> None:
        self.planner, self.fallback, self.costmap_config = planner, fallback, costmap
        # The fallback's search runs on the safety map's traversable cells (see fallback_path).
        self._fallback_search = None if fallback is None else make_planner(
            fallback.name, max_start_snap_m=MAX_BLIND_ZONE_M, reachable_goal=True)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="safety") if overlap else None

    @property
    def name(self) -> str:
        return self.planner.name

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def plan(self, frame: Frame, goal: Pose2D) -> GuardedPlan:
        timings: dict = {}
        t = time.perf_counter()
        try:
            mount = frame_mounting(frame, self.planner.extrinsics)
        except GeometryError as err:
            timings["calibration"] = time.perf_counter() - t
            return GuardedPlan(None, f"no camera mounting: {err}", timings)
        timings["calibration"] = time.perf_counter() - t

        def build() -> tuple[SafetyMap, float]:
            t0 = time.perf_counter()
            return build_safety_map(frame, mount, self.costmap_config), time.perf_counter() - t0

        pending = self._pool.submit(build) if self._pool is not None else None
        path = self.planner.plan_mounted(frame, goal, mount, timings)
        t = time.perf_counter()
        costmap, build_s = pending.result() if pending is not None else build()
        timings["safety_wait" if pending is not None else "safety_costmap"] = time.perf_counter() - t
        if pending is not None:
            timings["safety_costmap"] = build_s  # on the worker, overlapping the planner
        return self.check(frame, goal, mount, costmap, path, timings)

    def check(self, frame: Frame, goal: Pose2D, mount: Extrinsics, costmap: SafetyMap, path: DecodedPath,
              timings: dict | None = None) -> GuardedPlan:
        """The second half of :meth:`plan`: the planner's ``path`` against this frame's ``costmap``, and the
        fallback when it fails (bench's pipelined run calls it with a costmap built on another thread)."""
        timings = {} if timings is None else timings
        with _Stage(timings, "safety_check"):
            safe, why = check_path(costmap, path.points) if path.ok else (False, path.reason)
        if safe:
            return GuardedPlan(path, "", timings, mount)
        reason = f"path rejected: {why}" if path.ok else why
        if self.fallback is None:
            return GuardedPlan(None, reason, timings, mount)
        with _Stage(timings, "fallback"):
            backup = fallback_path(self._fallback_search, costmap, goal)
            safe, why = check_path(costmap, backup.points) if backup.ok else (False, backup.reason)
        if safe:
            note = f" ({backup.reason})" if backup.reason else ""
            return GuardedPlan(backup, f"{reason}; fallback {self.fallback.name}{note}", timings, mount)
        return GuardedPlan(None, f"{reason}; fallback {self.fallback.name}: {why}", timings, mount)


def fallback_path(search: Planner, safety: SafetyMap, goal: Pose2D) -> DecodedPath:
    """The PPG planner ``search``'s path on the safety map's own traversable cells, as 25 nodes.

    Made with ``max_start_snap_m`` = :data:`MAX_BLIND_ZONE_M` and ``reachable_goal`` (as
    :class:`GuardedPlanner` makes it), its start may be snapped across the blind zone (never through an
    obstacle), and a goal in unseen ground or cut off from the robot is replaced by the nearest
    traversable cell the robot can reach: the chair moves toward the goal over what it saw and replans
    as it sees more. The path message keeps the requested goal; the reason says it was shortened."""
    result = search.plan(safety.planning_costmap(), (0.0, 0.0), goal)
    if not result.ok:
        return DecodedPath.invalid(f"{search.name}: {result.reason}")
    path = nodes_to_path(resample_path(result.path))
    if result.goal_replaced:
        path = DecodedPath(path.points, path.ok, f"goal moved to ({result.goal[0]:.2f}, {result.goal[1]:.2f}), "
                                                 "the nearest seen reachable ground")
    return path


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
