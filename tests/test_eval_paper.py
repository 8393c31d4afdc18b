"""eval-paper end to end on a tiny dataset and one closed-loop episode per planner and scene."""

import json
import subprocess
import sys
from pathlib import Path

import cv2

REPO = Path(__file__).resolve().parents[1]


def cli(*args, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *map(str, args)], capture_output=True, text=True, cwd=REPO, timeout=timeout
    )


def test_eval_paper_writes_tables_and_the_fig5_png(tmp_path):
    ds = tmp_path / "ds"
    r = cli(
        "ppg",
        "--camera",
        "synthetic:6",
        "--frames",
        10,
        "--goals-per-frame",
        3,
        "--input-size",
        "128x192",
        "--noise",
        "0.05",
        "--out",
        ds,
    )
    assert r.returncode == 0, r.stderr
    out = tmp_path / "paper"
    r = cli(
        "eval-paper",
        "--dataset",
        ds,
        "--split",
        "all",
        "--max-samples",
        12,
        "--episodes",
        1,
        "--local",
        "apf,astar",
        "--scenes",
        "indoor",
        "--out",
        out,
    )
    assert r.returncode == 0, r.stderr
    data = json.loads((out / "results.json").read_text())
    table = data["table_ii"]
    for col in ("PPG A*", "PPG JPS", "PPG RRT*", "PPG PRM", "E3RS A*", "I3RS A*", "RCM (0.01) A*", "RCM (0.1) PRM"):
        assert 0.0 <= table[col]["sr"] <= 1.0, col
    assert set(data["table_iii"]) == {"APF", "ASTAR"} and data["table_iii"]["APF"]["indoor"]["episodes"] == 1
    fig = cv2.imread(str(out / "fig5.png"))
    assert fig is not None and fig.shape[0] > 200 and fig.std() > 5  # a drawn chart, not a blank image
    md = (out / "results.md").read_text()
    assert "Table II" in md and "Table III" in md and "PRM-APF" in md and "eval-paper" in md
    assert "Traceback" not in r.stderr and "eval-paper: Table III" in r.stderr  # progress is shown


def test_eval_paper_without_work_is_a_usage_error(tmp_path):
    r = cli("eval-paper", "--episodes", 0, "--out", tmp_path / "x")
    assert r.returncode == 2 and "nothing to do" in r.stderr
