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


def forward(model, kind: str, batch: dict):
    """The model's raw output for a batch: E3RS logits (B, 2, H, W) or I3RS nodes (B, 25, 2)."""
    if kind == "e3rs":
        return model(batch["rgb"], batch["goal_mask"])
    return model(batch["rgb"], batch["depth"], batch["goal"])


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
             tolerance_m: float = 0.5) -> dict:
    """SR/TC of the model and of its PPG teacher on every sample of ``dataset`` (scored on ground truth)."""
    model.eval()
    frames = _Frames(dataset)
    learned, teacher, decoder_only = Tally(), Tally(), Tally()
    iou_sum, iou_n = 0.0, 0
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    progress = Progress(progress_job, len(dataset), unit="samples") if progress_job else None
    for batch in loader:
        out = forward(model, kind, {k: v.to(device) for k, v in batch.items()}).cpu()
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
            else:
                nodes = out[i].numpy().astype(np.float64)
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
    return result
