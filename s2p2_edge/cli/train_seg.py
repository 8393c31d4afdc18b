"""``s2p2-edge train-seg``: train the RGB-D obstacle segmentation network (needs the training extra: torch).

Frames come from any ``--camera`` source. ``--labels truth`` trains on the frames' own labels (the
synthetic world's ground truth, a labelled dataset); ``--labels depth`` on the depth segmentation's,
SSLG's self-supervised labels, which is what a user's own unlabelled recordings give. Export the run
with ``s2p2-edge export --run OUT --out SEGNET.onnx`` and give it to serve, bench or PPG as
``--seg-model``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from ..errors import MissingDependencyError, UsageError
from .common import positive_int


def add_parser(sub):
    p = sub.add_parser(
        "train-seg", help="train the RGB-D obstacle segmentation network (needs torch)", description=__doc__
    )
    p.add_argument(
        "--camera",
        default="synthetic:1000",
        help="frames to train on: synthetic[:SEED], dir:PATH or file:REC.bag (default: %(default)s)",
    )
    p.add_argument("--frames", type=positive_int, default=1400, help="frames to take (default: %(default)s)")
    p.add_argument(
        "--scene-frames",
        type=positive_int,
        default=8,
        help="synthetic: frames per scene; frames of one scene share a split (default: %(default)s)",
    )
    p.add_argument(
        "--labels",
        choices=["truth", "depth"],
        default="truth",
        help="the frames' own labels, or the depth segmentation's (self-supervised; what an unlabelled "
        "recording has) (default: %(default)s)",
    )
    p.add_argument("--out", required=True, help="run folder (config.json, metrics.jsonl, last.pt, best.pt)")
    p.add_argument("--epochs", type=positive_int, default=10)
    p.add_argument("--batch-size", type=positive_int, default=12)
    p.add_argument("--lr", type=float, default=2e-3, help="AdamW learning rate, cosine to 1/20 (default: %(default)s)")
    p.add_argument(
        "--init", metavar="CHECKPOINT", help="fine-tune from these weights ('segnet': the shipped checkpoint, or a .pt)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=positive_int, help="CPU threads for torch")
    return p


def run(args) -> int:
    try:
        from s2p2_edge_train import checkpoint_file, segnet
    except ImportError as err:
        raise MissingDependencyError(
            f"training needs the training extra ({err}); install it with: pip install -e '.[train]'"
        ) from None
    if args.lr <= 0:
        raise UsageError(f"--lr must be > 0, got {args.lr}")
    model = segnet.SegNetConfig()
    if args.init:
        args.init = checkpoint_file(args.init)  # 'segnet': the shipped checkpoint
        try:
            _, init_cfg, _ = segnet.load(args.init)
        except ValueError as err:
            raise UsageError(f"--init: {err}") from None
        model = init_cfg.model
        print(
            f"fine-tuning from {args.init}: channels {list(model.channels)}, {init_cfg.labels} labels from "
            f"{init_cfg.source}"
        )
    cfg = segnet.SegTrainConfig(
        source=args.camera,
        frames=args.frames,
        scene_frames=args.scene_frames,
        labels=args.labels,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        init=str(args.init) if args.init else None,
        model=model,
    )
    try:
        best = segnet.train(cfg, args.out, threads=args.threads, report=lambda line: print(line, flush=True))
    except ValueError as err:
        raise UsageError(str(err)) from None
    keys = (
        "epoch",
        "obstacle_recall_fused",
        "obstacle_recall_depth",
        "missed_recall",
        "missed_recall_blind",
        "drivable_precision_fused",
        "drivable_precision_depth",
    )
    print(
        json.dumps(
            {"run": str(Path(args.out)), "best": {k: best.get(k) for k in keys}, "config": dataclasses.asdict(cfg)},
            default=str,
        )
    )
    return 0
