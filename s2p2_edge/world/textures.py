"""Procedural surface patterns, vectorised over hit points.

Every function takes coordinates in metres in the frame of the surface it
paints (a floor region's own frame, or an object's local frame) and ``fp``, the
size in metres of the pixel's footprint on the surface at that point. Detail
smaller than about a pixel is faded to its mean (a cheap box filter), so far
floors do not shimmer. Colours are BGR albedo in [0, 1], float32, shape (M, 3).

Patterns are pure functions of the coordinates, hence fixed in the world.
"""

from __future__ import annotations

import numpy as np

#: Floor patterns :func:`floor_albedo` knows.
FLOOR_TEXTURES = ("tiles", "wood", "carpet", "paving", "asphalt", "road", "grass", "concrete", "lino")


def hash01(ix: np.ndarray, iy: np.ndarray, salt: int = 0) -> np.ndarray:
    """A deterministic pseudo-random value in [0, 1) per integer lattice point (float32).

    ``ix``, ``iy`` are integer-valued arrays (e.g. from ``np.floor``); the hash is
    a multiply-xorshift in wrapping uint32 arithmetic.
    """
    hx = np.asarray(ix).astype(np.int32).view(np.uint32)
    hy = np.asarray(iy).astype(np.int32).view(np.uint32)
    h = hx * np.uint32(0x9E3779B1) + hy * np.uint32(0x85EBCA77) + np.uint32((salt * 0xC2B2AE3D) & 0xFFFFFFFF)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def value_noise(x: np.ndarray, y: np.ndarray, cell: float, salt: int = 0) -> np.ndarray:
    """Smooth noise in [0, 1) with features about ``cell`` metres across (bilinear, smoothstepped)."""
    gx, gy = x / cell, y / cell
    ix, iy = np.floor(gx), np.floor(gy)
    fx, fy = (gx - ix).astype(np.float32), (gy - iy).astype(np.float32)
    fx = fx * fx * (3 - 2 * fx)
    fy = fy * fy * (3 - 2 * fy)
    a, b = hash01(ix, iy, salt), hash01(ix + 1, iy, salt)
    c, d = hash01(ix, iy + 1, salt), hash01(ix + 1, iy + 1, salt)
    return (a + (b - a) * fx) + ((c + (d - c) * fx) - (a + (b - a) * fx)) * fy


def detail(size: float, fp: np.ndarray) -> np.ndarray:
    """Weight in [0, 1] of a feature ``size`` metres across seen with pixel footprint ``fp``: 1 sharp, 0 averaged."""
    return np.clip(size / np.maximum(fp, 1e-6) - 1.0, 0.0, 1.0).astype(np.float32)


def line_coverage(coord: np.ndarray, period: float, width: float, fp: np.ndarray, offset: float = 0.0) -> np.ndarray:
    """Fraction of a pixel (footprint ``fp``) covered by lines ``width`` wide every ``period`` metres.

    Lines sit at ``offset + k * period``. Box-filtered, so a thin joint fades to
    its area share ``width / period`` in the distance instead of aliasing.
    """
    u = (coord - offset) / period
    d = (np.abs(u - np.round(u)) * period).astype(np.float32)
    f = np.maximum(fp, 1e-6).astype(np.float32)
    cov = np.clip((np.minimum(d + f / 2, width / 2) - np.maximum(d - f / 2, -width / 2)) / f, 0.0, 1.0)
    far = f > period
    return np.where(far, np.float32(width / period), cov).astype(np.float32)


def _shade(colour, factor: np.ndarray) -> np.ndarray:
    return np.asarray(colour, dtype=np.float32)[None, :] * factor[:, None]


def _mix(base: np.ndarray, other, amount: np.ndarray) -> np.ndarray:
    other = np.asarray(other, dtype=np.float32)
    return base + (other - base) * amount[:, None]


def floor_albedo(texture: str, colour, scale: float, x: np.ndarray, y: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """BGR albedo (M, 3) of a floor pattern at surface coordinates (x, y) metres."""
    col = np.asarray(colour, dtype=np.float32)
    if texture == "tiles" or texture == "lino":
        ix, iy = np.floor(x / scale), np.floor(y / scale)
        amp = 0.10 if texture == "tiles" else 0.04
        f = 1.0 + amp * (hash01(ix, iy, 1) - 0.5) * 2.0 * detail(scale, fp)
        f += 0.03 * (value_noise(x, y, 0.4, 2) - 0.5) * detail(0.4, fp)
        out = _shade(col, f)
        if texture == "tiles":
            grout = np.maximum(line_coverage(x, scale, 0.008, fp), line_coverage(y, scale, 0.008, fp))
            out = _mix(out, col * 0.55, grout)
        return out
    if texture == "wood":
        row = np.floor(y / scale)
        plank_len = 8.0 * scale
        xs = x + hash01(row, row, 3) * plank_len
        ix = np.floor(xs / plank_len)
        f = 1.0 + 0.16 * (hash01(ix, row, 4) - 0.5) * 2.0 * detail(scale, fp)
        grain = np.sin((y * 90.0 + 4.0 * np.sin(x * 3.0 + row)).astype(np.float32))
        f += 0.05 * grain * detail(0.02, fp)
        out = _shade(col, f)
        gap = np.maximum(line_coverage(y, scale, 0.004, fp), line_coverage(xs, plank_len, 0.004, fp))
        return _mix(out, col * 0.45, gap)
    if texture == "carpet":
        f = 1.0 + 0.12 * (hash01(np.floor(x / 0.008), np.floor(y / 0.008), 5) - 0.5) * detail(0.008, fp)
        f += 0.08 * (value_noise(x, y, scale, 6) - 0.5)
        return _shade(col, f)
    if texture == "paving":
        brick_w = scale / 2.0
        row = np.floor(y / brick_w)
        xs = x + (row % 2) * scale / 2.0
        ix = np.floor(xs / scale)
        f = 1.0 + 0.14 * (hash01(ix, row, 7) - 0.5) * 2.0 * detail(brick_w, fp)
        f += 0.05 * (value_noise(x, y, 1.5, 8) - 0.5)
        out = _shade(col, f)
        joint = np.maximum(line_coverage(y, brick_w, 0.008, fp), line_coverage(xs, scale, 0.008, fp))
        return _mix(out, col * 0.6, joint)
    if texture in ("asphalt", "road"):
        f = 1.0 + 0.22 * (hash01(np.floor(x / 0.015), np.floor(y / 0.015), 9) - 0.5) * detail(0.015, fp)
        f += 0.12 * (value_noise(x, y, 2.0, 10) - 0.5)
        out = _shade(col, f)
        if texture == "road":  # a dashed centre line along the region's x axis
            line = line_coverage(y, 1e6, 0.12, fp) * (np.mod(x, 6.0) < 3.0)
            out = _mix(out, (0.85, 0.88, 0.9), line)
        return out
    if texture == "grass":
        f = 1.0 + 0.35 * (hash01(np.floor(x / 0.02), np.floor(y / 0.02), 11) - 0.5) * detail(0.02, fp)
        f += 0.30 * (value_noise(x, y, scale, 12) - 0.5)
        out = _shade(col, f)
        return _mix(out, (0.15, 0.45, 0.5), 0.5 * np.clip(value_noise(x, y, 3 * scale, 13) - 0.55, 0, 1))
    if texture == "concrete":
        ix, iy = np.floor(x / scale), np.floor(y / scale)
        f = 1.0 + 0.05 * (hash01(ix, iy, 14) - 0.5) * 2.0 * detail(scale, fp)
        f += 0.08 * (value_noise(x, y, 0.7, 15) - 0.5)
        f += 0.08 * (hash01(np.floor(x / 0.02), np.floor(y / 0.02), 16) - 0.5) * detail(0.02, fp)
        out = _shade(col, f)
        joint = np.maximum(line_coverage(x, scale, 0.012, fp), line_coverage(y, scale, 0.012, fp))
        return _mix(out, col * 0.6, joint)
    raise ValueError(f"unknown floor texture {texture!r}; expected one of {FLOOR_TEXTURES}")


def ceiling_albedo(colour, x: np.ndarray, y: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """A suspended ceiling: 0.6 m panels with thin frames and a bright light panel in some of them."""
    col = np.asarray(colour, dtype=np.float32)
    ix, iy = np.floor(x / 0.6), np.floor(y / 0.6)
    light = ((np.mod(ix, 4) == 0) & (np.mod(iy, 3) == 1)).astype(np.float32)
    f = 1.0 + 0.25 * light
    out = _shade(col, f)
    frame = np.maximum(line_coverage(x, 0.6, 0.02, fp), line_coverage(y, 0.6, 0.02, fp))
    return _mix(out, col * 0.7, frame)


def sky_albedo(colour, elevation: np.ndarray) -> np.ndarray:
    """Sky colour by ray elevation (sine of the angle above the horizon): pale at the horizon, deeper above."""
    col = np.asarray(colour, dtype=np.float32)
    t = np.clip(elevation, 0.0, 1.0).astype(np.float32)[:, None]
    horizon = np.minimum(col * 0.4 + 0.6, 1.0)
    return horizon + (col - horizon) * np.sqrt(t)
