"""Configuration of the synthetic frame source (units: pixels, metres, degrees, seconds)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from ...errors import UsageError
from ...geometry import Intrinsics
from ...world.scenes import SCENE_KINDS

#: The D415 colour camera at 1280x720 (fx = fy = 911.8 px): 2 atan(640 / 911.8).
D415_HFOV_DEG = math.degrees(2.0 * math.atan(640.0 / 911.777))


@dataclass(frozen=True)
class SyntheticConfig:
    """What :class:`~s2p2_edge.sources.synthetic.SyntheticSource` renders.

    Frame ``i`` is fully determined by ``(seed, i)`` and these fields. Scenes
    change every ``frames_per_scene`` frames. The defaults are the wheelchair's
    D415 (16:9, fx = fy = 912 px at 1280x720) on the mounts its real frames show; each scene draws its kind from
    ``scene_kinds``, a camera mount (height, pitch, roll within the ranges) and a
    cruise speed; with ``objects_ahead`` that fraction of the scenes also puts one to three small objects in the
    robot's way, 1.6-3.2 m ahead of its first pose, and the robot stops short of them
    (:func:`~s2p2_edge.world.scenes.objects_ahead`); each frame adds a small mount wobble (``mount_jitter_deg``,
    standard deviation of pitch and roll) and its own lighting and noise.
    ``scene_kinds`` and the ranges accept lists (as JSON gives them) and are
    stored as tuples. Bad values raise :class:`~s2p2_edge.errors.UsageError`.
    """

    seed: int = 0
    width: int = 320
    height: int = 180  # the D415's 16:9 (1280x720 scaled by 1/4); the runtime resizes it as a camera frame
    fps: float = 30.0
    frames_per_scene: int = 150
    scene_kinds: tuple[str, ...] = SCENE_KINDS
    hfov_deg: float = D415_HFOV_DEG  # fx = fy = 912 px at 1280x720
    camera_height_m: tuple[float, float] = (0.50, 0.55)  # the wheelchair's real frames: 0.51-0.54 m
    camera_pitch_deg: tuple[float, float] = (5.0, 15.0)  # positive looks down; real frames: 5.4-14.4
    camera_roll_deg: float = 1.5  # roll drawn uniformly in +-this
    mount_jitter_deg: float = 0.2
    speed_mps: tuple[float, float] = (0.4, 1.2)
    robot_radius_m: float = 0.35
    depth_noise: bool = True
    image_noise: bool = True
    lighting_variation: bool = True
    objects_ahead: float = 0.0  # this fraction of the scenes puts objects in the robot's way (world.scenes)

    def __post_init__(self) -> None:
        kinds = (self.scene_kinds,) if isinstance(self.scene_kinds, str) else tuple(self.scene_kinds)
        object.__setattr__(self, "scene_kinds", kinds)
        for name in ("camera_height_m", "camera_pitch_deg", "speed_mps"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        problems = []
        if not isinstance(self.seed, int) or self.seed < 0:
            problems.append(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.width < 8 or self.height < 8:
            problems.append(f"image size must be at least 8x8, got {self.width}x{self.height}")
        if not self.fps > 0:
            problems.append(f"fps must be positive, got {self.fps}")
        if self.frames_per_scene < 1:
            problems.append(f"frames_per_scene must be at least 1, got {self.frames_per_scene}")
        if not kinds:
            problems.append("scene_kinds must name at least one kind")
        unknown = [k for k in kinds if k not in SCENE_KINDS]
        if unknown:
            problems.append(f"unknown scene kinds {unknown}; expected some of {list(SCENE_KINDS)}")
        if not 1.0 < self.hfov_deg < 170.0:
            problems.append(f"hfov_deg must be in (1, 170), got {self.hfov_deg}")
        for name, lo_min in (("camera_height_m", 0.05), ("camera_pitch_deg", -30.0), ("speed_mps", 0.0)):
            rng = getattr(self, name)
            if len(rng) != 2 or rng[0] > rng[1] or rng[0] < lo_min:
                problems.append(f"{name} must be a (low, high) range with low >= {lo_min}, got {rng}")
        if not 0.0 <= self.objects_ahead <= 1.0:
            problems.append(f"objects_ahead must be a fraction in [0, 1], got {self.objects_ahead}")
        if self.robot_radius_m <= 0:
            problems.append(f"robot_radius_m must be positive, got {self.robot_radius_m}")
        if problems:
            raise UsageError("bad synthetic configuration: " + "; ".join(problems))

    def intrinsics(self) -> Intrinsics:
        """The virtual camera: centred, square pixels, ``hfov_deg`` across ``width``."""
        return Intrinsics.from_fov(self.width, self.height, math.radians(self.hfov_deg))

    def to_dict(self) -> dict:
        data = asdict(self)
        data["scene_kinds"] = list(self.scene_kinds)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "SyntheticConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise UsageError(f"unknown synthetic configuration keys {unknown}; known: {sorted(known)}")
        return cls(**data)
