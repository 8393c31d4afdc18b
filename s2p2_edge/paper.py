"""The paper's tables from the project's own models and data: Table II, Fig. 5 and Table III.

* Table II: SR and TC on a PPG dataset for the PPG planners, E3RS and I3RS (the runtime models; ours
  are trained on A* labels only, so their other planner columns stay empty) and RCM with two risk
  bounds (:func:`s2p2_edge.evaluation.compare_on_dataset`).
* Fig. 5: SR against the quality of the perceived costmap (Birk's distance D, six equal-count
  bins), PPG A* next to the learned models, drawn as a PNG (:func:`draw_quality_curve`).
* Table III: closed-loop SR of PRM-APF, PRM-DWA and PRM-S2P2 (and any other local planner) in
  indoor and outdoor worlds (:mod:`s2p2_edge.nav.sim`).
"""

from __future__ import annotations

import numpy as np

from .evaluation import TITLES

COLOURS = [(200, 80, 30), (40, 40, 220), (40, 160, 40), (0, 140, 255), (200, 40, 200), (120, 120, 120)]


def draw_quality_curve(curve: list[dict], names: list[str], width: int = 760, height: int = 460) -> np.ndarray:
    """SR (%) per costmap-distance bin, one line per column, as a BGR image (the paper's Fig. 5)."""
    import cv2

    img = np.full((height, width, 3), 255, np.uint8)
    font, black, grey = cv2.FONT_HERSHEY_SIMPLEX, (30, 30, 30), (200, 200, 200)
    left, right, top, bottom = 70, width - 20, 50, height - 70
    cv2.putText(img, "SR against perceived-costmap quality (Fig. 5)", (left, 30), font, 0.6, black, 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (right, bottom), grey, 1)
    for pct in range(0, 101, 20):
        y = bottom - (bottom - top) * pct // 100
        cv2.line(img, (left, y), (right, y), grey, 1)
        cv2.putText(img, f"{pct}%", (20, y + 4), font, 0.4, black, 1, cv2.LINE_AA)
    n = len(curve)
    xs = [left + (right - left) * (i + 0.5) / max(n, 1) for i in range(n)]
    for i, b in enumerate(curve):
        text = f"{b['d_min']:.2f}-{b['d_max']:.2f}"
        cv2.putText(img, text, (int(xs[i]) - 4 * len(text), bottom + 18), font, 0.38, black, 1, cv2.LINE_AA)
        cv2.putText(img, f"n={b['n']}", (int(xs[i]) - 18, bottom + 34), font, 0.35, black, 1, cv2.LINE_AA)
    cv2.putText(img, "costmap distance D (m), worse to the right", (right - 330, height - 12), font, 0.45, black, 1,
                cv2.LINE_AA)
    for k, name in enumerate(names):
        colour = COLOURS[k % len(COLOURS)]
        pts = np.array([[xs[i], bottom - (bottom - top) * b["sr"][k]] for i, b in enumerate(curve)], np.int32)
        if len(pts) >= 2:
            cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, (int(p[0]), int(p[1])), 4, colour, -1, cv2.LINE_AA)
        lx = left + 10 + 160 * k
        cv2.rectangle(img, (lx, top + 8), (lx + 14, top + 20), colour, -1)
        cv2.putText(img, name, (lx + 20, top + 19), font, 0.45, black, 1, cv2.LINE_AA)
    return img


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
