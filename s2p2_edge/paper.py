"""The paper's tables from the project's own models and data: Table II, Fig. 5 and Table III.

* Table II: SR and TC on a PPG dataset for the PPG planners, E3RS and I3RS (the runtime models; ours
  are trained on A* labels only, so their other planner columns stay empty) and RCM with two risk
  bounds (:func:`s2p2_edge.evaluation.compare_on_dataset`).
* Fig. 5: SR against the quality of the perceived costmap (Birk's distance D, six equal-count
  bins), PPG A* next to the learned models, drawn as a PNG (:func:`s2p2_edge.plots.quality_curve_figure`).
* Table III: closed-loop SR of PRM-APF, PRM-DWA and PRM-S2P2 (and any other local planner) in
  indoor and outdoor worlds (:mod:`s2p2_edge.nav.sim`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .evaluation import PAPER_ORDER, TITLES, compare_on_dataset, format_table_ii, quality_curve
from .progress import Progress


def column_name(col: tuple) -> str:
    group, planner, _ = col
    return f"{group} {TITLES.get(planner, planner)}"


def table_ii_markdown(columns, tallies) -> str:
    head = "| | " + " | ".join(column_name(c) for c in columns) + " |"
    rule = "|---" * (len(columns) + 1) + "|"
    sr = "| SR | " + " | ".join(f"{100 * tallies[c].success_rate:.1f} %" for c in columns) + " |"
    tc = "| TC | " + " | ".join(f"{tallies[c].mean_turning_cost:.3f}" for c in columns) + " |"
    return "\n".join([head, rule, sr, tc])


def table_iii_markdown(rows: dict[str, dict[str, dict]], scenes: list[str]) -> str:
    """``rows[planner][scene]`` is a :func:`s2p2_edge.nav.sim.summarise` result."""
    head = (
        "| approach | "
        + " | ".join(f"SR ({s})" for s in scenes)
        + " | "
        + " | ".join(f"collisions ({s})" for s in scenes)
        + " | "
        + " | ".join(f"TC ({s})" for s in scenes)
        + " |"
    )
    lines = [head, "|---" * (1 + 3 * len(scenes)) + "|"]
    for name, by_scene in rows.items():
        cells = [f"{100 * by_scene[s]['sr']:.0f} % of {by_scene[s]['episodes']}" for s in scenes]
        cells += [f"{100 * by_scene[s]['collision_rate']:.0f} %" for s in scenes]
        cells += [
            "-" if not np.isfinite(by_scene[s]["turning_cost"]) else f"{by_scene[s]['turning_cost']:.3f}"
            for s in scenes
        ]
        lines.append(f"| PRM-{name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


@dataclass
class PaperReport:
    """``s2p2-edge eval-paper``'s results.md and results.json, section by section; ``say`` gets each table as
    text as it is made (the command prints it)."""

    command: str
    say: Callable[[str], None] = lambda text: None
    markdown: list[str] = field(default_factory=list)
    data: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.markdown.append(
            f"# Results: the paper's tables from this project\n\nMade by `{self.command}` on "
            f"{time.strftime('%Y-%m-%d')}.\n"
        )
        self.data["command"] = self.command

    def table_ii(self, dataset: str, split: str, max_samples: int, e3rs: str, i3rs: str, out: Path) -> None:
        """Table II (PPG's planners, E3RS, I3RS and RCM on ``dataset``) and Fig. 5 (``out``/fig5.png)."""
        from .planner import make_path_planner
        from .plots import pyplot, quality_curve_figure
        from .ppg import dataset as ds

        ds.read_manifest(Path(dataset))
        pyplot()  # Fig. 5 needs matplotlib: say so before the work, not after it
        learned = {("E3RS", "astar"): make_path_planner(e3rs), ("I3RS", "astar"): make_path_planner(i3rs)}
        res = compare_on_dataset(
            dataset, split, list(PAPER_ORDER), [0.01, 0.1], learned, max_samples=max_samples, job="eval-paper: Table II"
        )
        columns, tallies = res["columns"], res["tallies"]
        self.say(format_table_ii(columns, tallies))
        self.markdown += [
            f"## Table II: SR and TC on {res['samples']} {split} samples of `{dataset}`\n",
            table_ii_markdown(columns, tallies),
            "",
            "E3RS and I3RS are trained on A* labels only (the paper trains one model per planner).\n",
        ]
        fig_cols = [c for c in columns if c[2] is None and c[1] == "astar"]
        curve = quality_curve(res["per_sample"], fig_cols, 6)
        self.say(curve["text"])
        quality_curve_figure(curve["data"], [column_name(c) for c in fig_cols], out / "fig5.png")
        self.markdown += [
            "## Fig. 5: SR against the perceived costmap's quality\n",
            "![Fig. 5](fig5.png)\n",
            "```",
            curve["text"],
            "```\n",
        ]
        self.data["table_ii"] = {
            column_name(c): {"sr": tallies[c].success_rate, "tc": tallies[c].mean_turning_cost} for c in columns
        }
        self.data["fig5"] = {"columns": [column_name(c) for c in fig_cols], "bins": curve["data"]}

    def table_iii(
        self, planners: list[str], scenes: list[str], episodes: int, noise: float, seed: int, follower: str
    ) -> None:
        """Table III: ``episodes`` closed-loop episodes of each local planner in each scene."""
        from .nav.local_planners import make_local_planner
        from .nav.sim import SimConfig, run_episode, summarise

        rows: dict = {}
        with Progress("eval-paper: Table III", len(scenes) * len(planners) * episodes, unit="episodes") as bar:
            for name in planners:
                planner = make_local_planner(name)
                try:
                    for scene in scenes:
                        cfg = SimConfig(scene=scene, seed=seed, label_noise=noise, follower=follower)
                        results = []
                        for i in range(episodes):
                            results.append(run_episode(planner, cfg, i))
                            bar.update()
                        rows.setdefault(planner.name.upper(), {})[scene] = summarise(results)
                finally:
                    planner.close()
        table = table_iii_markdown(rows, scenes)
        self.say(table)
        self.markdown += [
            f"## Table III: closed-loop SR ({episodes} episodes per cell, perception noise {noise:g}, "
            f"seed {seed}, follower {follower})\n",
            table,
            "",
        ]
        self.data["table_iii"] = rows

    def write(self, out: Path) -> Path:
        """``out``/results.md and results.json; the path of results.md."""
        (out / "results.md").write_text("\n".join(self.markdown) + "\n")
        (out / "results.json").write_text(json.dumps(self.data, indent=2, default=str) + "\n")
        return out / "results.md"
