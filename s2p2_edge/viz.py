"""Pictures people look at: depth and label colourings, side-by-side previews, PNG output."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .errors import UsageError
from .frame import LABEL_DRIVABLE, LABEL_OBSTACLE, Frame
from .geometry import valid_depth

#: BGR colours of the semantic classes: other = dark grey, drivable = green, obstacle = red.
LABEL_COLOURS = np.array([[60, 60, 60], [80, 200, 80], [60, 60, 230]], dtype=np.uint8)


def colorize_depth(depth: np.ndarray, max_range: float = 10.0) -> np.ndarray:
    """Depth in metres -> BGR (turbo colour map, near = blue), black where there is no measurement."""
    valid = valid_depth(depth, max_range)
    scaled = np.zeros(depth.shape, dtype=np.uint8)
    scaled[valid] = np.clip(depth[valid] / max_range * 255.0, 0, 255).astype(np.uint8)
    out = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
    out[~valid] = 0
    return out


def colorize_label(label: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    """Semantic label -> BGR; a grey 'no label' panel when there is none."""
    if label is None:
        panel = np.full(shape + (3,), 40, dtype=np.uint8)
        cv2.putText(panel, "no label", (10, shape[0] // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (200, 200, 200), 1)
        return panel
    return LABEL_COLOURS[np.clip(label, 0, len(LABEL_COLOURS) - 1)]


def overlay_label(image: np.ndarray, label: np.ndarray, alpha: float = 0.4) -> np.ndarray:
    """The label's drivable and obstacle classes blended over a BGR image."""
    out = image.copy()
    mask = (label == LABEL_DRIVABLE) | (label == LABEL_OBSTACLE)
    colours = LABEL_COLOURS[np.clip(label, 0, len(LABEL_COLOURS) - 1)]
    out[mask] = (image[mask] * (1 - alpha) + colours[mask] * alpha).astype(np.uint8)
    return out


def frame_preview(frame: Frame, max_width: int = 640) -> np.ndarray:
    """RGB | depth | label side by side, each panel at most ``max_width`` wide."""
    panels = [frame.image, colorize_depth(frame.depth), colorize_label(frame.label, frame.depth.shape)]
    scale = min(1.0, max_width / frame.width)
    if scale < 1.0:
        size = (int(round(frame.width * scale)), int(round(frame.height * scale)))
        panels = [
            cv2.resize(p, size, interpolation=cv2.INTER_NEAREST if i else cv2.INTER_AREA) for i, p in enumerate(panels)
        ]
    return np.hstack(panels)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write ``image`` as PNG, or raise a UsageError naming the path."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise UsageError(f"{path}: pictures are written as .png")
    if not path.parent.is_dir():
        raise UsageError(f"folder {path.parent} does not exist")
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise UsageError(f"cannot encode {path}")
    buf.tofile(path)
    return path


#: BGR colours of costmap cells.
COSTMAP_COLOURS = {"free": (235, 235, 235), "occupied": (40, 40, 40), "unknown": (150, 150, 150)}


def costmap_image(cells: np.ndarray, scale: int = 4) -> np.ndarray:
    """A costmap (rows along x forward, cols along y left) as a BGR picture seen from above.

    Forward is up and the robot's left is on the left, so the robot sits at the bottom centre.
    """
    from .geometry import FREE, OCCUPIED

    img = np.empty(cells.shape + (3,), dtype=np.uint8)
    img[:] = COSTMAP_COLOURS["unknown"]
    img[cells == FREE] = COSTMAP_COLOURS["free"]
    img[cells == OCCUPIED] = COSTMAP_COLOURS["occupied"]
    img = img[::-1, ::-1]  # x up, +y to the left
    return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def draw_path_on_costmap(
    img: np.ndarray, grid, path: np.ndarray, colour=(0, 0, 255), scale: int = 4, thickness: int = 2
) -> np.ndarray:
    """Draw a projected-body-frame path (metres) on a :func:`costmap_image` picture, in place."""
    if len(path) == 0:
        return img
    rows = (np.asarray(path)[:, 0] - grid.x_min) / grid.resolution
    cols = (np.asarray(path)[:, 1] - grid.y_min) / grid.resolution
    px = ((grid.cols - cols) * scale).round().astype(np.int32)
    py = ((grid.rows - rows) * scale).round().astype(np.int32)
    cv2.polylines(img, [np.stack([px, py], axis=1)], False, colour, thickness, cv2.LINE_AA)
    cv2.circle(img, (int(px[-1]), int(py[-1])), 2 * thickness, colour, -1, cv2.LINE_AA)
    return img
