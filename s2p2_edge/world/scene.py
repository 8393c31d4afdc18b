"""The persistent world model: floor regions and upright objects on a flat ground.

Everything here is in the **world frame** (x, y on the ground, z up; metres and
radians) unless a docstring says otherwise. The ground is the plane z = 0. A
world is immutable once built; the caches it builds lazily (its whole-world
occupancy and clearance maps) depend only on its fields.

* A :class:`FloorRegion` is a rectangle of ground with a surface texture and a
  drivable flag. :attr:`World.ground` is the base surface everywhere; the
  entries of :attr:`World.regions` lie on top of it, later ones on top of earlier.
* An object is a :class:`Box` or an upright :class:`Cylinder` standing on the
  ground. Walls, kerbs, furniture, posts and low road anomalies are all objects,
  and every object is an obstacle (label 2, OCCUPIED in occupancy grids).

Occupancy convention (used by :meth:`World.occupancy` and so by the ground
truth of every synthetic frame): a cell is OCCUPIED when any object's footprint
overlaps the cell (touching counts, so thin posts are never lost) or when the
ground at the cell centre is not drivable; otherwise it is FREE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..geometry import FREE, OCCUPIED, Extrinsics, GridSpec, Pose2D
from .shapes import Box, Colour, Cylinder, FloorRegion, Obstacle, overlaps_cells

__all__ = ["Box", "Cylinder", "FloorRegion", "Obstacle", "World", "WorldMap", "WorldTruth"]

#: Default resolution of the cached whole-world maps, metres per cell.
WORLD_MAP_RESOLUTION = 0.05


# --------------------------------------------------------------------------- maps and truth


@dataclass(frozen=True, eq=False)
class WorldMap:
    """A 2-D grid over the world frame: ``data[row, col]`` with rows along world x, columns along y.

    ``grid`` gives the origin (``grid.x_min``, ``grid.y_min``, the corner of cell
    (0, 0)) and the resolution in metres per cell.
    """

    grid: GridSpec
    data: np.ndarray

    @property
    def origin(self) -> tuple[float, float]:
        return self.grid.x_min, self.grid.y_min

    @property
    def resolution(self) -> float:
        return self.grid.resolution

    def lookup(self, points: np.ndarray, outside=OCCUPIED) -> np.ndarray:
        """Values at (N, 2) world points (nearest cell); ``outside`` where a point is off the map."""
        rows, cols = self.grid.to_cells(points)
        inside = self.grid.contains(rows, cols)
        out = np.full(rows.shape, outside, dtype=self.data.dtype)
        out[inside] = self.data[rows[inside], cols[inside]]
        return out


@dataclass(frozen=True, eq=False)
class WorldTruth:
    """The ground truth of one synthetic frame (implements :class:`s2p2_edge.frame.GroundTruth`).

    ``robot_pose`` is the robot's pose in the world frame and ``extrinsics`` the
    true camera mount the frame was rendered with.
    """

    world: "World"
    robot_pose: Pose2D
    extrinsics: Extrinsics

    def occupancy(self, grid: GridSpec) -> np.ndarray:
        """FREE / OCCUPIED (int8) on ``grid`` in the projected body frame of ``robot_pose``."""
        return self.world.occupancy(grid, self.robot_pose)


# --------------------------------------------------------------------------- the world


@dataclass(frozen=True, eq=False)
class World:
    """A static scene, world frame.

    ``bounds`` = (x_min, y_min, x_max, y_max) is the part of the world that
    matters: where poses are sampled and what the whole-world map covers.
    ``ceiling_height`` is the height of a ceiling plane (indoor), or None for the
    open sky, drawn in ``sky_colour`` (BGR). ``light_direction`` is a unit vector
    towards the main light (sun or ceiling lights), world frame. ``spawn``, when
    not empty, are the areas :meth:`sample_free_pose` draws from (the corridor
    itself rather than the rooms off it); only their outlines count.
    """

    kind: str
    bounds: tuple[float, float, float, float]
    ground: FloorRegion
    regions: tuple[FloorRegion, ...] = ()
    objects: tuple[Obstacle, ...] = ()
    ceiling_height: float | None = None
    ceiling_colour: Colour = (0.92, 0.93, 0.93)
    sky_colour: Colour = (0.92, 0.78, 0.55)
    light_direction: tuple[float, float, float] = (0.3, 0.2, 0.93)
    spawn: tuple[FloorRegion, ...] = ()
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, World):
            return NotImplemented
        keys = (
            "kind",
            "bounds",
            "ground",
            "regions",
            "objects",
            "ceiling_height",
            "ceiling_colour",
            "sky_colour",
            "light_direction",
            "spawn",
        )
        return all(getattr(self, k) == getattr(other, k) for k in keys)

    __hash__ = None  # type: ignore[assignment]

    @property
    def outdoor(self) -> bool:
        return self.ceiling_height is None

    @property
    def surfaces(self) -> tuple[FloorRegion, ...]:
        """The ground followed by the regions; :meth:`floor_index` indexes this tuple."""
        return (self.ground,) + tuple(self.regions)

    # -- the ground ----------------------------------------------------------

    def floor_index(self, points: np.ndarray) -> np.ndarray:
        """For (N, 2) world points, the index into :attr:`surfaces` of the surface on top (0 = ground)."""
        pts = np.asarray(points, dtype=np.float64)
        return self.floor_index_xy(pts[..., 0], pts[..., 1])

    def floor_index_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Like :meth:`floor_index`, for coordinates given as separate arrays."""
        index = np.zeros(np.shape(x), dtype=np.int16)
        for i, region in enumerate(self.regions, start=1):
            index[region.contains_xy(x, y)] = i
        return index

    def is_drivable(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of (N, 2) world points on drivable ground (objects not considered)."""
        table = np.array([s.drivable for s in self.surfaces])
        return table[self.floor_index(points)]

    # -- collision -----------------------------------------------------------

    def distance_to_objects(self, points: np.ndarray) -> np.ndarray:
        """Signed 2-D distance in metres from (N, 2) world points to the nearest object footprint."""
        pts = np.asarray(points, dtype=np.float64)
        dist = np.full(pts.shape[:-1], np.inf)
        for obj in self.objects:
            np.minimum(dist, obj.distance(pts), out=dist)
        return dist

    def point_in_collision(self, points: np.ndarray) -> np.ndarray:
        """True for (N, 2) world points inside an object footprint or on non-drivable ground."""
        return (self.distance_to_objects(points) <= 0.0) | ~self.is_drivable(points)

    def is_free(self, points: np.ndarray, radius: float = 0.0) -> np.ndarray:
        """True for (N, 2) world points whose disc of ``radius`` metres is collision-free.

        Exact against objects; the ground is checked at the centre and at 24
        points on two rings (radius and half radius), so a non-drivable sliver
        thinner than that sampling can slip through.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        free = (self.distance_to_objects(pts) > radius) & self.is_drivable(pts)
        if radius > 0:
            ang = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
            ring = np.concatenate(
                [radius * np.c_[np.cos(ang), np.sin(ang)], 0.5 * radius * np.c_[np.cos(ang[::2]), np.sin(ang[::2])]]
            )
            samples = pts[:, None, :] + ring[None, :, :]
            free &= self.is_drivable(samples.reshape(-1, 2)).reshape(len(pts), -1).all(axis=1)
        return free.reshape(np.asarray(points).shape[:-1])

    def footprint_in_collision(self, pose: Pose2D, polygon: np.ndarray, spacing: float = 0.025) -> bool:
        """Whether a robot footprint at ``pose`` touches an obstacle or non-drivable ground.

        ``polygon`` is (K, 2), the footprint's outline in the robot's projected
        body frame (x forward, y left). The polygon is sampled on a grid of
        ``spacing`` metres plus its outline, so overlaps thinner than about
        ``spacing / 2`` can be missed.
        """
        poly = np.asarray(polygon, dtype=np.float64)
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        gx = np.arange(lo[0], hi[0] + spacing, spacing)
        gy = np.arange(lo[1], hi[1] + spacing, spacing)
        grid = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
        keep = _points_in_polygon(grid, poly)
        edges = np.concatenate([_sample_segment(poly[i], poly[(i + 1) % len(poly)], spacing) for i in range(len(poly))])
        samples = pose.to_world(np.concatenate([grid[keep], edges]))
        return bool(np.any(self.point_in_collision(samples)))

    # -- occupancy -----------------------------------------------------------

    def occupancy(self, grid: GridSpec, pose: Pose2D | None = None, ground: bool = True) -> np.ndarray:
        """FREE / OCCUPIED (int8) on ``grid``.

        With ``pose`` the grid lies in that pose's local frame (a robot's
        projected body frame); without it, in the world frame. See the module
        docstring for the cell convention. ``ground=False`` marks objects only.
        """
        frame = pose if pose is not None else Pose2D(0.0, 0.0, 0.0)
        centres = grid.all_centres()
        if ground:
            occ = np.where(self.is_drivable(frame.to_world(centres)), FREE, OCCUPIED).astype(np.int8)
        else:
            occ = np.full(grid.shape, FREE, dtype=np.int8)
        half = grid.resolution / 2.0
        r0: int | np.ndarray  # each object's cell bounds: to_cells' arrays, then ints
        c0: int | np.ndarray
        r1: int | np.ndarray
        c1: int | np.ndarray
        for obj in self.objects:
            local = obj.in_frame(frame)
            r = local.bounding_radius + grid.resolution
            r0, c0 = grid.to_cells(np.array([local.x - r, local.y - r]))
            r1, c1 = grid.to_cells(np.array([local.x + r, local.y + r]))
            r0, c0 = max(int(r0), 0), max(int(c0), 0)
            r1, c1 = min(int(r1) + 1, grid.rows), min(int(c1) + 1, grid.cols)
            if r0 >= r1 or c0 >= c1:
                continue
            window = centres[r0:r1, c0:c1]
            occ[r0:r1, c0:c1][overlaps_cells(local, window, half)] = OCCUPIED
        return occ

    def world_grid(self, resolution: float = WORLD_MAP_RESOLUTION, margin: float = 1.0) -> GridSpec:
        """The world-frame grid covering :attr:`bounds` plus ``margin`` metres."""
        x0, y0, x1, y1 = self.bounds
        return GridSpec(
            x_min=x0 - margin,
            y_min=y0 - margin,
            rows=int(math.ceil((x1 - x0 + 2 * margin) / resolution)),
            cols=int(math.ceil((y1 - y0 + 2 * margin) / resolution)),
            resolution=resolution,
        )

    def occupancy_map(self, resolution: float = WORLD_MAP_RESOLUTION, margin: float = 1.0) -> WorldMap:
        """The whole-world occupancy map (world frame), cached per (resolution, margin)."""
        key = ("occupancy", resolution, margin)
        if key not in self._cache:
            grid = self.world_grid(resolution, margin)
            data = self.occupancy(grid)
            data.setflags(write=False)
            self._cache[key] = WorldMap(grid, data)
        return self._cache[key]

    def clearance_map(self) -> WorldMap:
        """Float32 distance in metres from each cell centre to the nearest OCCUPIED cell (world frame, cached).

        Measured between cell centres minus half a cell, so it slightly
        under-estimates the true clearance (conservative).
        """
        if "clearance" not in self._cache:
            occ = self.occupancy_map()
            free = (occ.data == FREE).astype(np.uint8)
            free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = 0  # off the map counts as blocked
            dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            data = np.maximum(dist * occ.resolution - occ.resolution / 2.0, 0.0).astype(np.float32)
            data.setflags(write=False)
            self._cache["clearance"] = WorldMap(occ.grid, data)
        return self._cache["clearance"]

    def object_distance_map(self) -> WorldMap:
        """Float32 distance in metres from each cell to the nearest object footprint (world frame, cached).

        The renderer darkens the floor near objects with it (contact shadows).
        """
        if "object_distance" not in self._cache:
            grid = self.occupancy_map().grid
            free = (self.occupancy(grid, ground=False) == FREE).astype(np.uint8)
            dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            data = (dist * grid.resolution).astype(np.float32)
            data.setflags(write=False)
            self._cache["object_distance"] = WorldMap(grid, data)
        return self._cache["object_distance"]

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Approximate clearance in metres at (N, 2) world points, from :meth:`clearance_map` (0 off the map)."""
        return self.clearance_map().lookup(points, outside=0.0)

    def sample_free_pose(
        self, rng: np.random.Generator, clearance: float = 0.4, max_tries: int = 200, within_spawn: bool = True
    ) -> Pose2D:
        """A random pose whose disc of ``clearance`` metres is collision-free, with a uniform heading.

        Positions are uniform over the qualifying cells of :meth:`clearance_map`
        (within :attr:`spawn` when set and ``within_spawn``), then checked exactly
        with :meth:`is_free`.
        Raises ``ValueError`` when the world has no such place.
        """
        cmap = self.clearance_map()
        ok = cmap.data >= clearance
        if self.spawn and within_spawn:
            centres = cmap.grid.all_centres()
            ok &= np.any([region.contains(centres) for region in self.spawn], axis=0)
        rows, cols = np.nonzero(ok)
        if len(rows) == 0:
            raise ValueError(f"the {self.kind} world has no place with {clearance} m clearance")
        res = cmap.resolution
        for _ in range(max_tries):
            k = int(rng.integers(len(rows)))
            centre = cmap.grid.cell_centres(rows[k], cols[k])
            xy = centre + rng.uniform(-res / 2, res / 2, size=2)
            theta = float(rng.uniform(-math.pi, math.pi))
            if self.is_free(xy[None, :], clearance)[0]:
                return Pose2D(float(xy[0]), float(xy[1]), theta)
        raise ValueError(f"no collision-free pose with {clearance} m clearance found in {max_tries} tries")

    def truth(self, robot_pose: Pose2D, extrinsics: Extrinsics) -> WorldTruth:
        return WorldTruth(self, robot_pose, extrinsics)


# --------------------------------------------------------------------------- helpers


def _points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd rule, vectorised over points (loops over the polygon's few edges)."""
    x, y = points[:, 0], points[:, 1]
    inside = np.zeros(len(points), dtype=bool)
    for i in range(len(polygon)):
        (x1, y1), (x2, y2) = polygon[i], polygon[(i - 1) % len(polygon)]
        crosses = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (x < x_at)
    return inside


def _sample_segment(a: np.ndarray, b: np.ndarray, spacing: float) -> np.ndarray:
    n = max(int(math.ceil(np.linalg.norm(b - a) / spacing)), 1)
    t = np.linspace(0.0, 1.0, n, endpoint=False)[:, None]
    return a[None, :] + t * (b - a)[None, :]
