"""Training instruments: dead units and gradient norms per block, and the image-blind ablation.

They exist because the first embedded I3RS trained to a model whose visual vector was zero on
every frame (docs/training.md, "What went wrong with the first embedded models"), and nothing in
its metrics said so.

* **Blocks.** :func:`activation_blocks` names the modules whose units can die: the stem and
  layer1..layer4 of each encoder stream (``rgb.*``, ``depth.*`` or ``goal.*`` by what the stream
  sees), I3RS's ``visual`` vector (a ReLU's output only with ``visual_relu``) and its coordinate
  encoders, E3RS's decoder stages. A **unit** is an output channel (dimension 1).
  :func:`gradient_blocks` adds the blocks without a ReLU (the LSTM, the position decoder, E3RS's
  last decoder stage).
* **Dead units** (:class:`ActivationProbe`): a unit is dead when its activation is exactly zero at
  every position of every probed sample (eval mode, as deployed). A dead unit passes no gradient
  back through its ReLU, so it stays dead.
* **Gradient norms** (:class:`GradientMeter`): the L2 norm of each block's parameter gradients,
  averaged over the steps of an epoch.
* **Image-blind ablation** (:func:`blind_batch`): the same model with its image inputs (E3RS: RGB;
  I3RS: RGB and depth) replaced by the per-pixel mean of the training split (:func:`mean_images`).
  ``s2p2_edge_train.evaluate.evaluate`` scores it beside the model.
* :func:`verdict` turns these into warnings: a visual block with more than half its units dead, or
  outputs that barely move when the image is taken away.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import cast

import torch
from torch import nn

from s2p2_edge.model_meta import model_kind

#: A block with more than this fraction of its units dead is reported dead (issue 13's bound).
DEAD_FRACTION_WARN = 0.5
#: I3RS is called image-blind when its nodes move less than this (metres, mean over nodes and
#: samples) when RGB and depth are replaced by the dataset mean.
BLIND_NODE_DIFF_M = 0.05
#: E3RS is called image-blind when its mask with the mean RGB overlaps the real one by at least this IoU.
BLIND_MASK_IOU = 0.95


def stream_blocks(prefix: str, encoder) -> list[tuple[str, nn.Module]]:
    """The stages of one ResNet encoder stream, named ``prefix.stage``."""
    return [(f"{prefix}.{name}", getattr(encoder, name)) for name in ("stem", "layer1", "layer2", "layer3", "layer4")]


def activation_blocks(model) -> "OrderedDict[str, nn.Module]":
    """name -> module whose output is a ReLU's (its dead units are counted): the model's own
    ``activation_blocks()`` (each kind's network says which of its parts end in a ReLU)."""
    return model.activation_blocks()


def gradient_blocks(model) -> "OrderedDict[str, nn.Module]":
    """name -> module whose parameter-gradient norm is tracked (every trainable part, once): the model's own
    ``gradient_blocks()``."""
    return model.gradient_blocks()


def visual_block_names(model) -> list[str]:
    """The blocks that carry the image (the model's ``visual_block_names()``): their dead units make a run's
    visual features dead."""
    return model.visual_block_names()


class ActivationProbe:
    """Per-unit max |activation| of each block over every forward pass while active.

    ``with ActivationProbe(blocks) as probe: model(...)``, then ``probe.dead_fraction()``.
    """

    def __init__(self, blocks: dict[str, nn.Module]) -> None:
        self.blocks = blocks
        self.peak: dict[str, torch.Tensor] = {}
        self._handles: list = []

    def _hook(self, name: str):
        def hook(module, inputs, output):
            out = output.detach()
            dims = [d for d in range(out.dim()) if d != 1]
            peak = out.abs().amax(dim=dims).float().cpu()
            self.peak[name] = peak if name not in self.peak else torch.maximum(self.peak[name], peak)

        return hook

    def __enter__(self) -> "ActivationProbe":
        self._handles = [m.register_forward_hook(self._hook(n)) for n, m in self.blocks.items()]
        return self

    def __exit__(self, *exc) -> None:
        for h in self._handles:
            h.remove()
        self._handles = []

    def dead_fraction(self) -> dict[str, float]:
        """name -> fraction of its units that were zero on every probed sample (blocks not run are left out)."""
        return {n: float((p == 0).float().mean()) for n, p in self.peak.items()}


class GradientMeter:
    """Mean over steps of each block's parameter-gradient L2 norm; call :meth:`step` after ``backward``."""

    def __init__(self, blocks: dict[str, nn.Module]) -> None:
        self.params = {n: [p for p in m.parameters() if p.requires_grad] for n, m in blocks.items()}
        self.reset()

    def reset(self) -> None:
        self.sums = {n: 0.0 for n in self.params}
        self.steps = 0

    @torch.no_grad()
    def step(self) -> None:
        norms = {}
        for name, params in self.params.items():
            grads = [p.grad for p in params if p.grad is not None]
            norms[name] = (
                torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
                if grads
                else torch.zeros(())
            )
        for name, value in norms.items():
            self.sums[name] += float(value)
        self.steps += 1

    def means(self) -> dict[str, float]:
        return {n: s / max(self.steps, 1) for n, s in self.sums.items()}


def mean_images(dataset, kind: str, max_frames: int = 128) -> dict[str, torch.Tensor]:
    """Per-pixel mean of the image inputs over up to ``max_frames`` distinct frames of ``dataset``.

    Returns {"rgb": (3, H, W)} for E3RS, plus "depth": (1, H, W) for I3RS, in the network's
    (normalised) input units.
    """
    names = model_kind(kind).image_inputs
    frames = list(OrderedDict.fromkeys(index for index, _ in dataset.items))
    if not frames:
        raise ValueError("no frames to average for the image-blind ablation")
    step = max(1, len(frames) // max_frames)
    picked = frames[::step][:max_frames]
    sums: dict[str, torch.Tensor] = {}
    for index in picked:
        tensors = dataset.frame_tensors(index)
        for name in names:
            sums[name] = sums.get(name, 0.0) + tensors[name].double()
    return {name: (s / len(picked)).float() for name, s in sums.items()}


def blind_batch(batch: dict, mean: dict[str, torch.Tensor]) -> dict:
    """``batch`` with each image input in ``mean`` replaced by that mean image (same device and dtype)."""
    out = dict(batch)
    for name, image in mean.items():
        x = batch[name]
        out[name] = image.to(device=x.device, dtype=x.dtype).unsqueeze(0).expand_as(x).contiguous()
    return out


def verdict(kind: str, dead: dict[str, float], val: dict, visual_blocks: list[str]) -> dict:
    """Flags and warning lines from an epoch's dead fractions and validation (with the blind ablation).

    Returns {"visual_dead": bool, "image_blind": bool, "warnings": [str, ...]}.
    """
    warnings = []
    dead_visual = {n: f for n, f in dead.items() if n in visual_blocks and f > DEAD_FRACTION_WARN}
    if dead_visual:
        worst = ", ".join(f"{n} {100 * f:.0f}%" for n, f in dead_visual.items())
        warnings.append(f"visual features dead: {worst} of units are zero on every validation sample")
    from .kinds import train_kind

    blind = False
    # a ModelKind that plans is assumed to set ablation (not enforced: one without fails here, as before)
    key = model_kind(kind).ablation[0]  # type: ignore[index]
    if key in val:
        said = train_kind(kind).blind(val[key])
        blind = said is not None
        if blind:
            warnings.append(cast(str, said))  # blind: said is not None
    other = {n: f for n, f in dead.items() if n not in visual_blocks and f > DEAD_FRACTION_WARN}
    if other:
        warnings.append("blocks with most units dead: " + ", ".join(f"{n} {100 * f:.0f}%" for n, f in other.items()))
    return {"visual_dead": bool(dead_visual), "image_blind": bool(blind), "warnings": warnings}
