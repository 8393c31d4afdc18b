"""The contract between the exporters (s2p2_edge_train, with torch) and the runtime (no torch): ONNX
input/output names and the metadata every S2P2 model carries.

Every key is prefixed ``s2p2.`` and stored in the ONNX model's ``metadata_props``:

================  ==========================================================================
format            this schema's version (``FORMAT``)
kind              ``e3rs`` or ``i3rs`` (path planners), ``segnet`` (the RGB-D obstacle segmentation)
inputs / outputs  JSON lists of tensor names, in order (a subset of :data:`INPUTS` / :data:`OUTPUTS`)
input_height/-width  the image size the model was trained at
channel_order     ``RGB``; rgb_mean / rgb_std JSON lists; depth_scale_m (see ``preprocess``)
nodes             25: path nodes (I3RS output rows; E3RS paths are resampled to it); planners only
classes           segnet only: JSON list of its output classes, in order (``SEG_CLASSES``)
frames            the frame conventions of the outputs, in words
precision         fp32, fp16 or int8
model_config      the model's configuration (JSON); config_hash: the training configuration's hash
package_version   s2p2-edge version that exported it; git_commit: the commit it was exported from
================  ==========================================================================
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from . import preprocess
from .errors import S2P2Error

FORMAT = "1"
PREFIX = "s2p2."
KINDS = ("e3rs", "i3rs", "segnet")
#: The kinds that plan a path (the others feed a planner).
PLANNER_KINDS = ("e3rs", "i3rs")
#: The segmentation network's output classes, in order: its labels mean what the frame labels mean.
SEG_CLASSES = ("other", "drivable", "obstacle")
#: Input tensor names and shapes (B is the dynamic batch axis).
INPUTS = {
    "e3rs": {"rgb": ("B", 3, "H", "W"), "goal_mask": ("B", 1, "H", "W")},
    "i3rs": {"rgb": ("B", 3, "H", "W"), "depth": ("B", 1, "H", "W"), "goal": ("B", 3)},
    "segnet": {"rgb": ("B", 3, "H", "W"), "depth": ("B", 1, "H", "W")},
}
#: The path nodes this runtime decodes (``decode.N_POINTS``): I3RS outputs this many rows, E3RS paths are
#: resampled to it.
NODES = 25
#: Output tensor names and shapes: E3RS gives two-class (not path / path) logits at the input
#: resolution, whose argmax is the path mask; I3RS gives NODES (x, y) nodes in metres.
OUTPUTS = {"e3rs": {"path_logits": ("B", 2, "H", "W")}, "i3rs": {"path_nodes": ("B", NODES, 2)},
           "segnet": {"seg_logits": ("B", len(SEG_CLASSES), "H", "W")}}
#: What each output means, for messages.
OUTPUT_MEANING = {"path_logits": "two-class path logits at the input resolution",
                  "path_nodes": f"{NODES} path nodes of (x, y) metres",
                  "seg_logits": f"{len(SEG_CLASSES)}-class ({', '.join(SEG_CLASSES)}) logits at the input resolution"}
#: Element types: the runtime feeds float32 inputs and decodes any floating-point output.
INPUT_TYPES = ("tensor(float)",)
OUTPUT_TYPES = ("tensor(float)", "tensor(float16)", "tensor(double)")
FRAMES = ("path_nodes: metres in the projected body frame (x forward, y left, origin on the ground below the "
          "robot); goal: (x, y, theta) in that frame; images: camera optical frame (x right, y down, z forward)")
PRECISIONS = ("fp32", "fp16", "int8")
REQUIRED = ("format", "kind", "inputs", "outputs", "input_height", "input_width", "channel_order", "rgb_mean",
            "rgb_std", "depth_scale_m", "precision")
#: What each kind needs besides.
KIND_REQUIRED = {"e3rs": ("nodes",), "i3rs": ("nodes",), "segnet": ("classes",)}


class ModelError(S2P2Error):
    """A model file the runtime cannot use: missing, corrupt, not an S2P2 model, or not what was asked for."""


@dataclass(frozen=True)
class ModelMeta:
    kind: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    input_height: int
    input_width: int
    nodes: int  # 0 for a segnet
    precision: str
    raw: dict

    @property
    def plans(self) -> bool:
        """Whether the model is a path planner (E3RS, I3RS), not a segmentation."""
        return self.kind in PLANNER_KINDS

    @property
    def output(self) -> str:
        return self.outputs[0]


def build_metadata(kind: str, inputs: list[str], outputs: list[str], input_height: int, input_width: int, *,
                   precision: str = "fp32", model_config: dict | None = None, config_hash: str = "",
                   package_version: str = "", git_commit: str = "", nodes: int = 25) -> dict[str, str]:
    """The ``metadata_props`` an exporter writes (all values strings)."""
    values = {
        "format": FORMAT, "kind": kind, "inputs": json.dumps(list(inputs)), "outputs": json.dumps(list(outputs)),
        "input_height": str(input_height), "input_width": str(input_width),
        "channel_order": preprocess.CHANNEL_ORDER, "rgb_mean": json.dumps(list(preprocess.RGB_MEAN)),
        "rgb_std": json.dumps(list(preprocess.RGB_STD)), "depth_scale_m": repr(preprocess.DEPTH_SCALE_M),
        "frames": FRAMES, "precision": precision,
        "model_config": json.dumps(model_config or {}, sort_keys=True), "config_hash": config_hash,
        "package_version": package_version, "git_commit": git_commit,
    }
    if kind in PLANNER_KINDS:
        values["nodes"] = str(nodes)
    else:
        values["classes"] = json.dumps(list(SEG_CLASSES))
    return {PREFIX + k: v for k, v in values.items()}


def parse_metadata(props: dict[str, str], source: str = "model") -> ModelMeta:
    """Validate an ONNX model's metadata against this runtime; raise ModelError with a one-line reason."""
    values = {k[len(PREFIX):]: v for k, v in props.items() if k.startswith(PREFIX)}
    if not values:
        raise ModelError(f"{source} is not an S2P2 model (it has no s2p2.* metadata; export it with s2p2-edge export)")
    missing = [k for k in REQUIRED if k not in values]
    if missing:
        raise ModelError(f"{source} lacks the metadata {', '.join(PREFIX + k for k in missing)}")
    if values["format"] != FORMAT:
        raise ModelError(f"{source} has metadata format {values['format']}; this runtime reads format {FORMAT}")
    kind = values["kind"]
    if kind not in KINDS:
        raise ModelError(f"{source} is of unknown kind '{kind}'")
    missing = [k for k in KIND_REQUIRED[kind] if k not in values]
    if missing:
        raise ModelError(f"{source} lacks the metadata {', '.join(PREFIX + k for k in missing)}")
    try:
        inputs, outputs = tuple(json.loads(values["inputs"])), tuple(json.loads(values["outputs"]))
        height, width = int(values["input_height"]), int(values["input_width"])
        nodes = int(values["nodes"]) if kind in PLANNER_KINDS else 0
        classes = json.loads(values["classes"]) if kind not in PLANNER_KINDS else None
        mean, std = json.loads(values["rgb_mean"]), json.loads(values["rgb_std"])
        depth_scale = float(values["depth_scale_m"])
    except (ValueError, TypeError) as err:
        raise ModelError(f"{source} has malformed metadata: {err}") from None
    unknown = [n for n in inputs if n not in INPUTS[kind]]
    if unknown or not inputs:
        raise ModelError(f"{source}: inputs {list(inputs)} are not those of an {kind} model ({list(INPUTS[kind])})")
    if list(outputs) != list(OUTPUTS[kind]):
        raise ModelError(f"{source}: outputs {list(outputs)}, expected {list(OUTPUTS[kind])}")
    if values["channel_order"] != preprocess.CHANNEL_ORDER or \
            [round(x, 6) for x in mean] != [round(x, 6) for x in preprocess.RGB_MEAN] or \
            [round(x, 6) for x in std] != [round(x, 6) for x in preprocess.RGB_STD] or \
            abs(depth_scale - preprocess.DEPTH_SCALE_M) > 1e-9:
        raise ModelError(f"{source} was trained with other preprocessing (channel order, normalisation or depth "
                         "scale) than this runtime applies")
    if height % 32 or width % 32 or height <= 0 or width <= 0:
        raise ModelError(f"{source} has input size {height}x{width}, not multiples of 32")
    if kind in PLANNER_KINDS and nodes != NODES:
        raise ModelError(f"{source} has {nodes} path nodes; this runtime decodes {NODES}")
    if kind not in PLANNER_KINDS and classes != list(SEG_CLASSES):
        raise ModelError(f"{source} segments into {classes}; this runtime reads {list(SEG_CLASSES)}")
    if values["precision"] not in PRECISIONS:
        raise ModelError(f"{source} has unknown precision '{values['precision']}'")
    return ModelMeta(kind=kind, inputs=inputs, outputs=outputs, input_height=height, input_width=width,
                     nodes=nodes, precision=values["precision"], raw=values)


# --------------------------------------------------------------------------- graph shapes


def expected_shape(meta: ModelMeta, name: str) -> tuple:
    """The shape input or output ``name`` must have for ``meta``'s kind and input size ('B': the batch axis)."""
    table = INPUTS[meta.kind] if name in INPUTS[meta.kind] else OUTPUTS[meta.kind]
    sizes = {"H": meta.input_height, "W": meta.input_width}
    return tuple(sizes.get(d, d) for d in table[name])


def shape_text(shape) -> str:
    """'(B, 25, 2)' for a graph shape; '?' for a dimension of unknown size."""
    return "(" + ", ".join("?" if d is None else str(d) for d in shape) + ")"


def shape_mismatch(shape, expected: tuple) -> tuple[bool, bool]:
    """Compare a graph's static ``shape`` (ints; strings or None for symbolic / unknown sizes) with ``expected``.

    Returns (mismatch, unresolved): ``mismatch`` when the rank differs, a fixed size differs, or the
    batch axis is fixed to more than 1 (the runtime feeds one frame); ``unresolved`` when a non-batch
    axis is symbolic or unknown, so only a run can tell (symbolic batch axes are expected).
    """
    shape = list(shape) if shape is not None else []
    if len(shape) != len(expected):
        return True, False
    unresolved = False
    for got, want in zip(shape, expected):
        fixed = isinstance(got, int) and not isinstance(got, bool)
        if want == "B":
            if fixed and got != 1:
                return True, False
        elif not fixed:
            unresolved = True
        elif got != want:
            return True, False
    return False, unresolved
