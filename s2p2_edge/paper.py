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

import numpy as np

from .evaluation import TITLES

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
    head = "| approach | " + " | ".join(f"SR ({s})" for s in scenes) + " | " + \
        " | ".join(f"collisions ({s})" for s in scenes) + " | " + " | ".join(f"TC ({s})" for s in scenes) + " |"
    lines = [head, "|---" * (1 + 3 * len(scenes)) + "|"]
    for name, by_scene in rows.items():
        cells = [f"{100 * by_scene[s]['sr']:.0f} % of {by_scene[s]['episodes']}" for s in scenes]
        cells += [f"{100 * by_scene[s]['collision_rate']:.0f} %" for s in scenes]
        cells += ["-" if not np.isfinite(by_scene[s]["turning_cost"]) else f"{by_scene[s]['turning_cost']:.3f}"
                  for s in scenes]
        lines.append(f"| PRM-{name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
