"""``s2p2-edge eval-paper``: the paper's Table II, Fig. 5 and Table III from the project's models and data."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

from ..errors import UsageError
from ..eval_options import SPLITS
from ..nav.sim import FOLLOWERS, SimConfig
from ..paper import PaperReport
from .common import positive_int


def add_parser(sub):
    p = sub.add_parser(
        "eval-paper",
        help="the paper's Table II, Fig. 5 and Table III from this project's models",
        description="Table II (SR/TC of PPG, E3RS, I3RS and RCM on a PPG dataset), Fig. 5 (SR against "
        "costmap quality, PNG) and Table III (closed-loop SR of PRM-APF, PRM-DWA and "
        "PRM-S2P2 indoors and outdoors), written with the command that made them into "
        "OUT/results.md.",
    )
    p.add_argument("--dataset", help="a PPG dataset with ground truth (synthetic) for Table II and Fig. 5")
    p.add_argument("--split", default="test", choices=SPLITS)
    p.add_argument("--max-samples", type=positive_int, default=400)
    p.add_argument(
        "--e3rs",
        default="e3rs",
        help="Table II's E3RS model (.onnx) trained on A* labels (default: the embedded one); Table III runs the "
        "planners --local names",
    )
    p.add_argument(
        "--i3rs",
        default="i3rs",
        help="Table II's I3RS model (.onnx) trained on A* labels (default: the embedded one); Table III runs the "
        "planners --local names",
    )
    p.add_argument(
        "--episodes", type=int, default=10, help="closed-loop episodes per planner and scene (0: no Table III)"
    )
    p.add_argument(
        "--local",
        default="apf,dwa,e3rs,i3rs,astar",
        help="local planners for Table III, comma-separated: names (e3rs and i3rs: the embedded models), exported "
        ".onnx files, each with +guard for serve's check (default: %(default)s)",
    )
    p.add_argument("--scenes", default="indoor,outdoor")
    p.add_argument("--noise", type=float, default=0.05, help="perception noise in the closed-loop runs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--follower",
        choices=sorted(FOLLOWERS),
        default=SimConfig.follower,
        help="the closed-loop runs' path follower, as in `s2p2-edge sim` (default: %(default)s)",
    )
    p.add_argument("--out", required=True, help="folder for results.md, fig5.png and results.json")
    return p


def run(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.dataset is None and args.episodes <= 0:
        raise UsageError("nothing to do: give --dataset (Table II, Fig. 5) and/or --episodes > 0 (Table III)")
    command = "s2p2-edge " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "s2p2-edge eval-paper"
    report = PaperReport(command, say=print)
    if args.dataset is not None:
        report.table_ii(args.dataset, args.split, args.max_samples, args.e3rs, args.i3rs, out)
    if args.episodes > 0:
        report.table_iii(
            [n.strip() for n in args.local.split(",") if n.strip()],
            [s.strip() for s in args.scenes.split(",") if s.strip()],
            args.episodes,
            args.noise,
            args.seed,
            args.follower,
        )
    print(f"wrote {report.write(out)}")
    return 0
