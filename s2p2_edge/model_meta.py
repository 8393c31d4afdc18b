"""The contract between the exporters (s2p2_edge_train, with torch) and the runtime (no torch): ONNX
input/output names and the metadata every S2P2 model carries.

Every key is prefixed ``s2p2.`` and stored in the ONNX model's ``metadata_props``:

================  ==========================================================================
format            this schema's version (``FORMAT``)
kind              a registered :class:`ModelKind`: ``e3rs`` or ``i3rs`` (path planners), ``segnet`` (the RGB-D
                  obstacle segmentation)
inputs / outputs  JSON lists of tensor names, in order (a subset of the kind's, :data:`MODEL_KINDS`)
input_height/-width  the image size the model was trained at
channel_order     ``RGB``; rgb_mean / rgb_std JSON lists; depth_scale_m (see ``preprocess``)
geometry_height_m  models with a ``geometry`` input only: the height channel's clipping range (JSON list)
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
from typing import Callable

from . import preprocess
from .errors import S2P2Error
from .registry import Registry

FORMAT = "1"
PREFIX = "s2p2."
#: The segmentation network's output classes, in order: its labels mean what the frame labels mean.
SEG_CLASSES = ("other", "drivable", "obstacle")
#: The path nodes this runtime decodes (``decode.N_POINTS``): I3RS outputs this many rows, E3RS paths are
#: resampled to it.
NODES = 25


@dataclass(frozen=True)
class ModelKind:
    """One kind of model, as the runtime knows it: its tensors (names and shapes, B the dynamic batch axis),
    the metadata it carries besides :data:`REQUIRED`, whether it plans, what the image-blind ablation replaces
    by the dataset mean, and for a planner how its output becomes a path. A new kind registers one of these
    (:data:`MODEL_KINDS`) and its training-side counterpart (``s2p2_edge_train.kinds``).

    ``decode(output, small, mount, goal) -> DecodedPath``: one sample's output (without the batch axis) on
    the frame resized to the model's input (``small``); ``depth_checked``: the decoded nodes are checked against
    the frame's depth (they are not derived from it); ``ablation``: (the result key, ``(output, blind_output) ->
    (numerator, denominator)`` summed over samples, the value when the denominator stays 0) saying how far the
    image-blind output is from the real one.
    """

    name: str
    inputs: dict
    outputs: dict
    output_meaning: dict
    plans: bool
    extra_metadata: tuple[str, ...] = ()
    image_inputs: tuple[str, ...] = ()
    decode: Callable | None = None
    depth_checked: bool = False
    ablation: tuple[str, Callable, float] | None = None


def _mask_overlap(out, blind):
    a, b = out.argmax(0).astype(bool), blind.argmax(0).astype(bool)
    return float((a & b).sum()), float((a | b).sum())


def _node_distance(out, blind):
    import numpy as np

    return float(np.linalg.norm(out - blind, axis=-1).mean()), 1.0


def _decode_mask(output, small, mount, goal):
    from .decode import mask_to_path

    return mask_to_path(output.argmax(0).astype(bool), small.depth, small.intrinsics, mount, goal)


def _decode_nodes(output, small, mount, goal):
    from .decode import nodes_to_path

    return nodes_to_path(output)


#: The kinds of model this runtime loads, by name (the ``s2p2.kind`` metadata).
MODEL_KINDS: Registry[ModelKind] = Registry("model kind", ModelKind, lambda k: k.name)
MODEL_KINDS.register(
    ModelKind(
        "e3rs",
        inputs={"rgb": ("B", 3, "H", "W"), "goal_mask": ("B", 1, "H", "W")},
        outputs={"path_logits": ("B", 2, "H", "W")},
        # two-class (not path / path) logits at the input resolution, whose argmax is the path mask
        output_meaning={"path_logits": "two-class path logits at the input resolution"},
        plans=True,
        extra_metadata=("nodes",),
        image_inputs=("rgb",),
        decode=_decode_mask,
        ablation=("blind_mask_iou", _mask_overlap, 1.0),
    )
)
MODEL_KINDS.register(
    ModelKind(
        "i3rs",
        inputs={
            "rgb": ("B", 3, "H", "W"),
            "depth": ("B", 1, "H", "W"),
            "geometry": ("B", 3, "H", "W"),
            "goal": ("B", 3),
        },
        outputs={"path_nodes": ("B", NODES, 2)},
        output_meaning={"path_nodes": f"{NODES} path nodes of (x, y) metres"},
        plans=True,
        extra_metadata=("nodes",),
        image_inputs=("rgb", "depth", "geometry"),
        decode=_decode_nodes,
        depth_checked=True,
        ablation=("blind_node_diff_m", _node_distance, float("nan")),
    )
)
MODEL_KINDS.register(
    ModelKind(
        "segnet",
        inputs={"rgb": ("B", 3, "H", "W"), "depth": ("B", 1, "H", "W")},
        outputs={"seg_logits": ("B", len(SEG_CLASSES), "H", "W")},
        output_meaning={
            "seg_logits": f"{len(SEG_CLASSES)}-class ({', '.join(SEG_CLASSES)}) logits at the input resolution"
        },
        plans=False,
        extra_metadata=("classes",),
    )
)


def model_kind(name: str) -> ModelKind:
    """The registered kind ``name``; a ModelError for one this runtime does not know."""
    kind = MODEL_KINDS.get(name)
    if kind is None:
        raise ModelError(f"unknown model kind '{name}'; this runtime knows {', '.join(MODEL_KINDS.names())}")
    return kind


#: Element types: the runtime feeds float32 inputs and decodes any floating-point output.
INPUT_TYPES = ("tensor(float)",)
OUTPUT_TYPES = ("tensor(float)", "tensor(float16)", "tensor(double)")
FRAMES = (
    "path_nodes: metres in the projected body frame (x forward, y left, origin on the ground below the "
    "robot); goal: (x, y, theta) in that frame; images: camera optical frame (x right, y down, z forward)"
)
PRECISIONS = ("fp32", "fp16", "int8")
REQUIRED = (
    "format",
    "kind",
    "inputs",
    "outputs",
    "input_height",
    "input_width",
    "channel_order",
    "rgb_mean",
    "rgb_std",
    "depth_scale_m",
    "precision",
)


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
    def spec(self) -> ModelKind:
        """Its kind's :class:`ModelKind`."""
        return model_kind(self.kind)

    @property
    def plans(self) -> bool:
        """Whether the model is a path planner (E3RS, I3RS), not a segmentation."""
        return self.spec.plans

    @property
    def output(self) -> str:
        return self.outputs[0]


def build_metadata(
    kind: str,
    inputs: list[str],
    outputs: list[str],
    input_height: int,
    input_width: int,
    *,
    precision: str = "fp32",
    model_config: dict | None = None,
    config_hash: str = "",
    package_version: str = "",
    git_commit: str = "",
    nodes: int = 25,
) -> dict[str, str]:
    """The ``metadata_props`` an exporter writes (all values strings)."""
    values = {
        "format": FORMAT,
        "kind": kind,
        "inputs": json.dumps(list(inputs)),
        "outputs": json.dumps(list(outputs)),
        "input_height": str(input_height),
        "input_width": str(input_width),
        "channel_order": preprocess.CHANNEL_ORDER,
        "rgb_mean": json.dumps(list(preprocess.RGB_MEAN)),
        "rgb_std": json.dumps(list(preprocess.RGB_STD)),
        "depth_scale_m": repr(preprocess.DEPTH_SCALE_M),
        "frames": FRAMES,
        "precision": precision,
        "model_config": json.dumps(model_config or {}, sort_keys=True),
        "config_hash": config_hash,
        "package_version": package_version,
        "git_commit": git_commit,
    }
    extra = {"nodes": str(nodes), "classes": json.dumps(list(SEG_CLASSES))}
    values.update({key: extra[key] for key in model_kind(kind).extra_metadata})
    if "geometry" in inputs:
        values["geometry_height_m"] = preprocess.geometry_metadata()
    return {PREFIX + k: v for k, v in values.items()}


def parse_metadata(props: dict[str, str], source: str = "model") -> ModelMeta:
    """Validate an ONNX model's metadata against this runtime; raise ModelError with a one-line reason."""
    values = {k[len(PREFIX) :]: v for k, v in props.items() if k.startswith(PREFIX)}
    if not values:
        raise ModelError(f"{source} is not an S2P2 model (it has no s2p2.* metadata; export it with s2p2-edge export)")
    missing = [k for k in REQUIRED if k not in values]
    if missing:
        raise ModelError(f"{source} lacks the metadata {', '.join(PREFIX + k for k in missing)}")
    if values["format"] != FORMAT:
        raise ModelError(f"{source} has metadata format {values['format']}; this runtime reads format {FORMAT}")
    kind = values["kind"]
    spec = MODEL_KINDS.get(kind)
    if spec is None:
        raise ModelError(f"{source} is of unknown kind '{kind}'")
    missing = [k for k in spec.extra_metadata if k not in values]
    if missing:
        raise ModelError(f"{source} lacks the metadata {', '.join(PREFIX + k for k in missing)}")
    try:
        inputs, outputs = tuple(json.loads(values["inputs"])), tuple(json.loads(values["outputs"]))
        height, width = int(values["input_height"]), int(values["input_width"])
        nodes = int(values["nodes"]) if "nodes" in spec.extra_metadata else 0
        classes = json.loads(values["classes"]) if "classes" in spec.extra_metadata else None
        mean, std = json.loads(values["rgb_mean"]), json.loads(values["rgb_std"])
        depth_scale = float(values["depth_scale_m"])
    except (ValueError, TypeError) as err:
        raise ModelError(f"{source} has malformed metadata: {err}") from None
    unknown = [n for n in inputs if n not in spec.inputs]
    if unknown or not inputs:
        raise ModelError(f"{source}: inputs {list(inputs)} are not those of an {kind} model ({list(spec.inputs)})")
    if list(outputs) != list(spec.outputs):
        raise ModelError(f"{source}: outputs {list(outputs)}, expected {list(spec.outputs)}")
    if (
        values["channel_order"] != preprocess.CHANNEL_ORDER
        or [round(x, 6) for x in mean] != [round(x, 6) for x in preprocess.RGB_MEAN]
        or [round(x, 6) for x in std] != [round(x, 6) for x in preprocess.RGB_STD]
        or abs(depth_scale - preprocess.DEPTH_SCALE_M) > 1e-9
    ):
        raise ModelError(
            f"{source} was trained with other preprocessing (channel order, normalisation or depth "
            "scale) than this runtime applies"
        )
    if "geometry" in inputs and values.get("geometry_height_m") != preprocess.geometry_metadata():
        raise ModelError(
            f"{source} takes a geometry input made with other constants (s2p2.geometry_height_m "
            f"{values.get('geometry_height_m')}, this runtime: {preprocess.geometry_metadata()})"
        )
    if height % 32 or width % 32 or height <= 0 or width <= 0:
        raise ModelError(f"{source} has input size {height}x{width}, not multiples of 32")
    if "nodes" in spec.extra_metadata and nodes != NODES:
        raise ModelError(f"{source} has {nodes} path nodes; this runtime decodes {NODES}")
    if "classes" in spec.extra_metadata and classes != list(SEG_CLASSES):
        raise ModelError(f"{source} segments into {classes}; this runtime reads {list(SEG_CLASSES)}")
    if values["precision"] not in PRECISIONS:
        raise ModelError(f"{source} has unknown precision '{values['precision']}'")
    return ModelMeta(
        kind=kind,
        inputs=inputs,
        outputs=outputs,
        input_height=height,
        input_width=width,
        nodes=nodes,
        precision=values["precision"],
        raw=values,
    )


# --------------------------------------------------------------------------- graph shapes


def expected_shape(meta: ModelMeta, name: str) -> tuple:
    """The shape input or output ``name`` must have for ``meta``'s kind and input size ('B': the batch axis)."""
    spec = meta.spec
    table = spec.inputs if name in spec.inputs else spec.outputs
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
