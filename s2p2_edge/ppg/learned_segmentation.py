"""The learned RGB-D obstacle segmentation (an exported ``segnet`` model) and how the runtime runs it.

Depth alone cannot see what is flush with the road to within its error: a flat stone, a flat bag, the
base of a cone the camera smooths into the ground (:mod:`.depth_segmentation`). SSLG trains a network on
its self-supervised labels so that colour carries what depth misses; this is that network: a small
two-stream RTFNet-style encoder (RGB and depth, the depth stream's features added into the RGB stream's
after every stage) with a U-Net decoder, trained on the synthetic world's truth and on depth labels
(``s2p2-edge train-seg``, ``s2p2_edge_train/segnet.py``), exported to ONNX with its metadata like the planners.

The fusion is conservative (``--segmentation fused``): the depth segmentation stays what it is, and a
pixel the network calls an obstacle becomes one (it is then not drivable), unless its depth puts it above
what can touch the chair. The network never makes anything drivable.

Inputs are made here, for training and the runtime alike: the frame resized to the model's input size
(image area-averaged or bilinear, depth nearest-neighbour), then :mod:`s2p2_edge.preprocess`'s tensors.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import threading
from collections import OrderedDict
from pathlib import Path

import cv2
import numpy as np

from ..weights import model_file
from ..engine import EngineConfig, InferenceEngine
from ..model_meta import SEG_CLASSES
from ..preprocess import depth_tensor, rgb_tensor

log = logging.getLogger(__name__)

#: The input size the shipped network is trained at: the processing frame (320x180 for a 16:9 camera),
#: its height rounded up to a multiple of 32.
INPUT_HEIGHT = 192
INPUT_WIDTH = 320
OBSTACLE = SEG_CLASSES.index("obstacle")
#: A pixel is the network's obstacle when its obstacle probability is at least this (a model's metadata
#: ``s2p2.obstacle_threshold`` overrides it).
DEFAULT_THRESHOLD = 0.5
#: Frames whose obstacles are kept for a second caller (see :meth:`SegNet.obstacles`).
RECENT_FRAMES = 4


def resize_inputs(image_bgr: np.ndarray, depth_m: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The image and depth at the network's size (depth nearest-neighbour: no depth is invented at edges)."""
    h, w = depth_m.shape
    if (h, w) != (height, width):
        shrink = width < w or height < h
        image_bgr = cv2.resize(image_bgr, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        depth_m = cv2.resize(depth_m, (width, height), interpolation=cv2.INTER_NEAREST)
    return image_bgr, depth_m


def net_inputs(
    image_bgr: np.ndarray, depth_m: np.ndarray, height: int = INPUT_HEIGHT, width: int = INPUT_WIDTH
) -> dict[str, np.ndarray]:
    """The network's feeds for one frame: {"rgb": (1, 3, H, W), "depth": (1, 1, H, W)} float32."""
    image, depth = resize_inputs(image_bgr, np.asarray(depth_m, dtype=np.float32), height, width)
    return {"rgb": rgb_tensor(image)[None], "depth": depth_tensor(depth)[None]}


def softmax(logits: np.ndarray) -> np.ndarray:
    """Class probabilities over axis 0 of (C, H, W) logits (float32)."""
    x = logits.astype(np.float32)
    x = x - x.max(axis=0, keepdims=True)
    np.exp(x, out=x)
    x /= x.sum(axis=0, keepdims=True)
    return x


class SegNet:
    """A loaded segmentation model: ``obstacle_probability(image, depth)`` at the frame's own size."""

    def __init__(self, path: str | Path, config: EngineConfig | None = None) -> None:
        self.engine = InferenceEngine(path, config, expected_kind="segnet")
        meta = self.engine.meta
        self.height, self.width = meta.input_height, meta.input_width
        try:
            self.threshold = float(meta.raw.get("obstacle_threshold", DEFAULT_THRESHOLD))
        except ValueError:
            self.threshold = DEFAULT_THRESHOLD
        if not 0.0 < self.threshold < 1.0:
            self.threshold = DEFAULT_THRESHOLD
        self._lock = threading.Lock()
        self._recent: OrderedDict[bytes, np.ndarray] = OrderedDict()

    def obstacle_probability(self, image_bgr: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """(H, W) float32 probability that each pixel is an obstacle, at the frame's size."""
        logits = self.engine.run(net_inputs(image_bgr, depth_m, self.height, self.width))[0]
        prob = softmax(logits)[OBSTACLE]
        broken = ~np.isfinite(prob)
        if broken.any():  # a model that breaks must not hide obstacles: where it did, everything is one
            log.error(
                "%s gave non-finite logits on %d pixels; they count as obstacles", self.engine.path, int(broken.sum())
            )
            prob[broken] = 1.0
        h, w = depth_m.shape
        if prob.shape != (h, w):
            prob = cv2.resize(prob, (w, h), interpolation=cv2.INTER_LINEAR)
        return prob

    def forget(self) -> None:
        """Drop the kept results (a benchmark timing the network itself)."""
        with self._lock:
            self._recent.clear()

    def obstacles(self, image_bgr: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """(H, W) bool: the pixels the network calls obstacles. The planner's costmap and the safety check
        segment the same frame; the second asks for what the first computed (the last few are kept, by the
        image's and depth's content), so the network runs once a frame."""
        h = hashlib.blake2b(digest_size=16)
        for a in (image_bgr, depth_m):
            a = np.ascontiguousarray(a)
            h.update(f"{a.dtype}{a.shape}".encode())
            h.update(a.data)
        key = h.digest()
        with self._lock:  # a second thread on the same frame waits for the first's result
            hit = self._recent.get(key)
            if hit is None:
                hit = self.obstacle_probability(image_bgr, depth_m) >= self.threshold
                hit.setflags(write=False)
                self._recent[key] = hit
                while len(self._recent) > RECENT_FRAMES:
                    self._recent.popitem(last=False)
            return hit


_lock = threading.Lock()


@functools.lru_cache(maxsize=4)
def _load(path: str, digest_key: tuple) -> SegNet:
    return SegNet(path)


def load_segnet(path: str | Path) -> SegNet:
    """The model at ``path``, loaded once per process (and again when the file changes); thread-safe."""
    p = Path(model_file(path))  # an embedded model's name, or a file
    try:
        stat = p.stat()
    except OSError:
        return SegNet(p)  # raises the engine's one-line ModelError
    with _lock:
        return _load(str(p.resolve()), (stat.st_mtime_ns, stat.st_size))
