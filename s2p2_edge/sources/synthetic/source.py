"""An endless, deterministic stream of rendered RGB-D frames from a simulated wheelchair.

Frame ``i`` belongs to scene ``i // frames_per_scene``. A scene is a world from
:mod:`s2p2_edge.world.scenes`, a camera mount and a smooth collision-free drive
through the world, all drawn from a generator seeded by ``(seed, scene)``; the
frame's own randomness (mount wobble, lighting, noise) comes from a generator
seeded by ``(seed, i)``. So frame ``i`` is the same whatever was read before,
and :meth:`SyntheticSource.frame_at` gives random access.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ...frame import Frame
from ...geometry import DEFAULT_DEPTH_SCALE_M, Extrinsics, Pose2D
from ...world.motion import DriveParams, wander
from ...world.noise import DepthNoise, ImageNoise
from ...world.render import Renderer, RenderSettings
from ...world.scene import World
from ...world.scenes import make_scene, objects_ahead
from ..base import FrameSource, SourceInfo
from .config import SyntheticConfig

_SCENE_STREAM, _FRAME_STREAM, _AHEAD_STREAM = 0, 1, 2  # keep the generators' seeds apart
#: With objects ahead, the robot's poses end this far (metres) before the nearest object placed.
_STOP_SHORT_M = 1.3
_CACHED_SCENES = 2


@dataclass(frozen=True, eq=False)
class SceneRun:
    """One scene of the stream: its world, camera mount, and the robot poses (world frame) of its frames."""

    index: int
    kind: str
    world: World
    mount: Extrinsics
    poses: tuple[Pose2D, ...]


class SyntheticSource(FrameSource):
    """Rendered frames of procedurally generated rooms, corridors, plazas and sidewalks; never ends."""

    kind = "synthetic"
    host_clock = True  # each frame is stamped when it is rendered

    def __init__(self, config: SyntheticConfig | None = None) -> None:
        super().__init__()
        self.config = config if config is not None else SyntheticConfig()
        self._renderer: Renderer | None = None
        self._settings = RenderSettings(
            vary_lighting=self.config.lighting_variation,
            image_noise=ImageNoise() if self.config.image_noise else None,
            depth_noise=DepthNoise() if self.config.depth_noise else None,
        )
        self._scenes: OrderedDict[int, SceneRun] = OrderedDict()
        self._next = 0

    # -- FrameSource -----------------------------------------------------------

    def _open_impl(self) -> None:
        self._renderer = Renderer(self.config.intrinsics())
        self._next = 0

    def _read_impl(self) -> Frame:
        frame = self.frame_at(self._next)
        self._next += 1
        return frame

    def _close_impl(self) -> None:
        self._renderer = None
        self._scenes.clear()

    def _info_impl(self) -> SourceInfo:
        cfg = self.config
        return SourceInfo(
            kind="synthetic",
            description=f"synthetic {'/'.join(cfg.scene_kinds)} scenes, seed {cfg.seed}",
            width=cfg.width,
            height=cfg.height,
            intrinsics=cfg.intrinsics(),
            depth_scale=DEFAULT_DEPTH_SCALE_M,
            fps=cfg.fps,
            frames=None,
            endless=True,
            has_label=True,
            extra={
                "seed": cfg.seed,
                "frames_per_scene": cfg.frames_per_scene,
                "scene_kinds": list(cfg.scene_kinds),
                "next_index": self._next,
            },
        )

    # -- random access -----------------------------------------------------------

    def seek(self, index: int) -> None:
        """Make the next ``read`` return frame ``index``."""
        self._require_open()
        if index < 0:
            raise ValueError(f"frame index must be non-negative, got {index}")
        self._next = int(index)

    def scene_at(self, scene_index: int) -> SceneRun:
        """Scene ``scene_index`` of the stream (built on first use; the last few are cached)."""
        if scene_index in self._scenes:
            self._scenes.move_to_end(scene_index)
            return self._scenes[scene_index]
        run = build_scene_run(self.config, scene_index)
        self._scenes[scene_index] = run
        while len(self._scenes) > _CACHED_SCENES:
            self._scenes.popitem(last=False)
        return run

    def frame_at(self, index: int) -> Frame:
        """Frame ``index`` of the stream, rendered now (``timestamp_ns`` is the render time)."""
        self._require_open()
        if index < 0:
            raise ValueError(f"frame index must be non-negative, got {index}")
        cfg = self.config
        run = self.scene_at(index // cfg.frames_per_scene)
        pose = run.poses[index % cfg.frames_per_scene]
        rng = np.random.default_rng([cfg.seed, _FRAME_STREAM, index])
        jitter = math.radians(cfg.mount_jitter_deg)
        extrinsics = run.mount.with_offsets(
            pitch=run.mount.pitch + float(rng.normal(0.0, jitter)), roll=run.mount.roll + float(rng.normal(0.0, jitter))
        )
        assert self._renderer is not None  # set while the source is open (checked above)
        out = self._renderer.render(run.world, pose, extrinsics, rng, self._settings)
        return Frame(
            image=out.image,
            depth=out.depth,
            intrinsics=self._renderer.intrinsics,
            timestamp_ns=time.time_ns(),
            seq=index,
            label=out.label,
            extrinsics=extrinsics,
            depth_scale=DEFAULT_DEPTH_SCALE_M,
            truth=run.world.truth(pose, extrinsics),
        )


def build_scene_run(config: SyntheticConfig, scene_index: int) -> SceneRun:
    """Scene ``scene_index`` for ``config``: a pure function of (config, scene_index)."""
    rng = np.random.default_rng([config.seed, _SCENE_STREAM, scene_index])
    kind = config.scene_kinds[int(rng.integers(len(config.scene_kinds)))]
    world = make_scene(kind, rng)
    mount = Extrinsics(
        height=float(rng.uniform(*config.camera_height_m)),
        pitch=math.radians(float(rng.uniform(*config.camera_pitch_deg))),
        roll=math.radians(float(rng.uniform(-config.camera_roll_deg, config.camera_roll_deg))),
    )
    params = DriveParams(radius=config.robot_radius_m, speed=float(rng.uniform(*config.speed_mps)), dt=1.0 / config.fps)
    poses = tuple(wander(world, rng, config.frames_per_scene, params))
    if config.objects_ahead > 0:  # its own generator: the scenes without objects ahead stay what they were
        ahead = np.random.default_rng([config.seed, _AHEAD_STREAM, scene_index])
        if ahead.random() < config.objects_ahead:
            world, poses = _objects_ahead(world, poses, ahead)
    return SceneRun(index=scene_index, kind=kind, world=world, mount=mount, poses=poses)


def _objects_ahead(world: World, poses: tuple[Pose2D, ...], rng: np.random.Generator):
    """The world with objects in the way of the first pose, and the poses cut where the robot comes within
    ``_STOP_SHORT_M`` of one (the robot then waits there)."""
    placed = objects_ahead(world, poses[0], rng)
    new = [o for o in placed.objects if o not in world.objects]
    if not new:
        return world, poses
    centres = np.array([[o.x, o.y] for o in new])
    near = [np.hypot(*(centres - [p.x, p.y]).T).min() <= _STOP_SHORT_M for p in poses]
    kept = list(poses[: near.index(True)] if True in near else poses) or [poses[0]]
    return placed, tuple(kept + [kept[-1]] * (len(poses) - len(kept)))
