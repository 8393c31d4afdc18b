"""The embedded learned planners plan from their images: outputs that follow the scene, an image-blind
ablation that changes them, and no block of units dead."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from s2p2_edge.engine import EngineConfig
from s2p2_edge.geometry import Pose2D
from s2p2_edge.planner import LearnedPlanner, frame_mounting
from s2p2_edge.sources import make_source, read_frames
from s2p2_edge.sources.synthetic import SyntheticConfig, SyntheticSource

REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "s2p2_edge" / "weights"  # the embedded models
CHECKPOINTS = REPO / "s2p2_edge_train" / "checkpoints"
GOAL = Pose2D(4.0, 0.0, 0.0)


def _planner(kind: str) -> LearnedPlanner:
    return LearnedPlanner(str(MODELS / f"{kind}_small.onnx"), engine=EngineConfig(providers=("cpu",), threads=1))


@pytest.fixture(scope="module")
def scenes():
    """Eight synthetic frames, each of another scene (other obstacles, mounts and light)."""
    with SyntheticSource(SyntheticConfig(seed=5, frames_per_scene=1)) as source:
        return [source.frame_at(k) for k in range(8)]


def _raw(planner: LearnedPlanner, frame, goal: Pose2D = GOAL, blind: dict | None = None) -> np.ndarray:
    mount = frame.extrinsics if frame.extrinsics is not None else frame_mounting(frame)
    _, feeds = planner.preprocess(frame, goal, mount)
    if blind:
        feeds = {**feeds, **{k: np.broadcast_to(v, feeds[k].shape).astype(np.float32) for k, v in blind.items()}}
    return planner.engine.run(feeds)[0]


def _grey(planner: LearnedPlanner) -> dict:
    """Every image input of the model blanked: a mean-grey image (0 after normalisation), no depth (0) and, for
    the geometry input, no measurement anywhere (all three channels 0)."""
    shapes = planner.engine.meta.spec.inputs
    return {
        n: np.zeros((1, shapes[n][1], 1, 1), np.float32)
        for n in planner.engine.meta.inputs
        if n in planner.engine.meta.spec.image_inputs
    }


def test_i3rs_nodes_for_one_goal_follow_the_scene(scenes):
    planner = _planner("i3rs")
    nodes = np.stack([_raw(planner, f) for f in scenes])  # (8, 25, 2)
    pair = [float(np.linalg.norm(nodes[i] - nodes[j], axis=-1).mean()) for i in range(8) for j in range(i + 1, 8)]
    assert max(pair) > 0.3 and np.median(pair) > 0.1, pair
    # the ablation: the same frames with every image input blanked (a mean-grey image, no depth)
    grey = _grey(planner)
    moved = [float(np.linalg.norm(_raw(planner, f) - _raw(planner, f, blind=grey), axis=-1).mean()) for f in scenes]
    assert np.median(moved) > 0.1, moved
    # and the goal still steers it: nodes end near the goal they are asked for
    for goal in (Pose2D(4.0, 1.5, 0.3), Pose2D(3.0, -1.5, -0.5)):
        end = _raw(planner, scenes[0], goal)[-1]
        assert np.hypot(end[0] - goal.x, end[1] - goal.y) < 1.0, (goal, end)


def test_e3rs_mask_depends_on_the_rgb(scenes):
    planner = _planner("e3rs")
    ious = []
    for frame in scenes:
        mask = _raw(planner, frame).argmax(0).astype(bool)
        blind = _raw(planner, frame, blind={"rgb": np.zeros((1, 3, 1, 1), np.float32)}).argmax(0).astype(bool)
        ious.append((mask & blind).sum() / max((mask | blind).sum(), 1))
    assert np.median(ious) < 0.85, ious


@pytest.mark.parametrize("kind", ["e3rs", "i3rs"])
def test_no_block_is_more_than_half_dead(kind, tmp_path):
    torch = pytest.importorskip("torch", reason="the training extra (torch) is not installed")
    from s2p2_edge_train.data import PPGDataset
    from s2p2_edge_train.evaluate import evaluate
    from s2p2_edge_train.train import load_checkpoint

    data = tmp_path / "ds"
    args = [
        "ppg",
        "--camera",
        "synthetic:9",
        "--scene-frames",
        2,
        "--frames",
        12,
        "--goals-per-frame",
        2,
        "--input-size",
        "128x192",
        "--workers",
        1,
        "--out",
        data,
    ]
    r = subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=dict(os.environ),
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    model, cfg, _ = load_checkpoint(CHECKPOINTS / f"{kind}_small.pt")
    torch.set_num_threads(1)
    result = evaluate(
        model, kind, PPGDataset(data, "all", planned_only=False), "cpu", progress_job=None, dead_units=True
    )
    worst = max(result["dead"].items(), key=lambda kv: kv[1])
    assert worst[1] <= 0.5, worst


def test_i3rs_depends_on_real_d415_frames(gmrpd):
    """On the real frames the nodes depend on the image: a mean-grey image without depth moves them by a
    metre. (They hardly differ between the three frames, 2-6 cm: the model does not see these frames'
    small obstacles; docs/results.md.)"""
    planner = _planner("i3rs")
    with make_source(f"dir:{gmrpd}") as source:
        frames = list(read_frames(source))
    grey = _grey(planner)
    assert len(frames) == 3
    for frame in frames:
        moved = np.linalg.norm(_raw(planner, frame) - _raw(planner, frame, blind=grey), axis=-1).mean()
        assert moved > 0.3, moved


def test_i3rs_bends_round_an_object_straight_ahead():
    """One object 2 m straight ahead on an otherwise clear walkway, the goal 4.5 m ahead behind it: the nodes
    leave the straight line where the object stands (the models shipped before session 13 ran within 0.1 m of
    it, through the object, as on the real frames; docs/results.md). Whether they leave it far enough to miss
    it is what ``eval`` on an ``--objects-ahead`` dataset measures."""
    import dataclasses

    from s2p2_edge.frame import Frame
    from s2p2_edge.sources.synthetic import build_scene_run
    from s2p2_edge.world import Box, Cylinder, RenderSettings, Renderer

    planner = _planner("i3rs")
    config = SyntheticConfig(seed=5, scene_kinds=("clutter",))
    renderer = Renderer(config.intrinsics())
    goal = Pose2D(4.5, 0.0, 0.0)
    makers = (
        lambda x, y: Cylinder(x, y, 0.15, 0.5, (0.1, 0.4, 0.9), "cone"),
        lambda x, y: Box(x, y, 0.5, 0.5, 0.5, 0.0, (0.3, 0.3, 0.6), "box"),
    )
    offsets: dict[str, list[float]] = {"object": [], "clear": []}
    for seed in range(4):
        run = build_scene_run(dataclasses.replace(config, seed=seed), 0)
        pose = run.poses[0]
        x, y = pose.to_world(np.array([[2.0, 0.0]]))[0]
        for name, objects in [("clear", ())] + [("object", (make(float(x), float(y)),)) for make in makers]:
            world = dataclasses.replace(run.world, objects=objects)
            out = renderer.render(world, pose, run.mount, seed, RenderSettings())
            frame = Frame(
                image=out.image,
                depth=out.depth,
                intrinsics=renderer.intrinsics,
                timestamp_ns=1,
                seq=seed,
                label=out.label,
                extrinsics=run.mount,
            )
            nodes = _raw(planner, frame, goal)
            offsets[name].append(float(abs(nodes[np.argmin(np.abs(nodes[:, 0] - 2.0)), 1])))
    assert np.median(offsets["object"]) > 0.3 and np.median(offsets["clear"]) < 0.2, offsets
