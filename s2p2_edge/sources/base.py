"""The frame-source interface every backend implements."""

from __future__ import annotations

import abc
from dataclasses import asdict, dataclass, field

from ..errors import S2P2Error
from ..frame import Frame
from ..geometry import Intrinsics


class SourceError(S2P2Error):
    """A source that cannot deliver: missing or corrupt files, a camera that is not there."""


class SourceNotOpenError(SourceError):
    """``read`` or ``info`` called on a source that is not open."""


class SourceUnavailable(SourceError):
    """A live source lost its device; it keeps trying to reconnect on later reads."""


class EndOfStream:
    """The distinct result of ``read`` once a finite source has delivered its last frame."""

    _instance: "EndOfStream | None" = None

    def __new__(cls) -> "EndOfStream":
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "END_OF_STREAM"

    def __bool__(self) -> bool:
        return False


END_OF_STREAM = EndOfStream()


@dataclass
class SourceInfo:
    """What a source holds, as ``s2p2-edge info`` prints it."""

    kind: str
    description: str
    width: int
    height: int
    intrinsics: Intrinsics
    depth_scale: float
    fps: float | None = None
    frames: int | None = None  # None when unknown or endless
    endless: bool = False  # live cameras, the synthetic world, looped files: never END_OF_STREAM
    has_label: bool = False
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        data = asdict(self)
        data["intrinsics"] = self.intrinsics.to_dict()
        return data


class FrameSource(abc.ABC):
    """A stream of :class:`Frame`.

    ``open()`` acquires the device or files, ``read()`` returns the next frame or
    :data:`END_OF_STREAM`, ``close()`` releases everything (and may be called twice).
    Use it as a context manager. ``read`` and ``info`` before ``open`` raise
    :class:`SourceNotOpenError`.
    """

    kind: str = "source"
    #: What serve needs to know of a source, declared by each backend instead of being recognised by its kind:
    #: ``live``: frames arrive at the device's rate whether read or not, so the newest frame wins (a stale one
    #: queued behind it is dropped); ``paces_itself``: ``read`` returns frames at the stream's rate (a camera,
    #: the SDK's real-time playback), so serve's ``--realtime`` does not pace it again; ``host_clock``: frame
    #: timestamps are this host's clock at capture (recordings and folders keep the time they were recorded).
    live: bool = False
    paces_itself: bool = False
    host_clock: bool = False

    def __init__(self) -> None:
        self._open = False

    # -- the interface --------------------------------------------------------

    def open(self) -> "FrameSource":
        if self._open:
            return self
        self._open_impl()
        self._open = True
        return self

    def read(self) -> Frame | EndOfStream:
        self._require_open()
        return self._read_impl()

    def close(self) -> None:
        if self._open:
            self._open = False
            self._close_impl()

    def info(self) -> SourceInfo:
        self._require_open()
        return self._info_impl()

    @property
    def is_open(self) -> bool:
        return self._open

    def __enter__(self) -> "FrameSource":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def __iter__(self):
        """Frames until the end of the stream (endless for live and synthetic sources)."""
        while True:
            item = self.read()
            if item is END_OF_STREAM:
                return
            yield item

    # -- what a backend writes ---------------------------------------------

    @abc.abstractmethod
    def _open_impl(self) -> None: ...

    @abc.abstractmethod
    def _read_impl(self) -> Frame | EndOfStream: ...

    @abc.abstractmethod
    def _close_impl(self) -> None: ...

    @abc.abstractmethod
    def _info_impl(self) -> SourceInfo: ...

    def _require_open(self) -> None:
        if not self._open:
            raise SourceNotOpenError(f"{self.kind} source is not open; call open() or use it in a with-block")
