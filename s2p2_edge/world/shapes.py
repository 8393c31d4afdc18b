"""The parts a world is made of: floor regions and upright objects on the ground.

World frame (x, y on the ground, z up), metres and radians; colours are BGR in
[0, 1]. All parts are frozen dataclasses holding Python floats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..geometry import Pose2D

Colour = tuple[float, float, float]  # BGR, each in [0, 1]


def _coerce(obj, names: tuple[str, ...]) -> None:
    """Store numeric fields of a frozen dataclass as Python floats and the colour as a float tuple.

    Keeps worlds comparable and keeps numpy float64 scalars out of float32 render arithmetic.
    """
    for name in names:
        object.__setattr__(obj, name, float(getattr(obj, name)))
    object.__setattr__(obj, "colour", tuple(float(c) for c in obj.colour))


@dataclass(frozen=True)
class FloorRegion:
    """A rectangle of ground, world frame.

    (x, y) is the centre, ``length`` runs along the region's own x axis (world x
    rotated by ``yaw`` about z), ``width`` along its y axis; ``inf`` makes it
    unbounded. ``texture`` names a pattern of :mod:`s2p2_edge.world.textures`,
    computed from coordinates in the region's own frame so it stays fixed in the
    world; ``scale`` is that pattern's feature size in metres (tile edge, brick
    length, plank width); ``colour`` is the mean BGR albedo in [0, 1].
    """

    x: float
    y: float
    length: float
    width: float
    drivable: bool
    texture: str = "concrete"
    colour: Colour = (0.6, 0.6, 0.6)
    scale: float = 0.5
    yaw: float = 0.0

    def __post_init__(self) -> None:
        _coerce(self, ("x", "y", "length", "width", "scale", "yaw"))
        object.__setattr__(self, "drivable", bool(self.drivable))

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) world points -> (N, 2) coordinates in the region's frame."""
        return Pose2D(self.x, self.y, self.yaw).to_local(points)

    def local_xy(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates as separate arrays -> region-frame coordinates (the renderer's fast path)."""
        if self.yaw == 0.0:
            return x - self.x, y - self.y
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = x - self.x, y - self.y
        return c * dx + s * dy, -s * dx + c * dy

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of (N, 2) world points on this region (boundary included)."""
        pts = np.asarray(points, dtype=np.float64)
        return self.contains_xy(pts[..., 0], pts[..., 1])

    def contains_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Like :meth:`contains`, for coordinates given as separate arrays."""
        lx, ly = self.local_xy(x, y)
        return (np.abs(lx) <= self.length / 2.0) & (np.abs(ly) <= self.width / 2.0)


@dataclass(frozen=True)
class Box:
    """An upright box standing on the ground, world frame.

    (x, y) is the centre of the footprint; ``length`` along the box's own x axis
    (world x rotated by ``yaw``), ``width`` along its y axis, ``height`` the top
    above the ground. ``kind`` is a tag (wall, kerb, furniture, building,
    anomaly, ...) that picks the surface detail the renderer draws.
    """

    x: float
    y: float
    length: float
    width: float
    height: float
    yaw: float = 0.0
    colour: Colour = (0.6, 0.6, 0.6)
    kind: str = "furniture"

    def __post_init__(self) -> None:
        _coerce(self, ("x", "y", "length", "width", "height", "yaw"))

    @property
    def half_extents(self) -> tuple[float, float]:
        return self.length / 2.0, self.width / 2.0

    @property
    def bounding_radius(self) -> float:
        return math.hypot(self.length, self.width) / 2.0

    def footprint(self) -> np.ndarray:
        """(4, 2) world corners of the footprint, counter-clockwise."""
        a, b = self.half_extents
        local = np.array([[a, b], [-a, b], [-a, -b], [a, -b]])
        return Pose2D(self.x, self.y, self.yaw).to_world(local)

    def corners_3d(self) -> np.ndarray:
        """(8, 3) world corners of the box."""
        fp = self.footprint()
        return np.concatenate([np.c_[fp, np.zeros(4)], np.c_[fp, np.full(4, self.height)]])

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed 2-D distance of (N, 2) world points to the footprint (negative inside)."""
        local = Pose2D(self.x, self.y, self.yaw).to_local(points)
        q = np.abs(local) - np.array(self.half_extents)
        outside = np.hypot(np.maximum(q[..., 0], 0.0), np.maximum(q[..., 1], 0.0))
        inside = np.minimum(np.maximum(q[..., 0], q[..., 1]), 0.0)
        return outside + inside

    def in_frame(self, pose: Pose2D) -> "Box":
        """This box expressed in the local frame of ``pose`` (e.g. a robot's projected body frame)."""
        x, y = pose.to_local(np.array([self.x, self.y]))
        return replace(self, x=float(x), y=float(y), yaw=self.yaw - pose.theta)


@dataclass(frozen=True)
class Cylinder:
    """An upright cylinder standing on the ground, world frame: centre (x, y), radius and height in metres."""

    x: float
    y: float
    radius: float
    height: float
    colour: Colour = (0.4, 0.4, 0.4)
    kind: str = "post"

    def __post_init__(self) -> None:
        _coerce(self, ("x", "y", "radius", "height"))

    @property
    def bounding_radius(self) -> float:
        return self.radius

    def corners_3d(self) -> np.ndarray:
        """(8, 3) world corners of the axis-aligned box around the cylinder."""
        r = self.radius
        fp = np.array([[r, r], [-r, r], [-r, -r], [r, -r]]) + np.array([self.x, self.y])
        return np.concatenate([np.c_[fp, np.zeros(4)], np.c_[fp, np.full(4, self.height)]])

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed 2-D distance of (N, 2) world points to the footprint (negative inside)."""
        pts = np.asarray(points, dtype=np.float64)
        return np.hypot(pts[..., 0] - self.x, pts[..., 1] - self.y) - self.radius

    def in_frame(self, pose: Pose2D) -> "Cylinder":
        x, y = pose.to_local(np.array([self.x, self.y]))
        return replace(self, x=float(x), y=float(y))


Obstacle = Box | Cylinder


def overlaps_cells(obj: Obstacle, centres: np.ndarray, half: float) -> np.ndarray:
    """Mask of axis-aligned square cells (centres (..., 2), half size ``half``) that a footprint overlaps.

    Exact: separating-axis test for a box, closest-point test for a circle.
    ``obj`` must be expressed in the cells' frame.
    """
    dx = centres[..., 0] - obj.x
    dy = centres[..., 1] - obj.y
    if isinstance(obj, Cylinder):
        ex = np.maximum(np.abs(dx) - half, 0.0)
        ey = np.maximum(np.abs(dy) - half, 0.0)
        return ex * ex + ey * ey <= obj.radius**2
    a, b = obj.half_extents
    c, s = abs(math.cos(obj.yaw)), abs(math.sin(obj.yaw))
    cy, sy = math.cos(obj.yaw), math.sin(obj.yaw)
    eps = 1e-9
    return (
        (np.abs(dx) <= half + a * c + b * s + eps)
        & (np.abs(dy) <= half + a * s + b * c + eps)
        & (np.abs(dx * cy + dy * sy) <= a + half * (c + s) + eps)
        & (np.abs(-dx * sy + dy * cy) <= b + half * (c + s) + eps)
    )
