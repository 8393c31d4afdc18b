"""Folder backend: the GMRPD layout (rgb/, depth_u16/, label/, camera.json)."""

from .config import DirectoryConfig
from .source import DirectorySource, DirectoryWriter

__all__ = ["DirectoryConfig", "DirectorySource", "DirectoryWriter"]
