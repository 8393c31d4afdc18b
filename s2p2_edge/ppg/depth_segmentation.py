"""Drivable area and road anomalies from depth alone: the self-supervised label generator of S2P2's
reference [wang2019self] (SSLG), with thresholds from the depth camera's error model.

SSLG (Wang, Sun and Liu, RA-L 2019) turns depth into disparity, finds the road's disparity profile in the
v-disparity map (a line ``d_r(v)``), calls a pixel drivable when its disparity is within a fixed band of
the profile, and calls every non-drivable region enclosed by the drivable area a road anomaly. Here, in
the same order:

1. **Disparity** ``d = f * baseline / z`` (the processing image's focal length, the D415's baseline).
   Pixels without depth, nearer than the camera's minimum range, flying pixels at depth edges (their
   depth is interpolated between two surfaces) and small islands of depth cut off from the rest (the
   specks a D415 leaves in its invalid side bands) have none.
2. **The road's disparity model.** A ground plane is a plane in (u, v, d) too. It starts from the camera
   mounting (configured, or fitted to the frame's depth) and is refined on this frame's ground: with the
   roll term ``a1 * (u - cx)`` (the *disparity transformation*: what makes every image row of the road
   one disparity) and, in the v-disparity domain, a quadratic road profile in ``v`` (a road that bends up
   or down, the model of Fan et al.), fitted robustly (Tukey weights) to the pixels near the plane. SSLG
   fits a straight line with a Hough transform; a least-squares fit to the pixels the plane already
   explains is cheaper and gives the same line on a planar road.
3. **Height above the road** ``h = H * (1 - d_g / d)`` (``H`` the camera's height, ``d_g`` the model's
   disparity at the pixel): exact for a planar road, the similar triangles along the pixel's ray.
4. **Thresholds from the error model.** The disparity error is about constant (the D415's ``subpixel``),
   so depth error grows with the square of the distance and the height error of a road pixel is
   ``sigma_h = H * sigma_d / d_g`` (of any point, ``H * d_g * sigma_d / d**2``). A pixel is *drivable* when
   ``|h| <= max(floor, k * sigma_h)``:
   SSLG's constant disparity band, with a floor for the road's own roughness that dominates near the
   camera, where the error model alone would call every paving joint an obstacle. It is an *obstacle*
   when it stands out above that, up to ``obstacle_max_height_m`` (what hangs below a seated person's
   head counts too); below the road (a drop, a pothole's far side) it is *other*: not drivable, unknown.
5. **Road anomalies** (SSLG's holes): every connected region of non-drivable pixels enclosed by drivable
   ones (not touching the image's border) at least ``anomaly_min_m`` across at its range is an obstacle.
   That includes regions *without depth* in the middle of the road: something there returned no depth
   (a dark or shiny object, a gap), and it is never drivable. Pixels of such a region without depth are
   given the depth of the road where the region meets it (its lowest pixel in each column): an object
   stands on the ground, so Algorithm 1 places it there.

What depth cannot see is anything flush with the road to within the threshold: a flat bag, a
cone whose depth the camera smooths into the ground. SSLG adds a colour saliency term for these; a
learned segmentation network on RGB-D is what would see them here.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np

from ..frame import LABEL_DRIVABLE, LABEL_OBSTACLE, LABEL_OTHER, Frame
from ..geometry import Extrinsics, ground_normal_from_extrinsics
from ..sensor import D415, StereoError


@dataclass(frozen=True)
class DepthSegConfig:
    #: Heights within this of the road are road at any range: its own roughness (paving, joints) and what a
    #: wheelchair drives over. A D415's error alone is below it within about 3.5 m.
    floor_m: float = 0.03
    k_sigma: float = 3.0  # ... and beyond that, this many standard deviations of the error model
    obstacle_max_height_m: float = 1.8  # above this a point cannot touch a wheelchair with a seated person
    min_range_m: float = 0.3  # a D415 measures nothing nearer
    max_range_m: float = 10.0
    flying_pixel_rel: float = 0.03  # as Algorithm 1's (depth off its 5x5 median by this fraction)
    #: Islands of depth (4-connected, cut off from the rest by pixels without depth) of at most this fraction
    #: of the image are not trusted: a D415 leaves such specks in its invalid bands at the image's sides. An
    #: island inside the road becomes a region without depth there, so still an obstacle (step 5).
    island_max_fraction: float = 0.005
    #: The refinement fits the pixels within this height of the mounting's plane (or 4 sigma, if larger).
    fit_band_m: float = 0.08
    fit_iterations: int = 3
    #: The refined road may differ from the mounting's plane by at most this height within 5 m; a fit
    #: further off (too little road in view, a wall taken for it) is dropped for the plane.
    max_refinement_m: float = 0.15
    anomaly_min_m: float = 0.05  # enclosed regions narrower than this (at their range) are depth speckle
    #: Road is drivable only where the obstacle threshold is at most this: farther away an obstacle this tall
    #: would not stand out of the depth error (7.6 m for a D415 0.52 m above the road).
    max_threshold_m: float = 0.06
    fit_stride: int = 2  # the road model is fitted on every fit_stride-th pixel in each direction
    stereo: StereoError = D415


@dataclass(frozen=True)
class RoadModel:
    """The road's disparity ``d_g(u, v) = a1 (u - cx) + c0 + c1 s + c2 s**2``, ``s = (v - cy) / fy``, and the
    camera's height above it."""

    a1: float
    c: tuple[float, float, float]
    height_m: float

    def disparity(self, u: np.ndarray, v: np.ndarray, cx: float, cy: float, fy: float) -> np.ndarray:
        s = (v - cy) / fy
        return self.a1 * (u - cx) + self.c[0] + self.c[1] * s + self.c[2] * s * s


def plane_model(mount: Extrinsics, fx: float, fy: float, baseline: float) -> RoadModel:
    """The mounting's ground plane as a road model: ``1/z = -(n . r) / H`` for the pixel's ray ``r``."""
    n = ground_normal_from_extrinsics(mount)
    k = -fx * baseline / mount.height
    # d = k (n_x (u - cx) / fx + n_y (v - cy) / fy + n_z)
    return RoadModel(a1=k * n[0] / fx, c=(k * n[2], k * n[1], 0.0), height_m=mount.height)


def _design(u, v, cx, cy, fy):
    s = (v - cy) / fy
    return np.stack([u - cx, np.ones_like(s), s, s * s], axis=1)


def refine_road(
    d: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    base: RoadModel,
    cx: float,
    cy: float,
    fx: float,
    fy: float,
    sigma_d: float,
    config: DepthSegConfig,
) -> RoadModel:
    """The road model refined on this frame's pixels near ``base`` (see the module docstring, step 2)."""
    dg = base.disparity(u, v, cx, cy, fy)
    ok = dg > 0
    h = base.height_m * (1.0 - dg[ok] / d[ok])
    sig_h = base.height_m * dg[ok] * sigma_d / np.square(d[ok])
    near = np.abs(h) <= np.maximum(config.fit_band_m, 4.0 * sig_h)
    u, v, d = u[ok][near], v[ok][near], d[ok][near]
    if len(d) < 200:
        return base
    a = _design(u, v, cx, cy, fy)
    x = np.array([base.a1, *base.c])
    # Residuals are measured as heights (so near rows, with large disparities, do not dominate).
    to_h = base.height_m / d
    for _ in range(config.fit_iterations):
        r = (d - a @ x) * to_h
        scale = max(config.floor_m / 2.0, 1.4826 * float(np.median(np.abs(r))))
        w = np.clip(1.0 - np.square(r / (4.685 * scale)), 0.0, None) ** 2 * np.square(to_h)
        if np.count_nonzero(w) < 100:
            return base
        aw = a * w[:, None]
        try:
            x = np.linalg.solve(aw.T @ a, aw.T @ d)
        except np.linalg.LinAlgError:
            return base
    model = RoadModel(a1=float(x[0]), c=(float(x[1]), float(x[2]), float(x[3])), height_m=base.height_m)
    # Within the ground the refinement was fitted on (and at most 5 m away), it must stay near the plane.
    within = d >= fx * config.stereo.baseline_m / 5.0
    diff = base.height_m * (model.disparity(u, v, cx, cy, fy) - a @ np.array([base.a1, *base.c])) / d
    if (
        not within.any()
        or not np.all(np.isfinite(diff))
        or np.percentile(np.abs(diff[within]), 95) > config.max_refinement_m
    ):
        return base
    return model


@functools.lru_cache(maxsize=8)
def _pixel_grid(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The (H, W) float32 column and row coordinates (read-only, shared)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    u.setflags(write=False)
    v.setflags(write=False)
    return u, v


def depth_segmentation(
    frame: Frame, mount: Extrinsics, config: DepthSegConfig = DepthSegConfig(), learned: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The (H, W) uint8 label (0 other, 1 drivable, 2 obstacle) and the depth Algorithm 1 should use with it
    (the frame's, plus the road's depth under road anomalies that have none).

    ``learned``: (H, W) bool, the pixels a learned segmentation calls obstacles. Each is an obstacle too
    (never drivable), unless its depth puts it above ``obstacle_max_height_m``. They are added after step 5,
    so that everything depth alone marks stays marked (a learned obstacle can open an enclosed region to the
    image's border); those without depth inside the road are already road anomalies, placed where they meet
    the road."""
    intr = frame.intrinsics
    depth = np.asarray(frame.depth, dtype=np.float32)
    hgt, wid = depth.shape
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth >= config.min_range_m) & (depth <= config.max_range_m)
    fb = intr.fx * config.stereo.baseline_m
    sigma_d = config.stereo.disparity_sigma_px(intr.fx)
    if config.flying_pixel_rel > 0 and valid.any():
        from .build import flying_pixels

        # (deviations within 3 sigma of the disparity noise are noise, however far away)
        valid &= ~flying_pixels(
            np.where(valid, depth, 0.0).astype(np.float32), config.flying_pixel_rel, floor=config.k_sigma * sigma_d / fb
        )
    if config.island_max_fraction > 0 and valid.any():
        n, comp, stats, _ = cast(
            "tuple[int, np.ndarray, np.ndarray, np.ndarray]",  # comp: int32 labels
            cv2.connectedComponentsWithStats(valid.astype(np.uint8), connectivity=4),
        )
        small = stats[:, cv2.CC_STAT_AREA] <= config.island_max_fraction * valid.size
        small[0] = False  # (the pixels without depth)
        if small.any():
            valid &= ~small[comp]
    label = np.full(depth.shape, LABEL_OTHER, dtype=np.uint8)
    out_depth = np.where(valid, depth, 0.0).astype(np.float32)
    if learned is not None and learned.shape != depth.shape:
        raise ValueError(f"learned obstacles of shape {learned.shape} for a {depth.shape} frame")
    if not valid.any():
        if learned is not None:
            label[learned] = LABEL_OBSTACLE
        return label, out_depth
    # Disparity over the whole image (0 without depth), float32: dense arithmetic beats gathering pixels.
    with np.errstate(divide="ignore"):
        d = np.where(valid, np.float32(fb) / np.where(valid, depth, np.float32(1.0)), np.float32(0.0))
    s = config.fit_stride
    sub = valid[::s, ::s]
    vs, us = np.nonzero(sub)
    model = refine_road(
        d[::s, ::s][sub].astype(np.float64),
        (us * s).astype(np.float64),
        (vs * s).astype(np.float64),
        plane_model(mount, intr.fx, intr.fy, config.stereo.baseline_m),
        intr.cx,
        intr.cy,
        intr.fx,
        intr.fy,
        sigma_d,
        config,
    )
    u, v = _pixel_grid(wid, hgt)
    dg = model.disparity(u, v, np.float32(intr.cx), np.float32(intr.cy), np.float32(intr.fy)).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_d = np.where(valid, np.float32(1.0) / np.where(valid, d, np.float32(1.0)), np.float32(0.0))
        h = np.float32(model.height_m) * (np.float32(1.0) - dg * inv_d)
        k_h = np.float32(config.k_sigma * model.height_m * sigma_d)
        floor = np.float32(config.floor_m)
        # Road, if this pixel were the road: its disparity dg plus noise, its height H (d - dg) / dg, with
        # sigma H sigma_d / dg (what decides how far the road can be told from a low obstacle) ...
        tol_road = np.maximum(floor, k_h / np.maximum(dg, np.float32(1e-6)))
        # ... and an obstacle, by the point's own height error, H dg sigma_d / d^2.
        tol_point = np.maximum(floor, k_h * np.maximum(dg, np.float32(0.0)) * inv_d * inv_d)
    obstacle = valid & (h > tol_point) & (h <= config.obstacle_max_height_m)
    drivable = valid & ~obstacle & (dg > 0) & (np.abs(h) <= tol_road) & (tol_road <= config.max_threshold_m)
    label[drivable] = LABEL_DRIVABLE
    label[obstacle] = LABEL_OBSTACLE
    _mark_anomalies(label, out_depth, model, intr, fb, config)
    if learned is not None:  # after the anomalies: what depth alone marks stays marked
        label[learned & ~(valid & (h > config.obstacle_max_height_m))] = LABEL_OBSTACLE
    return label, out_depth


def _mark_anomalies(
    label: np.ndarray, depth: np.ndarray, model: RoadModel, intr, fb: float, config: DepthSegConfig
) -> None:
    """SSLG's holes: non-drivable regions enclosed by the drivable area become obstacles (in place)."""
    road = label == LABEL_DRIVABLE
    if not road.any():
        return
    inside = (~road).astype(np.uint8)
    inside[0, :] = inside[-1, :] = inside[:, 0] = inside[:, -1] = 1  # regions touching the border are not enclosed
    n, comp = cv2.connectedComponents(inside, connectivity=8)
    if n <= 2:
        return
    wid = label.shape[1]
    v, u = np.nonzero((comp != comp[0, 0]) & (comp > 0))  # (0 is the road)
    k = comp[v, u]
    # The road where each region meets it: just below its lowest pixel, in each of its columns.
    key = k.astype(np.int64) * wid + u
    order = np.lexsort((v, key))
    key_sorted, v_sorted = key[order], v[order]
    last = np.r_[key_sorted[1:] != key_sorted[:-1], True]
    col_key, col_bottom = key_sorted[last], v_sorted[last]
    col_k, col_u = col_key // wid, col_key % wid
    dg = model.disparity(col_u.astype(np.float64), col_bottom + 1.0, intr.cx, intr.cy, intr.fy)
    ok = dg > 0
    z_contact = np.where(ok, fb / np.maximum(dg, 1e-6), 0.0)
    # Each region's width in metres at the road's depth under it.
    cols = np.bincount(col_k, minlength=n)
    z_sum = np.bincount(col_k, weights=z_contact, minlength=n)
    z_n = np.bincount(col_k, weights=ok.astype(np.float64), minlength=n)
    with np.errstate(divide="ignore", invalid="ignore"):
        width_m = cols / intr.fx * (z_sum / z_n)
    anomaly = np.nan_to_num(width_m, nan=0.0) >= config.anomaly_min_m
    hit = anomaly[k]
    label[v[hit], u[hit]] = LABEL_OBSTACLE
    missing = hit & (depth[v, u] <= 0)
    if missing.any():
        fill = z_contact[np.searchsorted(col_key, key[missing])]
        depth[v[missing], u[missing]] = fill.astype(np.float32)


def noise_threshold_m(
    z: np.ndarray, height_m: float, focal_px: float, config: DepthSegConfig = DepthSegConfig()
) -> np.ndarray:
    """The height above the road at which ground ``z`` metres away counts as an obstacle (for docs, tests)."""
    sigma_d = config.stereo.disparity_sigma_px(focal_px)
    d = focal_px * config.stereo.baseline_m / np.asarray(z, dtype=np.float64)
    return np.maximum(config.floor_m, config.k_sigma * height_m * sigma_d / d)
