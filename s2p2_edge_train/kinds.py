"""The training side of each model kind: how to build it, call it on a batch and score it with its loss. The
runtime side (tensors, metadata, decoding, what the image-blind ablation replaces) is
:class:`s2p2_edge.model_meta.ModelKind`; a new kind registers one of each.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from torch import nn

from s2p2_edge.decode import mask_to_path
from s2p2_edge.geometry import Pose2D
from s2p2_edge.model_meta import model_kind
from s2p2_edge.ppg.metrics import Tally, score_path
from s2p2_edge.registry import Registry

from .diagnostics import BLIND_MASK_IOU, BLIND_NODE_DIFF_M
from .e3rs import E3RS
from .i3rs import I3RS, MODALITY_INPUTS
from .losses import e3rs_loss, i3rs_loss, i3rs_modes_loss


@dataclass(frozen=True)
class TrainKind:
    """``build(model_config) -> nn.Module`` (fresh weights); ``forward(model, batch)``: the raw output the
    exporter's graph gives (``batch`` maps input names to tensors; an input the configuration leaves out is
    absent); ``loss(output, batch, train_config) -> (total, terms)``, where ``output`` is ``forward``'s (or, for a
    model with several modes, what its ``all_modes`` call gives); ``graph_inputs(model_config)``: the names of
    the exported graph's inputs, in the runtime kind's order; ``blind(value)``: the warning when the image-blind
    ablation's measure (the runtime kind's ``ablation`` key) says the model ignores its image, else None;
    ``nodes(output, frame, goal)``: one sample's output (numpy, no batch axis) as (25, 2) nodes on the stored
    ``frame`` for scoring, or None when it does not decode; ``extras``: a factory of the kind's own evaluation
    scores (``add(output, frame, goal, truth, sample, tolerance_m)``, then ``result() -> dict``), or None;
    ``supports``: the configuration features it has (``modality``/``head``, ``visual_pool``, ``modes``, the
    ``clearance`` term, E3RS's ``obstacle`` term), refused for a kind without them; ``legacy``: the values a
    configuration of this kind written before a field existed had (``ModelConfig.from_dict``)."""

    name: str
    build: Callable[..., nn.Module]
    forward: Callable
    loss: Callable
    graph_inputs: Callable[..., list[str]]
    blind: Callable[[float], str | None]
    nodes: Callable
    extras: Callable | None = None
    supports: frozenset = frozenset()
    legacy: dict = field(default_factory=dict)


def _build_e3rs(config) -> nn.Module:
    return E3RS(depth=config.depth, width=config.width)


def _build_i3rs(config) -> nn.Module:
    return I3RS(
        depth=config.depth,
        width=config.width,
        modality=config.modality,
        head=config.head,
        hidden=config.hidden,
        coord_dim=config.coord_dim,
        nodes=config.nodes,
        visual_relu=config.visual_relu,
        coord_relu=config.coord_relu,
        visual_pool=config.visual_pool,
        image_size=(config.input_height, config.input_width),
        modes=config.modes,
    )


def _e3rs_loss(out, batch: dict, cfg):
    return e3rs_loss(
        out,
        batch["path_label"],
        batch["inv_depth"],
        batch["valid"],
        lambda_er=cfg.lambda_er,
        obstacle=batch.get("obstacle"),
        lambda_eo=cfg.lambda_eo,
    )


def _i3rs_loss(out, batch: dict, cfg):
    if isinstance(out, tuple):  # every mode and the scores
        modes, scores = out
        return i3rs_modes_loss(
            modes, scores, batch["nodes"], batch["inv_depth"], batch["valid"], batch["P"], lambda_ir=cfg.lambda_ir
        )
    clearance = None
    if cfg.lambda_ic > 0:
        clearance = {
            "clearance": batch["clearance"],
            "grid": batch["grid"],
            "weight": cfg.lambda_ic,
            "margin_m": cfg.clearance_margin_m,
        }
    return i3rs_loss(
        out,
        batch["nodes"],
        batch["inv_depth"],
        batch["valid"],
        batch["P"],
        lambda_ir=cfg.lambda_ir,
        clearance=clearance,
    )


def _i3rs_forward(model, batch: dict):
    """The I3RS on a batch: RGB (if its modality takes it) and its other image input (depth or geometry, every
    one the runtime kind lists is in ``image_inputs``) as ``forward``'s ``depth``."""
    names = MODALITY_INPUTS[getattr(model, "module", model).modality]  # under DistributedDataParallel: its module
    other = next((n for n in names if n != "rgb"), None)
    return model(batch.get("rgb") if "rgb" in names else None, batch.get(other) if other else None, batch["goal"])


#: The kinds training knows, by name (each also a runtime kind: s2p2_edge.model_meta.MODEL_KINDS).
TRAIN_KINDS: Registry[TrainKind] = Registry("trainable model kind", TrainKind, lambda k: k.name)


def _inputs(kind: str, drop: Callable = lambda config: ()) -> Callable[..., list[str]]:
    def names(config) -> list[str]:
        return [n for n in model_kind(kind).inputs if n not in drop(config)]

    return names


def _mask_blind(iou: float) -> str | None:
    if iou >= BLIND_MASK_IOU:
        return f"image-blind: the mask with the mean RGB overlaps the real one at IoU {iou:.2f} (>= {BLIND_MASK_IOU})"
    return None


def _nodes_blind(moved_m: float) -> str | None:
    if moved_m < BLIND_NODE_DIFF_M:
        return (
            f"image-blind: replacing RGB and depth by the dataset mean moves the nodes by only {moved_m:.3f} m "
            f"(< {BLIND_NODE_DIFF_M} m)"
        )
    return None


def _mask_nodes(output, frame, goal):
    """E3RS: the path mask rebuilt into nodes with the stored frame's depth, by the runtime's own decoding."""
    path = model_kind("e3rs").decode(output, frame, frame.extrinsics, Pose2D(*goal))
    return path.nodes if path.ok else None


class _MaskScores:
    """E3RS's own scores: the mask's IoU with the label (planned samples), and the decoder alone on a mask
    covering the whole image (how much of E3RS's success the depth-based reconstruction brings by itself)."""

    def __init__(self) -> None:
        self.iou_sum, self.iou_n, self.decoder_only = 0.0, 0, Tally()

    def add(self, output, frame, goal, truth, sample: dict, tolerance_m: float) -> None:
        mask = output.argmax(0).astype(bool)
        alone = mask_to_path(np.ones_like(mask), frame.depth, frame.intrinsics, frame.extrinsics, Pose2D(*goal))
        self.decoder_only.add(score_path(alone.nodes, goal, truth, tolerance_m) if alone.ok else None)
        if bool(sample["planned"]):
            target = sample["path_label"].numpy().astype(bool)
            self.iou_sum += (mask & target).sum() / max((mask | target).sum(), 1)
            self.iou_n += 1

    def result(self) -> dict:
        return {
            "mask_iou": self.iou_sum / self.iou_n if self.iou_n else float("nan"),
            "decoder_only_sr": self.decoder_only.success_rate,
            "decoder_only_tc": self.decoder_only.mean_turning_cost,
        }


TRAIN_KINDS.register(
    TrainKind(
        "e3rs",
        _build_e3rs,
        lambda model, b: model(b["rgb"], b["goal_mask"]),
        _e3rs_loss,
        _inputs("e3rs"),
        _mask_blind,
        _mask_nodes,
        _MaskScores,
        supports=frozenset({"obstacle"}),
    )
)
TRAIN_KINDS.register(
    TrainKind(
        "i3rs",
        _build_i3rs,
        _i3rs_forward,
        _i3rs_loss,
        _inputs("i3rs", lambda config: set(model_kind("i3rs").image_inputs) - set(MODALITY_INPUTS[config.modality])),
        _nodes_blind,
        lambda output, frame, goal: output.astype(np.float64),
        supports=frozenset({"modality", "visual_pool", "modes", "clearance"}),
        # written before these fields: the original layout
        legacy={"visual_relu": True, "coord_relu": True},
    )
)


def train_kind(name: str) -> TrainKind:
    kind = TRAIN_KINDS.get(name)
    if kind is None:
        raise ValueError(f"kind must be one of {TRAIN_KINDS.names()}, got {name!r}")
    return kind
