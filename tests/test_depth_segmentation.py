"""The depth segmentation (SSLG from depth, D415 noise-model thresholds): what a camera without labels sees.

Scenes are ray-cast here (a ground plane and boxes, D415 depth noise), so every expectation is a fact of
geometry; the synthetic world and the real GMRPD frames check the same on rendered and real depth.
"""

import math

import numpy as np
import pytest

from s2p2_edge.frame import LABEL_DRIVABLE, LABEL_OBSTACLE, LABEL_OTHER, Frame
from s2p2_edge.geometry import Extrinsics, Intrinsics, camera_to_body, depth_to_point_cloud
from s2p2_edge.planner import processing_frame
from s2p2_edge.ppg.build import build_costmap
from s2p2_edge.ppg.depth_segmentation import DepthSegConfig, depth_segmentation, noise_threshold_m
from s2p2_edge.ppg.pipeline import frame_extrinsics
from s2p2_edge.ppg.seg_eval import score_frame, summary
from s2p2_edge.ppg.segmentation import SegmentationConfig, camera_segmentation, segment
from s2p2_edge.safety import SAFETY_COSTMAP
from s2p2_edge.sensor import D415
from s2p2_edge.sources import make_source, read_frames
from test_cli import assert_user_error, cli

INTR = Intrinsics(width=320, height=180, fx=228.0, fy=228.0, cx=160.0, cy=90.0)
MOUNT = Extrinsics(height=0.52, pitch=math.radians(10.0), roll=math.radians(1.0))


def cast(boxes=(), intr=INTR, mount=MOUNT, noise=True, seed=0):
    """Depth (camera z, m) of a ground plane and axis-aligned boxes ``(x0, x1, y0, y1, height)`` in the body
    frame, with the D415's error model; and each pixel's box index (-1: ground or nothing)."""
    rays = intr.rays() @ mount.rotation.T  # body-frame direction per metre of camera depth
    origin = mount.translation
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rays[..., 2] < -1e-9, -origin[2] / rays[..., 2], np.inf)
    which = np.full(t.shape, -1)
    for k, (x0, x1, y0, y1, h) in enumerate(boxes):
        lo, hi = np.array([x0, y0, 0.0]), np.array([x1, y1, h])
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (lo - origin) / rays, (hi - origin) / rays
        near = np.nanmax(np.minimum(a, b), axis=-1)
        far = np.nanmin(np.maximum(a, b), axis=-1)
        hit = (near <= far) & (near > 0) & (near < t)
        t[hit], which[hit] = near[hit], k
    t[~np.isfinite(t) | (t > 10.0)] = 0.0
    if noise:
        rng = np.random.default_rng(seed)
        t = np.where(t > 0, t + rng.standard_normal(t.shape) * D415.sigma(t), 0.0)
    return t.astype(np.float32), which


def frame_of(depth, label=None, intr=INTR, mount=MOUNT):
    h, w = depth.shape
    return Frame(
        image=np.full((h, w, 3), 128, np.uint8),
        depth=depth,
        intrinsics=intr,
        timestamp_ns=0,
        seq=0,
        label=label,
        extrinsics=mount,
    )


def label_of(depth, which):
    label = np.where(depth > 0, LABEL_DRIVABLE, LABEL_OTHER).astype(np.uint8)
    label[which >= 0] = LABEL_OBSTACLE
    return label


def test_the_threshold_follows_the_d415_error_tight_near_and_loose_far():
    z = np.array([1.0, 2.0, 3.0, 5.0, 7.0])
    t = noise_threshold_m(z, 0.52, INTR.fx)
    assert np.all(np.diff(t) >= 0)
    assert t[0] == pytest.approx(DepthSegConfig().floor_m)  # the road's roughness dominates near the camera
    assert t[-1] > t[0] and t[3] < 0.06  # a 6 cm obstacle still stands out of the error 5 m away
    # the error model itself: sigma_h = H sigma_z / z, sigma_z growing with z^2
    assert t[-1] == pytest.approx(3 * 0.52 * D415.sigma(7.0) / 7.0, rel=1e-6)


@pytest.mark.parametrize("x", [1.5, 3.0, 4.5])
def test_a_six_centimetre_obstacle_within_5_m_is_marked_over_its_footprint(x):
    box = (x, x + 0.25, -0.3, 0.1, 0.06)
    depth, which = cast([box])
    frame = frame_of(depth, label_of(depth, which))
    score = score_frame(frame, MOUNT, SegmentationConfig(origin="depth"))
    (obj,) = score.objects
    assert obj.footprint_cells >= 3 and obj.coverage >= 0.7, obj
    # and nothing else on the empty ground around it is an obstacle (3 sigma: a few pixels of noise at most)
    assert (score.label[which < 0] == LABEL_OBSTACLE).mean() < 0.005


def test_the_empty_road_is_drivable_out_to_where_a_six_centimetre_obstacle_would_still_show():
    depth, _ = cast()
    label, _ = depth_segmentation(frame_of(depth), MOUNT)
    cloud = depth_to_point_cloud(cast(noise=False)[0], INTR)  # the true ranges
    rng = np.hypot(*camera_to_body(cloud.points, MOUNT)[:, :2].T)
    lab = label[cloud.v, cloud.u]
    assert (lab[rng < 5.0] == LABEL_DRIVABLE).mean() > 0.95
    assert (lab == LABEL_OBSTACLE).mean() < 0.002
    # beyond 7.6 m of depth it cannot tell: not drivable
    assert (lab[cloud.points[:, 2] > 8.0] == LABEL_DRIVABLE).mean() < 0.01


def test_a_wrong_mounting_is_corrected_on_the_frame_and_a_bad_fit_falls_back_to_the_plane():
    depth, _ = cast()
    off = Extrinsics(height=0.52, pitch=math.radians(11.0), roll=0.0)  # 1 deg of pitch and roll off
    label, _ = depth_segmentation(frame_of(depth), off)
    assert (label[depth > 0] == LABEL_DRIVABLE).mean() > 0.85  # refined: the road model absorbed the error
    plain, _ = depth_segmentation(frame_of(depth), off, DepthSegConfig(fit_iterations=0))
    assert (plain[depth > 0] == LABEL_DRIVABLE).mean() < (label[depth > 0] == LABEL_DRIVABLE).mean()


def test_a_region_without_depth_inside_the_road_is_an_obstacle_placed_where_it_meets_the_road():
    depth, _ = cast(noise=False)
    hole = np.zeros(depth.shape, bool)
    hole[120:132, 150:162] = True  # about 2 m ahead: something the camera could not range
    depth[hole] = 0.0
    label, filled = depth_segmentation(frame_of(depth), MOUNT)
    assert (label[hole] == LABEL_OBSTACLE).all()
    # its depth is the road's just below it, so Algorithm 1 puts it on the ground where it stands
    under = depth[132, 150:162]
    assert np.allclose(filled[hole].reshape(12, 12), under[None, :], rtol=0.02)
    built = build_costmap(frame_of(filled), label, MOUNT, SAFETY_COSTMAP)
    cells = built.costmap.grid.to_cells(
        camera_to_body(depth_to_point_cloud(filled, INTR, mask=hole).points, MOUNT)[:, :2]
    )
    assert built.occupied_raw[cells].mean() > 0.9
    # speckle (one pixel) and the image's border bands without depth are not obstacles: unknown
    depth2, _ = cast(noise=False)
    depth2[100, 100] = 0.0
    depth2[:, :6] = 0.0
    label2, _ = depth_segmentation(frame_of(depth2), MOUNT)
    assert label2[100, 100] == LABEL_OTHER and (label2[:, :6] == LABEL_OTHER).all()


def test_a_drop_below_the_road_is_not_drivable_and_bad_depth_gives_no_drivable_pixel():
    depth, _ = cast(noise=False)
    # a kerb 15 cm down from 3 m on: the rays meet the lower ground farther away
    rays = INTR.rays() @ MOUNT.rotation.T
    with np.errstate(divide="ignore", invalid="ignore"):
        low = np.where(rays[..., 2] < 0, -(MOUNT.height + 0.15) / rays[..., 2], 0.0)
    far = (depth * np.hypot(rays[..., 0], rays[..., 1]) > 3.0) & (low < 10.0)
    depth[far] = low[far]
    label, _ = depth_segmentation(frame_of(depth), MOUNT)
    assert (label[far & (low < 6.0)] == LABEL_DRIVABLE).mean() < 0.05
    for bad in (np.zeros_like(depth), np.full_like(depth, np.nan), np.full_like(depth, np.inf)):
        label, filled = depth_segmentation(frame_of(bad), MOUNT)
        assert (label == LABEL_OTHER).all() and np.all(np.isfinite(filled))


def test_a_camera_without_labels_is_segmented_from_depth():
    f = _synthetic(1)[0]
    assert camera_segmentation(f).origin == "label"
    from dataclasses import replace

    unlabelled = replace(f, label=None)
    assert camera_segmentation(unlabelled).origin == "depth"
    seg = segment(unlabelled, SegmentationConfig(origin="depth"), None)  # mounting fitted to the depth
    assert (seg.label == LABEL_DRIVABLE).mean() > 0.2


def _synthetic(n=10, every=10):
    src = make_source("synthetic:300")
    src.open()
    try:
        return [processing_frame(f) for i, f in enumerate(read_frames(src, n * every)) if i % every == 0]
    finally:
        src.close()


def test_on_the_synthetic_world_it_sees_its_objects_and_calls_little_else_drivable():
    frames = _synthetic()
    depth = [score_frame(f, f.extrinsics, SegmentationConfig(origin="depth")) for f in frames]
    t = summary(depth)
    assert t["objects"] >= 30
    assert t["detected"] >= 0.9 * t["objects"], t
    assert t["drivable_precision"] >= 0.95, t
    old = summary([score_frame(f, f.extrinsics, SegmentationConfig(origin="geometric")) for f in frames])
    assert t["drivable_precision"] > old["drivable_precision"]  # what the new one is better at


def test_on_the_real_d415_frames_every_labelled_obstacle_within_5_m_is_marked(gmrpd):
    src = make_source(f"dir:{gmrpd}")
    src.open()
    frames = [processing_frame(f) for f in read_frames(src)]
    src.close()
    scores = [score_frame(f, frame_extrinsics(f), SegmentationConfig(origin="depth")) for f in frames]
    objects = [o for s in scores for o in s.in_range()]
    assert len(objects) == 5  # a bottle, three cones, a flat stone
    assert all(o.coverage >= 0.7 for o in objects), [o.coverage for o in objects]
    t = summary(scores)
    assert t["drivable_precision"] >= 0.95, t
    old = summary([score_frame(f, frame_extrinsics(f), SegmentationConfig(origin="geometric")) for f in frames])
    assert t["obstacle_recall"] > old["obstacle_recall"] and t["drivable_precision"] > old["drivable_precision"]


def test_eval_seg_prints_both_segmentations_and_writes_pictures(tmp_path):
    r = cli("eval-seg", "--camera", "synthetic:3", "--frames", 2, "--png", tmp_path, "--json", tmp_path / "r.json")
    assert r.returncode == 0, r.stderr
    assert "segmentation 'depth'" in r.stdout and "segmentation 'geometric'" in r.stdout
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "000000_depth.png",
        "000000_geometric.png",
        "000001_depth.png",
        "000001_geometric.png",
    ]
    import json

    data = json.loads((tmp_path / "r.json").read_text())
    assert set(data) == {"depth", "geometric"} and data["depth"]["summary"]["frames"] == 2
    assert_user_error(cli("eval-seg", "--camera", "synthetic:3", "--segmentation", "bogus"), "--segmentation")
    assert_user_error(cli("eval-seg", "--camera", "synthetic:3", "--png", tmp_path / "nope"), "--png")
