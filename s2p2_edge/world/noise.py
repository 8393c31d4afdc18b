"""Sensor and perception noise: RealSense-like depth, colour-sensor noise, and segmentation-label noise.

All models are frozen dataclasses with an ``apply(array, rng)`` method that
returns a new array and never modifies its input; for a given ``rng`` state the
result is deterministic. They are vectorised (numpy and OpenCV); the only Python
loops run over a handful of blobs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np

from ..frame import LABEL_DRIVABLE, LABEL_OBSTACLE, LABEL_OTHER
from ..geometry import DEFAULT_MAX_RANGE_M
from ..sensor import D415, StereoError

#: Image width the pixel sizes in these models are given for; they scale with the real width.
REFERENCE_WIDTH = 320


def as_rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    """A Generator from a Generator (returned as is), a seed, or None (seed 0)."""
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(0 if rng is None else rng)


def smooth_field(shape: tuple[int, int], rng: np.random.Generator, cells: tuple[int, int] = (4, 5)) -> np.ndarray:
    """A smooth random field in [-1, 1] of ``shape`` (H, W), varying over about ``cells`` blobs."""
    coarse = rng.uniform(-1.0, 1.0, size=cells).astype(np.float32)
    return np.clip(cv2.resize(coarse, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC), -1.0, 1.0)


def _blobs(shape: tuple[int, int], fraction: float, size: float, rng: np.random.Generator) -> np.ndarray:
    """Boolean mask of round-ish blobs about ``size`` pixels across covering about ``fraction`` of ``shape``.

    A coarse random on/off grid, smoothly upsampled and thresholded; the
    threshold is jittered by a second random field so the blobs are irregular.
    """
    h, w = shape
    size = max(size, 1.0)
    coarse_shape = (max(int(round(h / size)), 1), max(int(round(w / size)), 1))
    coarse = (rng.random(coarse_shape) < fraction).astype(np.float32)
    jitter = rng.uniform(0.3, 0.7, size=coarse_shape).astype(np.float32)
    up = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
    return up > cv2.resize(jitter, (w, h), interpolation=cv2.INTER_NEAREST)


# --------------------------------------------------------------------------- depth


@dataclass(frozen=True)
class DepthNoise:
    """An Intel RealSense D415-like depth error model, applied to a true depth image in metres.

    Calibrated against the real D415 frames of a wheelchair (GMRPD; see
    :mod:`s2p2_edge.world.realism` and ``tests/test_realism.py``):

    * Gaussian error with ``sigma = z**2 * subpixel / (f_native * baseline)``
      (Intel's RMS-error formula), ``f_native`` the focal length in pixels of the
      native ``native_width``-wide depth imager with ``native_hfov_deg``. The
      ``subpixel`` of 0.28 is what the real frames' ground shows outdoors (Intel
      quotes 0.08 for well-textured scenes indoors);
    * quantisation to ``quantum_m`` (the 1 mm depth unit);
    * no reading nearer than ``min_range_m`` or beyond ``max_range_m``;
    * stereo occlusion: depth comes from the left imager, so a pixel whose match
      in the right imager (``f_native * baseline / z`` native pixels to its left)
      falls off the image or behind a nearer surface has none: the left band,
      wider for near surfaces, and a shadow left of every near object;
    * ``right_band_fraction`` of the width at the right and ``bottom_band_fraction``
      of the height at the bottom without depth (the colour camera sees more than
      the depth imagers once depth is registered to it);
    * flying pixels: at depth edges, ``flying_fraction`` of the edge pixels take a
      depth between the two surfaces;
    * holes: blobs of zeros of two sizes, about ``hole_size_px`` and
      ``big_hole_size_px`` across, covering about ``hole_fraction`` and
      ``big_hole_fraction`` of the image (glare, textureless patches);
    * with the colour image: dark (luminance < ``dark_level``) and saturated
      (> ``bright_level``) pixels lose their depth with probability ``glare_dropout``;
    * speckle dropouts that grow with range (probability
      ``far_dropout * (z / max_range_m)**2`` per pixel).

    Pixel sizes are for a 320-wide image and scale with the width.
    """

    baseline_m: float = D415.baseline_m
    subpixel: float = D415.subpixel
    native_width: int = D415.native_width
    native_hfov_deg: float = D415.native_hfov_deg
    quantum_m: float = 0.001
    min_range_m: float = 0.3
    max_range_m: float = DEFAULT_MAX_RANGE_M
    hole_fraction: float = 0.015
    hole_size_px: float = 5.0
    big_hole_fraction: float = 0.02
    big_hole_size_px: float = 16.0
    far_dropout: float = 0.5
    left_band_fraction: float = 0.008
    right_band_fraction: float = 0.028
    bottom_band_fraction: float = 0.033
    stereo_occlusion: bool = True
    flying_fraction: float = 0.5
    flying_edge_ratio: float = 1.15
    dark_level: float = 0.06
    bright_level: float = 0.97
    glare_dropout: float = 0.7

    @property
    def stereo(self) -> StereoError:
        """The error model these fields describe (shared with the depth segmentation's thresholds)."""
        return StereoError(self.baseline_m, self.subpixel, self.native_width, self.native_hfov_deg)

    @property
    def native_focal_px(self) -> float:
        return self.stereo.native_focal_px

    def sigma(self, z: np.ndarray | float) -> np.ndarray | float:
        """Standard deviation in metres of a reading at true depth ``z`` metres."""
        return self.stereo.sigma(z)

    def disparity_px(self, z: np.ndarray | float, width: int) -> np.ndarray | float:
        """The stereo disparity of depth ``z`` in pixels of a ``width``-wide image."""
        with np.errstate(divide="ignore"):
            return self.native_focal_px * self.baseline_m / np.maximum(z, 1e-6) * (width / self.native_width)

    def left_band_px(self, width: int) -> int:
        """Columns at the left that never have depth (surfaces at the far range also need a match)."""
        far = float(self.disparity_px(self.max_range_m, width))
        return int(math.ceil(max(self.left_band_fraction * width, far)))

    def right_band_px(self, width: int) -> int:
        return int(round(self.right_band_fraction * width))

    def apply(self, depth: np.ndarray, rng: np.random.Generator, image: np.ndarray | None = None) -> np.ndarray:
        """Noisy float32 depth in metres (0 = none) from a true depth image (0 = nothing there).

        ``image`` (the (H, W, 3) BGR colour image, uint8 or 0..255 floats) adds the
        dark and glare dropouts.
        """
        z = np.asarray(depth, dtype=np.float32)
        h, w = z.shape
        valid = z > 0
        noise = rng.standard_normal(z.shape, dtype=np.float32)
        out = z + noise * cast(np.ndarray, self.sigma(z)).astype(np.float32)  # an array for an array
        if self.flying_fraction > 0:
            out = self._flying(z, valid, out, rng)
        if self.quantum_m > 0:
            out = np.round(out * np.float32(1.0 / self.quantum_m)) * np.float32(self.quantum_m)
        valid &= (out >= self.min_range_m) & (out <= self.max_range_m)
        for fraction, size_px in (
            (self.hole_fraction, self.hole_size_px),
            (self.big_hole_fraction, self.big_hole_size_px),
        ):
            if fraction > 0:
                valid &= ~_blobs((h, w), fraction, size_px * w / REFERENCE_WIDTH, rng)
        if self.far_dropout > 0:
            p_drop = np.float32(self.far_dropout / self.max_range_m**2) * z * z
            valid &= rng.random(z.shape, dtype=np.float32) >= p_drop
        if image is not None and self.glare_dropout > 0:
            grey = cv2.cvtColor(np.clip(np.asarray(image, dtype=np.float32), 0, 255), cv2.COLOR_BGR2GRAY) / 255.0
            glare = (grey < self.dark_level) | (grey > self.bright_level)
            valid &= ~(glare & (rng.random(z.shape, dtype=np.float32) < self.glare_dropout))
        if self.stereo_occlusion:
            valid &= ~self._occluded(z, w)
        valid[:, : self.left_band_px(w)] = False
        right = self.right_band_px(w)
        if right > 0:
            valid[:, w - right :] = False
        bottom = int(round(self.bottom_band_fraction * h))
        if bottom > 0:
            valid[h - bottom :, :] = False
        return np.where(valid, out, np.float32(0.0)).astype(np.float32)

    def _flying(self, z: np.ndarray, valid: np.ndarray, out: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Edge pixels that read a depth between the near and the far surface around them."""
        big = np.float32(1e6)
        zz = np.where(valid, z, big)
        kernel = np.ones((3, 3), np.uint8)
        near = cv2.erode(zz, kernel)
        far = cv2.dilate(np.where(valid, z, np.float32(0.0)), kernel)
        edge = valid & (far > near * np.float32(self.flying_edge_ratio)) & (near < big)
        edge &= rng.random(z.shape, dtype=np.float32) < self.flying_fraction
        mix = rng.random(z.shape, dtype=np.float32)
        return np.where(edge, near + mix * (far - near), out)

    def _occluded(self, z: np.ndarray, width: int) -> np.ndarray:
        """Pixels the right imager cannot see: their match lies left of its image (u < d(z)), or a nearer
        surface lies within the disparity difference to their right: some u + s (s > 0) holds a
        surface at z_f with ``s < d(z_f) - d(z_b)``, ``d`` the disparity in pixels.
        """
        d = np.where(z > 0, self.disparity_px(z, width), np.float32(0.0)).astype(np.float32)
        max_shift = int(math.ceil(float(self.disparity_px(self.min_range_m, width))))
        hidden = np.arange(width, dtype=np.float32)[None, :] < d  # the match would lie left of the image
        for s in range(1, min(max_shift, width - 1) + 1):
            hidden[:, :-s] |= d[:, s:] - d[:, :-s] > s
        return hidden


# --------------------------------------------------------------------------- colour


@dataclass(frozen=True)
class ImageNoise:
    """Colour-sensor effects on a float image (0..255 BGR): slight optical blur, then zero-mean noise.

    The noise has standard deviation ``sigma`` digital numbers and a triangular
    distribution (the sum of two uniform draws): close to Gaussian, and several
    times cheaper to draw, which matters at tens of thousands of frames.
    """

    sigma: float = 2.5  # digital numbers
    blur_sigma_px: float = 0.6

    #: Standard deviation of the sum of two uniform int8 draws.
    _TRIANGULAR_STD = math.sqrt(2.0 * (256.0**2 - 1.0) / 12.0)

    def apply(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Float (H, W, 3) in 0..255 -> uint8 BGR."""
        img: np.ndarray = np.asarray(image, dtype=np.float32)
        if self.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (3, 3), self.blur_sigma_px)
        if self.sigma > 0:
            draws = rng.integers(-128, 128, size=(2,) + img.shape, dtype=np.int8)
            noise = draws[0].astype(np.float32)
            noise += draws[1]
            img = img + noise * np.float32(self.sigma / self._TRIANGULAR_STD)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- labels


@dataclass(frozen=True)
class LabelNoise:
    """Segmentation errors a real network makes, scaled by one ``strength`` in [0, 1].

    At ``strength`` s:

    * the drivable area's boundary moves in or out by up to ``s * max_boundary_px``
      pixels, smoothly varying over the image (erosion in some places, dilation in
      others); pixels it gives up take the nearer of the obstacle / other labels;
    * each obstacle blob smaller than ``small_blob_fraction`` of the image is
      missed with probability ``s * miss_probability`` (it takes its surroundings'
      majority label);
    * about ``s * spurious_blobs`` false obstacle blobs (ellipses up to
      ``spurious_size_px`` across) appear on the drivable area.

    ``strength == 0`` returns an equal copy. Pixel sizes are for a 320-wide
    image and scale with the width.
    """

    strength: float = 0.5
    max_boundary_px: float = 16.0
    miss_probability: float = 0.6
    small_blob_fraction: float = 0.03
    spurious_blobs: float = 8.0
    spurious_size_px: float = 20.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.strength <= 1.0:
            raise ValueError(f"label-noise strength must be in [0, 1], got {self.strength}")

    def apply(self, label: np.ndarray, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """A perturbed copy of a uint8 (H, W) label image (0 other, 1 drivable, 2 obstacle)."""
        label = np.asarray(label)
        if label.ndim != 2:
            raise ValueError(f"label must be (H, W), got shape {label.shape}")
        out = label.astype(np.uint8, copy=True)
        if self.strength == 0.0:
            return out
        rng = as_rng(rng)
        scale = label.shape[1] / REFERENCE_WIDTH
        out = self._move_boundary(out, self.strength * self.max_boundary_px * scale, rng)
        out = self._miss_obstacles(out, rng)
        out = self._add_spurious(out, self.spurious_size_px * scale, rng)
        return out

    def _move_boundary(self, label: np.ndarray, radius: float, rng: np.random.Generator) -> np.ndarray:
        field = smooth_field(label.shape, rng)
        drivable = label == LABEL_DRIVABLE
        if radius <= 0 or drivable.all() or not drivable.any():
            return label
        dist_in = cv2.distanceTransform(drivable.astype(np.uint8), cv2.DIST_L2, 3)
        dist_out = cv2.distanceTransform((~drivable).astype(np.uint8), cv2.DIST_L2, 3)
        signed = np.where(drivable, dist_in - 0.5, 0.5 - dist_out)
        new_drivable = signed + radius * field > 0
        out = label.copy()
        out[new_drivable & ~drivable] = LABEL_DRIVABLE
        lost = drivable & ~new_drivable
        if lost.any():
            to_obstacle = cv2.distanceTransform((label != LABEL_OBSTACLE).astype(np.uint8), cv2.DIST_L2, 3)
            to_other = cv2.distanceTransform((label != LABEL_OTHER).astype(np.uint8), cv2.DIST_L2, 3)
            out[lost] = np.where(to_obstacle[lost] <= to_other[lost], LABEL_OBSTACLE, LABEL_OTHER)
        return out

    def _miss_obstacles(self, label: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        obstacle = (label == LABEL_OBSTACLE).astype(np.uint8)
        count, comp, stats, _ = cv2.connectedComponentsWithStats(obstacle, connectivity=8)
        if count <= 1:
            return label
        draws = rng.random(count)
        small = stats[:, cv2.CC_STAT_AREA] < self.small_blob_fraction * label.size
        missed = np.nonzero(small & (draws < self.strength * self.miss_probability))[0]
        out = label.copy()
        h, w = label.shape
        for k in missed[missed > 0]:
            x, y, bw, bh = stats[k, :4]
            x0, y0, x1, y1 = max(x - 3, 0), max(y - 3, 0), min(x + bw + 3, w), min(y + bh + 3, h)
            blob = comp[y0:y1, x0:x1] == k
            ring = cv2.dilate(blob.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~blob
            around = label[y0:y1, x0:x1][ring]
            around = around[around != LABEL_OBSTACLE]
            fill = np.bincount(around, minlength=3).argmax() if around.size else LABEL_DRIVABLE
            out[y0:y1, x0:x1][blob] = fill
        return out

    def _add_spurious(self, label: np.ndarray, size: float, rng: np.random.Generator) -> np.ndarray:
        n = int(rng.poisson(self.strength * self.spurious_blobs))
        rows, cols = np.nonzero(label == LABEL_DRIVABLE)
        if n == 0 or len(rows) == 0:
            return label
        mask = np.zeros(label.shape, dtype=np.uint8)
        picks = rng.integers(len(rows), size=n)
        axes = rng.uniform(0.2, 0.5, size=(n, 2)) * size
        angles = rng.uniform(0.0, 180.0, size=n)
        for k in range(n):
            centre = (int(cols[picks[k]]), int(rows[picks[k]]))
            half_axes = (max(int(round(axes[k, 0])), 1), max(int(round(axes[k, 1])), 1))
            cv2.ellipse(mask, centre, half_axes, float(angles[k]), 0.0, 360.0, 1, -1)
        out = label.copy()
        out[(mask > 0) & (label == LABEL_DRIVABLE)] = LABEL_OBSTACLE
        return out


def perturb_labels(label: np.ndarray, strength: float, rng: np.random.Generator | int | None = None) -> np.ndarray:
    """Shorthand for ``LabelNoise(strength).apply(label, rng)``."""
    return LabelNoise(strength=strength).apply(label, rng)
