"""SR and TC of a trained E3RS/I3RS next to the PPG planner that labelled its data (Table II layout)."""

from __future__ import annotations

import time
from collections import OrderedDict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from s2p2_edge.errors import UsageError
from s2p2_edge.evaluation import oracle_on_samples
from s2p2_edge.evaluation import table  # noqa: F401  (the one Table II layout)
from s2p2_edge.model_meta import model_kind
from s2p2_edge.ppg import dataset as ds
from s2p2_edge.ppg.metrics import Tally, score_path
from s2p2_edge.progress import Progress

from .data import PPGDataset
from .diagnostics import ActivationProbe, activation_blocks, blind_batch, mean_images
from .kinds import train_kind

if TYPE_CHECKING:
    from s2p2_edge.ppg.dataset import StoredFrame


def forward(model, kind: str, batch: dict):
    """The model's raw output for a batch: E3RS logits (B, 2, H, W) or I3RS nodes (B, 25, 2)."""
    return train_kind(kind).forward(model, batch)


class _Frames:
    """A small cache of stored frames (depth, camera, ground truth) for decoding and scoring."""

    def __init__(self, dataset: PPGDataset, size: int = 32) -> None:
        self._cache: OrderedDict[int, StoredFrame]
        self.dataset, self.size, self._cache = dataset, size, OrderedDict()

    def __call__(self, index: int):
        if index not in self._cache:
            self._cache[index] = self.dataset.frame(index)
            if len(self._cache) > self.size:
                self._cache.popitem(last=False)
        return self._cache[index]


@torch.no_grad()
def evaluate(
    model,
    kind: str,
    dataset: PPGDataset,
    device,
    batch_size: int = 8,
    progress_job: str | None = "eval",
    tolerance_m: float = 0.5,
    blind: dict | None = None,
    dead_units: bool = False,
) -> dict:
    """SR/TC of the model and of its PPG teacher on every sample of ``dataset`` (scored on ground truth).

    ``blind`` (the mean images of :func:`s2p2_edge_train.diagnostics.mean_images`) adds the image-blind ablation on
    the same samples: ``blind_sr``, ``blind_tc`` and, for I3RS, ``blind_node_diff_m`` (mean distance between
    the model's and the ablation's nodes, metres) or, for E3RS, ``blind_mask_iou`` (IoU of the two masks,
    pooled over the samples). ``dead_units`` adds ``dead``: block -> fraction of units zero on every sample.
    """
    model.eval()
    spec, runtime = train_kind(kind), model_kind(kind)
    frames = _Frames(dataset)
    learned, teacher, ablated = Tally(), Tally(), Tally()
    apart, apart_of = 0.0, 0.0  # the kind's measure of how far the blind outputs are (model_meta.ModelKind)
    extras = spec.extras() if spec.extras is not None else None
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    progress = Progress(progress_job, len(dataset), unit="samples") if progress_job else None
    probe = ActivationProbe(activation_blocks(model)) if dead_units else None
    for batch in loader:
        batch_dev = {k: v.to(device) for k, v in batch.items()}
        if probe is not None:
            with probe:
                out = forward(model, kind, batch_dev).cpu()
        else:
            out = forward(model, kind, batch_dev).cpu()
        out_blind = forward(model, kind, blind_batch(batch_dev, blind)).cpu() if blind is not None else None
        for i in range(len(batch["goal"])):
            frame = frames(int(batch["frame_index"][i]))
            truth = frame.truth if frame.truth is not None else frame.reference
            goal = batch["goal"][i].numpy().astype(np.float64)
            output = out[i].numpy()
            nodes = spec.nodes(output, frame, goal)
            learned.add(score_path(nodes, goal, truth, tolerance_m) if nodes is not None else None)
            teacher.add(
                score_path(batch["nodes"][i].numpy().astype(np.float64), goal, truth, tolerance_m)
                if bool(batch["planned"][i])
                else None
            )
            if out_blind is not None:
                blind_output = out_blind[i].numpy()
                # a ModelKind that plans is assumed to set ablation (not enforced: one without fails here, as before)
                num, den = runtime.ablation[1](output, blind_output)  # type: ignore[index]
                apart, apart_of = apart + num, apart_of + den
                blind_nodes = spec.nodes(blind_output, frame, goal)
                ablated.add(score_path(blind_nodes, goal, truth, tolerance_m) if blind_nodes is not None else None)
            if extras is not None:
                extras.add(output, frame, goal, truth, {k: v[i] for k, v in batch.items()}, tolerance_m)
        if progress:
            progress.update(len(batch["goal"]))
    if progress:
        progress.close()
    result: dict[str, Any] = {
        "samples": learned.total,
        "sr": learned.success_rate,
        "tc": learned.mean_turning_cost,
        "teacher_sr": teacher.success_rate,
        "teacher_tc": teacher.mean_turning_cost,
    }
    if extras is not None:
        result.update(extras.result())
    if blind is not None:
        # a ModelKind that plans is assumed to set ablation (not enforced: one without fails here, as before)
        key, _, empty = runtime.ablation  # type: ignore[misc]
        result.update(
            {
                "blind_sr": ablated.success_rate,
                "blind_tc": ablated.mean_turning_cost,
                key: apart / apart_of if apart_of else empty,
            }
        )
    if probe is not None:
        result["dead"] = probe.dead_fraction()
    return result


def evaluate_checkpoint(
    path: str | Path,
    dataset: str | Path,
    split: str = "test",
    max_samples: int | None = None,
    batch_size: int = 8,
    ablation: bool = True,
) -> tuple[str, str, dict]:
    """``s2p2-edge eval`` of a trained checkpoint (a run folder's best.pt or a .pt): the model's kind (its Table II
    name), the teacher's planner and :func:`evaluate`'s result on ``split``, with the image-blind ablation
    (``ablation``), the oracle on the same samples and whether SR was scored on ground truth."""
    from .train import load_checkpoint  # train imports this module

    path = Path(path)
    if not path.exists():
        raise UsageError(f"{path} does not exist")
    model, cfg, _ = load_checkpoint(path)
    kind = cfg.model.kind
    data = PPGDataset(dataset, split, planned_only=False, max_samples=max_samples)
    if len(data) == 0:
        raise UsageError(f"the {split} split of {dataset} holds no samples")
    blind, mean_s = None, 0.0
    if ablation:
        t = time.perf_counter()
        blind = mean_images(PPGDataset(dataset, split, planned_only=False), kind)
        mean_s = time.perf_counter() - t
    result = evaluate(model, kind, data, "cpu", batch_size, blind=blind)
    if blind is not None:
        result.update(
            {
                "blind_samples": result["samples"],
                "mean_images_s": mean_s,
                "blind_inputs": [n for n in train_kind(kind).graph_inputs(cfg.model) if n in blind],
            }
        )
    result["ground_truth"] = all(
        ds.read_frame(Path(dataset), index).truth is not None for index in dict.fromkeys(i for i, _ in data.items)
    )
    result.update(oracle_on_samples(dataset, data.items))
    return kind.upper(), data.manifest["config"]["planner"], result
