"""PPG datasets as torch datasets: the network inputs (made by ``s2p2_edge.preprocess``) and the targets."""

from __future__ import annotations

import json
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from s2p2_edge.frame import LABEL_OBSTACLE
from s2p2_edge.geometry import projection_matrix
from s2p2_edge.ppg import dataset as ds
from s2p2_edge.preprocess import IMAGE_TENSORS, image_tensors, inverse_depth


class PPGDataset(Dataset):
    """Samples of one split of a PPG dataset folder.

    With ``planned_only`` (training) only samples where the PPG found a path are used, since
    they are the only ones with a path label; evaluation takes every sample, a sample the
    teacher failed on counting against the teacher.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        planned_only: bool = True,
        max_samples: int | None = None,
        cache_frames: int = 16,
    ) -> None:
        self.root = Path(root)
        self.manifest = ds.read_manifest(self.root)
        self.items: list[tuple[int, int]] = []
        for entry in self.manifest["frames"]:
            if split != "all" and entry["split"] != split:
                continue
            meta = ds.frame_path(self.root, entry["index"]).with_suffix(".json")
            planned = json.loads(meta.read_text())["planned"]
            self.items += [(entry["index"], k) for k, ok in enumerate(planned) if ok or not planned_only]
        if max_samples is not None:
            self.items = self.items[:max_samples]
        self._cache: OrderedDict[int, dict] = OrderedDict()
        self._cache_size = cache_frames

    def __len__(self) -> int:
        return len(self.items)

    def frame(self, index: int) -> ds.StoredFrame:
        return ds.read_frame(self.root, index)

    def detour_weights(self, detour_weight: float, threshold_m: float = ds.DETOUR_THRESHOLD_M) -> torch.Tensor:
        """Sampling weight of every item: ``detour_weight`` for a detour (the PPG path leaves the straight
        line to its end by more than ``threshold_m``, :func:`s2p2_edge.ppg.dataset.path_deviation`), 1 otherwise."""
        weights = torch.ones(len(self.items), dtype=torch.float64)
        for i, (index, k) in enumerate(self.items):
            sample = ds.read_sample(self.root, index, k)
            if sample.ok and ds.path_deviation(sample.nodes) > threshold_m:
                weights[i] = float(detour_weight)
        return weights

    def frame_tensors(self, index: int) -> dict:
        """The network inputs and loss tensors of one stored frame (rgb, depth, geometry, inv_depth, valid, P, and the
        clearance map of the costmap its labels were planned on with its grid: x_min, y_min, resolution; and
        ``obstacle``, the pixels PPG's segmentation marked obstacle)."""
        return self._frame_tensors(index)

    def _frame_tensors(self, index: int) -> dict:
        if index in self._cache:
            self._cache.move_to_end(index)
            return self._cache[index]
        f = self.frame(index)
        inv, valid = inverse_depth(f.depth)
        tensors = {
            **{name: torch.from_numpy(t) for name, t in image_tensors(IMAGE_TENSORS, f, f.extrinsics).items()},
            "inv_depth": torch.from_numpy(inv),
            "valid": torch.from_numpy(valid),
            "P": torch.from_numpy(projection_matrix(f.intrinsics, f.extrinsics).astype(np.float32)),
            "clearance": torch.from_numpy(f.costmap.clearance()[None]),
            "obstacle": torch.from_numpy((f.label == LABEL_OBSTACLE)[None].astype(np.float32)),
            "grid": torch.tensor(
                [f.costmap.grid.x_min, f.costmap.grid.y_min, f.costmap.grid.resolution], dtype=torch.float32
            ),
        }
        self._cache[index] = tensors
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return tensors

    def __getitem__(self, i: int) -> dict:
        index, k = self.items[i]
        sample = ds.read_sample(self.root, index, k)
        item = dict(self._frame_tensors(index))
        nodes = np.nan_to_num(sample.nodes, nan=0.0).astype(np.float32)
        item.update(
            {
                "goal_mask": torch.from_numpy(sample.goal_label[None].astype(np.float32)),
                "path_label": torch.from_numpy(sample.path_label.astype(np.int64)),
                "goal": torch.from_numpy(sample.goal.astype(np.float32)),
                "nodes": torch.from_numpy(nodes),
                "planned": torch.tensor(sample.ok),
                "frame_index": torch.tensor(index),
                "k": torch.tensor(k),
            }
        )
        return item
