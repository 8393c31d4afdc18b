"""The ``synthetic`` frame source: an endless, deterministic stream of rendered frames."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from s2p2_edge.errors import UsageError
from s2p2_edge.frame import Frame
from s2p2_edge.geometry import OCCUPIED, GridSpec, camera_to_body, depth_to_point_cloud, wrap_angle
from s2p2_edge.sources.base import END_OF_STREAM, SourceNotOpenError
from s2p2_edge.sources.synthetic import SyntheticConfig, SyntheticSource, build_scene_run
from s2p2_edge.world import SCENE_KINDS, WorldTruth
from s2p2_edge.world.noise import DepthNoise

SMALL = dict(width=160, height=112, frames_per_scene=12)


def _same(a: Frame, b: Frame) -> bool:
    return (
        np.array_equal(a.image, b.image)
        and np.array_equal(a.depth, b.depth)
        and np.array_equal(a.label, b.label)
        and a.extrinsics == b.extrinsics
        and a.seq == b.seq
    )


def test_a_source_that_is_not_open_refuses():
    source = SyntheticSource(SyntheticConfig(**SMALL))
    with pytest.raises(SourceNotOpenError):
        source.read()
    with pytest.raises(SourceNotOpenError):
        source.info()
    with pytest.raises(SourceNotOpenError):
        source.frame_at(0)
    source.open()
    source.close()
    with pytest.raises(SourceNotOpenError):
        source.read()


def test_info_describes_an_endless_labelled_stream():
    config = SyntheticConfig(seed=4, fps=15.0, **SMALL)
    with SyntheticSource(config) as source:
        info = source.info()
    assert info.kind == "synthetic" and info.frames is None and info.fps == 15.0 and info.has_label
    assert (info.width, info.height) == (160, 112) and info.intrinsics == config.intrinsics()
    assert info.depth_scale == 0.001
    assert math.isclose(info.intrinsics.fx / info.width * 1280, 911.777, rel_tol=1e-6)  # the D415 at 1280x720
    assert info.extra["seed"] == 4
    assert info.to_dict()["intrinsics"]["width"] == 160


def test_frames_carry_everything_a_consumer_needs():
    config = SyntheticConfig(seed=1, **SMALL)
    with SyntheticSource(config) as source:
        before = time.time_ns()
        frames = [source.read() for _ in range(3)]
        after = time.time_ns()
    for i, frame in enumerate(frames):
        assert isinstance(frame, Frame) and frame.seq == i
        assert frame.image.shape == (112, 160, 3) and frame.depth.dtype == np.float32
        assert frame.label is not None and frame.label.dtype == np.uint8
        assert frame.depth_scale == 0.001
        assert before <= frame.timestamp_ns <= after
        ext = frame.extrinsics
        assert 0.45 <= ext.height <= 0.55
        assert 4.0 <= math.degrees(ext.pitch) <= 16.0 and abs(math.degrees(ext.roll)) <= 3.0
        assert isinstance(frame.truth, WorldTruth) and frame.truth.extrinsics == ext
        occ = frame.truth.occupancy(GridSpec.ahead())
        assert occ.shape == (100, 100) and occ.dtype == np.int8
        assert frame.truth.world.kind in SCENE_KINDS


def test_same_seed_same_frames_whatever_was_read_before():
    config = SyntheticConfig(seed=9, **SMALL)
    with SyntheticSource(config) as a, SyntheticSource(config) as b:
        sequential = [a.read() for _ in range(30)]  # crosses two scene changes
        # b reads in another order, from far away first, with its cache full of other scenes.
        b.frame_at(500)
        assert _same(b.frame_at(25), sequential[25])
        assert _same(b.frame_at(3), sequential[3])
        b.seek(13)
        assert _same(b.read(), sequential[13]) and _same(b.read(), sequential[14])
    with SyntheticSource(SyntheticConfig(seed=10, **SMALL)) as c:
        assert not np.array_equal(c.frame_at(3).image, sequential[3].image)


def test_the_robot_drives_smoothly_within_a_scene_and_jumps_between():
    config = SyntheticConfig(seed=2, width=64, height=48, frames_per_scene=40, speed_mps=(0.6, 0.6))
    for scene in range(3):
        run = build_scene_run(config, scene)
        assert len(run.poses) == 40
        xy = np.array([[p.x, p.y] for p in run.poses])
        steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        turns = np.abs(wrap_angle(np.diff([p.theta for p in run.poses])))
        assert steps.max() <= 0.6 / 30 + 1e-9 and turns.max() <= 1.2 / 30 + 1e-9
        assert steps.sum() > 0.3, "the robot makes progress"
        # Motion is along the heading (a wheelchair does not strafe): each step follows the chord of
        # its arc, i.e. the mean of the headings before and after it.
        moving = steps > 1e-6
        theta = np.array([p.theta for p in run.poses])
        mean_heading = (theta[:-1] + wrap_angle(theta[1:] - theta[:-1]) / 2.0)[moving]
        direction = np.arctan2(*np.diff(xy, axis=0)[moving][:, ::-1].T)
        assert moving.sum() > 10
        assert np.abs(wrap_angle(direction - mean_heading)).max() < 1e-6
        assert run.world.is_free(xy, 0.3).all(), "never in collision"
    with SyntheticSource(config) as source:
        last, first = source.frame_at(39), source.frame_at(40)
        assert last.truth.world is not first.truth.world


def test_scene_kinds_follow_the_config():
    config = SyntheticConfig(seed=0, scene_kinds=("plaza",), **SMALL)
    assert {build_scene_run(config, s).kind for s in range(4)} == {"plaza"}
    config = SyntheticConfig(seed=0, **SMALL)
    assert len({build_scene_run(config, s).kind for s in range(12)}) >= 3


def test_bad_configurations_are_refused():
    for bad in (
        dict(scene_kinds=("moon",)),
        dict(scene_kinds=()),
        dict(fps=0),
        dict(seed=-1),
        dict(frames_per_scene=0),
        dict(camera_height_m=(0.6, 0.4)),
        dict(width=2),
    ):
        with pytest.raises(UsageError):
            SyntheticConfig(**bad)
    with pytest.raises(UsageError):
        SyntheticConfig.from_dict({"sead": 1})
    assert SyntheticConfig.from_dict(SyntheticConfig(seed=3).to_dict()) == SyntheticConfig(seed=3)


def test_the_stream_never_ends_and_stays_valid():
    config = SyntheticConfig(seed=5, width=48, height=32, frames_per_scene=3)
    with SyntheticSource(config) as source:
        for i, frame in enumerate(source):
            assert frame is not END_OF_STREAM and frame.seq == i
            assert np.isfinite(frame.depth).all() and frame.depth.max() <= 10.0
            if i == 40:
                break
    assert i == 40


def test_depth_noise_switch_and_true_geometry():
    """Without depth noise, drivable pixels back-project onto the ground and obstacles into OCCUPIED cells."""
    config = SyntheticConfig(seed=6, depth_noise=False, frames_per_scene=20)
    grid = GridSpec.ahead()
    with SyntheticSource(config) as source, SyntheticSource(SyntheticConfig(seed=6, frames_per_scene=20)) as noisy:
        for index in (0, 7, 21, 45, 66):
            frame = source.frame_at(index)
            ground = depth_to_point_cloud(frame.depth, frame.intrinsics, mask=frame.label == 1)
            assert np.abs(camera_to_body(ground.points, frame.extrinsics)[:, 2]).max() < 0.01
            cloud = depth_to_point_cloud(frame.depth, frame.intrinsics, mask=frame.label == 2)
            rows, cols = grid.to_cells(cloud.in_projected_body(frame.extrinsics))
            inside = grid.contains(rows, cols)
            occ = frame.truth.occupancy(grid)
            assert (occ[rows[inside], cols[inside]] == OCCUPIED).mean() >= 0.999
            other = noisy.frame_at(index)
            assert np.array_equal(other.label, frame.label) and other.extrinsics == frame.extrinsics
            assert not np.array_equal(other.depth, frame.depth)
            left = DepthNoise().left_band_px(frame.width)
            assert (other.depth[:, :left] == 0).all() and (frame.depth[:, 20:] > 0).any()


def test_objects_ahead_stand_in_the_robots_way_and_the_robot_stops_short_of_them():
    """--objects-ahead: the scenes it touches get an object 1.6-3.2 m straight ahead of the first pose on a
    cleared walkway, the robot never comes within 1.3 m of what was placed, the camera sees it, and the scenes it
    does not touch (and every scene at 0) are the ones the source made before."""
    from s2p2_edge.world.scenes import AHEAD_FIRST_M, AHEAD_SIDE_M

    base = SyntheticConfig(seed=4, frames_per_scene=6)
    ahead = SyntheticConfig(seed=4, frames_per_scene=6, objects_ahead=1.0)
    touched = 0
    for index in range(6):
        plain, run = build_scene_run(base, index), build_scene_run(ahead, index)
        assert (
            plain.world == build_scene_run(SyntheticConfig(seed=4, frames_per_scene=6, objects_ahead=0.0), index).world
        )
        new = [o for o in run.world.objects if o not in plain.world.objects]
        if not new:
            assert run.world == plain.world and run.poses == plain.poses
            continue
        touched += 1
        start = run.poses[0]
        local = start.to_local(np.array([[o.x, o.y] for o in new]))
        first = local[np.argmin(local[:, 0])]
        assert AHEAD_FIRST_M[0] - 1e-9 <= first[0] <= AHEAD_FIRST_M[1] + 1e-9 and abs(first[1]) <= AHEAD_SIDE_M
        for pose in run.poses:
            assert np.hypot(*(np.array([[o.x, o.y] for o in new]) - [pose.x, pose.y]).T).min() > 1.3
        assert run.poses[0] == plain.poses[0] and len(run.poses) == len(plain.poses)
    assert touched >= 4
    with SyntheticSource(SyntheticConfig(seed=4, frames_per_scene=1, objects_ahead=1.0, depth_noise=False)) as src:
        frame = src.read()
    points = camera_to_body(depth_to_point_cloud(frame.depth, frame.intrinsics).points, frame.extrinsics)
    ahead_pts = points[(points[:, 0] > 1.4) & (points[:, 0] < 3.5) & (np.abs(points[:, 1]) < 0.7)]
    assert (ahead_pts[:, 2] > 0.05).sum() > 20  # the camera sees something standing in the way
    with pytest.raises(UsageError, match="objects_ahead"):
        SyntheticConfig(objects_ahead=1.5)
