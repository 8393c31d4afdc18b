"""``s2p2-edge eval``: SR and TC of a trained model next to the PPG planner that labelled its data."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import UsageError
from .common import positive_int
from .train import import_training


def add_parser(sub):
    p = sub.add_parser("eval", help="SR and TC of a trained model on a dataset's test split (needs torch)",
                       description="Score a trained E3RS/I3RS and the PPG planner that made its labels on the "
                                   "ground truth, in the layout of the paper's Table II.")
    p.add_argument("--model", required=True, help="a run folder (its best.pt) or a checkpoint .pt")
    p.add_argument("--dataset", required=True, help="a folder written by s2p2-edge ppg")
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument("--max-samples", type=positive_int)
    p.add_argument("--batch-size", type=positive_int, default=8)
    p.add_argument("--json", help="also write the result to this JSON file")
    return p


def run(args) -> int:
    _, train = import_training()
    from models.data import PPGDataset
    from models.evaluate import evaluate, table

    path = Path(args.model)
    if not path.exists():
        raise UsageError(f"{path} does not exist")
    model, cfg, _ = train.load_checkpoint(path)
    data = PPGDataset(args.dataset, args.split, planned_only=False, max_samples=args.max_samples)
    if len(data) == 0:
        raise UsageError(f"the {args.split} split of {args.dataset} holds no samples")
    result = evaluate(model, cfg.model.kind, data, "cpu", args.batch_size)
    planner = data.manifest["config"]["planner"]
    print(table(cfg.model.kind, planner, result))
    if args.json:
        Path(args.json).write_text(json.dumps({"model": str(path), "dataset": args.dataset, "split": args.split,
                                               "planner": planner, **result}, indent=2) + "\n")
    return 0
