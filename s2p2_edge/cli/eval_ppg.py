"""``s2p2-edge eval-ppg``: SR and TC of the PPG planners and the RCM baseline on a PPG dataset.

Every planner plans, for every sample of the split, from the robot to the sample's goal on the
*perceived* costmap stored with the frame (or on the RCM costmap built from the same points),
and the 25-node path is scored against the frame's *ground-truth* costmap, as the paper's
Table II does for its 'Traditional (PPG)' and RCM columns.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import UsageError
from ..eval_options import SPLITS
from ..evaluation import PAPER_ORDER, compare_on_dataset, format_table_ii, quality_curve
from ..ppg import dataset as ds
from ..ppg.planners import PLANNERS
from .common import check_output_file, positive_int


def add_parser(sub):
    p = sub.add_parser(
        "eval-ppg", help="SR and TC of the PPG planners and RCM on a dataset (Table II)", description=__doc__
    )
    p.add_argument("--dataset", required=True, help="a folder written by s2p2-edge ppg")
    p.add_argument("--split", default="test", choices=SPLITS)
    p.add_argument("--planners", default=",".join(PAPER_ORDER), help="comma-separated (default: all four)")
    p.add_argument("--rcm", default="0.01,0.1", help="RCM risk bounds, comma-separated ('' for none)")
    p.add_argument("--max-samples", type=positive_int, help="evaluate at most this many samples")
    p.add_argument("--tolerance", type=float, default=0.5, help="goal tolerance in metres (default: 0.5)")
    p.add_argument("--bins", type=positive_int, default=6, help="costmap-quality bins for the SR curve (Fig. 5)")
    p.add_argument("--json", help="also write the results to this JSON file")
    return p


def run(args) -> int:
    check_output_file(args.json, "--json")  # before the work, not after it
    root = Path(args.dataset)
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    unknown = [p for p in planners if p not in PLANNERS]
    if unknown:
        raise UsageError(f"unknown planner(s) {', '.join(unknown)}; choose from {', '.join(sorted(PLANNERS))}")
    try:
        deltas = [float(d) for d in args.rcm.split(",") if d.strip()]
    except ValueError:
        raise UsageError(f"--rcm takes risk bounds like 0.01,0.1, got '{args.rcm}'") from None
    ds.read_manifest(root)  # a clear error for a folder that is not a dataset
    out = compare_on_dataset(
        root, args.split, planners, deltas, max_samples=args.max_samples, tolerance_m=args.tolerance
    )
    columns, tallies = out["columns"], out["tallies"]
    print(format_table_ii(columns, tallies))
    curve = quality_curve(out["per_sample"], columns, args.bins)
    print()
    print(curve["text"])
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "dataset": str(root),
                    "split": args.split,
                    "samples": out["samples"],
                    "results": [
                        {
                            "group": g,
                            "planner": n,
                            "delta": d,
                            "sr": tallies[(g, n, d)].success_rate,
                            "tc": tallies[(g, n, d)].mean_turning_cost,
                        }
                        for g, n, d in columns
                    ],
                    "quality_curve": curve["data"],
                },
                indent=2,
            )
            + "\n"
        )
    return 0
