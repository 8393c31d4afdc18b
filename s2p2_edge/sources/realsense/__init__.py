"""RealSense backend: live cameras, recording playback and recording, via pyrealsense2 (imported lazily)."""

from .config import FILTER_ORDER, PLAYBACK_SUFFIXES, RealSenseConfig
from .recorder import RealSenseRecorder
from .source import RealSenseSource

__all__ = ["FILTER_ORDER", "PLAYBACK_SUFFIXES", "RealSenseConfig", "RealSenseRecorder", "RealSenseSource"]
