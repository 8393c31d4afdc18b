"""From a frame to the networks' input tensors: the one definition training and the runtime share.

Numbers here are written into every exported ONNX model's metadata and checked by the runtime.

* ``rgb``: (3, H, W) float32, **RGB** channel order (frames are BGR; converted here), scaled to
  [0, 1], then normalised with :data:`RGB_MEAN` and :data:`RGB_STD`.
* ``depth``: (1, H, W) float32 metres divided by :data:`DEPTH_SCALE_M` and clipped to [0, 1];
  0 means no measurement.
* ``geometry``: (3, H, W) float32, what the depth says about the scene's shape through the mounted camera:
  the ``depth`` channel above; the height of each pixel's point above the ground plane (body z, metres,
  clipped to :data:`GEOMETRY_HEIGHT_M`); and 1 where the depth is a measurement, else 0 (the other two
  channels are 0 there). Unlike raw depth it reads the same on any mount: an obstacle is where the height
  is above 0, whatever the camera's height and pitch (an HHA-like encoding, Gupta et al. 2014).
* ``goal_mask``: (1, H, W) float32 0/1, the binary goal label L_G drawn by PPG's own code.
* ``goal``: (3,) float32 (x, y, theta) in metres and radians in the projected body frame.
"""

from __future__ import annotations

import json

import cv2
import numpy as np

from .geometry import Extrinsics, Intrinsics, height_above_ground, valid_depth

INPUT_HEIGHT = 224
INPUT_WIDTH = 320
CHANNEL_ORDER = "RGB"
RGB_MEAN = (0.485, 0.456, 0.406)
RGB_STD = (0.229, 0.224, 0.225)
DEPTH_SCALE_M = 10.0
#: The range the ``geometry`` input's height channel is clipped to, metres (below: holes and noise; above: the
#: obstacle height Algorithm 1 keeps).
GEOMETRY_HEIGHT_M = (-1.0, 2.0)


def rgb_tensor(image_bgr: np.ndarray) -> np.ndarray:
    """(H, W, 3) BGR uint8 -> (3, H, W) float32 normalised RGB."""
    rgb = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2RGB).astype(np.float32) * np.float32(1.0 / 255.0)
    rgb -= np.asarray(RGB_MEAN, dtype=np.float32)
    rgb /= np.asarray(RGB_STD, dtype=np.float32)
    return np.ascontiguousarray(rgb.transpose(2, 0, 1))


def depth_tensor(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) metres -> (1, H, W) float32 in [0, 1] (0 = no measurement)."""
    d = np.where(valid_depth(depth_m), depth_m, 0.0).astype(np.float32)
    return np.clip(d / np.float32(DEPTH_SCALE_M), 0.0, 1.0)[None]


def geometry_tensor(depth_m: np.ndarray, intrinsics: Intrinsics, mount: Extrinsics) -> np.ndarray:
    """(H, W) metres -> (3, H, W) float32: scaled depth, height above the ground (metres), validity (module doc)."""
    low, high = GEOMETRY_HEIGHT_M  # the range holds 0, which the height is where the depth is no measurement
    height = np.clip(height_above_ground(depth_m, intrinsics, mount), low, high)
    return np.concatenate([depth_tensor(depth_m), height[None], valid_depth(depth_m)[None].astype(np.float32)])


#: The image inputs, by tensor name: ``(frame at the model's input size, camera mount) -> (C, H, W)`` float32.
IMAGE_TENSORS = {
    "rgb": lambda frame, mount: rgb_tensor(frame.image),
    "depth": lambda frame, mount: depth_tensor(frame.depth),
    "geometry": lambda frame, mount: geometry_tensor(frame.depth, frame.intrinsics, mount),
}


def image_tensors(names, frame, mount: Extrinsics) -> dict[str, np.ndarray]:
    """The image inputs among ``names`` (others are skipped) for ``frame`` (at the model's input size)."""
    return {n: IMAGE_TENSORS[n](frame, mount) for n in names if n in IMAGE_TENSORS}


def inverse_depth(depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(1, H, W) inverse depth (1/m, 0 where invalid) and its validity mask, for the plane losses."""
    valid = valid_depth(depth_m)
    inv = np.zeros(depth_m.shape, dtype=np.float32)
    inv[valid] = 1.0 / depth_m[valid]
    return inv[None], valid[None]


def metadata() -> dict:
    """The preprocessing constants, as written into ONNX metadata."""
    return {
        "input_height": INPUT_HEIGHT,
        "input_width": INPUT_WIDTH,
        "channel_order": CHANNEL_ORDER,
        "rgb_mean": list(RGB_MEAN),
        "rgb_std": list(RGB_STD),
        "depth_scale_m": DEPTH_SCALE_M,
    }


def geometry_metadata() -> str:
    """The ``geometry`` input's constants as written into the metadata of a model that takes it."""
    return json.dumps(list(GEOMETRY_HEIGHT_M))
