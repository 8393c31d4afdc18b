"""Statistics of an RGB-D frame that say whether synthetic frames look like a real camera's.

:func:`frame_stats` measures, on any labelled :class:`~s2p2_edge.frame.Frame` (a
real D415 frame with its hand-made label, or a synthetic one with its truth):

* the fraction of pixels without depth, overall and on the drivable ground
  (near and far, by where each pixel's ray meets the fitted ground plane);
* the invalid bands at the image's left and right edges (columns with almost no depth);
* the ground plane fitted to the drivable pixels: camera height, pitch and roll;
* the depth noise against distance, read from the ground: the robust spread
  (1.4826 x MAD) of the drivable points' heights above the fitted plane in
  distance bins, turned into the depth error those heights imply
  (``sigma_z = sigma_h * z / height``) and summarised by ``noise_k`` in
  ``sigma_z = noise_k * z**2``, the stereo law.

:func:`compare` sets a synthetic summary beside a real one with the bounds the
tests hold them to. Everything is in metres and radians; sizes are fractions of
the image so that frames of different resolutions compare.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..frame import LABEL_DRIVABLE, Frame
from ..geometry import GeometryError, depth_to_point_cloud, estimate_ground_plane, ground_under_pixels, valid_depth

#: Distance bins (metres along the optical axis) of the noise and invalid-ground measures.
RANGE_BINS = ((0.5, 1.5), (1.5, 2.5), (2.5, 3.5), (3.5, 5.0), (5.0, 7.0))
#: A column belongs to an edge band when at least this fraction of it has no depth.
BAND_COLUMN_INVALID = 0.98
#: Ground nearer than this (metres) is "near" for the invalid-ground split.
NEAR_GROUND_M = 1.5


@dataclass(frozen=True)
class FrameStats:
    invalid_fraction: float
    ground_invalid_near: float  # drivable pixels whose ray meets the ground within NEAR_GROUND_M, without depth
    ground_invalid_far: float  # the same beyond it
    left_band: float  # fraction of the width
    right_band: float
    bottom_band: float  # fraction of the height
    height_m: float
    pitch_rad: float
    roll_rad: float
    depth_sigma_m: tuple  # per RANGE_BINS: depth error implied by the ground's height spread (NaN: too few points)
    noise_k: float  # sigma_z ~= noise_k * z**2 (1/m), fitted over the bins

    def to_dict(self) -> dict:
        return asdict(self)


def _band(invalid_cols: np.ndarray) -> int:
    n = 0
    while n < len(invalid_cols) and invalid_cols[n] >= BAND_COLUMN_INVALID:
        n += 1
    return n


def frame_stats(frame: Frame, min_points: int = 200) -> FrameStats:
    """The statistics above for one frame; it needs a label with drivable ground.

    Raises :class:`~s2p2_edge.geometry.GeometryError` when the frame has no label
    or too little drivable ground with depth to fit a plane.
    """
    if frame.label is None:
        raise GeometryError(f"frame {frame.seq} has no label; realism statistics need the drivable ground")
    depth = frame.depth
    valid = valid_depth(depth)
    drivable = frame.label == LABEL_DRIVABLE
    count = int((drivable & valid).sum())
    if count < min_points:
        raise GeometryError(f"frame {frame.seq}: too little drivable ground with depth ({count})")
    plane = estimate_ground_plane(depth, frame.intrinsics, mask=drivable, max_range=7.0)
    invalid_cols = (~valid).mean(axis=0)
    w = frame.width

    # Where each drivable pixel's ray meets the fitted plane (camera depth; 0 beyond the last bin).
    _, t_plane = ground_under_pixels(frame.intrinsics, plane.to_extrinsics(), max_range=RANGE_BINS[-1][1])
    hits = drivable & (t_plane > 0)
    near = hits & (t_plane < NEAR_GROUND_M)
    far = hits & (t_plane >= NEAR_GROUND_M)

    cloud = depth_to_point_cloud(depth, frame.intrinsics, mask=drivable, max_range=RANGE_BINS[-1][1])
    heights = plane.signed_height(cloud.points)
    z = cloud.points[:, 2]
    sigmas, zs = [], []
    for lo, hi in RANGE_BINS:
        sel = (z >= lo) & (z < hi)
        if sel.sum() < min_points:
            sigmas.append(float("nan"))
            continue
        hb = heights[sel]
        sigma_h = 1.4826 * float(np.median(np.abs(hb - np.median(hb))))
        zc = float(np.median(z[sel]))
        sigmas.append(sigma_h * zc / plane.height)
        zs.append((zc, sigmas[-1]))
    # sigma = k z^2: the median over the bins of sigma / z^2 (each bin counts alike, in relative terms).
    noise_k = float(np.median([s / zc**2 for zc, s in zs])) if zs else float("nan")
    return FrameStats(
        invalid_fraction=float((~valid).mean()),
        ground_invalid_near=float((~valid[near]).mean()) if near.any() else float("nan"),
        ground_invalid_far=float((~valid[far]).mean()) if far.any() else float("nan"),
        left_band=_band(invalid_cols) / w,
        right_band=_band(invalid_cols[::-1]) / w,
        bottom_band=_band((~valid).mean(axis=1)[::-1]) / frame.height,
        height_m=plane.height,
        pitch_rad=plane.pitch,
        roll_rad=plane.roll,
        depth_sigma_m=tuple(sigmas),
        noise_k=noise_k,
    )


def summarize(stats: list[FrameStats]) -> dict:
    """Medians over frames of every scalar statistic (the noise bins too), plus min and max of the mount."""
    if not stats:
        raise ValueError("no frame statistics to summarise")
    out: dict[str, Any] = {}
    values: np.ndarray | list[float]
    for name in (
        "invalid_fraction",
        "ground_invalid_near",
        "ground_invalid_far",
        "left_band",
        "right_band",
        "bottom_band",
        "height_m",
        "pitch_rad",
        "roll_rad",
        "noise_k",
    ):
        values = np.array([getattr(s, name) for s in stats], dtype=float)
        out[name] = float(np.nanmedian(values)) if np.isfinite(values).any() else float("nan")
    for name in ("height_m", "pitch_rad"):
        values = [getattr(s, name) for s in stats]
        out[name + "_range"] = (float(min(values)), float(max(values)))
    bins = np.array([s.depth_sigma_m for s in stats], dtype=float)
    out["depth_sigma_m"] = tuple(float(np.nanmedian(col)) if np.isfinite(col).any() else float("nan") for col in bins.T)
    out["frames"] = len(stats)
    return out


@dataclass(frozen=True)
class Check:
    name: str
    real: float
    synthetic: float
    bound: str  # how they are held together, in words
    ok: bool


def _within(name: str, real: float, syn: float, abs_tol: float) -> Check:
    return Check(name, real, syn, f"|diff| <= {abs_tol:g}", bool(abs(real - syn) <= abs_tol))


def _ratio(name: str, real: float, syn: float, factor: float) -> Check:
    ok = real > 0 and syn > 0 and 1.0 / factor <= syn / real <= factor
    return Check(name, real, syn, f"ratio in [1/{factor:g}, {factor:g}]", bool(ok))


def compare(real: dict, synthetic: dict) -> list[Check]:
    """The synthetic summary beside the real one, each statistic with its bound.

    Bounds: invalid fractions within 0.12 overall (the sky and far facades vary
    with the scene) and 0.08 on the ground; edge bands within 1.5 % of the
    width or height; the noise coefficient and the depth error in the 1.5-5 m
    bins within a factor of 2; every real frame's camera height and pitch inside
    the synthetic frames' range (give or take 1 cm and 2 degrees).
    """
    checks = [
        _within("invalid fraction", real["invalid_fraction"], synthetic["invalid_fraction"], 0.12),
        _within("ground invalid, near", real["ground_invalid_near"], synthetic["ground_invalid_near"], 0.08),
        _within("ground invalid, far", real["ground_invalid_far"], synthetic["ground_invalid_far"], 0.08),
        _within("left band", real["left_band"], synthetic["left_band"], 0.015),
        _within("right band", real["right_band"], synthetic["right_band"], 0.015),
        _within("bottom band", real["bottom_band"], synthetic["bottom_band"], 0.015),
        _ratio("noise k (sigma_z = k z^2)", real["noise_k"], synthetic["noise_k"], 2.0),
    ]
    for (lo, hi), r, s in zip(RANGE_BINS, real["depth_sigma_m"], synthetic["depth_sigma_m"]):
        if 1.5 <= lo and hi <= 5.0 and math.isfinite(r) and math.isfinite(s):
            checks.append(_ratio(f"depth sigma {lo:g}-{hi:g} m", r, s, 2.0))
    for name, unit, scale, slack in (("height_m", "m", 1.0, 0.01), ("pitch_rad", "deg", math.degrees(1.0), 2.0)):
        rlo, rhi = real[name + "_range"]
        slo, shi = synthetic[name + "_range"]
        checks.append(
            Check(
                f"real {name.split('_')[0]} range inside synthetic ({unit})",
                rlo * scale,
                slo * scale,
                f"real [{rlo * scale:.2f}, {rhi * scale:.2f}] in synthetic [{slo * scale:.2f}, "
                f"{shi * scale:.2f}] + {slack:g}",
                bool(slo * scale - slack <= rlo * scale and rhi * scale <= shi * scale + slack),
            )
        )
    return checks


def format_checks(checks: list[Check]) -> str:
    """A plain-text table of :func:`compare`'s result."""
    lines = [f"{'statistic':<38} {'real':>9} {'synthetic':>10}  bound", "-" * 78]
    for c in checks:
        lines.append(f"{c.name:<38} {c.real:>9.4f} {c.synthetic:>10.4f}  {c.bound}{'' if c.ok else '  <- OUT'}")
    return "\n".join(lines)
