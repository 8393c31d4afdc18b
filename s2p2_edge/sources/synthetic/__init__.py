"""The ``synthetic`` frame source: rendered frames of a simulated wheelchair driving through generated scenes."""

from .config import SyntheticConfig
from .source import SceneRun, SyntheticSource, build_scene_run

__all__ = ["SceneRun", "SyntheticConfig", "SyntheticSource", "build_scene_run"]
