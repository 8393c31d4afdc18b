"""``s2p2-edge eval``: SR and TC of a trained model next to the PPG planner that labelled its data."""

from __future__ import annotations

import json
from pathlib import Path

from ..eval_options import EVAL_OPTIONS
from ..evaluation import evaluate_model, result_json, table
from ..planner import FRAME_PLANNERS
from ..weights import model_file
from .common import check_output_file
from .options import add_options, resolve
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
    add_options(p, EVAL_OPTIONS, config=True)
    p.add_argument("--json", help="also write the result to this JSON file")
    return p


def run(args) -> int:
    check_output_file(args.json, "--json")  # before the work, not after it
    values = resolve(args, EVAL_OPTIONS)
    model = model_file(values["model"])  # an embedded model by name (i3rs, e3rs): its ONNX file
    ablation = not values["no_ablation"]
    if model.endswith(".onnx") or FRAME_PLANNERS.get(model) is not None:
        name, teacher, result = evaluate_model(
            model, values["dataset"], values["split"], values["max_samples"], ablation
        )
    else:
        import_training()  # a checkpoint needs torch: a one-line error without the training extra
        from s2p2_edge_train.evaluate import evaluate_checkpoint

        name, teacher, result = evaluate_checkpoint(
            model, values["dataset"], values["split"], values["max_samples"], values["batch_size"], ablation
        )
    print(table(name, teacher, result))
    if args.json:
        report = result_json(model, values["dataset"], values["split"], teacher, result)
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    return 0
