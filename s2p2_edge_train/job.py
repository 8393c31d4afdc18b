"""``s2p2-edge train``'s job: the values of :data:`s2p2_edge.train_options.TRAIN_OPTIONS` as a
:class:`~s2p2_edge_train.train.TrainConfig` (the network's shape from the dataset, the ``init`` checkpoint and
the options), checked, then trained."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable, Mapping

from s2p2_edge.errors import UsageError
from s2p2_edge.ppg import dataset as ds

from . import checkpoint_file
from .config import ModelConfig
from .train import WIDENING_MODALITIES, TrainConfig, load_checkpoint, train

#: The network's shape without --init, where the options leave it open.
DEFAULT_SHAPE = {"depth": 18, "width": 0.25, "modality": "rgbd", "head": "many_to_many"}
#: Shape fields a fine-tune may set apart from its checkpoint: the layers they shape start new.
RESHAPING = ("visual_pool", "modes")


def _init_shape(kind: str, init: str, report: Callable[[str], None]) -> dict:
    """The network shape of checkpoint ``init``, which must be of ``kind``."""
    try:
        _, init_cfg, _ = load_checkpoint(init)
    except ValueError as err:
        raise UsageError(f"--init: {err}") from None
    m = init_cfg.model
    if m.kind != kind:
        raise UsageError(f"--init {init} is an {m.kind.upper()} checkpoint, not {kind.upper()}")
    report(
        f"fine-tuning from {init}: {m.kind} depth {m.depth} width {m.width} {m.modality} {m.head}, "
        f"trained {m.input_height}x{m.input_width}"
    )
    fields = ("depth", "width", "modality", "head", "visual_relu", "coord_relu", "hidden", "coord_dim", "nodes")
    return {name: getattr(m, name) for name in (*fields, *RESHAPING)}


def train_config(values: Mapping[str, Any], report: Callable[[str], None] = lambda line: None) -> TrainConfig:
    """The :class:`TrainConfig` of ``values``; a one-line UsageError for what train refuses (no dataset, nothing to
    resume, an --init of another kind or shape, a configuration the model or the trainer refuses)."""
    dataset, out, kind = Path(values["dataset"]), Path(values["out"]), values["model"]
    init = checkpoint_file(values["init"]) if values.get("init") else None  # a shipped checkpoint by name
    if not (dataset / "manifest.json").is_file():
        raise UsageError(f"{dataset} is not a PPG dataset (no manifest.json); make one with s2p2-edge ppg")
    if values["resume"] and not (out / "last.pt").is_file():
        raise UsageError(f"nothing to resume: {out} has no last.pt")
    manifest_cfg = json.loads((dataset / "manifest.json").read_text())["config"]
    shape: dict[str, Any] = {**DEFAULT_SHAPE, "visual_relu": bool(values["visual_relu"])}
    if init:
        shape = _init_shape(kind, init, report)
    asked = {k: values[k] for k in DEFAULT_SHAPE if values.get(k) is not None}
    if init and values["visual_relu"] and not shape["visual_relu"]:
        asked["visual_relu"] = True
    if init and (shape["modality"], asked.get("modality")) in WIDENING_MODALITIES:
        shape["modality"] = asked["modality"]
    if init and any(shape[k] != v for k, v in asked.items()):
        raise UsageError(
            f"--init {init} is a {shape} network; leave out the flags that differ from it (asked: {asked})"
        )
    shape.update(asked)
    shape.update({name: values[name] for name in RESHAPING if values.get(name) is not None})
    try:
        model = ModelConfig(kind=kind, input_height=manifest_cfg["height"], input_width=manifest_cfg["width"], **shape)
        return TrainConfig(
            model=model,
            dataset=str(dataset),
            out=str(out),
            epochs=values["epochs"],
            batch_size=values["batch_size"],
            lr=values["lr"],
            momentum=values["momentum"],
            workers=values["workers"],
            seed=values["seed"],
            lambda_er=values["lambda_er"],
            lambda_ir=values["lambda_ir"],
            lambda_ic=values["lambda_ic"],
            clearance_margin_m=values["clearance_margin"],
            lambda_eo=values["lambda_eo"],
            val_samples=values["val_samples"],
            max_steps_per_epoch=values.get("max_steps_per_epoch"),
            device=values["device"],
            threads=values.get("threads"),
            optimizer=values["optimizer"],
            weight_decay=values["weight_decay"],
            warmup_steps=values["warmup_steps"],
            grad_clip=values.get("grad_clip"),
            detour_weight=values["detour_weight"],
            detour_threshold_m=values["detour_threshold"],
            lr_schedule=values["lr_schedule"],
            init=init,
        )
    except ValueError as err:
        raise UsageError(str(err)) from None


def run_training(values: Mapping[str, Any], report: Callable[[str], None]) -> None:
    """Train as ``values`` say (resuming with ``resume``); ``report`` gets the dataset's mix and each epoch's
    line (on the first process only under torchrun)."""
    cfg = train_config(values, report)
    if os.environ.get("RANK", "0") == "0":
        report(ds.format_mix(ds.path_mix(Path(cfg.dataset), "train", threshold_m=cfg.detour_threshold_m)))
    try:
        train(cfg, resume=values["resume"], report=report)
    except ValueError as err:
        raise UsageError(str(err)) from None
