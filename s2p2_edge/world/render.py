"""A vectorised ray caster: a :class:`~s2p2_edge.world.scene.World` seen by a camera at a robot pose.

One ray per pixel (camera optical frame, z = 1, from ``Intrinsics.rays``) is
turned into the world frame with ``geometry.camera_pose_in_world``; because the
ray's camera-z component is 1, the ray parameter ``t`` of a hit *is* the depth
the camera reports. Rays are intersected with the ground (z = 0), the ceiling
(indoor) and every object, the nearest hit wins. Objects are culled against the
view and against what is already drawn, and each is intersected only over the
pixel window its projected bounding box covers, so cost scales with what is
visible. The only Python loop runs over the scene's objects.

Outputs (:class:`Rendering`): BGR uint8 image, float32 depth in metres (0 =
none; noisy when the settings ask), the noise-free depth, and the uint8 label
(0 other: non-drivable ground, ceiling, sky; 1 drivable floor; 2 obstacle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from ..frame import LABEL_DRIVABLE, LABEL_OBSTACLE, LABEL_OTHER
from ..geometry import (
    DEFAULT_MAX_RANGE_M,
    Extrinsics,
    Intrinsics,
    Pose2D,
    body_to_camera,
    camera_pose_in_world,
    points_to_pixels,
    projected_to_body,
)
from . import textures
from .noise import DepthNoise, ImageNoise, as_rng
from .scene import World, WorldMap
from .shapes import Box, Cylinder

HIT_SKY, HIT_GROUND, HIT_CEILING = -1, 0, 1  # object k gets hit id 2 + k
_NEAR_M = 0.02
_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]])


def world_to_camera(points_w: np.ndarray, robot: Pose2D, extrinsics: Extrinsics) -> np.ndarray:
    """(..., 3) world points -> camera optical frame, for a robot pose and camera mount.

    A thin composition of ``Pose2D.to_local`` and ``geometry.body_to_camera``.
    """
    pts = np.asarray(points_w, dtype=np.float64)
    body = projected_to_body(robot.to_local(pts[..., :2]), pts[..., 2])
    return body_to_camera(body, extrinsics)


# --------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class Lighting:
    """Per-frame illumination: exposure ``gain``, colour ``temperature`` (-1 warm .. +1 cool),
    ``ambient`` share of the light, and ``direction`` (unit vector to the light, world frame)."""

    gain: float = 1.0
    temperature: float = 0.0
    ambient: float = 0.45
    direction: tuple[float, float, float] = (0.3, 0.2, 0.93)

    @classmethod
    def neutral(cls, world: World) -> "Lighting":
        return cls(direction=cast("tuple[float, float, float]", tuple(world.light_direction)))  # a 3-vector

    @classmethod
    def sample(cls, world: World, rng: np.random.Generator) -> "Lighting":
        """Random exposure and white balance, and the world's light direction slightly perturbed."""
        d = np.asarray(world.light_direction, dtype=np.float64) + rng.normal(0.0, 0.08, size=3)
        d[2] = abs(d[2]) + 0.05
        d /= np.linalg.norm(d)
        return cls(
            gain=float(rng.uniform(0.7, 1.25)),
            temperature=float(rng.uniform(-1.0, 1.0)),
            ambient=float(rng.uniform(0.35, 0.6)),
            direction=cast("tuple[float, float, float]", tuple(float(v) for v in d)),
        )  # d is (3,)

    def white_balance(self) -> np.ndarray:
        """BGR channel gains: a cool light lifts blue and lowers red."""
        k = 0.12 * self.temperature
        return np.array([1.0 + k, 1.0, 1.0 - k], dtype=np.float32)


@dataclass(frozen=True)
class RenderSettings:
    """What a render adds on top of the ideal image: lighting variation and noise models (None = off)."""

    vary_lighting: bool = True
    image_noise: ImageNoise | None = field(default_factory=ImageNoise)
    depth_noise: DepthNoise | None = field(default_factory=DepthNoise)
    max_range_m: float = DEFAULT_MAX_RANGE_M
    max_distance_m: float = 80.0  # objects farther than this are not drawn
    cull: bool = True  # per-object pixel windows and occlusion culling (False: every object over every pixel)

    @classmethod
    def clean(cls) -> "RenderSettings":
        """Neutral light, no image noise, no depth noise."""
        return cls(vary_lighting=False, image_noise=None, depth_noise=None)


@dataclass
class Rendering:
    """One rendered view. ``depth`` follows the settings' noise; ``depth_true`` is exact (both cut at max range)."""

    image: np.ndarray  # (H, W, 3) uint8 BGR
    depth: np.ndarray  # (H, W) float32 metres, 0 = none
    depth_true: np.ndarray  # (H, W) float32 metres, 0 = nothing within range
    label: np.ndarray  # (H, W) uint8
    lighting: Lighting


# --------------------------------------------------------------------------- renderer


@dataclass
class _Prepared:
    """Per-world arrays the renderer reuses across frames."""

    world: World
    corners: np.ndarray  # (n, 8, 3) world-frame bounding-box corners of each object
    centres: np.ndarray  # (n, 2)
    radii: np.ndarray  # (n,)
    surface_drivable: np.ndarray  # (len(world.surfaces),) bool
    object_distance: WorldMap  # distance to the nearest object, for contact shadows


class Renderer:
    """Renders worlds through one camera model; rays are computed once, here."""

    def __init__(self, intrinsics: Intrinsics) -> None:
        self.intrinsics = intrinsics
        rays = intrinsics.rays()
        self._rx = rays[0, :, 0].astype(np.float32)  # (W,) camera-frame ray x per column
        self._ry = rays[:, 0, 1].astype(np.float32)  # (H,) camera-frame ray y per row
        self._ray_len = np.linalg.norm(rays, axis=-1).astype(np.float32).ravel()  # rotation keeps it
        self._prepared: _Prepared | None = None

    def _prepare(self, world: World) -> _Prepared:
        if self._prepared is None or self._prepared.world is not world:
            objs = world.objects
            corners = np.stack([o.corners_3d() for o in objs]) if objs else np.zeros((0, 8, 3))
            self._prepared = _Prepared(
                world=world,
                corners=corners,
                centres=np.array([[o.x, o.y] for o in objs]).reshape(-1, 2),
                radii=np.array([o.bounding_radius for o in objs]),
                surface_drivable=np.array([s.drivable for s in world.surfaces]),
                object_distance=world.object_distance_map(),
            )
        return self._prepared

    def render(
        self,
        world: World,
        pose: Pose2D,
        extrinsics: Extrinsics,
        rng: np.random.Generator | int | None = None,
        settings: RenderSettings | None = None,
    ) -> Rendering:
        """Render ``world`` seen from the camera mounted with ``extrinsics`` on a robot at ``pose`` (world frame).

        Random draws (lighting, then image noise, then depth noise) come from
        ``rng`` in that order, so a given seed and settings give identical output.
        """
        settings = settings if settings is not None else RenderSettings()
        rng = as_rng(rng)
        prep = self._prepare(world)
        h, w = self.intrinsics.height, self.intrinsics.width
        rot, cam_w = camera_pose_in_world(pose, extrinsics)
        cam = tuple(float(v) for v in cam_w)  # Python floats keep the float32 arrays float32
        r32 = rot.astype(np.float32)
        # World-frame ray directions (camera z component 1, so t = depth): outer sums, no (H, W, 3) matmul.
        d = [self._rx[None, :] * r32[i, 0] + self._ry[:, None] * r32[i, 1] + r32[i, 2] for i in range(3)]
        t, hit = self._trace(world, prep, pose, extrinsics, cam, d, settings)

        lighting = Lighting.sample(world, rng) if settings.vary_lighting else Lighting.neutral(world)
        albedo, shade, label = self._shade(world, prep, cam, d, t, hit, np.asarray(lighting.direction, np.float32))
        light_level = lighting.ambient + (1.0 - lighting.ambient) * shade
        gain = (255.0 * lighting.gain) * lighting.white_balance()
        radiance = np.stack([albedo[c] * (light_level * gain[c]) for c in range(3)], axis=-1).reshape(h, w, 3)
        if settings.image_noise is not None:
            image = settings.image_noise.apply(radiance, rng)
        else:
            image = np.clip(radiance + 0.5, 0, 255).astype(np.uint8)

        depth_true = np.where(t <= settings.max_range_m, t, np.float32(0.0)).astype(np.float32)
        if settings.depth_noise is not None:
            depth = settings.depth_noise.apply(depth_true, rng, image=image)
        else:
            depth = depth_true.copy()
        return Rendering(image=image, depth=depth, depth_true=depth_true, label=label.reshape(h, w), lighting=lighting)

    # -- tracing ---------------------------------------------------------------

    def _trace(self, world, prep, pose, extrinsics, cam, d, settings):
        """Nearest hit per pixel: ray parameter ``t`` (= depth, inf for sky) and hit id (int16)."""
        dx, dy, dz = d
        cz = float(cam[2])
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = [np.float32(1.0) / c for c in d]  # reciprocals, inf where a component is 0
            down = dz < 0
            t = np.where(down, -cz * inv[2], np.float32(np.inf)).astype(np.float32)
            hit = np.where(down, np.int16(HIT_GROUND), np.int16(HIT_SKY)).astype(np.int16)
            if world.ceiling_height is not None:
                up = dz > 0
                t = np.where(up, (world.ceiling_height - cz) * inv[2], t).astype(np.float32)
                hit[up] = HIT_CEILING
        if not world.objects:
            return t, hit
        horiz = dx * dx + dy * dy
        win, zmin, visible = self._windows(prep, pose, extrinsics)
        dist = np.hypot(prep.centres[:, 0] - cam[0], prep.centres[:, 1] - cam[1]) - prep.radii
        if not settings.cull:  # the reference path: no windows, no occlusion test, no distance limit
            win[:] = (0, t.shape[0], 0, t.shape[1])
            zmin[:] = -np.inf
            visible[:] = True
        visible &= dist < (settings.max_distance_m if settings.cull else np.inf)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            for k in np.argsort(dist):  # near to far, so that far objects are often culled as occluded
                if not visible[k]:
                    continue
                v0, v1, u0, u1 = win[k]
                tw = t[v0:v1, u0:u1]
                if tw.max() < zmin[k]:
                    continue  # everything in the window is nearer than the object: occluded
                sl = (slice(v0, v1), slice(u0, u1))
                obj = world.objects[k]
                if isinstance(obj, Box):
                    tn = _intersect_box(obj, cam, [c[sl] for c in d], [c[sl] for c in inv])
                else:
                    tn = _intersect_cylinder(obj, cam, [c[sl] for c in d], horiz[sl])
                m = tn < tw
                tw[m] = tn[m]
                hit[sl][m] = 2 + k
        return t, hit

    # -- shading ---------------------------------------------------------------

    def _shade(self, world, prep, cam, d, t, hit, light):
        """Flat albedo (three (N,) BGR planes), (N,) light factor in [0, 1] and (N,) uint8 label.

        Pixels are grouped by hit id with one stable argsort, so every surface is
        shaded once, over exactly the pixels where it is visible.
        """
        n_pix = t.size
        tf, hf = t.ravel(), hit.ravel()
        dflat = [c.ravel() for c in d]
        order = np.argsort(hf, kind="stable")
        starts = np.searchsorted(hf[order], np.arange(HIT_SKY, 3 + len(world.objects)))
        albedo = [np.empty(n_pix, dtype=np.float32) for _ in range(3)]
        shade = np.empty(n_pix, dtype=np.float32)
        label = np.zeros(n_pix, dtype=np.uint8)
        fx = self.intrinsics.fx
        for hid in range(HIT_SKY, 2 + len(world.objects)):
            pix = order[starts[hid - HIT_SKY] : starts[hid - HIT_SKY + 1]]
            if len(pix) == 0:
                continue
            tp = tf[pix]
            dp = [c[pix] for c in dflat]
            ray_len = self._ray_len[pix]
            if hid == HIT_SKY:
                _put(albedo, pix, textures.sky_albedo(world.sky_colour, dp[2] / ray_len))
                shade[pix] = 1.0
            elif hid == HIT_GROUND:
                gx, gy = cam[0] + tp * dp[0], cam[1] + tp * dp[1]
                idx = world.floor_index_xy(gx, gy)
                label[pix] = np.where(prep.surface_drivable[idx], LABEL_DRIVABLE, LABEL_OTHER)
                fp = tp * ray_len / (fx * np.maximum(-dp[2] / ray_len, 0.02))
                col = np.empty((len(pix), 3), dtype=np.float32)
                for k in np.flatnonzero(np.bincount(idx, minlength=len(world.surfaces))):
                    sel = np.flatnonzero(idx == k)
                    surf = world.surfaces[k]
                    lx, ly = surf.local_xy(gx[sel], gy[sel])
                    col[sel] = textures.floor_albedo(surf.texture, surf.colour, surf.scale, lx, ly, fp[sel])
                _put(albedo, pix, col)
                shade[pix] = max(float(light[2]), 0.0) * _contact_shadow(prep.object_distance, gx, gy)
            elif hid == HIT_CEILING:
                fp = tp * ray_len / (fx * np.maximum(dp[2] / ray_len, 0.02))
                _put(
                    albedo,
                    pix,
                    textures.ceiling_albedo(world.ceiling_colour, cam[0] + tp * dp[0], cam[1] + tp * dp[1], fp),
                )
                shade[pix] = 0.8
            else:
                obj = world.objects[hid - 2]
                p = np.stack([cam[i] + tp * dp[i] for i in range(3)], axis=-1)  # world hit points
                n = _normals(obj, p)
                cos_inc = np.abs(n[:, 0] * dp[0] + n[:, 1] * dp[1] + n[:, 2] * dp[2]) / ray_len
                fp = tp * ray_len / (fx * np.maximum(cos_inc, 0.1))
                _put(albedo, pix, _object_albedo(obj, p, n, fp))
                shade[pix] = 0.5 + 0.5 * (n @ light)
                label[pix] = LABEL_OBSTACLE
        return albedo, shade, label

    # -- objects ---------------------------------------------------------------

    def _windows(self, prep: _Prepared, pose: Pose2D, extrinsics: Extrinsics):
        """Per object: the pixel window (v0, v1, u0, u1) its box projects into, and its nearest depth."""
        intr = self.intrinsics
        pc = world_to_camera(prep.corners, pose, extrinsics)  # (n, 8, 3)
        a, b = pc[:, _EDGES[:, 0]], pc[:, _EDGES[:, 1]]  # (n, 12, 3)
        za, zb = a[..., 2], b[..., 2]
        crossing = (za - _NEAR_M) * (zb - _NEAR_M) < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(crossing, (_NEAR_M - za) / (zb - za), 0.0)
        clipped = a + s[..., None] * (b - a)
        pts = np.concatenate([pc, clipped], axis=1)  # (n, 20, 3)
        use = np.concatenate([pc[..., 2] >= _NEAR_M, crossing], axis=1)
        u, v, _ = points_to_pixels(pts, intr)  # NaN behind the camera, where ``use`` is False anyway
        big = 1e9
        u0 = np.where(use, u, big).min(axis=1)
        u1 = np.where(use, u, -big).max(axis=1)
        v0 = np.where(use, v, big).min(axis=1)
        v1 = np.where(use, v, -big).max(axis=1)
        zmin = np.where(use, pts[..., 2], np.inf).min(axis=1)
        win = np.stack([np.floor(v0), np.ceil(v1) + 1, np.floor(u0), np.ceil(u1) + 1], axis=1)
        win = np.clip(win, 0, [intr.height, intr.height, intr.width, intr.width]).astype(np.int64)
        visible = use.any(axis=1) & (win[:, 0] < win[:, 1]) & (win[:, 2] < win[:, 3])
        return win, zmin, visible


def _contact_shadow(distance: WorldMap, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Floor light factor in (0, 1]: darker within some 15 cm of an object's foot (ambient occlusion)."""
    rows, cols = distance.grid.to_cells(np.stack([x, y], axis=-1))
    inside = distance.grid.contains(rows, cols)
    d = np.full(len(x), 10.0, dtype=np.float32)
    d[inside] = distance.data[rows[inside], cols[inside]]
    return 1.0 - 0.45 * np.exp(-d / 0.15)


def _put(planes: list[np.ndarray], pix: np.ndarray, colours: np.ndarray) -> None:
    """Scatter (M, 3) colours into three flat planes at pixel indices ``pix`` (faster than a row scatter)."""
    for c in range(3):
        planes[c][pix] = colours[:, c]


def _slab(lo: float, hi: float, o: float, inv: np.ndarray):
    t1, t2 = (lo - o) * inv, (hi - o) * inv
    return np.minimum(t1, t2), np.maximum(t1, t2)


def _intersect_box(box: Box, cam: np.ndarray, dw: list[np.ndarray], inv: list[np.ndarray]) -> np.ndarray:
    """Distance along each ray to where it enters an upright box (inf where it misses)."""
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    a, b = box.half_extents
    if abs(s) < 1e-9 or abs(c) < 1e-9:  # axis-aligned: slabs in the world frame, reusing the reciprocals
        if abs(c) < 1e-9:
            a, b = b, a
        nx, fx_ = _slab(box.x - a, box.x + a, float(cam[0]), inv[0])
        ny, fy_ = _slab(box.y - b, box.y + b, float(cam[1]), inv[1])
    else:
        ox, oy = cam[0] - box.x, cam[1] - box.y
        with np.errstate(divide="ignore"):
            ilx = np.float32(1.0) / (c * dw[0] + s * dw[1])
            ily = np.float32(1.0) / (-s * dw[0] + c * dw[1])
        nx, fx_ = _slab(-a, a, float(c * ox + s * oy), ilx)
        ny, fy_ = _slab(-b, b, float(-s * ox + c * oy), ily)
    nz, fz = _slab(0.0, box.height, float(cam[2]), inv[2])
    near = np.maximum(np.maximum(nx, ny), nz)
    far = np.minimum(np.minimum(fx_, fy_), fz)
    return np.where((near <= far) & (near > _NEAR_M), near, np.float32(np.inf))


def _intersect_cylinder(cyl: Cylinder, cam: np.ndarray, dw: list[np.ndarray], horiz: np.ndarray) -> np.ndarray:
    """Distance along each ray to where it enters an upright cylinder, side or top cap (inf where it misses)."""
    ox, oy, oz = float(cam[0] - cyl.x), float(cam[1] - cyl.y), float(cam[2])
    b = ox * dw[0] + oy * dw[1]
    cc = ox * ox + oy * oy - cyl.radius**2
    disc = b * b - horiz * cc
    t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / horiz
    z_side = oz + t_side * dw[2]
    side = (disc >= 0) & (t_side > _NEAR_M) & (z_side >= 0) & (z_side <= cyl.height)
    tn = np.where(side, t_side, np.float32(np.inf))
    if oz > cyl.height:
        t_top = (cyl.height - oz) / dw[2]
        px, py = ox + t_top * dw[0], oy + t_top * dw[1]
        top = (t_top > _NEAR_M) & (px * px + py * py <= cyl.radius**2)
        tn = np.where(top & ~side, t_top, tn)
    return tn.astype(np.float32, copy=False)


def _normals(obj, p: np.ndarray) -> np.ndarray:
    """(M, 3) outward unit normals at points ``p`` (world) on an object's surface."""
    n = np.zeros((len(p), 3), dtype=np.float32)
    if isinstance(obj, Cylinder):
        cap = p[:, 2] >= obj.height - 1e-4
        n[cap, 2] = 1.0
        side = ~cap
        n[side, 0] = (p[side, 0] - obj.x) / obj.radius
        n[side, 1] = (p[side, 1] - obj.y) / obj.radius
        return n
    c, s = math.cos(obj.yaw), math.sin(obj.yaw)
    a, b = obj.half_extents
    lx = c * (p[:, 0] - obj.x) + s * (p[:, 1] - obj.y)
    ly = -s * (p[:, 0] - obj.x) + c * (p[:, 1] - obj.y)
    gaps = np.stack([np.abs(lx) - a, np.abs(ly) - b, p[:, 2] - obj.height], axis=-1)
    face = np.argmax(gaps, axis=1)  # the face a surface point lies on is the one it is (nearly) on
    sx = np.where(face == 0, np.sign(lx), 0.0)
    sy = np.where(face == 1, np.sign(ly), 0.0)
    n[:, 0] = c * sx - s * sy
    n[:, 1] = s * sx + c * sy
    n[:, 2] = face == 2
    return n


def _object_albedo(obj, p: np.ndarray, n: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """BGR albedo (M, 3) of object surface points ``p`` (world) with normals ``n``; detail by ``obj.kind``."""
    col = np.asarray(obj.colour, dtype=np.float32)
    out = np.broadcast_to(col, (len(p), 3)).copy()
    z = p[:, 2]
    if obj.kind == "wall":
        skirting = textures.line_coverage(z, 1e6, 0.16, fp)  # a 8 cm band at the floor
        out += (col * 0.55 - out) * skirting[:, None]
    elif obj.kind in ("building", "kerb", "vehicle") and isinstance(obj, Box):
        c, s = math.cos(obj.yaw), math.sin(obj.yaw)
        lx = c * (p[:, 0] - obj.x) + s * (p[:, 1] - obj.y)
        ly = -s * (p[:, 0] - obj.x) + c * (p[:, 1] - obj.y)
        along = np.where(np.abs(n[:, 0] * c + n[:, 1] * s) > 0.5, ly, lx)  # horizontal coordinate on the face
        vertical = np.abs(n[:, 2]) < 0.5
        if obj.kind == "kerb":
            joints = textures.line_coverage(lx, 1.0, 0.01, fp)
            out *= (1.0 - 0.35 * joints)[:, None]
            out[~vertical] *= 1.08
        elif obj.kind == "building":
            fu, fz = np.mod(along, 3.0) / 3.0, np.mod(z, 3.2) / 3.2
            window = vertical & (z > 1.0) & (fu > 0.25) & (fu < 0.75) & (fz > 0.3) & (fz < 0.8)
            out[window] = (0.45, 0.38, 0.32)
        else:  # vehicle: a dark glass band
            glass = vertical & (z > 0.95) & (z < obj.height - 0.08)
            out[glass] = (0.25, 0.22, 0.2)
    elif obj.kind == "post" and obj.height < 1.3:
        band = (z > obj.height - 0.16) & (z < obj.height - 0.08)  # reflective band of a bollard
        out[band] = (0.9, 0.9, 0.9)
    return out
