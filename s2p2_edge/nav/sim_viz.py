"""Pictures of a closed-loop episode: the map from above with the robot, its paths and goals.

Colours follow the paper's Fig. 6: the driven path green, the global path magenta, the start red,
the goal blue, the intermediate goals orange; the latest local path is cyan and the robot's
footprint black (red after a collision). The camera's view of the latest plan is inset top right.
Images are BGR uint8 at ``scale`` pixels per metre.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import UsageError
from ..geometry import FREE, OCCUPIED, Pose2D
from .robot import RobotModel

GREEN, MAGENTA, RED, BLUE, ORANGE, CYAN, BLACK = (
    (40, 160, 40),
    (200, 40, 200),
    (40, 40, 220),
    (200, 80, 30),
    (0, 140, 255),
    (200, 200, 0),
    (20, 20, 20),
)


class MapCanvas:
    """World points -> pixels of an image of the whole map (x to the right, y up)."""

    def __init__(self, occupancy_map, scale: float = 20.0) -> None:
        self.grid, self.scale = occupancy_map.grid, float(scale)
        cells = occupancy_map.cells
        img = np.full(cells.shape + (3,), 170, np.uint8)  # unknown: grey
        img[cells == FREE] = 255
        img[cells == OCCUPIED] = 60
        img = np.ascontiguousarray(img.transpose(1, 0, 2)[::-1])  # rows along y (up), columns along x
        size = (
            int(round(self.grid.rows * self.grid.resolution * scale)),
            int(round(self.grid.cols * self.grid.resolution * scale)),
        )
        self.base = cv2.resize(img, size, interpolation=cv2.INTER_NEAREST)

    def px(self, points_w: np.ndarray) -> np.ndarray:
        pts = np.atleast_2d(np.asarray(points_w, dtype=np.float64))
        u = (pts[:, 0] - self.grid.x_min) * self.scale
        v = self.base.shape[0] - (pts[:, 1] - self.grid.y_min) * self.scale
        return np.stack([u, v], axis=1).round().astype(np.int32)

    def line(self, img, points_w, colour, thickness=2) -> None:
        if points_w is not None and len(points_w) >= 2:
            cv2.polylines(img, [self.px(points_w)], False, colour, thickness, cv2.LINE_AA)

    def dot(self, img, point_w, colour, radius=5) -> None:
        u, v = self.px(point_w)[0]
        cv2.circle(img, (int(u), int(v)), radius, colour, -1, cv2.LINE_AA)


def draw_episode(trace: dict, step: int | None = None, scale: float = 20.0) -> np.ndarray:
    """The episode up to control step ``step`` (the end when None), as a BGR image."""
    ep = trace["episode"]
    canvas = MapCanvas(ep.map, scale)
    img = canvas.base.copy()
    poses: list[Pose2D] = trace["poses"]
    k = len(poses) if step is None else min(step + 1, len(poses))
    canvas.line(img, ep.route.global_path, MAGENTA, 2)
    drive = np.array([[ep.start.x, ep.start.y]] + [[p.x, p.y] for p in poses[:k]])
    canvas.line(img, drive, GREEN, 2)
    plans = [i for i, pt in enumerate(trace["plan_times"]) if pt <= _time_of(trace, k)]
    if plans and trace["local_paths"][plans[-1]] is not None:
        canvas.line(img, trace["local_paths"][plans[-1]], CYAN, 2)
    for g in ep.route.goals[:-1]:
        canvas.dot(img, (g.x, g.y), ORANGE, 5)
    canvas.dot(img, (ep.start.x, ep.start.y), RED, 6)
    canvas.dot(img, (ep.goal.x, ep.goal.y), BLUE, 6)
    robot = poses[k - 1] if k else ep.start
    collided = trace["outcome"] == "collision" and k == len(poses)
    outline = canvas.px(robot.to_world(RobotModel().footprint()))
    cv2.polylines(img, [outline], True, RED if collided else BLACK, 2, cv2.LINE_AA)
    if plans:
        inset = trace["images"][plans[-1]]
        h = max(1, img.shape[0] // 4)
        w = max(1, int(inset.shape[1] * h / inset.shape[0]))
        if w < img.shape[1] // 2:
            img[:h, -w:] = cv2.resize(inset, (w, h), interpolation=cv2.INTER_AREA)
    label = f"{trace.get('planner', '')} {trace['outcome'] if step is None or k == len(poses) else ''}".strip()
    cv2.putText(
        img,
        f"t={_time_of(trace, k):.1f} s {label}",
        (8, img.shape[0] - 10),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        BLACK,
        1,
        cv2.LINE_AA,
    )
    return img


def _time_of(trace: dict, k: int) -> float:
    return k * trace.get("dt", 0.1)


def write_video(trace: dict, path: str | Path, every: int = 2, fps: float = 10.0, scale: float = 20.0) -> Path:
    """The episode as an .mp4 (every ``every``-th control step), or as numbered PNGs into a folder."""
    out = Path(path)
    steps = list(range(0, len(trace["poses"]), every)) + [len(trace["poses"]) - 1]
    if out.suffix.lower() != ".mp4":
        out.mkdir(parents=True, exist_ok=True)
        for n, k in enumerate(steps):
            cv2.imwrite(str(out / f"frame_{n:05d}.png"), draw_episode(trace, k, scale))
        return out
    first = draw_episode(trace, steps[0], scale)
    h, w = first.shape[:2]
    # cv2.VideoWriter_fourcc exists at runtime but opencv's bundled stubs only declare VideoWriter.fourcc
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w - w % 2, h - h % 2))  # type: ignore[attr-defined]
    if not writer.isOpened():
        raise UsageError(f"cannot write {out}: this OpenCV has no MP4 encoder; give a folder for PNG frames instead")
    try:
        for k in steps:
            writer.write(draw_episode(trace, k, scale)[: h - h % 2, : w - w % 2])
    finally:
        writer.release()
    return out
