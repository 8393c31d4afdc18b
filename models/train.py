"""Training E3RS or I3RS on a PPG dataset: SGD, checkpoints and resume, validation SR/TC every epoch.

One process trains on the CPU (the default here) or one GPU. Several GPUs or machines use
PyTorch's own DistributedDataParallel: launch the same command under ``torchrun``
(``torchrun --nproc-per-node 4 $(which s2p2-edge) train ...``, and ``--nnodes``/``--rdzv-endpoint`` across machines);
every rank trains on its share of each epoch, rank 0 validates, logs and writes checkpoints.

A run folder holds ``config.json``, ``metrics.jsonl`` (one line per epoch: loss terms,
validation SR/TC), ``last.pt`` (to resume) and ``best.pt`` (highest validation SR, then
lowest validation loss).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler

from s2p2_edge.progress import Progress

from .config import ModelConfig, build_model
from .data import PPGDataset
from .evaluate import evaluate, forward
from .losses import e3rs_loss, i3rs_loss


@dataclass
class TrainConfig:
    model: ModelConfig
    dataset: str
    out: str
    epochs: int = 10
    batch_size: int = 8
    lr: float = 1e-4  # the paper's SGD learning rate
    momentum: float = 0.9
    weight_decay: float = 0.0
    workers: int = 0
    seed: int = 0
    lambda_er: float = 0.10  # the paper's
    lambda_ir: float = 0.15  # the paper's
    val_samples: int = 200  # validation SR/TC on at most this many samples per epoch
    max_steps_per_epoch: int | None = None
    device: str = "auto"
    threads: int | None = None
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        data = asdict(self)
        data["model"] = self.model.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "TrainConfig":
        data = dict(data)
        data["model"] = ModelConfig.from_dict(data["model"])
        return cls(**data)

    #: Fields that do not shape the weights, or may change when a run is resumed.
    RUNTIME_FIELDS = ("out", "epochs", "workers", "device", "threads", "val_samples")

    def shaping(self) -> dict:
        return {k: v for k, v in self.to_dict().items() if k not in self.RUNTIME_FIELDS}

    def digest(self) -> str:
        """A hash of everything that shapes the trained weights (written into exported models)."""
        return hashlib.sha256(json.dumps(self.shaping(), sort_keys=True).encode()).hexdigest()[:16]


def loss_for(kind: str, out, batch: dict, cfg: TrainConfig):
    if kind == "e3rs":
        return e3rs_loss(out, batch["path_label"], batch["inv_depth"], batch["valid"], lambda_er=cfg.lambda_er)
    return i3rs_loss(out, batch["nodes"], batch["inv_depth"], batch["valid"], batch["P"], lambda_ir=cfg.lambda_ir)


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def _bare(model):
    return model.module if hasattr(model, "module") else model


def train(cfg: TrainConfig, resume: bool = False) -> dict:
    """Train; returns the last epoch's metrics. With ``resume``, continue from ``out/last.pt``."""
    rank, world = _distributed()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = _device(cfg.device)
    if world > 1 and device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    out = Path(cfg.out)
    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model).to(device)
    optimizer = torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    start_epoch, best = 0, {"sr": -1.0, "loss": math.inf, "epoch": -1}
    if resume:
        state = torch.load(out / "last.pt", map_location=device, weights_only=False)
        if TrainConfig.from_dict(state["config"]).digest() != cfg.digest():
            raise ValueError(f"{out / 'last.pt'} was trained with another configuration; only the number of "
                             "epochs and the machine settings may change on --resume")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        start_epoch, best = state["epoch"] + 1, state["best"]
    elif rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
        (out / "metrics.jsonl").write_text("")
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda"
                                                          else None)

    train_set = PPGDataset(cfg.dataset, "train", planned_only=True)
    val_set = PPGDataset(cfg.dataset, "val", planned_only=False, max_samples=cfg.val_samples)
    if len(train_set) == 0:
        raise ValueError(f"{cfg.dataset} has no planned samples in its train split")
    kind = cfg.model.kind
    metrics: dict = {}
    for epoch in range(start_epoch, cfg.epochs):
        if world > 1:
            sampler = DistributedSampler(train_set, num_replicas=world, rank=rank, shuffle=True, seed=cfg.seed)
            sampler.set_epoch(epoch)
        else:  # seeded per epoch, so a resumed run sees the same batches as an uninterrupted one
            sampler = RandomSampler(train_set, generator=torch.Generator().manual_seed(cfg.seed * 100003 + epoch))
        loader = DataLoader(train_set, batch_size=cfg.batch_size, sampler=sampler, num_workers=cfg.workers,
                            drop_last=len(train_set) >= 2 * cfg.batch_size)
        steps = len(loader) if cfg.max_steps_per_epoch is None else min(len(loader), cfg.max_steps_per_epoch)
        model.train()
        sums: dict = {}
        t0 = time.perf_counter()
        progress = Progress(f"train {kind} epoch {epoch + 1}/{cfg.epochs}", steps, unit="batches") \
            if rank == 0 else None
        for step, batch in enumerate(loader):
            if step >= steps:
                break
            batch = {k: v.to(device) for k, v in batch.items()}
            total, terms = loss_for(kind, forward(model, kind, batch), batch, cfg)
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            optimizer.step()
            for name, value in {"loss": total, **terms}.items():
                sums[name] = sums.get(name, 0.0) + float(value.detach())
            if progress:
                progress.update(status=" ".join(f"{k} {v / (step + 1):.4g}" for k, v in sums.items()))
        if progress:
            progress.close()
        if rank != 0:
            continue
        metrics = {"epoch": epoch, "train": {k: v / max(steps, 1) for k, v in sums.items()},
                   "train_time_s": time.perf_counter() - t0}
        metrics["val"] = evaluate(_bare(model), kind, val_set, device, cfg.batch_size, progress_job="validate") \
            if len(val_set) else {}
        metrics["val"]["loss"] = _val_loss(_bare(model), kind, val_set, device, cfg)
        sr = metrics["val"].get("sr", float("nan"))
        improved = (sr > best["sr"]) or (sr == best["sr"] and metrics["val"]["loss"] < best["loss"])
        if improved or best["epoch"] < 0:
            best = {"sr": sr if sr == sr else -1.0, "loss": metrics["val"]["loss"], "epoch": epoch}
        state = {"model": _bare(model).state_dict(), "optimizer": optimizer.state_dict(), "epoch": epoch,
                 "config": cfg.to_dict(), "best": best, "metrics": metrics}
        _save(state, out / "last.pt")
        if best["epoch"] == epoch:
            _save(state, out / "best.pt")
        with open(out / "metrics.jsonl", "a") as fh:
            fh.write(json.dumps(metrics) + "\n")
        print(f"epoch {epoch + 1}/{cfg.epochs}: loss {metrics['train'].get('loss', float('nan')):.4f}, "
              f"val loss {metrics['val']['loss']:.4f}, val SR {100 * sr:.1f}% "
              f"(PPG {100 * metrics['val'].get('teacher_sr', float('nan')):.1f}%), "
              f"TC {metrics['val'].get('tc', float('nan')):.3f}" + (", best" if best["epoch"] == epoch else ""))
    if world > 1:
        dist.barrier()
    return metrics


@torch.no_grad()
def _val_loss(model, kind: str, dataset: PPGDataset, device, cfg: TrainConfig) -> float:
    total, n = 0.0, 0
    loader = DataLoader(dataset, batch_size=cfg.batch_size)
    for batch in loader:
        keep = batch["planned"]
        if not keep.any():
            continue
        batch = {k: v[keep].to(device) for k, v in batch.items()}
        loss, _ = loss_for(kind, forward(model, kind, batch), batch, cfg)
        total += float(loss) * int(keep.sum())
        n += int(keep.sum())
    return total / n if n else float("nan")


def _save(state: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path, device="cpu"):
    """(model in eval mode, TrainConfig, checkpoint dict) from a run folder or a .pt file."""
    path = Path(path)
    if path.is_dir():
        path = path / "best.pt" if (path / "best.pt").is_file() else path / "last.pt"
    state = torch.load(path, map_location=device, weights_only=False)
    cfg = TrainConfig.from_dict(state["config"])
    model = build_model(cfg.model)
    model.load_state_dict(state["model"])
    return model.eval(), cfg, state
