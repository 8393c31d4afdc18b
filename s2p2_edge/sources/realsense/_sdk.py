"""Lazy import of pyrealsense2, so the rest of the project runs without it."""

from __future__ import annotations

from ...errors import MissingDependencyError


def import_pyrealsense2():
    """Return the ``pyrealsense2`` module or raise a one-line, actionable error."""
    try:
        import pyrealsense2 as rs
    except ImportError as err:
        hint = (
            "install the system library libusb-1.0-0 (apt-get install libusb-1.0-0)"
            if "libusb" in str(err)
            else "pip install pyrealsense2"
        )
        raise MissingDependencyError(
            f"RealSense support needs pyrealsense2, which did not import ({err}); {hint}"
        ) from None
    return rs


def sdk_message(err: Exception) -> str:
    """The SDK's error text on one line."""
    return " ".join(str(err).split())
