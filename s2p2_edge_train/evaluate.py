"""SR and TC of a trained E3RS/I3RS next to the PPG planner that labelled its data (Table II layout)."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import torch
from torch.utils.data import DataLoader

from s2p2_edge.decode import mask_to_path
from s2p2_edge.geometry import Pose2D
from s2p2_edge.ppg.metrics import Tally, score_path
from s2p2_edge.evaluation import table  # noqa: F401  (the one Table II layout)
from s2p2_edge.progress import Progress

from .data import PPGDataset
from .diagnostics import ActivationProbe, activation_blocks, blind_batch
from .kinds import train_kind


def forward(model, kind: str, batch: dict):
    """The model's raw output for a batch: E3RS logits (B, 2, H, W) or I3RS nodes (B, 25, 2)."""
    return train_kind(kind).forward(model, batch)


class _Frames:
    """A small cache of stored frames (depth, camera, ground truth) for decoding and scoring."""

    def __init__(self, dataset: PPGDataset, size: int = 32) -> None:
        self.dataset, self.size, self._cache = dataset, size, OrderedDict()

    def __call__(self, index: int):
        if index not in self._cache:
            self._cache[index] = self.dataset.frame(index)
            if len(self._cache) > self.size:
                self._cache.popitem(last=False)
        return self._cache[index]


@torch.no_grad()
def evaluate(model, kind: str, dataset: PPGDataset, device, batch_size: int = 8, progress_job: str | None = "eval",
             tolerance_m: float = 0.5, blind: dict | None = None, dead_units: bool = False) -> dict:
    """SR/TC of the model and of its PPG teacher on every sample of ``dataset`` (scored on ground truth).

    ``blind`` (the mean images of :func:`s2p2_edge_train.diagnostics.mean_images`) adds the image-blind ablation on
    the same samples: ``blind_sr``, ``blind_tc`` and, for I3RS, ``blind_node_diff_m`` (mean distance between
    the model's and the ablation's nodes, metres) or, for E3RS, ``blind_mask_iou`` (IoU of the two masks,
    pooled over the samples). ``dead_units`` adds ``dead``: block -> fraction of units zero on every sample.
    """
    model.eval()
    frames = _Frames(dataset)
    learned, teacher, decoder_only, ablated = Tally(), Tally(), Tally(), Tally()
    iou_sum, iou_n = 0.0, 0
    node_diff_sum, inter_sum, union_sum = 0.0, 0, 0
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
            if kind == "e3rs":
                mask = out[i].argmax(0).numpy().astype(bool)
                decoded = mask_to_path(mask, frame.depth, frame.intrinsics, frame.extrinsics, Pose2D(*goal))
                nodes = decoded.nodes if decoded.ok else None
                # the decoder alone, on a mask covering the whole image: how much of E3RS's success the
                # depth-based reconstruction brings by itself
                alone = mask_to_path(np.ones_like(mask), frame.depth, frame.intrinsics, frame.extrinsics,
                                     Pose2D(*goal))
                decoder_only.add(score_path(alone.nodes, goal, truth, tolerance_m) if alone.ok else None)
                if bool(batch["planned"][i]):
                    target = batch["path_label"][i].numpy().astype(bool)
                    iou_sum += (mask & target).sum() / max((mask | target).sum(), 1)
                    iou_n += 1
                if out_blind is not None:
                    mask_blind = out_blind[i].argmax(0).numpy().astype(bool)
                    inter_sum += int((mask & mask_blind).sum())
                    union_sum += int((mask | mask_blind).sum())
                    dec = mask_to_path(mask_blind, frame.depth, frame.intrinsics, frame.extrinsics, Pose2D(*goal))
                    ablated.add(score_path(dec.nodes, goal, truth, tolerance_m) if dec.ok else None)
            else:
                nodes = out[i].numpy().astype(np.float64)
                if out_blind is not None:
                    nodes_blind = out_blind[i].numpy().astype(np.float64)
                    node_diff_sum += float(np.linalg.norm(nodes - nodes_blind, axis=1).mean())
                    ablated.add(score_path(nodes_blind, goal, truth, tolerance_m))
            learned.add(score_path(nodes, goal, truth, tolerance_m) if nodes is not None else None)
            teacher.add(score_path(batch["nodes"][i].numpy().astype(np.float64), goal, truth, tolerance_m)
                        if bool(batch["planned"][i]) else None)
        if progress:
            progress.update(len(batch["goal"]))
    if progress:
        progress.close()
    result = {"samples": learned.total, "sr": learned.success_rate, "tc": learned.mean_turning_cost,
              "teacher_sr": teacher.success_rate, "teacher_tc": teacher.mean_turning_cost}
    if kind == "e3rs":
        result.update({"mask_iou": iou_sum / iou_n if iou_n else float("nan"),
                       "decoder_only_sr": decoder_only.success_rate, "decoder_only_tc": decoder_only.mean_turning_cost})
    if blind is not None:
        result.update({"blind_sr": ablated.success_rate, "blind_tc": ablated.mean_turning_cost})
        if kind == "e3rs":
            result["blind_mask_iou"] = inter_sum / union_sum if union_sum else 1.0
        else:
            result["blind_node_diff_m"] = node_diff_sum / learned.total if learned.total else float("nan")
    if probe is not None:
        result["dead"] = probe.dead_fraction()
    return result
