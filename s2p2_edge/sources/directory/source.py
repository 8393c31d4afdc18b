"""Frames from a folder of PNG files (the GMRPD layout), and a writer for that layout."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import cast

import cv2
import numpy as np

from ...frame import Frame
from ...geometry import DEFAULT_DEPTH_SCALE_M, Extrinsics, GeometryError, Intrinsics, depth_from_raw, depth_to_raw
from ..base import END_OF_STREAM, EndOfStream, FrameSource, SourceError, SourceInfo
from .config import IMAGE_SUFFIXES, DirectoryConfig


class DirectorySource(FrameSource):
    kind = "dir"

    def __init__(self, config: DirectoryConfig) -> None:
        super().__init__()
        self.config = config
        self._names: list[str] = []
        self._rgb_files: dict[str, Path] = {}
        self._index = 0
        self._seq = 0

    def _open_impl(self) -> None:
        root = self.config.path
        if not root.is_dir():
            raise SourceError(f"folder {root} does not exist")
        for sub in ("rgb", "depth_u16"):
            if not (root / sub).is_dir():
                raise SourceError(
                    f"folder {root} has no {sub}/ (expected rgb/, depth_u16/, optional label/, camera.json)"
                )
        camera_file = root / "camera.json"
        if not camera_file.is_file():
            raise SourceError(f"folder {root} has no camera.json with the intrinsics")
        try:
            camera = json.loads(camera_file.read_text())
            self.intrinsics = Intrinsics.from_dict(camera)
            self.extrinsics = Extrinsics.from_dict(camera["extrinsics"]) if "extrinsics" in camera else None
        except (json.JSONDecodeError, GeometryError, TypeError, AttributeError) as err:
            raise SourceError(f"{camera_file} is not a valid camera description: {err}") from None
        self.depth_scale = float(camera.get("depth_scale_m", DEFAULT_DEPTH_SCALE_M))
        self.max_range = self.config.resolved_max_range(camera)

        self._rgb_files = {p.stem: p for p in sorted((root / "rgb").iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
        if not self._rgb_files:
            raise SourceError(f"{root / 'rgb'} holds no images")
        missing = [n for n in self._rgb_files if not (root / "depth_u16" / f"{n}.png").is_file()]
        if missing:
            raise SourceError(
                f"{len(missing)} image(s) in {root / 'rgb'} have no depth_u16/NAME.png, e.g. {missing[0]}"
            )
        self._names = sorted(self._rgb_files)
        self._has_label = (root / "label").is_dir()
        self._index = 0
        self._seq = 0

    def _close_impl(self) -> None:
        pass

    def _read_impl(self) -> Frame | EndOfStream:
        if self._index >= len(self._names):
            if not self.config.loop:
                return END_OF_STREAM
            self._index = 0
        name = self._names[self._index]
        self._index += 1
        root = self.config.path
        image = _imread(self._rgb_files[name], cv2.IMREAD_COLOR, np.uint8, 3)
        raw = _imread(root / "depth_u16" / f"{name}.png", cv2.IMREAD_UNCHANGED, np.uint16, 2)
        label = None
        label_file = root / "label" / f"{name}.png"
        if self._has_label and label_file.is_file():
            label = _imread(label_file, cv2.IMREAD_UNCHANGED, np.uint8, 2)
        extrinsics = self.extrinsics
        extrinsics_file = root / "extrinsics" / f"{name}.json"
        if extrinsics_file.is_file():
            try:
                extrinsics = Extrinsics.from_dict(json.loads(extrinsics_file.read_text()))
            except (json.JSONDecodeError, GeometryError, TypeError, AttributeError) as err:
                raise SourceError(f"{extrinsics_file} is not a valid camera mounting: {err}") from None
        k = self.intrinsics
        for what, arr in (("image", image), ("depth", raw), ("label", label)):
            if arr is not None and arr.shape[:2] != (k.height, k.width):
                raise SourceError(
                    f"{name}: {what} is {arr.shape[1]}x{arr.shape[0]} but camera.json says {k.width}x{k.height}"
                )
        frame = Frame(
            image=image,
            depth=depth_from_raw(raw, self.depth_scale, self.max_range),
            intrinsics=k,
            timestamp_ns=time.time_ns(),
            seq=self._seq,
            label=label,
            extrinsics=extrinsics,
            depth_scale=self.depth_scale,
        )
        self._seq += 1
        return frame

    def _info_impl(self) -> SourceInfo:
        k = self.intrinsics
        return SourceInfo(
            kind=self.kind,
            description=f"folder {self.config.path}",
            width=k.width,
            height=k.height,
            intrinsics=k,
            depth_scale=self.depth_scale,
            fps=self.config.fps,
            frames=None if self.config.loop else len(self._names),
            endless=self.config.loop,
            has_label=self._has_label,
            extra={
                "names": self._names[:5] + (["..."] if len(self._names) > 5 else []),
                "max_range_m": self.max_range,
                "extrinsics": self.extrinsics.to_dict() if self.extrinsics else None,
            },
        )


def _imread(path: Path, flags: int, dtype, ndim: int) -> np.ndarray:
    """Read an image or raise a SourceError naming the file and what is wrong with it."""
    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise SourceError(f"cannot decode {path} (corrupt or not an image)")
    if img.dtype != dtype or img.ndim != ndim:
        raise SourceError(
            f"{path} is {img.dtype} with {img.ndim} dimension(s); expected {np.dtype(dtype).name} "
            f"{'colour' if ndim == 3 else 'single-channel'}"
        )
    return img


class DirectoryWriter:
    """Writes frames in the layout :class:`DirectorySource` reads (``NAME`` = zero-padded sequence).

    A frame's extrinsics, when it has them, go to ``extrinsics/NAME.json`` (they may change from
    frame to frame, as in the synthetic world).
    """

    def __init__(self, path: str | Path, depth_scale: float | None = None) -> None:
        self.path = Path(path)
        self.depth_scale = depth_scale
        self._camera: dict | None = None
        self.frames_written = 0

    def __enter__(self) -> "DirectoryWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def write(self, frame: Frame) -> None:
        if self._camera is None:
            for sub in ("rgb", "depth_u16", "label"):
                (self.path / sub).mkdir(parents=True, exist_ok=True)
            if self.depth_scale is None:
                self.depth_scale = frame.depth_scale
            self._camera = {**frame.intrinsics.to_dict(), "depth_scale_m": self.depth_scale}
            (self.path / "camera.json").write_text(json.dumps(self._camera, indent=2) + "\n")
        elif frame.intrinsics.to_dict() != {k: self._camera[k] for k in frame.intrinsics.to_dict()}:
            raise SourceError(f"frame {frame.seq} has other intrinsics than the first; a folder keeps one camera model")
        name = f"{self.frames_written:06d}.png"
        _imwrite(self.path / "rgb" / name, frame.image)
        # (set at the first frame, from the argument or that frame's)
        _imwrite(self.path / "depth_u16" / name, depth_to_raw(frame.depth, cast(float, self.depth_scale)))
        if frame.label is not None:
            _imwrite(self.path / "label" / name, frame.label)
        if frame.extrinsics is not None:
            (self.path / "extrinsics").mkdir(exist_ok=True)
            (self.path / "extrinsics" / name).with_suffix(".json").write_text(json.dumps(frame.extrinsics.to_dict()))
        self.frames_written += 1

    def close(self) -> None:
        pass


def _imwrite(path: Path, img: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise SourceError(f"cannot encode {path}")
    buf.tofile(path)
