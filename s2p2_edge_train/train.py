"""Training E3RS or I3RS on a PPG dataset: AdamW or SGD, checkpoints and resume, validation every epoch.

One process trains on the CPU (the default here) or one GPU. Several GPUs or machines use
PyTorch's own DistributedDataParallel: launch the same command under ``torchrun``
(``torchrun --nproc-per-node 4 $(which s2p2-edge) train ...``, and ``--nnodes``/``--rdzv-endpoint`` across machines);
every rank trains on its share of each epoch, rank 0 validates, logs and writes checkpoints.

A run folder holds ``config.json``, ``metrics.jsonl`` (one line per epoch: loss terms,
validation SR/TC, and the instruments of :mod:`s2p2_edge_train.diagnostics`: ``dead`` units and
``grad_norm`` per block, the image-blind ablation in ``val``, the ``visual_dead`` and
``image_blind`` flags and their ``warnings``), ``last.pt`` (to resume) and ``best.pt`` (highest
validation SR, then lowest validation loss). Checkpoints also keep ``input_mean``, the mean
images the ablation used.

``detour_weight`` > 1 draws detour samples (:func:`s2p2_edge.ppg.dataset.path_deviation` above
``detour_threshold_m``) that many times as often as straight ones.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler, WeightedRandomSampler

from s2p2_edge.train_options import LR_SCHEDULES, OPTIMIZERS  # the one list each (the CLI's choices)
from s2p2_edge.progress import Progress

from .config import ModelConfig, build_model
from .data import PPGDataset
from .diagnostics import GradientMeter, gradient_blocks, mean_images, verdict, visual_block_names
from .evaluate import evaluate, forward
from .kinds import train_kind

log = logging.getLogger(__name__)


#: The cosine schedule ends at this fraction of the initial learning rate.
COSINE_FLOOR = 0.05


@dataclass
class TrainConfig:
    model: ModelConfig
    dataset: str
    out: str
    epochs: int = 10
    batch_size: int = 8
    lr: float = 1e-3  # for AdamW (the paper's SGD used 1e-4)
    momentum: float = 0.9  # SGD only
    weight_decay: float = 0.0
    optimizer: str = "adamw"  # or 'sgd' (the paper's)
    warmup_steps: int = 0  # linear learning-rate warm-up from 0 over this many steps
    lr_schedule: str = "cosine"  # or 'constant': cosine decays the rate to 1/20 of lr over the epochs
    grad_clip: float | None = None  # clip the gradients' total L2 norm to this
    detour_weight: float = 1.0  # sampling weight of detour samples (1 = uniform sampling)
    detour_threshold_m: float = 0.3  # a PPG path this far off the straight line to its end is a detour
    workers: int = 0
    seed: int = 0
    lambda_er: float = 0.10  # the paper's
    lambda_ir: float = 0.15  # the paper's
    # I3RS: weight of the clearance term (s2p2_edge_train.losses.path_clearance_loss; 0 = the paper's loss)
    lambda_ic: float = 0.0
    clearance_margin_m: float = 0.2  # ... which asks for this much clearance of the labelled costmap's obstacles
    # E3RS: weight of the obstacle term (s2p2_edge_train.losses.mask_obstacle_loss; 0 = the paper's loss)
    lambda_eo: float = 0.0
    val_samples: int = 200  # validation SR/TC on at most this many samples per epoch
    max_steps_per_epoch: int | None = None
    device: str = "auto"
    threads: int | None = None
    init: str | None = None  # start from these weights (fine-tuning): a checkpoint or a run folder
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")
        if not self.detour_weight > 0 or not self.detour_threshold_m >= 0 or self.warmup_steps < 0:
            raise ValueError("detour_weight must be > 0, detour_threshold_m >= 0 and warmup_steps >= 0")
        if not self.lambda_ic >= 0 or not self.clearance_margin_m >= 0:
            raise ValueError("lambda_ic and clearance_margin_m must be >= 0")
        if self.lambda_ic > 0 and ("clearance" not in train_kind(self.model.kind).supports or self.model.modes > 1):
            raise ValueError("the clearance term (lambda_ic) is for an I3RS with one mode, whose output is nodes")
        if not self.lambda_eo >= 0:
            raise ValueError("lambda_eo must be >= 0")
        if self.lambda_eo > 0 and "obstacle" not in train_kind(self.model.kind).supports:
            raise ValueError("the obstacle term (lambda_eo) is for E3RS, whose output is a path mask")

    def to_dict(self) -> dict:
        data = asdict(self)
        data["model"] = self.model.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "TrainConfig":
        data = {**cls.BEFORE_FIELDS, **data}
        data["model"] = ModelConfig.from_dict(data["model"])
        return cls(**data)

    #: What a configuration written before these fields existed trained with.
    BEFORE_FIELDS = {"optimizer": "sgd", "lr_schedule": "constant"}

    #: Fields that do not shape the weights, or may change when a run is resumed.
    RUNTIME_FIELDS = ("out", "epochs", "workers", "device", "threads", "val_samples")
    #: Fields added later, with the value every earlier run had: left out of :meth:`shaping` at that value, so
    #: an earlier run keeps its digest (and can be resumed).
    LATER_FIELDS = {"lambda_ic": 0.0, "clearance_margin_m": 0.2, "lambda_eo": 0.0}

    def shaping(self) -> dict:
        shape = {
            k: v
            for k, v in self.to_dict().items()
            if k not in self.RUNTIME_FIELDS and (k not in self.LATER_FIELDS or v != self.LATER_FIELDS[k])
        }
        if self.lambda_ic == 0:  # the margin shapes nothing without the term
            shape.pop("clearance_margin_m", None)
        shape["model"] = self.model.shaping()
        return shape

    def digest(self) -> str:
        """A hash of everything that shapes the trained weights (written into exported models)."""
        return hashlib.sha256(json.dumps(self.shaping(), sort_keys=True).encode()).hexdigest()[:16]


def loss_for(kind: str, out, batch: dict, cfg: TrainConfig):
    """The loss of ``out`` (:func:`training_output`) on ``batch``: (total, terms), as the kind scores it."""
    return train_kind(kind).loss(out, batch, cfg)


def training_output(model, kind: str, batch: dict):
    """What the loss is computed on: the model's output, or for an I3RS with several modes every mode and the
    scores (:meth:`s2p2_edge_train.i3rs.I3RS.forward_all`)."""
    if getattr(_bare(model), "modes", 1) > 1:  # through the module's own call, so DDP sees it
        return model(batch["rgb"], batch["depth"], batch["goal"], all_modes=True)
    return forward(model, kind, batch)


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


def make_optimizer(model, cfg: TrainConfig) -> torch.optim.Optimizer:
    if cfg.optimizer == "sgd":
        return torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    if cfg.optimizer == "adamw":
        return torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {cfg.optimizer!r}")


def _sampler(train_set: PPGDataset, cfg: TrainConfig, epoch: int, rank: int, world: int, weights):
    """This epoch's order of training samples: seeded per epoch, so a resumed run sees the same batches."""
    generator = torch.Generator().manual_seed(cfg.seed * 100003 + epoch)
    sampler: WeightedRandomSampler | DistributedSampler
    if weights is not None:  # detour oversampling: with replacement; under DDP every rank draws alike, takes its share
        sampler = WeightedRandomSampler(weights, len(train_set), replacement=True, generator=generator)
        return list(sampler)[rank::world] if world > 1 else sampler
    if world > 1:
        sampler = DistributedSampler(train_set, num_replicas=world, rank=rank, shuffle=True, seed=cfg.seed)
        sampler.set_epoch(epoch)
        return sampler
    return RandomSampler(train_set, generator=generator)


def train(cfg: TrainConfig, resume: bool = False, report: Callable[[str], None] | None = None) -> dict:
    """Train; returns the last epoch's metrics. With ``resume``, continue from ``out/last.pt``. ``report``:
    where the per-epoch lines go (the command line prints them; default: this module's log, at info)."""
    report = report or log.info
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
    optimizer = make_optimizer(model, cfg)
    start_epoch, best = 0, {"sr": -1.0, "loss": math.inf, "epoch": -1}
    if cfg.init and not resume:
        fresh = load_weights(model, cfg.init, cfg.model, device)["fresh_layers"]
        if fresh and rank == 0:
            report(f"from {cfg.init}: every weight but {', '.join(fresh)} (new: another {'/'.join(RESHAPING_FIELDS)})")
    if resume:
        state = torch.load(out / "last.pt", map_location=device, weights_only=False)
        if TrainConfig.from_dict(state["config"]).digest() != cfg.digest():
            raise ValueError(
                f"{out / 'last.pt'} was trained with another configuration; only the number of "
                "epochs and the machine settings may change on --resume"
            )
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        start_epoch, best = state["epoch"] + 1, state["best"]
    elif rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
        (out / "metrics.jsonl").write_text("")
    grads = GradientMeter(gradient_blocks(model))
    visual_blocks = visual_block_names(model)
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )

    train_set = PPGDataset(cfg.dataset, "train", planned_only=True)
    val_set = PPGDataset(cfg.dataset, "val", planned_only=False, max_samples=cfg.val_samples)
    if len(train_set) == 0:
        raise ValueError(f"{cfg.dataset} has no planned samples in its train split")
    kind = cfg.model.kind
    weights = train_set.detour_weights(cfg.detour_weight, cfg.detour_threshold_m) if cfg.detour_weight != 1.0 else None
    # the image-blind ablation's inputs: the per-pixel mean images of the training split
    blind = mean_images(train_set, kind) if rank == 0 and len(val_set) else None
    metrics: dict = {}
    for epoch in range(start_epoch, cfg.epochs):
        loader = DataLoader(
            train_set,
            batch_size=cfg.batch_size,
            num_workers=cfg.workers,
            sampler=_sampler(train_set, cfg, epoch, rank, world, weights),
            drop_last=len(train_set) >= 2 * cfg.batch_size,
        )
        steps = len(loader) if cfg.max_steps_per_epoch is None else min(len(loader), cfg.max_steps_per_epoch)
        model.train()
        sums: dict = {}
        grads.reset()
        t0 = time.perf_counter()
        progress = (
            Progress(f"train {kind} epoch {epoch + 1}/{cfg.epochs}", steps, unit="batches") if rank == 0 else None
        )
        for step, batch in enumerate(loader):
            if step >= steps:
                break
            rate = learning_rate(cfg, epoch * steps + step, cfg.epochs * steps)
            for group in optimizer.param_groups:
                group["lr"] = rate
            batch = {k: v.to(device) for k, v in batch.items()}
            total, terms = loss_for(kind, training_output(model, kind, batch), batch, cfg)
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            grads.step()
            if cfg.grad_clip:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            optimizer.step()
            for name, value in {"loss": total, **terms}.items():
                sums[name] = sums.get(name, 0.0) + float(value.detach())
            if progress:
                progress.update(status=" ".join(f"{k} {v / (step + 1):.4g}" for k, v in sums.items()))
        if progress:
            progress.close()
        if rank != 0:
            continue
        metrics = {
            "epoch": epoch,
            "train": {k: v / max(steps, 1) for k, v in sums.items()},
            "train_time_s": time.perf_counter() - t0,
            "grad_norm": grads.means(),
        }
        t1 = time.perf_counter()
        metrics["val"] = (
            evaluate(
                _bare(model),
                kind,
                val_set,
                device,
                cfg.batch_size,
                progress_job="validate",
                blind=blind,
                dead_units=True,
            )
            if len(val_set)
            else {}
        )
        metrics["dead"] = metrics["val"].pop("dead", {})
        metrics["val"]["loss"] = _val_loss(_bare(model), kind, val_set, device, cfg)
        metrics["val_time_s"] = time.perf_counter() - t1
        metrics.update(verdict(kind, metrics["dead"], metrics["val"], visual_blocks))
        sr = metrics["val"].get("sr", float("nan"))
        improved = (sr > best["sr"]) or (sr == best["sr"] and metrics["val"]["loss"] < best["loss"])
        if improved or best["epoch"] < 0:
            best = {"sr": sr if sr == sr else -1.0, "loss": metrics["val"]["loss"], "epoch": epoch}
        state = {
            "model": _bare(model).state_dict(),
            "optimizer": optimizer.state_dict(),
            "epoch": epoch,
            "config": cfg.to_dict(),
            "best": best,
            "metrics": metrics,
            "input_mean": blind,
        }
        _save(state, out / "last.pt")
        if best["epoch"] == epoch:
            _save(state, out / "best.pt")
        with open(out / "metrics.jsonl", "a") as fh:
            fh.write(json.dumps(metrics) + "\n")
        report(epoch_line(metrics, cfg, best["epoch"] == epoch, visual_blocks))
    if world > 1:
        dist.barrier()
    return metrics


def _group(name: str) -> str:
    return name.split(".")[0]


def epoch_line(metrics: dict, cfg: TrainConfig, is_best: bool, visual_blocks: list[str]) -> str:
    """The epoch's summary line (and a WARNING line when the visual features are dead or ignored)."""
    val, sr = metrics["val"], metrics["val"].get("sr", float("nan"))
    text = (
        f"epoch {metrics['epoch'] + 1}/{cfg.epochs}: loss {metrics['train'].get('loss', float('nan')):.4f}, "
        f"val loss {val['loss']:.4f}, val SR {100 * sr:.1f}% "
        f"(PPG {100 * val.get('teacher_sr', float('nan')):.1f}%), "
        f"TC {val.get('tc', float('nan')):.3f}" + (", best" if is_best else "")
    )
    if "blind_sr" in val:
        moved = (
            f"nodes move {val['blind_node_diff_m']:.3f} m"
            if "blind_node_diff_m" in val
            else f"mask IoU {val['blind_mask_iou']:.2f}"
        )
        text += f"; image-blind SR {100 * val['blind_sr']:.1f}%, {moved}"
    dead = metrics.get("dead", {})
    if dead:
        groups: dict = {}
        for name, frac in dead.items():
            groups[_group(name)] = max(groups.get(_group(name), 0.0), frac)
        text += "; dead units (worst block) " + " ".join(f"{g} {100 * f:.0f}%" for g, f in groups.items())
    norms: dict = {}
    for name, value in metrics.get("grad_norm", {}).items():
        norms[_group(name)] = norms.get(_group(name), 0.0) + value * value
    if norms:
        text += "; |grad| " + " ".join(f"{g} {v**0.5:.2g}" for g, v in norms.items())
    for warning in metrics.get("warnings", []):
        text += f"\nWARNING: {warning}"
    return text


@torch.no_grad()
def _val_loss(model, kind: str, dataset: PPGDataset, device, cfg: TrainConfig) -> float:
    total, n = 0.0, 0
    loader = DataLoader(dataset, batch_size=cfg.batch_size)
    for batch in loader:
        keep = batch["planned"]
        if not keep.any():
            continue
        batch = {k: v[keep].to(device) for k, v in batch.items()}
        loss, _ = loss_for(kind, training_output(model, kind, batch), batch, cfg)
        total += float(loss) * int(keep.sum())
        n += int(keep.sum())
    return total / n if n else float("nan")


def learning_rate(cfg: TrainConfig, step: int, total_steps: int) -> float:
    """The rate at global ``step`` of ``total_steps``: linear warm-up, then constant or cosine down to the floor."""
    rate = cfg.lr
    if cfg.lr_schedule == "cosine" and total_steps > 1:
        progress = min(1.0, step / (total_steps - 1))
        rate = cfg.lr * (COSINE_FLOOR + (1.0 - COSINE_FLOOR) * 0.5 * (1.0 + math.cos(math.pi * progress)))
    if cfg.warmup_steps:
        rate *= min(1.0, (step + 1) / cfg.warmup_steps)
    return rate


#: Fields a fine-tune may change from its ``--init`` checkpoint, with the parameters (name prefixes) they shape:
#: those start new, every other weight is loaded.
RESHAPING_FIELDS = {"visual_pool": ("visual.",), "modes": ("mode_vectors", "mode_score.")}
#: Modalities a fine-tune may widen (checkpoint's, asked): the new input's first channels are the old input
#: (``geometry``'s first channel is the ``depth`` input), so a weight that takes more input channels keeps the
#: checkpoint's on those and starts at zero on the others: the widened model starts computing what the old did.
WIDENING_MODALITIES = {("rgbd", "rgbg")}


def load_weights(model, path: str | Path, model_config: ModelConfig, device="cpu") -> dict:
    """Put the weights of checkpoint ``path`` into ``model`` (fine-tuning); they must be of the same network,
    but for :data:`RESHAPING_FIELDS`. The returned checkpoint's ``fresh_layers`` names the parameters that
    did not come from it (empty when the networks are the same)."""
    state = _read_checkpoint(path, device)
    theirs = ModelConfig.from_dict(TrainConfig.from_dict(state["config"]).model.to_dict())
    mine, other = model_config.to_dict(), theirs.to_dict()
    sized = mine["visual_pool"] == other["visual_pool"] == "spatial"
    if sized and (mine["input_height"], mine["input_width"]) != (other["input_height"], other["input_width"]):
        raise ValueError(
            f"{path} is a spatial-pooling I3RS for {other['input_height']}x{other['input_width']} "
            f"images; it cannot fine-tune at {mine['input_height']}x{mine['input_width']}"
        )
    reshaped = [k for k in RESHAPING_FIELDS if mine[k] != other[k]]
    widened = (other["modality"], mine["modality"]) in WIDENING_MODALITIES
    for name in ("input_height", "input_width", *RESHAPING_FIELDS, *(("modality",) if widened else ())):
        mine.pop(name), other.pop(name)
    if mine != other:
        diff = {k: (other[k], mine[k]) for k in mine if mine[k] != other[k]}
        raise ValueError(f"{path} holds another network than the one asked for (checkpoint vs asked: {diff})")
    weights = {k: v.float() if v.is_floating_point() else v for k, v in state["model"].items()}
    state["fresh_layers"] = []
    own = model.state_dict()
    if widened:
        weights = {k: _widened(v, own[k]) if k in own else v for k, v in weights.items()}
    if not reshaped:
        model.load_state_dict(weights)
        return state
    fresh = tuple(prefix for name in reshaped for prefix in RESHAPING_FIELDS[name])
    kept = {k: v for k, v in weights.items() if k in own and own[k].shape == v.shape and not k.startswith(fresh)}
    model.load_state_dict(kept, strict=False)
    state["fresh_layers"] = sorted(set(own) - set(kept))
    return state


def _widened(theirs: torch.Tensor, mine: torch.Tensor) -> torch.Tensor:
    """``theirs`` in ``mine``'s shape where ``mine`` takes more input channels (dimension 1; zero on the new
    ones); else ``theirs`` as it is."""
    if (
        theirs.dim() < 2
        or theirs.shape == mine.shape
        or theirs.shape[0] != mine.shape[0]
        or theirs.shape[2:] != mine.shape[2:]
        or theirs.shape[1] > mine.shape[1]
    ):
        return theirs
    out = torch.zeros_like(mine)
    out[:, : theirs.shape[1]] = theirs
    return out


def save_release(path_or_state, out: str | Path) -> Path:
    """A checkpoint to ship: the weights in fp16, the configuration, the last metrics and the training split's
    mean images (for the image-blind ablation); no optimiser state. Loads with :func:`load_checkpoint` and
    fine-tunes with ``train --init``."""
    state = path_or_state if isinstance(path_or_state, dict) else _read_checkpoint(path_or_state)
    half = lambda t: t.half() if torch.is_tensor(t) and t.is_floating_point() else t  # noqa: E731
    slim = {
        "model": {k: half(v) for k, v in state["model"].items()},
        "config": state["config"],
        "epoch": state.get("epoch"),
        "metrics": state.get("metrics"),
        "best": state.get("best"),
        "input_mean": None if state.get("input_mean") is None else {k: half(v) for k, v in state["input_mean"].items()},
        "release": True,
    }
    out = Path(out)
    _save(slim, out)
    return out


def _read_checkpoint(path: str | Path, device="cpu") -> dict:
    path = Path(path)
    if path.is_dir():
        path = path / "best.pt" if (path / "best.pt").is_file() else path / "last.pt"
    if not path.is_file():
        raise ValueError(f"no checkpoint at {path}")
    try:
        return torch.load(path, map_location=device, weights_only=False)
    except Exception as err:  # noqa: BLE001 - a truncated or foreign file: say which and why
        raise ValueError(f"{path} is not a readable checkpoint ({type(err).__name__}: {err})") from None


def _save(state: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path, device="cpu"):
    """(model in eval mode, TrainConfig, checkpoint dict) from a run folder or a .pt file."""
    state = _read_checkpoint(path, device)
    cfg = TrainConfig.from_dict(state["config"])
    model = build_model(cfg.model)
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state["model"].items()})
    if state.get("input_mean") is not None:
        state["input_mean"] = {k: v.float() if torch.is_tensor(v) else v for k, v in state["input_mean"].items()}
    return model.eval(), cfg, state
