"""``s2p2-edge eval``: SR and TC of a trained model next to the PPG planner that labelled its data."""

from __future__ import annotations

import json
import time
from pathlib import Path

from ..errors import UsageError
from .common import check_output_file, positive_int
from ..planner import FRAME_PLANNERS
from ..weights import model_file
from .train import import_training


def add_parser(sub):
    p = sub.add_parser(
        "eval",
        help="SR and TC of a model or planner on a dataset's test split",
        description="Score a trained E3RS/I3RS (a run folder or checkpoint: needs torch), an exported "
        "ONNX model or a PPG planner (astar, jps, prm, rrtstar: through the runtime, no "
        "torch) and the PPG planner that made the labels on the ground truth, in the "
        "layout of the paper's Table II.",
    )
    p.add_argument(
        "--model",
        required=True,
        help="a run folder (its best.pt), a checkpoint .pt, an exported .onnx, an embedded model (i3rs, "
        f"e3rs) or a planner on the frame's costmap ({', '.join(FRAME_PLANNERS.names())})",
    )
    p.add_argument("--dataset", required=True, help="a folder written by s2p2-edge ppg")
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument("--max-samples", type=positive_int)
    p.add_argument("--batch-size", type=positive_int, default=8)
    p.add_argument(
        "--no-ablation",
        action="store_true",
        help="skip the image-blind ablation of a learned model (it runs the model a second time on "
        "every sample, with its image inputs replaced by the split's mean image)",
    )
    p.add_argument("--json", help="also write the result to this JSON file")
    return p


def run(args) -> int:
    check_output_file(args.json, "--json")  # before the work, not after it
    args.model = model_file(args.model)  # an embedded model by name (i3rs, e3rs): its ONNX file
    if args.model.endswith(".onnx") or FRAME_PLANNERS.get(args.model) is not None:
        return _run_runtime(args)
    _, train = import_training()
    from ..evaluation import oracle_on_samples
    from ..ppg import dataset as ds
    from s2p2_edge_train.data import PPGDataset
    from s2p2_edge_train.evaluate import evaluate

    path = Path(args.model)
    if not path.exists():
        raise UsageError(f"{path} does not exist")
    model, cfg, _ = train.load_checkpoint(path)
    data = PPGDataset(args.dataset, args.split, planned_only=False, max_samples=args.max_samples)
    if len(data) == 0:
        raise UsageError(f"the {args.split} split of {args.dataset} holds no samples")
    blind, mean_s = None, 0.0
    if not args.no_ablation:
        from s2p2_edge_train.diagnostics import mean_images

        t = time.perf_counter()
        blind = mean_images(PPGDataset(args.dataset, args.split, planned_only=False), cfg.model.kind)
        mean_s = time.perf_counter() - t
    result = evaluate(model, cfg.model.kind, data, "cpu", args.batch_size, blind=blind)
    if blind is not None:
        from s2p2_edge_train.kinds import train_kind

        result.update(
            {
                "blind_samples": result["samples"],
                "mean_images_s": mean_s,
                "blind_inputs": [n for n in train_kind(cfg.model.kind).graph_inputs(cfg.model) if n in blind],
            }
        )
    result["ground_truth"] = all(
        ds.read_frame(Path(args.dataset), index).truth is not None
        for index in dict.fromkeys(index for index, _ in data.items)
    )
    result.update(oracle_on_samples(args.dataset, data.items))
    _print(args, cfg.model.kind.upper(), data.manifest["config"]["planner"], result)
    return 0


def _run_runtime(args) -> int:
    """ONNX models and classical planners through the runtime's one planning call."""
    from ..evaluation import evaluate_planner
    from ..planner import make_path_planner
    from ..ppg import dataset as ds

    manifest = ds.read_manifest(Path(args.dataset))
    if args.model.endswith(".onnx") and not Path(args.model).is_file():
        raise UsageError(f"{args.model} does not exist")
    planner = make_path_planner(args.model)
    result = evaluate_planner(planner, args.dataset, args.split, args.max_samples, ablation=not args.no_ablation)
    if result["samples"] == 0:
        raise UsageError(f"the {args.split} split of {args.dataset} holds no samples")
    name = planner.engine.meta.kind.upper() if hasattr(planner, "engine") else args.model
    _print(args, name, manifest["config"]["planner"], result)
    return 0


def _print(args, name: str, teacher: str, result: dict) -> None:
    from ..evaluation import result_rows, table

    print(table(name, teacher, result))
    if args.json:
        rows = {"rows": result_rows(result)} if any(k in result for k in ("oracle_sr", "oracle_unavailable")) else {}
        Path(args.json).write_text(
            json.dumps(
                {
                    "model": args.model,
                    "dataset": args.dataset,
                    "split": args.split,
                    "planner": teacher,
                    **result,
                    **rows,
                },
                indent=2,
            )
            + "\n"
        )
