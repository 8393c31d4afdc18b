"""The RGB-D obstacle segmentation network and its training (``s2p2-edge train-seg``).

Network (written from scratch, no pretrained weights): two encoders of four stages each (3x3 conv
stride 2, BN, ReLU; 3x3 conv, BN, ReLU), one on RGB and one on depth; as in RTFNet the depth stream's
output is *added* into the RGB stream after every stage, the RGB stream runs on on the fused feature and
the depth stream on its own. A U-Net decoder upsamples the fused top feature x2 three times, each time
concatenating the fused feature of that scale, and a 1x1 convolution gives the three classes' logits
(other, drivable, obstacle) at half the input resolution, upsampled bilinearly to the input's.

Training data are frames of any source (the synthetic world, a folder, a recording), resized as the
runtime resizes them (:func:`s2p2_edge.ppg.learned_segmentation.net_inputs`), labelled by ``truth``
(the frame's own label: the synthetic world's ground truth, a dataset's hand labels) or ``depth`` (the
depth segmentation, SSLG's self-supervised labels: what a user's own recordings have). The loss is
cross-entropy with obstacles weighted up, and obstacle pixels that the depth segmentation misses weighted
up again: they are what the network is for. Augmentation: horizontal flips, brightness, contrast and
colour changes, blocks of depth dropped (a D415's holes), and objects
pressed into the ground's depth (:func:`_flatten`), so colour has to carry obstacles too.

Every epoch logs (metrics.jsonl and the progress line) validation pixel scores of the network alone and
fused with the depth segmentation (obstacle recall, drivable precision), the obstacle recall on the
pixels depth misses with the real RGB and with the dataset's mean RGB (the image-blind ablation), the
fraction of dead units per block and the gradient norm per block.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from s2p2_edge.frame import LABEL_DRIVABLE, LABEL_OBSTACLE, LABEL_OTHER
from s2p2_edge.geometry import GeometryError, ground_under_pixels
from s2p2_edge.model_meta import SEG_CLASSES, model_kind
from s2p2_edge.preprocess import DEPTH_SCALE_M
from s2p2_edge.ppg import learned_segmentation as ls
from s2p2_edge.ppg.pipeline import frame_extrinsics
from s2p2_edge.ppg.segmentation import SegmentationConfig, segment
from s2p2_edge.progress import Progress
from s2p2_edge.sensor import D415

from .diagnostics import ActivationProbe, GradientMeter

log = logging.getLogger(__name__)

LABEL_SOURCES = ("truth", "depth")
#: The image-blind ablation and the "depth's misses" scores count obstacle pixels within this range (or
#: without depth): where a wheelchair must see them.
NEAR_M = 5.0
DEAD_FRACTION_WARN = 0.5


@dataclass(frozen=True)
class SegNetConfig:
    channels: tuple[int, ...] = (16, 32, 48, 64)
    input_height: int = ls.INPUT_HEIGHT
    input_width: int = ls.INPUT_WIDTH

    def __post_init__(self) -> None:
        if len(self.channels) < 2 or any(int(c) < 4 for c in self.channels):
            raise ValueError(f"channels must be at least two stages of >= 4, got {self.channels}")
        stride = 2 ** len(self.channels)
        if self.input_height % 32 or self.input_width % 32 or self.input_height % stride or self.input_width % stride:
            raise ValueError(
                f"input size must be multiples of 32 and of {stride}, got {self.input_height}x{self.input_width}"
            )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d

    @classmethod
    def from_dict(cls, data: dict) -> "SegNetConfig":
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        if "channels" in values:
            values["channels"] = tuple(int(c) for c in values["channels"])
        return cls(**values)


def _conv(in_ch: int, out_ch: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(out_ch), nn.ReLU(inplace=True)
    )


class _Stage(nn.Sequential):
    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__(_conv(in_ch, out_ch, 2), _conv(out_ch, out_ch))


class SegNet(nn.Module):
    """``forward(rgb (B,3,H,W), depth (B,1,H,W))`` -> logits (B, 3, H, W)."""

    input_names = tuple(model_kind("segnet").inputs)  # the positional inputs, by their ONNX names

    def __init__(self, config: SegNetConfig = SegNetConfig()) -> None:
        super().__init__()
        self.config = config
        ch = list(config.channels)
        self.rgb = nn.ModuleList(_Stage(i, o) for i, o in zip([3] + ch[:-1], ch))
        self.depth = nn.ModuleList(_Stage(i, o) for i, o in zip([1] + ch[:-1], ch))
        self.up = nn.ModuleList(_conv(ch[k + 1] + ch[k], ch[k]) for k in range(len(ch) - 1))
        self.head = nn.Conv2d(ch[0], len(SEG_CLASSES), 1)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        a, b, skips = rgb, depth, []
        for stage_a, stage_b in zip(self.rgb, self.depth):
            a = stage_a(a)
            b = stage_b(b)
            a = a + b
            skips.append(a)
        x = skips[-1]
        for k in range(len(skips) - 2, -1, -1):
            x = F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)
            x = self.up[k](torch.cat([x, skips[k]], dim=1))
        return F.interpolate(self.head(x), scale_factor=2.0, mode="bilinear", align_corners=False)

    def blocks(self) -> dict[str, nn.Module]:
        """The blocks whose dead units and gradient norms training reports."""
        out = {f"rgb.{i}": m for i, m in enumerate(self.rgb)}
        out.update({f"depth.{i}": m for i, m in enumerate(self.depth)})
        out.update({f"up.{i}": m for i, m in enumerate(self.up)})
        return out


# --------------------------------------------------------------------------- data


@dataclass
class SegData:
    """Frames as uint8 images, float16 depth, uint8 targets and the depth segmentation's obstacles."""

    image: np.ndarray  # (N, H, W, 3) BGR
    depth: np.ndarray  # (N, H, W) metres, float16
    target: np.ndarray  # (N, H, W) 0 other, 1 drivable, 2 obstacle
    depth_label: np.ndarray  # (N, H, W) the depth segmentation's label (for the misses and the fused scores)
    ground: np.ndarray  # (N, H, W) float16: the depth at which each pixel's ray meets the ground (0: never)

    def __len__(self) -> int:
        return len(self.target)

    def subset(self, idx) -> "SegData":
        return SegData(self.image[idx], self.depth[idx], self.target[idx], self.depth_label[idx], self.ground[idx])


def collect(frames, labels: str, height: int, width: int, progress: Progress | None = None) -> SegData:
    """Training arrays from ``frames`` (an iterable of Frame at processing width)."""
    if labels not in LABEL_SOURCES:
        raise ValueError(f"labels must be one of {LABEL_SOURCES}, got {labels!r}")
    images, depths, targets, depth_labels, grounds = [], [], [], [], []
    for frame in frames:
        unlabelled = dataclasses.replace(frame, label=None)
        try:
            mount = frame.extrinsics or frame_extrinsics(unlabelled)
        except GeometryError:
            mount = None  # no ground in view: no flattening for this frame
        seg = segment(unlabelled, SegmentationConfig(origin="depth"), mount)
        grounds.append(
            np.zeros((height, width), np.float16)
            if mount is None
            else ground_under_pixels(frame.intrinsics.scaled(width, height), mount)[1].astype(np.float16)
        )
        if labels == "truth":
            if frame.label is None:
                raise ValueError(f"frame {frame.seq} has no label; train on --labels depth")
            target = frame.label
        else:
            target = seg.label
        image, depth = ls.resize_inputs(frame.image, np.asarray(frame.depth, np.float32), height, width)
        size = (width, height)
        images.append(image)
        depths.append(depth.astype(np.float16))
        targets.append(cv2.resize(target, size, interpolation=cv2.INTER_NEAREST))
        depth_labels.append(cv2.resize(seg.label, size, interpolation=cv2.INTER_NEAREST))
        if progress is not None:
            progress.update()
    if not targets:
        raise ValueError("no frames to train on")
    return SegData(np.stack(images), np.stack(depths), np.stack(targets), np.stack(depth_labels), np.stack(grounds))


def _flatten(
    depth: np.ndarray,
    target: np.ndarray,
    ground: np.ndarray,
    rng: np.random.Generator,
    share: float = 0.5,
    grounded_only: bool = False,
) -> np.ndarray:
    """``depth`` with a ``share`` of the obstacle objects (8-connected) pressed into the ground: their pixels
    get the ground's depth along their rays, with the camera's noise (none where the ray meets no ground).
    ``grounded_only``: only objects whose every pixel's ray meets the ground (no object-shaped hole left in
    the depth to give them away)."""
    n, comp = cv2.connectedComponents((target == LABEL_OBSTACLE).astype(np.uint8), connectivity=8)
    if n <= 1:
        return depth
    chosen = np.r_[False, rng.random(n - 1) < share]
    if grounded_only:
        holes = np.bincount(comp.ravel(), weights=(ground <= 0).ravel(), minlength=n)
        chosen &= holes == 0
    flat = chosen[comp]
    out = depth.copy()
    z = ground[flat]
    # with the camera's noise, so that a flattened object is not told by its too-smooth depth
    out[flat] = np.where(z > 0, z + rng.normal(0.0, 1.0, z.shape) * D415.sigma(z), 0.0)
    return out


def tensors(
    data: SegData, idx: np.ndarray, rng: np.random.Generator | None = None, flatten_p: float = 0.0, flat: bool = False
) -> dict[str, torch.Tensor]:
    """A batch of network inputs and targets; with ``rng``, augmented (flips, colour, dropped depth, and with
    probability ``flatten_p`` obstacles flattened into the ground). ``flat``: no augmentation, every obstacle
    flattened (the depth-flat test: what only colour can show)."""
    rgb, depth, target, dlabel = [], [], [], []
    for i in idx:
        image = data.image[i].astype(np.float32)
        d = data.depth[i].astype(np.float32)
        t, dl = data.target[i], data.depth_label[i]
        if flat:
            d = _flatten(
                d, t, data.ground[i].astype(np.float32), np.random.default_rng(int(i)), share=1.0, grounded_only=True
            )
        if rng is not None:
            flipped = rng.random() < 0.5
            if flipped:
                image, d, t, dl = image[:, ::-1], d[:, ::-1], t[:, ::-1], dl[:, ::-1]
            gain = rng.uniform(0.6, 1.4) * rng.uniform(0.85, 1.15, size=3)  # exposure and white balance
            mean = image.mean()
            contrast = rng.uniform(0.7, 1.3)
            image = np.clip((image - mean) * contrast + mean, 0, 255) * gain + rng.uniform(-20, 20)
            image = np.clip(image + rng.normal(0, rng.uniform(0, 6), image.shape), 0, 255)
            if rng.random() < flatten_p:  # objects depth cannot tell from the ground: only colour shows them
                d = _flatten(
                    d,
                    t,
                    data.ground[i].astype(np.float32)[:, ::-1] if flipped else data.ground[i].astype(np.float32),
                    rng,
                )
            if rng.random() < 0.5:  # holes: a D415 loses depth on dark, shiny, textureless surfaces
                d = d.copy()
                h, w = d.shape
                for _ in range(int(rng.integers(1, 5))):
                    bh, bw = int(rng.integers(h // 16, h // 3)), int(rng.integers(w // 16, w // 3))
                    y, x = int(rng.integers(0, h - bh)), int(rng.integers(0, w - bw))
                    d[y : y + bh, x : x + bw] = 0.0
        feeds = ls.net_inputs(np.ascontiguousarray(image).astype(np.uint8), np.ascontiguousarray(d), *d.shape)
        rgb.append(feeds["rgb"][0])
        depth.append(feeds["depth"][0])
        target.append(np.ascontiguousarray(t))
        dlabel.append(np.ascontiguousarray(dl))
    return {
        "rgb": torch.from_numpy(np.stack(rgb)),
        "depth": torch.from_numpy(np.stack(depth)),
        "target": torch.from_numpy(np.stack(target).astype(np.int64)),
        "depth_label": torch.from_numpy(np.stack(dlabel).astype(np.int64)),
    }


# --------------------------------------------------------------------------- training


@dataclass(frozen=True)
class SegTrainConfig:
    source: str = "synthetic:0"
    frames: int = 1200
    val_fraction: float = 0.15
    scene_frames: int = 8  # synthetic: frames per scene (more scenes for the same frames)
    labels: str = "truth"
    epochs: int = 10
    batch_size: int = 12
    lr: float = 2e-3
    weight_decay: float = 1e-4
    obstacle_weight: float = 3.0  # the obstacle class's weight in the loss
    missed_weight: float = 3.0  # ... times this on obstacle pixels the depth segmentation misses
    #: The share of training frames whose obstacles are partly flattened into the ground's depth
    #: (see :func:`_flatten`): what makes the network find obstacles by colour where depth shows none.
    flatten_p: float = 0.4
    seed: int = 0
    init: str | None = None
    model: SegNetConfig = field(default_factory=SegNetConfig)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["model"] = self.model.to_dict()
        return d

    @classmethod
    def from_dict(cls, data: dict) -> "SegTrainConfig":
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        values["model"] = SegNetConfig.from_dict(values.get("model", {}))
        return cls(**values)


def loss_fn(logits: torch.Tensor, batch: dict, cfg: SegTrainConfig) -> torch.Tensor:
    target = batch["target"]
    per_pixel = F.cross_entropy(logits, target, reduction="none")
    obstacle = target == LABEL_OBSTACLE
    weight = torch.ones_like(per_pixel)
    weight[obstacle] = cfg.obstacle_weight
    weight[obstacle & (batch["depth_label"] != LABEL_OBSTACLE)] *= cfg.missed_weight
    if cfg.labels == "depth":
        # The depth segmentation's "other" is unknown (no depth, a flying pixel, beyond its range), not "no
        # obstacle": it must not teach the network to drop an obstacle it sees there.
        weight[target == LABEL_OTHER] = 0.0
    return (per_pixel * weight).sum() / weight.sum().clamp_min(1.0)


def mean_rgb(data: SegData) -> torch.Tensor:
    """The training frames' mean image, as the network's (normalised) RGB input: the image-blind ablation."""
    mean = data.image[:: max(1, len(data) // 128)].astype(np.float64).mean(axis=0).astype(np.uint8)
    return torch.from_numpy(ls.net_inputs(mean, np.zeros(mean.shape[:2], np.float32), *mean.shape[:2])["rgb"][0])


@torch.no_grad()
def evaluate(
    model: SegNet,
    data: SegData,
    threshold: float = ls.DEFAULT_THRESHOLD,
    blind_rgb: torch.Tensor | None = None,
    batch_size: int = 16,
) -> dict:
    """Pixel scores on ``data``: the network alone, fused with the depth segmentation, and the depth alone."""
    model.eval()
    counts = {
        k: 0
        for k in (
            "obst",
            "net_hit",
            "fused_hit",
            "depth_hit",
            "missed",
            "missed_hit",
            "missed_blind",
            "fused_drv",
            "fused_drv_ok",
            "depth_drv",
            "depth_drv_ok",
            "drv",
            "net_obst",
            "net_obst_ok",
            "flat",
            "flat_hit",
            "flat_blind",
        )
    }
    for start in range(0, len(data), batch_size):
        idx = np.arange(start, min(len(data), start + batch_size))
        # The depth-flat test: every obstacle standing wholly on the ground in the image pressed into the
        # ground's depth; only colour can show them (the pixels scored: those flattened, within NEAR_M).
        batch = tensors(data, idx)
        flat = tensors(data, idx, flat=True)
        ground = torch.from_numpy(data.ground[idx].astype(np.float32))
        pressed = (flat["depth"][:, 0] != batch["depth"][:, 0]) & (ground > 0) & (ground <= NEAR_M)
        near = (flat["target"] == LABEL_OBSTACLE) & pressed
        counts["flat"] += int(near.sum())
        counts["flat_hit"] += int(
            ((torch.softmax(model(flat["rgb"], flat["depth"]), 1)[:, LABEL_OBSTACLE] >= threshold) & near).sum()
        )
        if blind_rgb is not None:
            blind = model(blind_rgb.unsqueeze(0).expand_as(flat["rgb"]).contiguous(), flat["depth"])
            counts["flat_blind"] += int(((torch.softmax(blind, 1)[:, LABEL_OBSTACLE] >= threshold) & near).sum())
        logits = model(batch["rgb"], batch["depth"])
        net = torch.softmax(logits, 1)[:, LABEL_OBSTACLE] >= threshold
        target, dl = batch["target"], batch["depth_label"]
        obst = target == LABEL_OBSTACLE
        d_obst = dl == LABEL_OBSTACLE
        # Depth's misses that matter: obstacle pixels the depth segmentation does not call obstacles, within
        # NEAR_M or without depth (farther ones are beyond where depth calls anything drivable).
        depth_m = batch["depth"][:, 0] * DEPTH_SCALE_M
        missed = obst & ~d_obst & ((depth_m <= 0) | (depth_m <= NEAR_M))
        fused_drv = (dl == LABEL_DRIVABLE) & ~net
        counts["obst"] += int(obst.sum())
        counts["net_hit"] += int((net & obst).sum())
        counts["depth_hit"] += int((d_obst & obst).sum())
        counts["fused_hit"] += int(((net | d_obst) & obst).sum())
        counts["missed"] += int(missed.sum())
        counts["missed_hit"] += int((net & missed).sum())
        counts["fused_drv"] += int(fused_drv.sum())
        counts["fused_drv_ok"] += int((fused_drv & (target == LABEL_DRIVABLE)).sum())
        counts["depth_drv"] += int((dl == LABEL_DRIVABLE).sum())
        counts["depth_drv_ok"] += int(((dl == LABEL_DRIVABLE) & (target == LABEL_DRIVABLE)).sum())
        counts["drv"] += int((target == LABEL_DRIVABLE).sum())
        counts["net_obst"] += int(net.sum())
        counts["net_obst_ok"] += int((net & obst).sum())
        if blind_rgb is not None:
            blind = model(blind_rgb.unsqueeze(0).expand_as(batch["rgb"]).contiguous(), batch["depth"])
            counts["missed_blind"] += int(((torch.softmax(blind, 1)[:, LABEL_OBSTACLE] >= threshold) & missed).sum())
    ratio = lambda a, b: counts[a] / counts[b] if counts[b] else float("nan")  # noqa: E731
    out = {
        "obstacle_recall_net": ratio("net_hit", "obst"),
        "obstacle_precision_net": ratio("net_obst_ok", "net_obst"),
        "obstacle_recall_depth": ratio("depth_hit", "obst"),
        "obstacle_recall_fused": ratio("fused_hit", "obst"),
        "missed_recall": ratio("missed_hit", "missed"),
        "drivable_precision_depth": ratio("depth_drv_ok", "depth_drv"),
        "drivable_precision_fused": ratio("fused_drv_ok", "fused_drv"),
        "drivable_recall_depth": ratio("depth_drv_ok", "drv"),
        "drivable_recall_fused": ratio("fused_drv_ok", "drv"),
        "missed_pixels": counts["missed"],
        "flat_recall": ratio("flat_hit", "flat"),
        "flat_pixels": counts["flat"],
    }
    if blind_rgb is not None:
        out["missed_recall_blind"] = ratio("missed_blind", "missed")
        out["flat_recall_blind"] = ratio("flat_blind", "flat")
    return out


def frames_for(cfg: SegTrainConfig):
    """The frames of ``cfg.source`` at processing width."""
    from s2p2_edge.planner import processing_frame
    from s2p2_edge.sources import SourceOptions, make_source, read_frames

    source = make_source(cfg.source, SourceOptions(scene_frames=cfg.scene_frames))
    with source:
        for frame in read_frames(source, cfg.frames):
            yield processing_frame(frame)


def train(
    cfg: SegTrainConfig,
    out: str | Path,
    threads: int | None = None,
    data: SegData | None = None,
    report: Callable[[str], None] | None = None,
) -> dict:
    """Train into run folder ``out`` (config.json, metrics.jsonl, last.pt, best.pt); returns the best metrics.
    ``data``: frames already collected (:func:`collect`; benchmarks), instead of ``cfg.source``'s. ``report``:
    where the per-epoch lines go (the command line prints them; default: this module's log, at info)."""
    report = report or log.info
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    m = cfg.model
    if data is None:
        with Progress("train-seg: frames", cfg.frames) as progress:
            data = collect(frames_for(cfg), cfg.labels, m.input_height, m.input_width, progress)
    # Whole scenes go to one split (frames of a scene are alike).
    scene = np.arange(len(data)) // max(1, cfg.scene_frames)
    n_scenes = int(scene.max()) + 1
    if n_scenes < 2:
        raise ValueError(
            f"{len(data)} frames are one scene of {cfg.scene_frames}: training needs at least two "
            "(one to validate on); give more frames or fewer scene frames"
        )
    val_scenes = set(rng.permutation(n_scenes)[: max(1, int(round(cfg.val_fraction * n_scenes)))].tolist())
    is_val = np.array([s in val_scenes for s in scene])
    train_set, val_set = data.subset(np.nonzero(~is_val)[0]), data.subset(np.nonzero(is_val)[0])
    log.info(
        "train-seg: %d training frames, %d validation frames (%s labels)", len(train_set), len(val_set), cfg.labels
    )
    model = SegNet(m)
    if cfg.init:
        model.load_state_dict(load(cfg.init)[0].state_dict())
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, math.ceil(len(train_set) / cfg.batch_size))
    total = cfg.epochs * steps_per_epoch
    blind = mean_rgb(train_set)
    meter = GradientMeter(model.blocks())
    best, step = None, 0
    metrics_file = (out / "metrics.jsonl").open("w")
    for epoch in range(cfg.epochs):
        model.train()
        meter.reset()
        order = rng.permutation(len(train_set))
        running, t0 = 0.0, time.monotonic()
        with Progress(f"train-seg: epoch {epoch + 1}/{cfg.epochs}", steps_per_epoch, unit="steps") as progress:
            for k in range(steps_per_epoch):
                idx = order[k * cfg.batch_size : (k + 1) * cfg.batch_size]
                if len(idx) == 0:
                    continue
                for group in opt.param_groups:
                    group["lr"] = cfg.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * step / max(1, total - 1))))
                batch = tensors(train_set, idx, rng, cfg.flatten_p)
                loss = loss_fn(model(batch["rgb"], batch["depth"]), batch, cfg)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                meter.step()
                opt.step()
                step += 1
                running += float(loss.detach())
                progress.update(status=f"loss {running / (k + 1):.4f}")
        with ActivationProbe(model.blocks()) as probe:
            val = evaluate(model, val_set, blind_rgb=blind)
        dead = probe.dead_fraction()
        record = {
            "epoch": epoch + 1,
            "loss": running / steps_per_epoch,
            "seconds": time.monotonic() - t0,
            **val,
            "dead_fraction": dead,
            "grad_norm": meter.means(),
        }
        warnings = [f"{n}: {100 * f:.0f}% of units dead" for n, f in dead.items() if f > DEAD_FRACTION_WARN]
        if val.get("flat_recall_blind", 0) >= val["flat_recall"] - 0.15 and val["flat_pixels"]:
            warnings.append(
                "image-blind: with the mean RGB the network finds almost as many depth-flat obstacles as with the image"
            )
        record["warnings"] = warnings
        metrics_file.write(json.dumps(record, default=float) + "\n")
        metrics_file.flush()
        report(epoch_line(record))
        for warning in warnings:
            log.warning("train-seg: epoch %d: %s", epoch + 1, warning)
        state = {"model": model.state_dict(), "config": cfg.to_dict(), "epoch": epoch + 1, "metrics": record}
        _save(state, out / "last.pt")
        # Best: the most of depth's misses found, plus how many more depth-flat obstacles the image finds than
        # the mean colour (what colour adds), less twice the drivable recall the fusion loses, among epochs
        # whose fusion keeps the depth segmentation's drivable precision.
        score = float(
            np.nan_to_num(val["missed_recall"])
            + np.nan_to_num(val["flat_recall"] - val.get("flat_recall_blind", 0.0))
            - 2.0 * max(0.0, np.nan_to_num(val["drivable_recall_depth"] - val["drivable_recall_fused"]))
        )
        if not val["drivable_precision_fused"] >= val["drivable_precision_depth"] - 0.005:
            score -= 2.0
        if best is None or score > best[0]:
            best = (score, record)
            _save(state, out / "best.pt")
    metrics_file.close()
    return best[1] if best else {}


def epoch_line(record: dict) -> str:
    """One epoch's summary: the loss, validation pixel scores (the network, fused, depth alone), the
    image-blind ablation on depth's misses, the worst block's dead units, and the warnings."""
    grads = record["grad_norm"]
    return (
        f"epoch {record['epoch']}: loss {record['loss']:.4f} | val obstacle recall net "
        f"{record['obstacle_recall_net']:.3f}, fused {record['obstacle_recall_fused']:.3f} (depth "
        f"{record['obstacle_recall_depth']:.3f}) | on depth's misses {record['missed_recall']:.3f} (mean RGB "
        f"{record.get('missed_recall_blind', float('nan')):.3f}) | depth-flat obstacles "
        f"{record['flat_recall']:.3f} "
        f"(mean RGB {record.get('flat_recall_blind', float('nan')):.3f}) | drivable precision fused "
        f"{record['drivable_precision_fused']:.3f} (depth {record['drivable_precision_depth']:.3f}), recall "
        f"{record['drivable_recall_fused']:.3f} ({record['drivable_recall_depth']:.3f}) | dead max "
        f"{100 * max(record['dead_fraction'].values(), default=0.0):.0f}% | grad rgb.0 {grads.get('rgb.0', 0):.3g} "
        f"depth.0 {grads.get('depth.0', 0):.3g}" + "".join(f" | WARNING {w}" for w in record["warnings"])
    )


def _save(state: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load(path: str | Path) -> tuple[SegNet, SegTrainConfig, dict]:
    """(model in eval mode, its training configuration, the checkpoint) from a run folder or a .pt file."""
    path = Path(path)
    if path.is_dir():
        path = path / "best.pt" if (path / "best.pt").is_file() else path / "last.pt"
    if not path.is_file():
        raise ValueError(f"no segmentation checkpoint at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
        cfg = SegTrainConfig.from_dict(state["config"])
    except Exception as err:  # noqa: BLE001 - a truncated or foreign file: say which and why
        raise ValueError(f"{path} is not a segmentation checkpoint ({type(err).__name__}: {err})") from None
    model = SegNet(cfg.model)
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state["model"].items()})
    return model.eval(), cfg, state


def save_release(source: str | Path, out: str | Path) -> Path:
    """The checkpoint to ship: fp16 weights and the configuration (``train-seg --init`` fine-tunes from it)."""
    _, _, state = load(source)
    slim = {
        "model": {k: v.half() if v.is_floating_point() else v for k, v in state["model"].items()},
        "config": state["config"],
        "epoch": state.get("epoch"),
        "metrics": state.get("metrics"),
        "release": True,
    }
    out = Path(out)
    _save(slim, out)
    return out
