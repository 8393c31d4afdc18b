"""What the camera saw a moment ago, carried with the robot's motion: the safety check's short memory.

A forward camera does not see the ground just ahead of the chair (the blind zone) nor beside it, and a
low obstacle the chair approaches drops out of view before the chair reaches it. Without a memory the
safety check *assumes* the blind zone free unless something there is seen now (``s2p2_edge.safety``,
rule 4). With odometry, :class:`GroundMemory` keeps the last frames' ground seen free and their obstacle
points, each with the odometry pose it was seen from, and gives them back in the robot's present
projected body frame:

* **obstacles are not forgotten** while they are out of view: a remembered obstacle point that falls on a
  cell the camera does not see now is an obstacle in this frame's check (a cell in view now is judged by
  what the camera sees now: an obstacle that moved away is gone);
* **ground seen free** a moment ago counts as seen where the camera does not see now (beside the chair,
  in the blind zone), so the chair may turn onto ground it drove past;
* ground seen free longer ago than ``horizon_s`` (3 s: something may have come there since) and
  obstacles seen longer ago than ``obstacle_horizon_s`` (3 s too: kept for 30 s, the perception noise of
  every frame piled up out of view around the chair and boxed it in, in the simulator), or either seen
  more than ``max_travel_m`` of driving ago (odometry drifts), are dropped. The known gap: a chair that
  stands beside a wall's corner, turning, for longer than that forgets the corner, and a turn at a path's
  start may sweep its body into it (once in 80 guarded episodes in the simulator; longer or confirmed
  obstacle memories boxed the chair in: docs/results.md, Table III, session 15). A frame is
  kept when the robot moved or turned since the last kept one; standing still, the newest replaces it, so
  a chair waiting in place keeps what it saw on the way.

The robot's pose comes from odometry (serve's ``odom`` topic, the simulator's pose). Without odometry
nothing is remembered and the blind-zone assumption stands, as before. Frames: the world (odometry)
frame for what is stored, the projected body frame of the present pose for what is recalled; metres.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

import numpy as np

from .errors import UsageError
from .geometry import GridSpec, Pose2D


@dataclass(frozen=True)
class MemoryConfig:
    horizon_s: float = 3.0  # ground seen free longer ago than this is forgotten (something may have come)
    #: Obstacles are forgotten as soon: kept longer, the noise of a segmentation's every frame piles up
    #: around the chair (out of view, nothing clears it) and boxes it in.
    obstacle_horizon_s: float = 3.0
    max_travel_m: float = 4.0  # ... and either, seen more than this much driving ago (odometry drift)
    max_frames: int = 20  # frames kept: a new one when the robot moved or turned since the last ...
    min_move_m: float = 0.1  # ... by this much, or ...
    min_turn_rad: float = math.radians(5.0)  # ... this much; else it replaces the last (a robot standing still)

    def __post_init__(self) -> None:
        for name in ("horizon_s", "obstacle_horizon_s", "max_travel_m", "min_move_m", "min_turn_rad"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise UsageError(f"memory {name} must be finite and >= 0, got {value!r}")
        if not (isinstance(self.max_frames, int) and self.max_frames >= 1):
            raise UsageError(f"memory max_frames must be an integer >= 1, got {self.max_frames!r}")


@dataclass(frozen=True)
class _Seen:
    t: float  # seconds (the caller's clock: frame timestamps)
    pose: Pose2D  # odometry pose the frame was seen from
    travel: float  # odometry distance driven up to then
    grid: GridSpec
    seen: np.ndarray  # (rows, cols) bool, ground seen free
    obstacles_w: np.ndarray  # (N, 2) obstacle points, world frame


@dataclass(frozen=True)
class Recalled:
    """What the memory gives back for the present pose, on the present grid (projected body frame)."""

    seen: np.ndarray  # (rows, cols) bool: ground seen free in a remembered frame
    obstacle_xy: np.ndarray  # (N, 2): remembered obstacle points
    frames: int  # how many remembered frames contributed


class GroundMemory:
    """A short, odometry-carried memory of ground seen free and obstacles (see the module docstring).
    ``remember`` and ``recall`` may be called from different threads."""

    def __init__(self, config: MemoryConfig = MemoryConfig()) -> None:
        self.config = config
        self._lock = threading.Lock()
        self._frames: deque[_Seen] = deque(maxlen=config.max_frames)
        self._travel = 0.0
        self._last_pose: Pose2D | None = None

    def clear(self) -> None:
        with self._lock:
            self._frames.clear()
            self._travel, self._last_pose = 0.0, None

    def _advance(self, pose: Pose2D) -> float:
        if self._last_pose is not None:
            self._travel += math.hypot(pose.x - self._last_pose.x, pose.y - self._last_pose.y)
        self._last_pose = pose
        return self._travel

    def remember(self, t: float, pose: Pose2D, grid: GridSpec, seen: np.ndarray, obstacle_xy: np.ndarray) -> None:
        """Store a frame's ground seen free (on ``grid``, in the frame's projected body frame at ``pose``) and
        its obstacle points (N, 2) (same frame)."""
        if not (math.isfinite(t) and all(math.isfinite(v) for v in (pose.x, pose.y, pose.theta))):
            return  # a bad stamp or pose is not remembered (and not trusted to recall against)
        with self._lock:
            travel = self._advance(pose)
            if self._frames:
                last = self._frames[-1]
                still = (
                    math.hypot(pose.x - last.pose.x, pose.y - last.pose.y) < self.config.min_move_m
                    and abs(math.remainder(pose.theta - last.pose.theta, math.tau)) < self.config.min_turn_rad
                )
                if still and t >= last.t:
                    self._frames.pop()  # the same view, newer
            pts = np.asarray(obstacle_xy, dtype=np.float64).reshape(-1, 2)
            self._frames.append(_Seen(t, pose, travel, grid, np.asarray(seen, bool).copy(), pose.to_world(pts)))

    def recall(self, t: float, pose: Pose2D, grid: GridSpec) -> Recalled:
        """The remembered ground and obstacles that are still fresh, in the projected body frame at ``pose``."""
        seen = np.zeros(grid.shape, bool)
        obstacles = [np.zeros((0, 2))]
        frames = 0
        if not all(math.isfinite(v) for v in (t, pose.x, pose.y, pose.theta)):
            return Recalled(seen, obstacles[0], 0)
        with self._lock:
            travel = (
                self._travel
                if self._last_pose is None
                else self._travel + math.hypot(pose.x - self._last_pose.x, pose.y - self._last_pose.y)
            )
            horizon, reach = self.config.obstacle_horizon_s, self.config.max_travel_m
            fresh = [f for f in self._frames if 0.0 <= t - f.t <= horizon and travel - f.travel <= reach]
        if not fresh:
            return Recalled(seen, obstacles[0], 0)
        centres_w = pose.to_world(grid.all_centres().reshape(-1, 2))
        for f in fresh:
            obstacles.append(pose.to_local(f.obstacles_w))
            frames += 1
            if t - f.t > self.config.horizon_s:
                continue  # its free ground is too old to trust; its obstacles are not
            rows, cols = f.grid.to_cells(f.pose.to_local(centres_w))
            inside = f.grid.contains(rows, cols)
            hit = np.zeros(len(rows), bool)
            hit[inside] = f.seen[rows[inside], cols[inside]]
            seen |= hit.reshape(grid.shape)
        return Recalled(seen, np.concatenate(obstacles), frames)
