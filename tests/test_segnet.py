"""The learned RGB-D segmentation: trained, exported with its metadata, loaded by the runtime, fused
conservatively with the depth segmentation; the shipped network sees with its image and keeps the real
frames' ground honest."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from s2p2_edge import model_meta
from s2p2_edge.frame import LABEL_DRIVABLE, LABEL_OBSTACLE
from s2p2_edge.model_meta import ModelError
from s2p2_edge.planner import processing_frame
from s2p2_edge.ppg.pipeline import frame_extrinsics
from s2p2_edge.ppg.seg_eval import score_frame, summary
from s2p2_edge.ppg.segmentation import SegmentationConfig, camera_segmentation, segment
from s2p2_edge.sources import make_source, read_frames

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "s2p2_edge" / "weights" / "segnet_small.onnx"


def cli(*args, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *map(str, args)], capture_output=True, text=True, cwd=REPO, timeout=timeout
    )


def frames(camera: str, n: int, scene_frames: int | None = None):
    from s2p2_edge.sources import SourceOptions

    with make_source(camera, SourceOptions(scene_frames=scene_frames)) as src:
        return [processing_frame(f) for f in read_frames(src, n)]


# --------------------------------------------------------------------------- metadata


def test_segnet_metadata_round_trips_and_is_checked():
    props = model_meta.build_metadata("segnet", ["rgb", "depth"], ["seg_logits"], 192, 320)
    meta = model_meta.parse_metadata(props)
    assert meta.kind == "segnet" and not meta.plans and meta.inputs == ("rgb", "depth")
    assert "s2p2.nodes" not in props and json.loads(props["s2p2.classes"]) == ["other", "drivable", "obstacle"]
    with pytest.raises(ModelError, match="classes"):
        model_meta.parse_metadata({k: v for k, v in props.items() if k != "s2p2.classes"})
    with pytest.raises(ModelError, match="segments into"):
        model_meta.parse_metadata({**props, "s2p2.classes": json.dumps(["drivable", "other", "obstacle"])})
    with pytest.raises(ModelError, match="outputs"):
        model_meta.parse_metadata({**props, "s2p2.outputs": json.dumps(["path_nodes"])})
    planner = model_meta.build_metadata("i3rs", ["rgb", "depth", "goal"], ["path_nodes"], 224, 320)
    assert model_meta.parse_metadata(planner).plans and "s2p2.classes" not in planner


def test_fused_needs_a_model():
    from s2p2_edge.errors import UsageError

    with pytest.raises(UsageError, match="seg-model"):
        SegmentationConfig(origin="fused")


# --------------------------------------------------------------------------- a tiny network, end to end


@pytest.fixture(scope="module")
def tiny_segnet(tmp_path_factory):
    """A network trained for one epoch on a few synthetic frames through the CLI, then exported."""
    pytest.importorskip("torch", reason="the training extra (torch) is not installed")
    pytest.importorskip("onnx", reason="the training extra (onnx) is not installed")
    folder = tmp_path_factory.mktemp("segnet")
    r = cli(
        "train-seg",
        "--camera",
        "synthetic:5",
        "--frames",
        16,
        "--scene-frames",
        4,
        "--epochs",
        1,
        "--batch-size",
        8,
        "--out",
        folder / "run",
        "--threads",
        2,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "epoch 1: loss" in r.stdout and "on depth's misses" in r.stdout and "dead max" in r.stdout
    record = json.loads((folder / "run" / "metrics.jsonl").read_text().splitlines()[0])
    assert {"dead_fraction", "grad_norm", "missed_recall_blind", "drivable_precision_fused"} <= set(record)
    assert set(record["dead_fraction"]) >= {"rgb.0", "depth.0", "up.0"}
    out = folder / "segnet.onnx"
    r = cli("export", "--run", folder / "run", "--out", out, "--release", folder / "segnet.pt")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "segnet fp32" in r.stdout and "train-seg --init" in r.stdout
    return out


def test_the_exported_network_carries_its_metadata_and_the_runtime_checks_it(tiny_segnet, tmp_path):
    import onnx

    from s2p2_edge.engine import InferenceEngine
    from s2p2_edge.planner import LearnedPlanner
    from s2p2_edge.ppg.learned_segmentation import SegNet

    net = SegNet(tiny_segnet)
    assert net.engine.meta.kind == "segnet" and (net.height, net.width) == (192, 320)
    f = frames("synthetic:9", 1)[0]
    prob = net.obstacle_probability(f.image, f.depth)
    assert prob.shape == f.depth.shape and np.all((prob >= 0) & (prob <= 1))
    # A segmentation is not a planner, and a planner is not a segmentation.
    with pytest.raises(ModelError, match="segments, it does not plan"):
        LearnedPlanner(str(tiny_segnet))
    with pytest.raises(ModelError, match="i3rs model, but an segnet"):
        SegNet(REPO / "s2p2_edge" / "weights" / "i3rs_small.onnx")
    r = cli("serve", "--model", tiny_segnet, "--camera", "synthetic:1", "--frames", 1)
    assert r.returncode == 2 and "does not plan" in r.stderr and "Traceback" not in r.stderr
    # Metadata that lies about the classes is refused at load.
    m = onnx.load(str(tiny_segnet))
    for p in m.metadata_props:
        if p.key == "s2p2.classes":
            p.value = json.dumps(["other", "obstacle", "drivable"])
    bad = tmp_path / "bad.onnx"
    onnx.save(m, str(bad))
    with pytest.raises(ModelError, match="segments into"):
        InferenceEngine(bad, expected_kind="segnet")
    r = cli("bench", "--model", "astar", "--camera", "synthetic:1", "--frames", 2, "--seg-model", bad)
    assert r.returncode == 2 and "segments into" in r.stderr and "Traceback" not in r.stderr


def test_fusion_only_adds_obstacles(tiny_segnet):
    for f in frames("synthetic:11", 3):
        f = replace(f, label=None)
        depth = segment(f, SegmentationConfig(origin="depth"), f.extrinsics)
        fused = segment(f, camera_segmentation(f, tiny_segnet), f.extrinsics)
        assert camera_segmentation(f, tiny_segnet).origin == "fused"
        assert np.all(fused.label[depth.label == LABEL_OBSTACLE] == LABEL_OBSTACLE)  # depth's obstacles stay
        assert not np.any((fused.label == LABEL_DRIVABLE) & (depth.label != LABEL_DRIVABLE))  # nothing new drivable


def test_a_network_that_breaks_blocks_instead_of_hiding(tiny_segnet, monkeypatch):
    from s2p2_edge.ppg.learned_segmentation import SegNet

    net = SegNet(tiny_segnet)
    monkeypatch.setattr(net.engine, "run", lambda feeds: np.full((1, 3, 192, 320), np.nan, np.float32))
    f = frames("synthetic:9", 1)[0]
    assert net.obstacles(f.image, f.depth).all()


def test_hostile_frames_give_labels_not_crashes(tiny_segnet):
    f = replace(frames("synthetic:9", 1)[0], label=None)
    cfg = camera_segmentation(f, tiny_segnet)
    for depth in (np.zeros_like(f.depth), np.full_like(f.depth, np.nan), np.full_like(f.depth, np.inf)):
        seg = segment(replace(f, depth=depth), cfg, f.extrinsics)
        assert seg.label.shape == f.depth.shape and not np.any(seg.label == LABEL_DRIVABLE)
    black = segment(replace(f, image=np.zeros_like(f.image)), cfg, f.extrinsics)
    assert black.label.shape == f.depth.shape


def test_serve_bench_and_ppg_take_the_network(tiny_segnet, tmp_path):
    r = cli(
        "bench",
        "--model",
        "astar",
        "--camera",
        "synthetic:1",
        "--frames",
        3,
        "--warmup",
        1,
        "--seg-model",
        tiny_segnet,
        "--json",
        tmp_path / "b.json",
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads((tmp_path / "b.json").read_text())["config"]["seg_model"] == str(tiny_segnet)
    r = cli(
        "ppg",
        "--camera",
        "synthetic:1",
        "--frames",
        2,
        "--out",
        tmp_path / "d",
        "--segmentation",
        "fused",
        "--seg-model",
        tiny_segnet,
        "--workers",
        1,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    r = cli("ppg", "--camera", "synthetic:1", "--frames", 2, "--out", tmp_path / "e", "--seg-model", tiny_segnet)
    assert r.returncode == 2 and "--segmentation fused" in r.stderr
    r = cli("serve", "--model", "astar", "--camera", "synthetic:1", "--frames", 1, "--seg-model", tmp_path / "no.onnx")
    assert r.returncode == 2 and "does not exist" in r.stderr and "Traceback" not in r.stderr


def test_fine_tuning_from_the_release_on_depth_labels(tiny_segnet, tmp_path):
    r = cli(
        "train-seg",
        "--camera",
        "synthetic:6",
        "--frames",
        8,
        "--scene-frames",
        4,
        "--epochs",
        1,
        "--labels",
        "depth",
        "--init",
        tiny_segnet.with_suffix(".pt"),
        "--out",
        tmp_path / "ft",
        "--threads",
        2,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "fine-tuning from" in r.stdout
    r = cli("train-seg", "--camera", "synthetic:6", "--out", tmp_path / "x", "--init", tmp_path / "none.pt")
    assert r.returncode == 2 and "--init" in r.stderr and "Traceback" not in r.stderr
    r = cli("train-seg", "--camera", "synthetic:6", "--frames", 3, "--out", tmp_path / "y")
    assert r.returncode == 2 and "at least two" in r.stderr and "Traceback" not in r.stderr


# --------------------------------------------------------------------------- the shipped network


def shipped():
    if not SHIPPED.is_file():
        pytest.fail(f"{SHIPPED} is missing")
    from s2p2_edge.ppg.learned_segmentation import SegNet

    return SegNet(SHIPPED)


def test_the_shipped_network_sees_with_its_image():
    """The depth-flat test and the image-blind ablation: every obstacle standing wholly on the ground in the
    image is pressed into the ground's depth (with the D415's noise), so that only colour shows it; the
    network finds many of those pixels with the image and few with the frames' mean colour instead."""
    import cv2

    from s2p2_edge.geometry import ground_under_pixels
    from s2p2_edge.sensor import D415

    net = shipped()
    fs = frames("synthetic:300", 80, scene_frames=4)[::4]  # 20 frames of 20 scenes
    mean = np.mean([f.image for f in fs], axis=0).astype(np.uint8)
    rng = np.random.default_rng(0)
    hit = blind = pressed = 0
    for f in fs:
        ground = ground_under_pixels(f.intrinsics, f.extrinsics)[1]
        n, comp = cv2.connectedComponents((f.label == LABEL_OBSTACLE).astype(np.uint8), connectivity=8)
        holes = np.bincount(comp.ravel(), weights=(ground <= 0).ravel(), minlength=n)
        flat = np.isin(comp, np.flatnonzero(holes == 0)) & (comp > 0)
        depth = f.depth.copy()
        depth[flat] = ground[flat] + rng.standard_normal(int(flat.sum())) * D415.sigma(ground[flat])
        near = flat & (ground <= 5.0)
        pressed += int(near.sum())
        hit += int((net.obstacle_probability(f.image, depth) >= net.threshold)[near].sum())
        blind += int((net.obstacle_probability(mean, depth) >= net.threshold)[near].sum())
    assert pressed > 300
    assert hit / pressed >= 0.35 and hit / pressed >= blind / pressed + 0.2, (hit, blind, pressed)


def test_the_shipped_network_fused_on_the_real_d415_frames(gmrpd):
    """Real frames, labels as truth: every obstacle within 5 m still covered, more obstacle pixels than depth
    alone, drivable precision kept at 0.95 or more; the fused segmentation's cost stated by eval-seg."""
    shipped()
    fs = frames(f"dir:{gmrpd}", 3)
    fused = [score_frame(f, frame_extrinsics(f), SegmentationConfig(origin="fused", net=SHIPPED)) for f in fs]
    depth = [score_frame(f, frame_extrinsics(f), SegmentationConfig(origin="depth")) for f in fs]
    objects = [o for s in fused for o in s.in_range()]
    assert len(objects) == 5 and all(o.coverage >= 0.7 for o in objects), [o.coverage for o in objects]
    t, d = summary(fused), summary(depth)
    assert t["drivable_precision"] >= 0.95, t
    assert t["obstacle_recall"] >= d["obstacle_recall"], (t, d)


def test_the_guard_checks_paths_against_what_the_network_marks(tiny_segnet, tmp_path, monkeypatch):
    """End to end on unlabelled frames (a folder written without labels, as a camera gives them): the
    planner's costmap and the safety check both take the network's obstacles. With a network that marks
    nothing, depth's verdict stands and paths reach a metre and more; with one that marks every pixel an
    obstacle, no ground in view is seen and a valid path is at most a creep into the blind zone (the ground
    under the view's lower edge, assumed free: see s2p2_edge.safety)."""
    from s2p2_edge.geometry import Pose2D
    from s2p2_edge.planner import ClassicalPlanner
    from s2p2_edge.ppg import learned_segmentation as ls
    from s2p2_edge.safety import GuardedPlanner
    from s2p2_edge.sources.directory.source import DirectoryWriter

    with DirectoryWriter(tmp_path / "rec") as out:
        for f in frames("synthetic:2", 3):
            out.write(replace(f, label=None))
    with make_source(f"dir:{tmp_path / 'rec'}") as src:
        unlabelled = [processing_frame(f) for f in read_frames(src)]
    assert unlabelled and all(f.label is None for f in unlabelled)

    def guard():
        return GuardedPlanner(
            ClassicalPlanner("astar", seg_net=tiny_segnet), ClassicalPlanner("astar", seg_net=tiny_segnet), overlap=True
        )

    net = ls.load_segnet(tiny_segnet)
    reach, seen = {}, {}
    for marks in (False, True):
        monkeypatch.setattr(net, "obstacles", lambda image, depth, m=marks: np.full(depth.shape, m))
        g = guard()
        plans = [g.plan(f, Pose2D(3.0, 0.0)) for f in unlabelled]
        seen[marks] = int(g.last_map.seen.sum())
        g.close()
        reach[marks] = max((float(np.hypot(*p.path.points[-1, :2])) for p in plans if p.valid), default=0.0)
    assert seen[False] > 100 and seen[True] == 0, seen  # the check's seen ground is the fused segmentation's
    assert reach[False] >= 1.0 and reach[True] <= 0.5, reach  # at most a creep into the blind zone


def test_serve_hands_the_network_to_the_planner_and_the_check(tiny_segnet):
    from s2p2_edge.serve import Server, ServeConfig

    server = Server(ServeConfig(model="astar", seg_model=tiny_segnet), make_source("synthetic:1"))
    try:
        assert server.planner.seg_net == tiny_segnet  # the planner's costmap and the safety check's map
        # (the fallback searches the check's own map: it builds no costmap, so it needs no network)
        assert server.guard.planner is server.planner
    finally:
        server.guard.close()
