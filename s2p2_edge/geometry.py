"""Frames, units and projections: the one module that owns them.

Conventions (everything in the project uses these, nothing else re-derives them):

* Units: metres, radians, seconds; depth images in metres as float32 with 0.0
  meaning "no measurement".
* Camera optical frame ``c``: x right, y down, z forward (OpenCV / RealSense).
* Body frame ``b`` (ROS REP 103): x forward, y left, z up; its origin lies on the
  ground directly below the robot's reference point.
* Projected body frame ``pb`` (the paper's): the x-y plane of the body frame, so a
  point in ``pb`` is the body point with z dropped. Planning happens here.
* World frame ``w``: x, y on the ground, z up. A robot pose in the world is a
  :class:`Pose2D` (x, y, heading theta about z).

The camera's mounting is an :class:`Extrinsics`: height of the optical centre
above the ground, pitch (positive = looking down), roll (rotation about the
body's forward axis, positive tilts the camera's right side down, i.e. right-hand
rule about +x) and yaw, plus its x, y offsets from the body origin.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import numpy.typing as npt

#: The RealSense D4xx default: one depth unit is one millimetre.
DEFAULT_DEPTH_SCALE_M = 0.001
#: The range beyond which a D415 depth reading is treated as invalid.
DEFAULT_MAX_RANGE_M = 10.0


class GeometryError(ValueError):
    """Input that geometry cannot work with (bad intrinsics, too few points)."""


# --------------------------------------------------------------------------- intrinsics


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an undistorted image, in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise GeometryError(f"image size must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0) or not all(math.isfinite(v) for v in (self.fx, self.fy, self.cx, self.cy)):
            raise GeometryError(f"focal lengths must be positive and finite, got fx={self.fx} fy={self.fy}")

    @classmethod
    def from_dict(cls, data: dict) -> "Intrinsics":
        try:
            return cls(
                width=int(data["width"]),
                height=int(data["height"]),
                fx=float(data["fx"]),
                fy=float(data["fy"]),
                cx=float(data["cx"]),
                cy=float(data["cy"]),
            )
        except KeyError as missing:
            raise GeometryError(f"intrinsics lack the key {missing}") from None
        except (TypeError, ValueError) as bad:
            raise GeometryError(f"intrinsics hold a non-numeric value: {bad}") from None

    @classmethod
    def from_json(cls, path: str | Path) -> "Intrinsics":
        """Read a ``camera.json`` like the GMRPD fixtures' (width, height, fx, fy, cx, cy)."""
        try:
            data = json.loads(Path(path).read_text())
        except OSError as err:
            raise GeometryError(f"cannot read intrinsics file {path}: {err.strerror}") from None
        except json.JSONDecodeError as err:
            raise GeometryError(f"intrinsics file {path} is not valid JSON: {err.msg} (line {err.lineno})") from None
        if not isinstance(data, dict):
            raise GeometryError(f"intrinsics file {path} must hold a JSON object")
        return cls.from_dict(data)

    @classmethod
    def from_realsense(cls, rs_intrinsics) -> "Intrinsics":
        """From a ``pyrealsense2.intrinsics`` (duck-typed: width, height, fx, fy, ppx, ppy)."""
        return cls(
            width=int(rs_intrinsics.width),
            height=int(rs_intrinsics.height),
            fx=float(rs_intrinsics.fx),
            fy=float(rs_intrinsics.fy),
            cx=float(rs_intrinsics.ppx),
            cy=float(rs_intrinsics.ppy),
        )

    @classmethod
    def from_fov(cls, width: int, height: int, horizontal_fov_rad: float) -> "Intrinsics":
        """A centred camera with square pixels and the given horizontal field of view."""
        fx = (width / 2.0) / math.tan(horizontal_fov_rad / 2.0)
        return cls(width, height, fx, fx, (width - 1) / 2.0, (height - 1) / 2.0)

    def to_dict(self) -> dict:
        return asdict(self)

    def scaled(self, width: int, height: int) -> "Intrinsics":
        """The intrinsics of the same camera after resizing the image to ``width`` x ``height``.

        Uses the pixel-centre convention of ``cv2.resize``: pixel centres map as
        ``u' = (u + 0.5) * sx - 0.5``.
        """
        sx = width / self.width
        sy = height / self.height
        return Intrinsics(
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
        )

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def horizontal_fov(self) -> float:
        return 2.0 * math.atan2(self.width / 2.0, self.fx)

    @property
    def vertical_fov(self) -> float:
        return 2.0 * math.atan2(self.height / 2.0, self.fy)

    def rays(self) -> np.ndarray:
        """Per-pixel viewing rays in the camera frame, shape (H, W, 3), with z = 1.

        A point at depth ``d`` seen by pixel (v, u) is ``d * rays[v, u]``.
        """
        u = (np.arange(self.width, dtype=np.float64) - self.cx) / self.fx
        v = (np.arange(self.height, dtype=np.float64) - self.cy) / self.fy
        rays = np.empty((self.height, self.width, 3), dtype=np.float64)
        rays[..., 0] = u[None, :]
        rays[..., 1] = v[:, None]
        rays[..., 2] = 1.0
        return rays


# --------------------------------------------------------------------------- rotations


def rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


#: Rotation taking camera-optical axes to body axes for a level camera looking
#: forward: optical z -> body x, optical x -> body -y, optical y -> body -z.
R_BODY_FROM_OPTICAL_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def wrap_angle(angle):
    """Wrap an angle (or array of angles) to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


# --------------------------------------------------------------------------- extrinsics


@dataclass(frozen=True)
class Extrinsics:
    """Camera mounting: the camera optical frame expressed in the body frame.

    ``rotation`` maps camera-frame vectors into the body frame, ``translation`` is
    the optical centre in the body frame: ``p_b = rotation @ p_c + translation``.
    """

    height: float
    pitch: float
    roll: float = 0.0
    yaw: float = 0.0
    x: float = 0.0
    y: float = 0.0

    @property
    def rotation(self) -> np.ndarray:
        return rot_z(self.yaw) @ rot_y(self.pitch) @ rot_x(self.roll) @ R_BODY_FROM_OPTICAL_LEVEL

    @property
    def translation(self) -> np.ndarray:
        return np.array([self.x, self.y, self.height])

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "Extrinsics":
        try:
            return cls(
                **{k: float(data[k]) for k in ("height", "pitch")},
                **{k: float(data.get(k, 0.0)) for k in ("roll", "yaw", "x", "y")},
            )
        except KeyError as missing:
            raise GeometryError(f"extrinsics lack the key {missing}") from None

    def with_offsets(self, **changes) -> "Extrinsics":
        return replace(self, **changes)


def camera_to_body(points_c: np.ndarray, extrinsics: Extrinsics) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 3) body-frame points."""
    pts = np.asarray(points_c, dtype=np.float64)
    return pts @ extrinsics.rotation.T + extrinsics.translation


def body_to_camera(points_b: np.ndarray, extrinsics: Extrinsics) -> np.ndarray:
    """(N, 3) body-frame points -> (N, 3) camera-frame points."""
    pts = np.asarray(points_b, dtype=np.float64)
    return (pts - extrinsics.translation) @ extrinsics.rotation


def body_to_projected(points_b: np.ndarray) -> np.ndarray:
    """(N, 3) body-frame points -> (N, 2) projected-body-frame points (z dropped)."""
    return np.asarray(points_b)[..., :2]


def projected_to_body(points_pb: np.ndarray, z: float | np.ndarray = 0.0) -> np.ndarray:
    """(N, 2) projected-body-frame points -> (N, 3) body points at height ``z`` (ground by default)."""
    pts = np.asarray(points_pb, dtype=np.float64)
    out = np.empty(pts.shape[:-1] + (3,))
    out[..., :2] = pts
    out[..., 2] = z
    return out


# --------------------------------------------------------------------------- depth


def depth_from_raw(
    raw: np.ndarray, depth_scale: float = DEFAULT_DEPTH_SCALE_M, max_range: float = DEFAULT_MAX_RANGE_M
) -> np.ndarray:
    """Raw integer depth (e.g. uint16 in depth units) -> float32 metres, 0.0 where invalid.

    Invalid readings are 0 and anything beyond ``max_range``.
    """
    if depth_scale <= 0:
        raise GeometryError(f"depth scale must be positive, got {depth_scale}")
    depth = np.asarray(raw).astype(np.float32) * np.float32(depth_scale)
    depth[~valid_depth(depth, max_range)] = 0.0
    return depth


def depth_to_raw(depth: np.ndarray, depth_scale: float = DEFAULT_DEPTH_SCALE_M) -> np.ndarray:
    """Float metres -> uint16 depth units (rounded), 0 where invalid or beyond the uint16 range."""
    if depth_scale <= 0:
        raise GeometryError(f"depth scale must be positive, got {depth_scale}")
    d = np.asarray(depth, dtype=np.float64)
    units = np.rint(np.where(np.isfinite(d) & (d > 0), d, 0.0) / depth_scale)
    units[(units < 0) | (units > np.iinfo(np.uint16).max)] = 0
    return units.astype(np.uint16)


def valid_depth(depth: np.ndarray, max_range: float = DEFAULT_MAX_RANGE_M) -> np.ndarray:
    """Boolean mask of usable depth readings: finite, > 0 and <= ``max_range`` metres."""
    d = np.asarray(depth)
    with np.errstate(invalid="ignore"):
        return np.isfinite(d) & (d > 0) & (d <= max_range)


def pixels_to_points(u: np.ndarray, v: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Pixel coordinates (u right, v down) and depths in metres -> (N, 3) camera-frame points."""
    z = np.asarray(depth, dtype=np.float64)
    x = (np.asarray(u, dtype=np.float64) - intrinsics.cx) / intrinsics.fx * z
    y = (np.asarray(v, dtype=np.float64) - intrinsics.cy) / intrinsics.fy * z
    return np.stack([x, y, z], axis=-1)


def points_to_pixels(points_c: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) camera-frame points -> (u, v, z). Points with z <= 0 get u = v = NaN."""
    pts = np.asarray(points_c, dtype=np.float64)
    z = pts[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        in_front = z > 1e-9
        u = np.where(in_front, pts[..., 0] / z * intrinsics.fx + intrinsics.cx, np.nan)
        v = np.where(in_front, pts[..., 1] / z * intrinsics.fy + intrinsics.cy, np.nan)
    return u, v, z


def in_image(u: np.ndarray, v: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Mask of (sub)pixel coordinates that fall inside the image."""
    with np.errstate(invalid="ignore"):
        return (u >= -0.5) & (u < intrinsics.width - 0.5) & (v >= -0.5) & (v < intrinsics.height - 0.5)


@dataclass
class PointCloud:
    """Points back-projected from a depth image, with the pixel each came from."""

    points: np.ndarray  # (N, 3) float64, camera frame
    u: np.ndarray  # (N,) int pixel column
    v: np.ndarray  # (N,) int pixel row

    def __len__(self) -> int:
        return len(self.points)

    def in_body(self, extrinsics: Extrinsics) -> np.ndarray:
        return camera_to_body(self.points, extrinsics)

    def in_projected_body(self, extrinsics: Extrinsics) -> np.ndarray:
        return body_to_projected(self.in_body(extrinsics))


def depth_to_point_cloud(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    mask: np.ndarray | None = None,
    max_range: float = DEFAULT_MAX_RANGE_M,
    stride: int = 1,
) -> PointCloud:
    """Back-project every valid depth pixel (optionally only where ``mask``) into the camera frame.

    ``stride`` > 1 takes every stride-th pixel in both directions (a cheap subsample).
    """
    depth = np.asarray(depth)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise GeometryError(
            f"depth is {depth.shape[1]}x{depth.shape[0]} but the intrinsics are {intrinsics.width}x{intrinsics.height}"
        )
    keep = valid_depth(depth, max_range)
    if mask is not None:
        keep &= np.asarray(mask, dtype=bool)
    if stride > 1:
        sub = np.zeros_like(keep)
        sub[::stride, ::stride] = True
        keep &= sub
    v, u = np.nonzero(keep)
    return PointCloud(points=pixels_to_points(u, v, depth[v, u], intrinsics), u=u, v=v)


def project_body_points(points_b: np.ndarray, extrinsics: Extrinsics, intrinsics: Intrinsics):
    """(N, 3) body-frame points -> image (u, v, depth) through the mounted camera."""
    return points_to_pixels(body_to_camera(points_b, extrinsics), intrinsics)


def ground_under_pixels(
    intrinsics: Intrinsics, extrinsics: Extrinsics, max_range: float = DEFAULT_MAX_RANGE_M
) -> tuple[np.ndarray, np.ndarray]:
    """Where each pixel's ray meets the ground plane (body z = 0).

    Returns the (H, W, 2) projected-body-frame points and the (H, W) depth (camera z,
    metres) at which the ray reaches the ground; depth is 0 where the ray never meets
    the ground in front of the camera or meets it beyond ``max_range``.
    """
    rays_b = intrinsics.rays() @ extrinsics.rotation.T  # body-frame direction per unit camera depth
    down = rays_b[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(down < -1e-9, -extrinsics.height / down, 0.0)
    t[t > max_range] = 0.0
    points = extrinsics.translation[:2] + t[..., None] * rays_b[..., :2]
    return points, t.astype(np.float32)


def height_above_ground(depth: np.ndarray, intrinsics: Intrinsics, extrinsics: Extrinsics) -> np.ndarray:
    """(H, W) metres above the ground plane (body z) of the point each pixel sees at ``depth`` (camera z,
    metres), through the mounted camera; 0 where the depth is not a measurement (:func:`valid_depth`)."""
    d = np.asarray(depth)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise GeometryError(f"depth of shape {d.shape} for a {intrinsics.width}x{intrinsics.height} camera")
    valid = valid_depth(d)
    up_per_depth = _rays(intrinsics) @ extrinsics.rotation[2].astype(np.float32)  # body z per metre of depth
    height = np.float32(extrinsics.height) + up_per_depth * np.where(valid, d, 0.0).astype(np.float32)
    return np.where(valid, height, np.float32(0.0)).astype(np.float32)


@lru_cache(maxsize=4)
def _rays(intrinsics: Intrinsics) -> np.ndarray:
    """:meth:`Intrinsics.rays` in float32, computed once per camera (read-only; a camera's frames share it)."""
    rays = intrinsics.rays().astype(np.float32)
    rays.flags.writeable = False
    return rays


def projection_matrix(intrinsics: Intrinsics, extrinsics: Extrinsics) -> np.ndarray:
    """The 3x4 matrix taking homogeneous body-frame points [x, y, z, 1] to homogeneous pixels [u w, v w, w].

    ``K [R^T | -R^T t]`` for the mounted camera; for projected-body ground points use z = 0.
    Consumers that must project in another framework (the training losses in torch) apply
    this matrix rather than re-deriving the camera model.
    """
    rot_cb = extrinsics.rotation.T
    return intrinsics.matrix @ np.hstack([rot_cb, (-rot_cb @ extrinsics.translation)[:, None]])


# --------------------------------------------------------------------------- 2-D poses


@dataclass(frozen=True)
class Pose2D:
    """A pose on the ground plane: position in metres and heading in radians (about z up)."""

    x: float
    y: float
    theta: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])

    def to_world(self, points_local: np.ndarray) -> np.ndarray:
        """(N, 2) points in this pose's local frame -> (N, 2) points in the parent frame."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        pts = np.asarray(points_local, dtype=np.float64)
        return np.stack(
            [self.x + c * pts[..., 0] - s * pts[..., 1], self.y + s * pts[..., 0] + c * pts[..., 1]], axis=-1
        )

    def to_local(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 2) points in the parent frame -> (N, 2) points in this pose's local frame."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        pts = np.asarray(points_world, dtype=np.float64)
        dx, dy = pts[..., 0] - self.x, pts[..., 1] - self.y
        return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)

    def compose(self, other: "Pose2D") -> "Pose2D":
        """This pose followed by ``other`` expressed in this pose's frame."""
        x, y = self.to_world(np.array([other.x, other.y]))
        return Pose2D(float(x), float(y), float(wrap_angle(self.theta + other.theta)))

    def relative(self, other: "Pose2D") -> "Pose2D":
        """``other`` (in the parent frame) expressed in this pose's frame."""
        x, y = self.to_local(np.array([other.x, other.y]))
        return Pose2D(float(x), float(y), float(wrap_angle(other.theta - self.theta)))


def camera_pose_in_world(robot: Pose2D, extrinsics: Extrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation of the camera optical frame in the world frame for a robot pose."""
    r_wb = rot_z(robot.theta)
    rotation = r_wb @ extrinsics.rotation
    translation = np.array([robot.x, robot.y, 0.0]) + r_wb @ extrinsics.translation
    return rotation, translation


# --------------------------------------------------------------------------- ground plane


@dataclass(frozen=True)
class GroundPlane:
    """The ground in the camera frame: ``normal . p = -height`` for ground points ``p``.

    ``normal`` is a unit vector pointing from the ground up towards the camera side,
    so ``height`` (the camera's distance above the plane) is positive.
    """

    normal: np.ndarray
    height: float
    inlier_fraction: float
    rms_residual: float
    num_inliers: int

    def signed_height(self, points_c: np.ndarray) -> np.ndarray:
        """Height of camera-frame points above the plane, in metres (positive above)."""
        return np.asarray(points_c) @ self.normal + self.height

    @property
    def pitch(self) -> float:
        return self._angles()[0]

    @property
    def roll(self) -> float:
        return self._angles()[1]

    def _angles(self) -> tuple[float, float]:
        # The up vector in "level" body axes is Rx(roll)^T Ry(pitch)^T e_z
        # = [-sin(pitch), sin(roll) cos(pitch), cos(roll) cos(pitch)].
        up = R_BODY_FROM_OPTICAL_LEVEL @ self.normal
        pitch = -math.asin(float(np.clip(up[0], -1.0, 1.0)))
        roll = math.atan2(float(up[1]), float(up[2]))
        return pitch, roll

    def to_extrinsics(self, yaw: float = 0.0, x: float = 0.0, y: float = 0.0) -> Extrinsics:
        """The camera mounting this plane implies (yaw and offsets are unobservable from the ground)."""
        return Extrinsics(height=self.height, pitch=self.pitch, roll=self.roll, yaw=yaw, x=x, y=y)


def ground_normal_from_extrinsics(extrinsics: Extrinsics) -> np.ndarray:
    """The body's up axis expressed in the camera frame."""
    return extrinsics.rotation.T @ np.array([0.0, 0.0, 1.0])


def _plane_lstsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total-least-squares plane through points: unit normal n and offset d with n.p + d = 0."""
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    n = vt[-1]
    return n, -float(n @ centroid)


def fit_ground_plane(
    points_c: np.ndarray,
    *,
    threshold: float = 0.03,
    iterations: int = 200,
    seed: int = 0,
    min_points: int = 50,
    expected_up: np.ndarray | None = None,
    max_tilt: float = math.radians(45.0),
) -> GroundPlane:
    """Robust ground-plane fit in the camera frame: RANSAC, then least squares on the inliers.

    Candidate planes whose upward normal is more than ``max_tilt`` away from
    ``expected_up`` (default: the camera's -y axis, i.e. "up" for an upright camera)
    are rejected, so a wall never wins over the floor.
    """
    pts = np.asarray(points_c, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise GeometryError(f"points must have shape (N, 3), got {pts.shape}")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < min_points:
        raise GeometryError(f"too few valid points for a ground plane ({len(pts)} < {min_points})")
    up = np.array([0.0, -1.0, 0.0]) if expected_up is None else np.asarray(expected_up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    cos_tilt = math.cos(max_tilt)

    rng = np.random.default_rng(seed)
    sample = rng.choice(len(pts), size=(iterations, 3))
    a, b, c = pts[sample[:, 0]], pts[sample[:, 1]], pts[sample[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    normals[ok] /= norms[ok, None]
    # Orient every candidate upwards, then drop the degenerate and the steep ones.
    normals *= np.where(normals @ up < 0, -1.0, 1.0)[:, None]
    ok &= normals @ up >= cos_tilt
    if not np.any(ok):
        raise GeometryError("no plane near the expected ground orientation was found")
    normals, a = normals[ok], a[ok]
    offsets = -np.einsum("ij,ij->i", normals, a)

    # Score candidates on a subsample to keep this fast on full-resolution clouds.
    eval_pts = pts if len(pts) <= 20000 else pts[rng.choice(len(pts), 20000, replace=False)]
    residuals = np.abs(eval_pts @ normals.T + offsets[None, :])
    best = int(np.argmax((residuals < threshold).sum(axis=0)))
    n, d = normals[best], offsets[best]

    for _ in range(3):  # refine: least squares on the inliers, re-select, repeat
        inliers = np.abs(pts @ n + d) < threshold
        if inliers.sum() < 3:
            break
        n, d = _plane_lstsq(pts[inliers])
        if n @ up < 0:
            n, d = -n, -d
    inliers = np.abs(pts @ n + d) < threshold
    if inliers.sum() < min_points:
        raise GeometryError(f"too few ground inliers ({int(inliers.sum())} < {min_points})")
    resid = pts[inliers] @ n + d
    # Plane: n.p + d = 0 with n pointing up; the camera (origin) is at height d above it.
    if d <= 0:
        raise GeometryError("the fitted plane lies above the camera; this is not a ground plane")
    return GroundPlane(
        normal=n,
        height=float(d),
        inlier_fraction=float(inliers.mean()),
        rms_residual=float(np.sqrt(np.mean(resid**2))),
        num_inliers=int(inliers.sum()),
    )


def estimate_ground_plane(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    mask: np.ndarray | None = None,
    *,
    max_range: float = 6.0,
    max_points: int = 60000,
    seed: int = 0,
    threshold: float = 0.03,
) -> GroundPlane:
    """Fit the ground plane to a depth image, optionally only to ``mask`` (e.g. drivable pixels).

    Without a mask, the lower half of the image is used (the ground dominates it for a
    camera pitched down) and points beyond ``max_range`` are ignored, where depth noise
    grows quadratically. This is how a frame with unknown extrinsics is calibrated:
    ``estimate_ground_plane(...).to_extrinsics()``.
    """
    depth = np.asarray(depth)
    if mask is None:
        mask = np.zeros(depth.shape, dtype=bool)
        mask[depth.shape[0] // 2 :, :] = True
    cloud = depth_to_point_cloud(depth, intrinsics, mask=mask, max_range=max_range)
    pts = cloud.points
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
    return fit_ground_plane(pts, threshold=threshold, seed=seed)


# --------------------------------------------------------------------------- grids


#: Cell values of every occupancy grid and costmap in the project (ROS nav_msgs convention).
FREE = 0
OCCUPIED = 100
UNKNOWN = -1


@dataclass(frozen=True)
class GridSpec:
    """A regular 2-D grid on the ground of some frame (the projected body frame by default).

    Cell (row i, column j) covers x in [x_min + i*res, x_min + (i+1)*res) and
    y in [y_min + j*res, y_min + (j+1)*res): rows run along x (forward), columns along y (left).
    """

    x_min: float
    y_min: float
    rows: int
    cols: int
    resolution: float = 0.1

    @classmethod
    def ahead(
        cls, forward: float = 10.0, side: float = 5.0, resolution: float = 0.1, behind: float = 0.0
    ) -> "GridSpec":
        """The grid in front of the robot: ``behind``..``forward`` metres ahead, +-``side`` to the sides."""
        rows = int(round((forward + behind) / resolution))
        cols = int(round(2.0 * side / resolution))
        return cls(x_min=-behind, y_min=-side, rows=rows, cols=cols, resolution=resolution)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    @property
    def x_max(self) -> float:
        return self.x_min + self.rows * self.resolution

    @property
    def y_max(self) -> float:
        return self.y_min + self.cols * self.resolution

    def to_cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) metric points -> integer (row, col); may lie outside the grid (see ``contains``)."""
        pts = np.asarray(points, dtype=np.float64)
        rows = np.floor((pts[..., 0] - self.x_min) / self.resolution).astype(np.int64)
        cols = np.floor((pts[..., 1] - self.y_min) / self.resolution).astype(np.int64)
        return rows, cols

    def contains(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return (rows >= 0) & (rows < self.rows) & (cols >= 0) & (cols < self.cols)

    def cell_centres(self, rows: npt.ArrayLike, cols: npt.ArrayLike) -> np.ndarray:
        """Integer (row, col) -> (N, 2) metric centres."""
        return np.stack(
            [
                self.x_min + (np.asarray(rows) + 0.5) * self.resolution,
                self.y_min + (np.asarray(cols) + 0.5) * self.resolution,
            ],
            axis=-1,
        )

    def all_centres(self) -> np.ndarray:
        """(rows, cols, 2) metric centres of every cell."""
        r, c = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing="ij")
        return self.cell_centres(r, c)


# --------------------------------------------------------------------------- registration


def register_depth(
    depth: np.ndarray,
    depth_intrinsics: Intrinsics,
    colour_intrinsics: Intrinsics,
    rotation: np.ndarray,
    translation: np.ndarray,
    max_range: float = DEFAULT_MAX_RANGE_M,
) -> np.ndarray:
    """Re-project a depth image into the colour camera's pixels (float32 metres, 0 = none).

    ``rotation`` and ``translation`` take depth-camera points into the colour camera
    (``p_colour = rotation @ p_depth + translation``). Each depth pixel covers the colour
    pixels between the projections of its corners, so upsampling leaves no holes, and the
    nearest surface wins where several land on one pixel. Lens distortion is not modelled
    (the D4xx colour and depth streams report zero coefficients).
    """
    cloud = depth_to_point_cloud(depth, depth_intrinsics, max_range=max_range)
    out = np.full((colour_intrinsics.height, colour_intrinsics.width), np.inf)
    if len(cloud):
        rot, trans = np.asarray(rotation, dtype=np.float64), np.asarray(translation, dtype=np.float64)
        z = cloud.points[:, 2]
        corners = []
        for du in (-0.5, 0.5):
            pts = pixels_to_points(cloud.u + du, cloud.v + du, z, depth_intrinsics) @ rot.T + trans
            corners.append(points_to_pixels(pts, colour_intrinsics))
        (u0, v0, _), (u1, v1, _) = corners
        zc = (cloud.points @ rot.T + trans)[:, 2]
        ok = np.isfinite(u0) & np.isfinite(u1) & (zc > 0)
        # colour pixel j (spanning [j - 0.5, j + 0.5)) is covered when its centre lies in [u_min, u_max)
        w, h = colour_intrinsics.width, colour_intrinsics.height
        c0 = np.clip(np.ceil(np.minimum(u0, u1)[ok]).astype(np.int64), 0, w - 1)
        c1 = np.clip(np.ceil(np.maximum(u0, u1)[ok]).astype(np.int64) - 1, 0, w - 1)
        r0 = np.clip(np.ceil(np.minimum(v0, v1)[ok]).astype(np.int64), 0, h - 1)
        r1 = np.clip(np.ceil(np.maximum(v0, v1)[ok]).astype(np.int64) - 1, 0, h - 1)
        c1, r1 = np.maximum(c1, c0), np.maximum(r1, r0)
        zc = zc[ok]
        flat = out.ravel()
        for dr in range(int((r1 - r0).max(initial=0)) + 1):
            for dc in range(int((c1 - c0).max(initial=0)) + 1):
                sel = (r0 + dr <= r1) & (c0 + dc <= c1)
                idx = (r0[sel] + dr) * colour_intrinsics.width + (c0[sel] + dc)
                np.minimum.at(flat, idx, zc[sel])
    out[~np.isfinite(out)] = 0.0
    registered = out.astype(np.float32)
    registered[~valid_depth(registered, max_range)] = 0.0
    return registered
