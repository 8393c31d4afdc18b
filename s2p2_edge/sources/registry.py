"""The frame-source registry: each backend registers a ``--camera`` scheme, a factory and how to check the
argument after the colon. The built-in backends register in :mod:`s2p2_edge.sources.builtin`; another package
registers its own the same way, without editing this one::

    from s2p2_edge.sources import Backend, register_backend
    register_backend(Backend("mycam", build=lambda argument, options: MyCamSource(argument),
                             usage="mycam[:ID]"))

An installed package can also name its backends under the ``s2p2_edge.sources`` entry-point group (each
entry point is a :class:`Backend`, or a callable returning one: :mod:`s2p2_edge.registry`).

A factory builds the source without opening it and imports its SDK only then, so a backend costs nothing
until it is asked for. What serve must know of a source (live, pacing itself, host clock) the source declares
itself (:class:`~s2p2_edge.sources.base.FrameSource`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Literal

from ..registry import Registry
from .base import FrameSource


@dataclass(frozen=True)
class SourceSpec:
    """A parsed ``--camera`` argument."""

    scheme: str
    argument: str | None = None

    def __str__(self) -> str:
        return self.scheme if self.argument is None else f"{self.scheme}:{self.argument}"


@dataclass
class SourceOptions:
    """Options common to the command-line tools; each backend takes those that apply to it."""

    width: int | None = None  # live camera / synthetic resolution
    height: int | None = None
    fps: float | None = None
    realtime: bool = False  # recordings: pace like a camera and drop frames
    loop: bool = False  # recordings and folders: start again at the end
    filters: tuple[str, ...] = ()  # RealSense post-processing filters
    scene_frames: int | None = None  # synthetic: frames per scene
    objects_ahead: float | None = None  # synthetic: the fraction of scenes with objects in the robot's way


@dataclass(frozen=True)
class Backend:
    """One ``--camera`` scheme.

    ``build(argument, options)``: the source, not yet opened (``argument`` is what follows the colon, or
    None); it raises :class:`~s2p2_edge.errors.UsageError` for options it cannot take. ``argument``: whether
    the scheme takes one (``"none"``, ``"optional"``, ``"required"``), named ``argument_name`` in messages;
    ``check_argument(text)`` returns what is wrong with one, or None. ``usage``: the forms, for ``--help``.
    """

    scheme: str
    build: Callable[[str | None, SourceOptions], FrameSource]
    usage: str
    argument: Literal["none", "optional", "required"] = "optional"
    argument_name: str = "ARG"
    check_argument: Callable[[str], str | None] | None = None

    def __post_init__(self) -> None:
        if not self.scheme or not self.scheme.isidentifier() or not self.scheme.islower():
            raise ValueError(f"a camera scheme is a lower-case identifier, got {self.scheme!r}")
        if self.argument not in ("none", "optional", "required"):
            raise ValueError(f"argument must be none, optional or required, got {self.argument!r}")


#: The entry-point group where installed packages name their camera backends.
ENTRY_POINT_GROUP = "s2p2_edge.sources"

REGISTRY: Registry[Backend] = Registry("camera backend", Backend, lambda b: b.scheme, ENTRY_POINT_GROUP)


def register_backend(backend: Backend, *, replace: bool = False) -> Backend:
    """Make ``backend`` available as ``--camera SCHEME[...]``; a scheme already taken is refused unless
    ``replace``."""
    return REGISTRY.register(backend, replace=replace)


def unregister_backend(scheme: str) -> None:
    REGISTRY.unregister(scheme)


def get_backend(scheme: str) -> Backend | None:
    """The backend registered for ``scheme`` (installed plugins included), or None."""
    return REGISTRY.get(scheme)


def backends() -> tuple[Backend, ...]:
    """Every registered backend (installed plugins included), in registration order."""
    return REGISTRY.entries()


def camera_help() -> str:
    """The accepted ``--camera`` forms, for help texts and error messages."""
    return ", ".join(b.usage for b in backends())
