"""``s2p2-edge eval-paper``: the paper's Table II, Fig. 5 and Table III from the project's models and data."""

from __future__ import annotations

import json
import shlex
import sys
import time
from pathlib import Path

from ..errors import UsageError
from ..evaluation import PAPER_ORDER, compare_on_dataset, format_table_ii, quality_curve
from ..nav.local_planners import make_local_planner
from ..nav.sim import FOLLOWERS, SimConfig, run_episode, summarise
from ..paper import column_name, table_ii_markdown, table_iii_markdown
from ..plots import pyplot, quality_curve_figure
from ..planner import make_path_planner
from ..ppg import dataset as ds
from ..progress import Progress
from .common import positive_int


def add_parser(sub):
    p = sub.add_parser("eval-paper", help="the paper's Table II, Fig. 5 and Table III from this project's models",
                       description="Table II (SR/TC of PPG, E3RS, I3RS and RCM on a PPG dataset), Fig. 5 (SR against "
                                   "costmap quality, PNG) and Table III (closed-loop SR of PRM-APF, PRM-DWA and "
                                   "PRM-S2P2 indoors and outdoors), written with the command that made them into "
                                   "OUT/results.md.")
    p.add_argument("--dataset", help="a PPG dataset with ground truth (synthetic) for Table II and Fig. 5")
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument("--max-samples", type=positive_int, default=400)
    p.add_argument("--e3rs", default="e3rs", help="E3RS model (.onnx) trained on A* labels (default: the embedded one)")
    p.add_argument("--i3rs", default="i3rs", help="I3RS model (.onnx) trained on A* labels (default: the embedded one)")
    p.add_argument("--episodes", type=int, default=10, help="closed-loop episodes per planner and scene (0: no "
                                                            "Table III)")
    p.add_argument("--local", default="apf,dwa,e3rs,i3rs,astar",
                   help="local planners for Table III (default: %(default)s)")
    p.add_argument("--scenes", default="indoor,outdoor")
    p.add_argument("--noise", type=float, default=0.05, help="perception noise in the closed-loop runs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--follower", choices=sorted(FOLLOWERS), default=SimConfig.follower,
                   help="the closed-loop runs' path follower, as in `s2p2-edge sim` (default: %(default)s)")
    p.add_argument("--out", required=True, help="folder for results.md, fig5.png and results.json")
    return p


def run(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.dataset is None and args.episodes <= 0:
        raise UsageError("nothing to do: give --dataset (Table II, Fig. 5) and/or --episodes > 0 (Table III)")
    command = "s2p2-edge " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:] else "s2p2-edge eval-paper"
    md = [f"# Results: the paper's tables from this project\n\nMade by `{command}` on {time.strftime('%Y-%m-%d')}.\n"]
    data: dict = {"command": command}
    if args.dataset is not None:
        ds.read_manifest(Path(args.dataset))
        pyplot()  # Fig. 5 needs matplotlib: say so before the work, not after it
        learned = {("E3RS", "astar"): make_path_planner(args.e3rs), ("I3RS", "astar"): make_path_planner(args.i3rs)}
        res = compare_on_dataset(args.dataset, args.split, list(PAPER_ORDER), [0.01, 0.1], learned,
                                 max_samples=args.max_samples, job="eval-paper: Table II")
        columns, tallies = res["columns"], res["tallies"]
        print(format_table_ii(columns, tallies))
        md += [f"## Table II: SR and TC on {res['samples']} {args.split} samples of `{args.dataset}`\n",
               table_ii_markdown(columns, tallies), "",
               "E3RS and I3RS are trained on A* labels only (the paper trains one model per planner).\n"]
        fig_cols = [c for c in columns if c[2] is None and c[1] == "astar"]
        curve = quality_curve(res["per_sample"], fig_cols, 6)
        print(curve["text"])
        quality_curve_figure(curve["data"], [column_name(c) for c in fig_cols], out / "fig5.png")
        md += ["## Fig. 5: SR against the perceived costmap's quality\n", "![Fig. 5](fig5.png)\n", "```",
               curve["text"], "```\n"]
        data["table_ii"] = {column_name(c): {"sr": tallies[c].success_rate, "tc": tallies[c].mean_turning_cost}
                            for c in columns}
        data["fig5"] = {"columns": [column_name(c) for c in fig_cols], "bins": curve["data"]}
    if args.episodes > 0:
        scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
        names = [n.strip() for n in args.local.split(",") if n.strip()]
        rows: dict = {}
        with Progress("eval-paper: Table III", len(scenes) * len(names) * args.episodes, unit="episodes") as bar:
            for name in names:
                planner = make_local_planner(name)
                try:
                    for scene in scenes:
                        cfg = SimConfig(scene=scene, seed=args.seed, label_noise=args.noise, follower=args.follower)
                        results = []
                        for i in range(args.episodes):
                            results.append(run_episode(planner, cfg, i))
                            bar.update()
                        rows.setdefault(planner.name.upper(), {})[scene] = summarise(results)
                finally:
                    planner.close()
        table = table_iii_markdown(rows, scenes)
        print(table)
        md += [f"## Table III: closed-loop SR ({args.episodes} episodes per cell, perception noise {args.noise:g}, "
               f"seed {args.seed}, follower {args.follower})\n", table, ""]
        data["table_iii"] = rows
    (out / "results.md").write_text("\n".join(md) + "\n")
    (out / "results.json").write_text(json.dumps(data, indent=2, default=str) + "\n")
    print(f"wrote {out / 'results.md'}")
    return 0
