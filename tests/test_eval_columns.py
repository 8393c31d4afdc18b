"""`s2p2-edge eval`'s four rows on the same samples (issue 13): oracle (PPG on the ground truth), teacher
(the stored labels), the model and its image-blind ablation (image inputs replaced by the split's mean).

The embedded I3RS plans from its images: the ablation's node difference must say so; of two hand-made ONNX
models, the one whose nodes depend on the RGB must show a clearly larger one than the one that ignores it.
No torch involved.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx", reason="onnx (training extra) builds the test graph")
from onnx import TensorProto, helper  # noqa: E402

from s2p2_edge.engine import EngineConfig  # noqa: E402
from s2p2_edge.evaluation import evaluate_planner  # noqa: E402
from s2p2_edge.model_meta import build_metadata  # noqa: E402
from s2p2_edge.planner import make_path_planner  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
EMBEDDED = REPO / "s2p2_edge" / "weights"
H, W = 128, 192  # the embedded models' input size


def cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
        env=dict(os.environ),
    )


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("cols") / "ds"
    r = cli(
        "ppg",
        "--camera",
        "synthetic:8",
        "--scene-frames",
        1,
        "--frames",
        4,
        "--goals-per-frame",
        2,
        "--input-size",
        f"{H}x{W}",
        "--workers",
        1,
        "--out",
        out,
    )  # four scenes: a mean image unlike each
    assert r.returncode == 0, r.stderr
    return out


def rgb_i3rs(path, gain: float = 1.0):
    """An "I3RS" whose nodes lie on the straight line to the goal, shifted by ``gain`` times the mean squared
    RGB input: it looks at its image (gain 0: it does not), so the mean image moves its nodes."""
    k = (np.arange(1, 26) / 25.0).astype(np.float32)
    weights = np.zeros((3, 50), np.float32)
    weights[0, 0::2] = k
    weights[1, 1::2] = k
    nodes = [
        helper.make_node("MatMul", ["goal", "W"], ["flat"]),
        helper.make_node("Reshape", ["flat", "shape"], ["raw_nodes"]),
        helper.make_node("Mul", ["rgb", "rgb"], ["sq"]),
        helper.make_node("ReduceMean", ["sq"], ["m_rgb"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("ReduceMean", ["depth"], ["m_depth"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("Mul", ["m_depth", "zero"], ["z"]),
        helper.make_node("Mul", ["m_rgb", "gain"], ["g_rgb"]),
        helper.make_node("Add", ["g_rgb", "z"], ["m"]),
        helper.make_node("Reshape", ["m", "bshape"], ["mb"]),
        helper.make_node("Add", ["raw_nodes", "mb"], ["path_nodes"]),
    ]
    graph = helper.make_graph(
        nodes,
        "rgb_shift",
        [
            helper.make_tensor_value_info("rgb", TensorProto.FLOAT, ["B", 3, H, W]),
            helper.make_tensor_value_info("depth", TensorProto.FLOAT, ["B", 1, H, W]),
            helper.make_tensor_value_info("goal", TensorProto.FLOAT, ["B", 3]),
        ],
        [helper.make_tensor_value_info("path_nodes", TensorProto.FLOAT, ["B", 25, 2])],
        [
            helper.make_tensor("W", TensorProto.FLOAT, [3, 50], weights.ravel()),
            helper.make_tensor("shape", TensorProto.INT64, [3], [-1, 25, 2]),
            helper.make_tensor("bshape", TensorProto.INT64, [3], [-1, 1, 1]),
            helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]),
            helper.make_tensor("gain", TensorProto.FLOAT, [], [gain]),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    helper.set_model_props(
        model,
        build_metadata(
            "i3rs",
            ["rgb", "depth", "goal"],
            ["path_nodes"],
            H,
            W,
            config_hash="abc123",
            package_version="test",
            git_commit="deadbeef",
        ),
    )
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return path


def _planner(path):
    return make_path_planner(str(path), engine=EngineConfig(providers=("cpu",), threads=1))


def test_eval_prints_and_writes_the_four_rows_for_the_embedded_i3rs(dataset, tmp_path):
    out = tmp_path / "r.json"
    r = cli("eval", "--model", EMBEDDED / "i3rs_small.onnx", "--dataset", dataset, "--split", "all", "--json", out)
    assert r.returncode == 0, r.stderr
    for row in ("oracle", "teacher", "model", "ablation", "guarded"):
        assert row in r.stdout
    assert "PPG A* on ground truth" in r.stdout and "nodes move" in r.stdout and "published on" in r.stdout
    result = json.loads(out.read_text())
    rows = {row["row"]: row for row in result["rows"]}
    assert list(rows) == ["oracle", "teacher", "model", "ablation", "guarded"]
    assert 0.0 <= rows["guarded"]["learned_published"] <= 1.0
    assert {row["samples"] for row in rows.values()} == {8}
    assert rows["oracle"]["sr"] >= rows["teacher"]["sr"] - 0.15  # PPG on the truth vs on perception
    # the embedded I3RS plans from its images: the ablation column shows it
    assert rows["ablation"]["node_diff_m"] > 0.05
    assert result["ground_truth"] is True and result["ablation_s"] >= 0.0
    # the row names what the ablation replaced: the model's own image inputs
    image_inputs = [n for n in _planner(EMBEDDED / "i3rs_small.onnx").engine.meta.inputs if n != "goal"]
    assert result["blind_inputs"] == image_inputs
    assert "mean " + "+".join("RGB" if n == "rgb" else n for n in image_inputs) in r.stdout
    r = cli("eval", "--model", EMBEDDED / "i3rs_small.onnx", "--dataset", dataset, "--split", "all", "--no-ablation")
    assert r.returncode == 0, r.stderr
    assert "oracle" in r.stdout and "ablation" not in r.stdout


def test_embedded_e3rs_reports_the_ablations_mask_iou(dataset):
    result = evaluate_planner(_planner(EMBEDDED / "e3rs_small.onnx"), dataset, "all")
    assert result["samples"] == result["oracle_samples"] == result["blind_samples"] == 8
    assert 0.0 <= result["blind_mask_iou"] <= 1.0 and 0.0 <= result["blind_sr"] <= 1.0
    assert result["oracle_sr"] >= result["teacher_sr"] - 0.15


def test_a_model_that_uses_its_image_moves_under_the_ablation(dataset, tmp_path):
    blind = evaluate_planner(_planner(rgb_i3rs(tmp_path / "blind.onnx", gain=0.0)), dataset, "all", max_samples=4)
    seeing = evaluate_planner(_planner(rgb_i3rs(tmp_path / "rgb.onnx")), dataset, "all", max_samples=4)
    assert seeing["blind_samples"] == seeing["oracle_samples"] == 4
    assert seeing["blind_node_diff_m"] > 0.1
    assert seeing["blind_node_diff_m"] > 5 * blind["blind_node_diff_m"] + 0.05


def test_a_dataset_without_ground_truth_says_so_and_still_reports_the_ablation(tmp_path):
    rec = tmp_path / "run.db3"
    assert cli("record", "--camera", "synthetic:2", "--scene-frames", 1, "--frames", 3, "--out", rec).returncode == 0
    data = tmp_path / "ds"
    r = cli(
        "ppg",
        "--camera",
        f"file:{rec}",
        "--segmentation",
        "geometric",
        "--goals-per-frame",
        2,
        "--input-size",
        f"{H}x{W}",
        "--out",
        data,
    )
    assert r.returncode == 0, r.stderr
    out = tmp_path / "r.json"
    r = cli("eval", "--model", EMBEDDED / "i3rs_small.onnx", "--dataset", data, "--split", "all", "--json", out)
    assert r.returncode == 0, r.stderr
    assert "cannot be computed" in r.stdout and "nodes move" in r.stdout
    rows = {row["row"]: row for row in json.loads(out.read_text())["rows"]}
    assert rows["oracle"]["sr"] is None and rows["model"]["sr"] is None
    assert rows["ablation"]["node_diff_m"] > 0.05


def test_published_means_the_learned_path_passed_this_frames_check(dataset, tmp_path):
    """A model that drives straight at every goal: the guarded row counts as published exactly the samples
    whose straight path the frame's safety check accepts, recomputed here from the dataset."""
    from s2p2_edge.evaluation import _runtime_frame, split_frames
    from s2p2_edge.geometry import Pose2D
    from s2p2_edge.ppg import dataset as ds
    from s2p2_edge.safety import build_safety_map, check_path

    planner = _planner(rgb_i3rs(tmp_path / "straight.onnx", gain=0.0))
    result = evaluate_planner(planner, dataset, "all", ablation=False)
    passed = total = 0
    for entry in split_frames(ds.read_manifest(dataset), "all"):
        stored = ds.read_frame(dataset, entry["index"])
        frame = _runtime_frame(stored, entry["index"])
        safety = build_safety_map(frame, stored.extrinsics)
        for k in range(entry["samples"]):
            goal = Pose2D(*ds.read_sample(dataset, entry["index"], k).goal)
            path = planner.plan(frame, goal).path
            passed += bool(path.ok and check_path(safety, path.points)[0])
            total += 1
    assert total == result["samples"] == 8
    assert result["learned_published"] == pytest.approx(passed / total)
    assert 0 < passed < total  # some straight paths cross obstacles or unseen ground on these four scenes


def test_sr_is_split_by_whether_the_straight_line_to_the_goal_is_blocked(dataset, tmp_path):
    """A planner that draws the straight line to the goal succeeds on every clear sample and on no blocked one;
    the split says so, and `eval` prints it."""
    line = evaluate_planner(_planner(rgb_i3rs(tmp_path / "line.onnx", gain=0.0)), dataset, "all")
    split = line["by_line"]
    assert split["blocked"]["samples"] + split["clear"]["samples"] == line["samples"] == 8
    assert split["blocked"]["samples"] >= 1 and split["clear"]["samples"] >= 1
    assert split["blocked"]["sr"] == 0.0 and split["clear"]["sr"] == 1.0
    assert split["clear"]["blind_sr"] == 1.0  # its ablation is the same line
    r = cli("eval", "--model", tmp_path / "line.onnx", "--dataset", dataset, "--split", "all", "--no-ablation")
    assert r.returncode == 0, r.stderr
    assert (
        f"straight line to the goal blocked {split['blocked']['samples']}: model 0.0%" in r.stdout
        and f"clear {split['clear']['samples']}: model 100.0%" in r.stdout
    )
