"""The camera's mounting: calibrated once (`s2p2-edge calibrate`), or tracked from the frames (serve, bench).

Issue 15's targets: the tracked mounting within 0.5 degrees and 1 cm of a full fit, on real D415 frames (the
GMRPD ones, skipped without them) and on synthetic frames with the mounting hidden; a frame the estimate does
not fit gets its own ground; no frame without ground breaks the tracker.
"""

import math
import os
import subprocess
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from s2p2_edge.calibration import MountTracker, TrackerConfig, calibrate, write_mount
from s2p2_edge.errors import UsageError
from s2p2_edge.geometry import GeometryError, Pose2D
from s2p2_edge.planner import ClassicalPlanner, frame_mounting, processing_frame
from s2p2_edge.safety import GuardedPlanner
from s2p2_edge.sources import SourceOptions, make_source, read_frames

REPO = Path(__file__).resolve().parents[1]
DEG, CM = math.radians(0.5), 0.01


def cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
        env=dict(os.environ),
    )


def unmounted(frames):
    """The frames as a camera without a known mounting delivers them (no extrinsics, no labels)."""
    return [replace(f, extrinsics=None, label=None) for f in frames]


def full_fit(frame):
    return frame_mounting(processing_frame(frame))


def close(a, b, deg: float = DEG) -> bool:
    return abs(a.height - b.height) <= CM and abs(a.pitch - b.pitch) <= deg and abs(a.roll - b.roll) <= deg


@pytest.fixture(scope="module")
def two_scenes():
    """20 frames of each of two synthetic scenes (two mountings), the mounting hidden, and the true ones."""
    with make_source("synthetic:3", SourceOptions(scene_frames=20)) as source:
        frames = list(read_frames(source, 40))
    return unmounted(frames), [f.extrinsics for f in frames]


@pytest.fixture(scope="module")
def real(gmrpd):
    with make_source(f"dir:{gmrpd}") as source:
        return unmounted(list(read_frames(source, 3)))


def test_the_tracked_mounting_stays_within_half_a_degree_and_a_centimetre_of_a_full_fit(real):
    for frame in real:
        tracker = MountTracker(background=False)
        for _ in range(91):  # the first fit, then refining refits every 30 frames
            tracked = tracker.mounting(frame)
        assert tracker.refits >= 2 and tracker.misfits <= 1
        assert close(tracked, full_fit(frame)), (tracked, full_fit(frame))


def test_frames_of_other_mountings_are_planned_with_their_own_ground(real):
    """The three real frames come from three mountings (pitch 5.4 to 14 degrees): cycled through one tracker,
    each is still planned within the bounds of its own full fit."""
    own = [full_fit(f) for f in real]
    tracker = MountTracker(background=False)
    for i in range(30):
        assert close(tracker.mounting(real[i % 3]), own[i % 3])
    assert tracker.misfits >= 10
    assert tracker.replaced == 0  # two other mountings taking turns never agree three frames in a row


def test_a_hidden_synthetic_mounting_is_tracked_and_a_new_one_is_taken(two_scenes):
    """The synthetic camera wobbles 0.2 degrees (standard deviation) from frame to frame about its scene's
    mounting, which a full fit of each frame follows: the tracker gives the mounting it fits within the check's
    0.6 degrees (plus the check's noise), and the second scene's mounting replaces the first's."""
    frames, truth = two_scenes
    tracker = MountTracker(TrackerConfig(refit_every=5), background=False)
    errors = []
    for i, frame in enumerate(frames):
        tracked, full = tracker.mounting(frame), full_fit(frame)
        errors.append(max(abs(tracked.pitch - full.pitch), abs(tracked.roll - full.roll)))
        assert abs(tracked.height - full.height) <= CM
        assert abs(tracked.height - truth[i].height) < 0.01 and abs(tracked.pitch - truth[i].pitch) < math.radians(1)
    assert max(errors) <= math.radians(0.75) and np.median(errors) <= math.radians(0.3)
    assert tracker.replaced == 1
    assert tracker.misfits <= 12


def test_a_frame_without_depth_has_no_mounting_and_one_facing_a_wall_keeps_the_estimate(two_scenes):
    frames, _ = two_scenes
    blank = replace(frames[0], depth=np.zeros_like(frames[0].depth))
    broken = replace(frames[0], depth=np.full_like(frames[0].depth, np.nan))
    wall = replace(frames[0], depth=np.full_like(frames[0].depth, 1.5))  # a wall filling the view, 1.5 m ahead
    tracker = MountTracker(background=False)
    with pytest.raises(GeometryError):
        tracker.mounting(blank)  # no estimate yet, no ground: no mounting
    estimate = tracker.mounting(frames[0])
    for frame in (blank, broken):  # a blinded or failing depth stream: no mounting to plan with, said so
        with pytest.raises(GeometryError, match="sees no ground"):
            tracker.mounting(frame)
    assert tracker.blind == 2
    assert tracker.mounting(wall) == estimate  # depth, but no ground: the fixed camera's mounting stays
    assert tracker.kept == 1 and tracker.extrinsics == estimate


def test_no_path_for_a_frame_without_depth_with_or_without_a_fixed_mounting(two_scenes):
    """A blank depth frame once gave a valid fallback path into the blind zone (0.45 m ahead, nothing seen):
    now it gives none, whether the mounting is tracked or fixed."""
    frames, truth = two_scenes
    blank = replace(frames[1], depth=np.zeros_like(frames[1].depth))
    tracked = GuardedPlanner(
        ClassicalPlanner("astar"), ClassicalPlanner("astar"), overlap=False, mounts=MountTracker(background=False)
    )
    fixed = GuardedPlanner(ClassicalPlanner("astar", extrinsics=truth[0]), ClassicalPlanner("astar"), overlap=False)
    for guard in (tracked, fixed):
        assert guard.plan(frames[0], Pose2D(3.0, 0.0, 0.0)).valid  # a frame with ground plans
        plan = guard.plan(blank, Pose2D(3.0, 0.0, 0.0))
        assert not plan.valid and plan.path is None
        assert "sees no ground" in plan.reason
        guard.close()


def test_refits_on_the_worker_thread_refine_the_estimate(two_scenes):
    """serve's way: the refining refits run on a worker and are taken on a later frame (the wobbling synthetic
    camera, so the check's bound, as above)."""
    frames, _ = two_scenes
    tracker = MountTracker(TrackerConfig(refit_every=2))
    try:
        for frame in frames[:20]:
            assert close(tracker.mounting(frame), full_fit(frame), math.radians(0.75))
        assert tracker.refits >= 5 and tracker.refined >= 1  # results taken from the worker and blended in
    finally:
        tracker.close()


def test_calibrate_takes_the_median_and_the_cli_writes_a_mount_serve_reads(tmp_path, two_scenes):
    frames, truth = two_scenes
    result = calibrate(frames[:20])
    assert result.frames == 20 and result.failed == 0
    assert abs(result.extrinsics.height - truth[0].height) < 0.01
    assert abs(result.extrinsics.pitch - truth[0].pitch) < math.radians(0.5)
    with pytest.raises(GeometryError, match="no frame showed enough ground"):
        calibrate([replace(frames[0], depth=np.zeros_like(frames[0].depth))])

    folder = tmp_path / "rec"
    r = cli("record", "--camera", "synthetic:3", "--scene-frames", 20, "--frames", 12, "--out", folder)
    assert r.returncode == 0, r.stderr
    toml = tmp_path / "serve.toml"
    toml.write_text((REPO / "deploy" / "config" / "serve.toml").read_text())
    r = cli("calibrate", "--camera", f"dir:{folder}", "--write", toml)
    assert r.returncode == 0, r.stderr
    assert "median of 12 frames" in r.stdout and f"set mount in {toml}" in r.stdout
    mount = tomllib.loads(toml.read_text())["mount"]
    height, pitch, roll = (float(v) for v in mount.split(","))
    assert abs(height - truth[0].height) < 0.01 and abs(math.radians(pitch) - truth[0].pitch) < math.radians(0.5)
    r = cli("serve", "--config", toml, "--help")  # the file still parses as serve's configuration
    assert r.returncode == 0, r.stderr


def test_calibrate_refuses_to_write_frames_of_different_mountings(tmp_path, gmrpd):
    toml = tmp_path / "serve.toml"
    r = cli("calibrate", "--camera", f"dir:{gmrpd}", "--write", toml)
    assert r.returncode == 1
    assert "do not share one mounting" in r.stdout and "not written" in r.stderr
    assert not toml.exists()


def test_write_mount_replaces_the_line_or_adds_one_before_any_table(tmp_path):
    path = tmp_path / "both.toml"  # a commented example above the line in force: the one in force is replaced
    path.write_text('# mount = "0.52,10.0"\nmount = "0.60,12.0"\n')
    assert "line 2" in write_mount(path, "0.5,9,0")
    assert tomllib.loads(path.read_text()) == {"mount": "0.5,9,0"}
    broken = tmp_path / "broken.toml"
    broken.write_text('model = "unterminated\n')
    with pytest.raises(UsageError, match="would not be valid TOML"):
        write_mount(broken, "0.5,9,0")
    assert broken.read_text() == 'model = "unterminated\n'  # left as it was
    path = tmp_path / "a.toml"
    path.write_text('model = "m.onnx"\n# mount = "0.5,10"\ncamera = "realsense"\n')
    assert "line 2" in write_mount(path, "0.510,9.00,0.10")
    assert tomllib.loads(path.read_text()) == {"model": "m.onnx", "mount": "0.510,9.00,0.10", "camera": "realsense"}
    path.write_text('model = "m.onnx"\n[extra]\nmount = "x"\n')
    write_mount(path, "0.5,9,0")
    assert tomllib.loads(path.read_text()) == {"model": "m.onnx", "mount": "0.5,9,0", "extra": {"mount": "x"}}
    fresh = tmp_path / "new.toml"
    assert "wrote" in write_mount(fresh, "0.5,9,0")
    assert tomllib.loads(fresh.read_text()) == {"mount": "0.5,9,0"}
