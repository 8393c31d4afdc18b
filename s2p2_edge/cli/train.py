"""``s2p2-edge train``: train E3RS or I3RS on a PPG dataset (needs the training extra: torch)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..errors import MissingDependencyError, UsageError
from ..ppg import dataset as ds
from .common import positive_int


def add_parser(sub):
    p = sub.add_parser(
        "train",
        help="train E3RS or I3RS on a PPG dataset (needs torch)",
        description="Train a model on the labels `s2p2-edge ppg` wrote. Run it under torchrun for "
        "several GPUs or machines.",
    )
    p.add_argument("--model", required=True, choices=["e3rs", "i3rs"])
    p.add_argument("--dataset", required=True, help="a folder written by s2p2-edge ppg")
    p.add_argument("--out", required=True, help="run folder (config.json, metrics.jsonl, last.pt, best.pt)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last.pt")
    p.add_argument("--epochs", type=positive_int, default=10)
    p.add_argument("--batch-size", type=positive_int, default=8)
    p.add_argument(
        "--optimizer",
        choices=["adamw", "sgd"],
        default="adamw",
        help="adamw (default) or sgd (the paper's; with momentum)",
    )
    p.add_argument(
        "--lr",
        type=float,
        default=1e-3,
        help="learning rate (default 1e-3, for adamw; the paper's SGD used 1e-4; SGD at 0.01 killed the "
        "first embedded I3RS's visual features, see docs/training.md)",
    )
    p.add_argument("--momentum", type=float, default=0.9, help="SGD momentum")
    p.add_argument("--weight-decay", type=float, default=0.0)
    p.add_argument("--warmup-steps", type=int, default=0, help="linear learning-rate warm-up over this many steps")
    p.add_argument(
        "--lr-schedule",
        choices=["cosine", "constant"],
        default="cosine",
        help="cosine (default: down to 1/20 of --lr by the last epoch; it spans --epochs, so resume with "
        "the same --epochs) or constant",
    )
    p.add_argument(
        "--init",
        metavar="CHECKPOINT",
        help="fine-tune: start from these weights (i3rs or e3rs: the shipped checkpoints, a .pt or a run "
        "folder); the network's shape (depth, width, modality, head) comes from the checkpoint",
    )
    p.add_argument("--grad-clip", type=float, help="clip the gradients' total L2 norm to this")
    p.add_argument(
        "--detour-weight",
        type=float,
        default=1.0,
        help="draw detour samples (PPG path > --detour-threshold off the straight line) this many times "
        "as often as straight ones (default 1: uniform)",
    )
    p.add_argument("--detour-threshold", type=float, default=0.3, help="metres (default: %(default)s)")
    p.add_argument(
        "--visual-relu",
        action="store_true",
        help="I3RS: end the visual vector in a ReLU, as the first embedded model did (its visual ReLUs "
        "died; for comparison only)",
    )
    p.add_argument(
        "--visual-pool",
        choices=["mean", "spatial"],
        help="I3RS: how the visual vector comes from the encoder's top feature: mean (global average "
        "pooling; the default, and the shipped models') or spatial (every cell in its place, so "
        "the model knows where obstacles are; with --init the other layers are loaded and this "
        "one starts new)",
    )
    p.add_argument(
        "--modes",
        type=positive_int,
        help="I3RS: paths per goal, each with a learned mode vector, scored; the best-scored one is the "
        "output (default 1, the paper's; trained winner-takes-all, so an obstacle straight ahead is "
        "passed on one side instead of the average of both; with --init the other weights are "
        "loaded)",
    )
    p.add_argument("--workers", type=int, default=0, help="data-loading processes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--depth", type=int, choices=[18, 34, 50], help="ResNet depth (default 18; the paper: 50)")
    p.add_argument("--width", type=float, help="channel width multiplier (default 0.25; 1.0 = RTFNet)")
    p.add_argument(
        "--modality",
        choices=["rgbd", "rgb", "depth", "rgbg"],
        help="I3RS inputs: rgbd (the default), rgb or depth (ablations), or rgbg: RGB and the depth's "
        "geometry (each pixel's height above the ground, through the camera's mount; --init from an "
        "rgbd checkpoint widens its depth input)",
    )
    p.add_argument(
        "--head", choices=["many_to_many", "one_to_many", "fc"], help="I3RS path head (default many_to_many; ablation)"
    )
    p.add_argument("--lambda-er", type=float, default=0.10)
    p.add_argument("--lambda-ir", type=float, default=0.15)
    p.add_argument(
        "--lambda-ic",
        type=float,
        default=0.0,
        help="I3RS: weight of the clearance term, not the paper's (default 0: off): a path pays where it "
        "runs less clear of the labelled costmap's obstacles than its label, so a path straight "
        "through an obstacle is pushed out to one side instead of averaging both (docs/training.md)",
    )
    p.add_argument(
        "--clearance-margin",
        type=float,
        default=0.2,
        help="metres of clearance the term asks for, at most the label's own (default: %(default)s)",
    )
    p.add_argument(
        "--lambda-eo",
        type=float,
        default=0.0,
        help="E3RS: weight of the obstacle term, not the paper's (default 0: off): the mask pays for its "
        "mean probability on the pixels PPG's segmentation marked obstacle, so a band drawn "
        "straight into an obstacle costs what the image shows (docs/training.md)",
    )
    p.add_argument("--val-samples", type=positive_int, default=200)
    p.add_argument("--max-steps-per-epoch", type=positive_int)
    p.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N")
    p.add_argument("--threads", type=positive_int, help="CPU threads for torch")
    return p


def _init_shape(train, args) -> dict:
    """The network shape of the --init checkpoint, which must be of the --model kind."""
    try:
        _, init_cfg, _ = train.load_checkpoint(args.init)
    except ValueError as err:
        raise UsageError(f"--init: {err}") from None
    m = init_cfg.model
    if m.kind != args.model:
        raise UsageError(f"--init {args.init} is an {m.kind.upper()} checkpoint, not {args.model.upper()}")
    print(
        f"fine-tuning from {args.init}: {m.kind} depth {m.depth} width {m.width} {m.modality} {m.head}, "
        f"trained {m.input_height}x{m.input_width}"
    )
    return {
        "depth": m.depth,
        "width": m.width,
        "modality": m.modality,
        "head": m.head,
        "visual_relu": m.visual_relu,
        "coord_relu": m.coord_relu,
        "hidden": m.hidden,
        "coord_dim": m.coord_dim,
        "nodes": m.nodes,
        "visual_pool": m.visual_pool,
        "modes": m.modes,
    }


def import_training():
    try:
        from s2p2_edge_train import config, train
    except ImportError as err:
        raise MissingDependencyError(
            f"training needs the training extra ({err}); install it with: pip install -e '.[train]'"
        ) from None
    return config, train


def run(args) -> int:
    config, train = import_training()
    from s2p2_edge_train import checkpoint_file

    args.init = checkpoint_file(args.init) if args.init else args.init  # a shipped checkpoint by name
    if not (Path(args.dataset) / "manifest.json").is_file():
        raise UsageError(f"{args.dataset} is not a PPG dataset (no manifest.json); make one with s2p2-edge ppg")
    if args.resume and not (Path(args.out) / "last.pt").is_file():
        raise UsageError(f"nothing to resume: {args.out} has no last.pt")
    manifest_cfg = json.loads((Path(args.dataset) / "manifest.json").read_text())["config"]
    shape = {"depth": 18, "width": 0.25, "modality": "rgbd", "head": "many_to_many", "visual_relu": args.visual_relu}
    if args.init:
        shape = _init_shape(train, args)
    asked = {k: getattr(args, k) for k in ("depth", "width", "modality", "head") if getattr(args, k) is not None}
    if args.init and args.visual_relu and not shape["visual_relu"]:
        asked["visual_relu"] = True
    if args.init and (shape["modality"], asked.get("modality")) in train.WIDENING_MODALITIES:
        shape["modality"] = asked["modality"]
    if args.init and any(shape[k] != v for k, v in asked.items()):
        raise UsageError(
            f"--init {args.init} is a {shape} network; leave out the flags that differ from it (asked: {asked})"
        )
    shape.update(asked)
    for name in ("visual_pool", "modes"):  # may differ from --init's: the layers they shape start new
        if getattr(args, name) is not None:
            shape[name] = getattr(args, name)
    try:
        model = config.ModelConfig(
            kind=args.model, input_height=manifest_cfg["height"], input_width=manifest_cfg["width"], **shape
        )
    except ValueError as err:
        raise UsageError(str(err)) from None
    try:
        cfg = train.TrainConfig(
            model=model,
            dataset=str(args.dataset),
            out=str(args.out),
            epochs=args.epochs,
            batch_size=args.batch_size,
            lr=args.lr,
            momentum=args.momentum,
            workers=args.workers,
            seed=args.seed,
            lambda_er=args.lambda_er,
            lambda_ir=args.lambda_ir,
            lambda_ic=args.lambda_ic,
            clearance_margin_m=args.clearance_margin,
            lambda_eo=args.lambda_eo,
            val_samples=args.val_samples,
            max_steps_per_epoch=args.max_steps_per_epoch,
            device=args.device,
            threads=args.threads,
            optimizer=args.optimizer,
            weight_decay=args.weight_decay,
            warmup_steps=args.warmup_steps,
            grad_clip=args.grad_clip,
            detour_weight=args.detour_weight,
            detour_threshold_m=args.detour_threshold,
            lr_schedule=args.lr_schedule,
            init=str(args.init) if args.init else None,
        )
    except ValueError as err:
        raise UsageError(str(err)) from None
    if os.environ.get("RANK", "0") == "0":
        print(ds.format_mix(ds.path_mix(Path(args.dataset), "train", threshold_m=args.detour_threshold)))
    try:
        train.train(cfg, resume=args.resume, report=lambda line: print(line, flush=True))
    except ValueError as err:
        raise UsageError(str(err)) from None
    return 0
