"""The contract every frame source keeps, and each backend's own behaviour."""

import shutil
import time

import numpy as np
import pytest

from s2p2_edge.geometry import depth_to_raw
from s2p2_edge.sources import (
    END_OF_STREAM,
    SourceError,
    SourceNotOpenError,
    SourceOptions,
    make_source,
    parse_camera,
    read_frames,
)
from s2p2_edge.sources.directory import DirectoryWriter
from s2p2_edge.sources.realsense import RealSenseRecorder
from s2p2_edge.errors import UsageError

N_RECORDED = 6
SMALL = SourceOptions(width=160, height=112)


@pytest.fixture(scope="module")
def synthetic_frames():
    with make_source("synthetic:7", SMALL) as src:
        return list(read_frames(src, N_RECORDED))


@pytest.fixture(scope="module")
def frame_dir(tmp_path_factory, synthetic_frames):
    path = tmp_path_factory.mktemp("frames") / "run"
    with DirectoryWriter(path) as writer:
        for f in synthetic_frames:
            writer.write(f)
    return path


@pytest.fixture(scope="module")
def recording(tmp_path_factory, synthetic_frames):
    path = tmp_path_factory.mktemp("rec") / "run.db3"
    with RealSenseRecorder(path, fps=30) as rec:
        for f in synthetic_frames:
            rec.write(f)
    return path


@pytest.fixture(params=["synthetic", "dir", "file", "gmrpd"])
def camera(request):
    """(camera argument, options, number of frames or None for endless)."""
    if request.param == "synthetic":
        return "synthetic:3", SMALL, None
    if request.param == "dir":
        return f"dir:{request.getfixturevalue('frame_dir')}", SourceOptions(), N_RECORDED
    if request.param == "file":
        return f"file:{request.getfixturevalue('recording')}", SourceOptions(), N_RECORDED
    return f"dir:{request.getfixturevalue('gmrpd')}", SourceOptions(), 3


def test_source_contract(camera):
    spec, options, n = camera
    source = make_source(spec, options)
    with pytest.raises(SourceNotOpenError):
        source.read()
    with pytest.raises(SourceNotOpenError):
        source.info()
    with source:
        info = source.info()
        assert info.endless == (n is None)
        frames = list(read_frames(source, n if n is not None else 4))
        if n is not None:
            assert source.read() is END_OF_STREAM
            assert source.read() is END_OF_STREAM  # the end stays the end
            assert info.frames in (n, None)
    assert not source.is_open
    source.close()  # closing twice is harmless
    with pytest.raises(SourceNotOpenError):
        source.read()

    assert len(frames) == (n if n is not None else 4)
    for i, f in enumerate(frames):
        assert f.seq == i
        assert f.image.dtype == np.uint8 and f.image.shape == (info.height, info.width, 3)
        assert f.depth.dtype == np.float32 and f.depth.shape == (info.height, info.width)
        assert np.all(np.isfinite(f.depth)) and np.all(f.depth >= 0) and np.all(f.depth <= 10.0)
        assert np.count_nonzero(f.depth) > 0.3 * f.depth.size
        assert f.intrinsics == info.intrinsics
        assert isinstance(f.timestamp_ns, int) and f.timestamp_ns > 0
        if f.label is not None:
            assert set(np.unique(f.label)) <= {0, 1, 2}
    assert all(b.timestamp_ns > a.timestamp_ns for a, b in zip(frames, frames[1:]))

    # reopening starts from the beginning again, with the same content
    with make_source(spec, options) as again:
        first = again.read()
    np.testing.assert_array_equal(first.image, frames[0].image)
    np.testing.assert_array_equal(first.depth, frames[0].depth)


def test_recording_round_trip_is_exact(recording, synthetic_frames):
    with make_source(f"file:{recording}") as src:
        info = src.info()
        back = list(read_frames(src))
    assert len(back) == len(synthetic_frames)
    k0 = synthetic_frames[0].intrinsics
    for key in ("width", "height"):
        assert getattr(info.intrinsics, key) == getattr(k0, key)
    for key in ("fx", "fy", "cx", "cy"):  # the SDK stores intrinsics as float32
        assert np.float32(getattr(info.intrinsics, key)) == np.float32(getattr(k0, key))
    assert np.float32(info.depth_scale) == np.float32(synthetic_frames[0].depth_scale)
    for orig, got in zip(synthetic_frames, back):
        scale = orig.depth_scale
        np.testing.assert_array_equal(depth_to_raw(got.depth, scale), depth_to_raw(orig.depth, scale))
        np.testing.assert_array_equal(got.image, orig.image)
        assert abs(got.timestamp_ns - orig.timestamp_ns) < 1000  # within a microsecond


def test_recording_loop_and_realtime(recording, synthetic_frames):
    n = len(synthetic_frames)
    with make_source(f"file:{recording}", SourceOptions(loop=True)) as src:
        frames = list(read_frames(src, 2 * n + 1))
    assert len(frames) == 2 * n + 1
    np.testing.assert_array_equal(frames[n].image, frames[0].image)
    with make_source(f"file:{recording}", SourceOptions(realtime=True)) as src:
        t0 = time.monotonic()
        frames = list(read_frames(src))
        elapsed = time.monotonic() - t0
    assert 1 <= len(frames) <= n
    assert elapsed < 10.0


def test_truncated_and_foreign_recordings_fail_clearly(tmp_path, recording):
    data = recording.read_bytes()
    truncated = tmp_path / "truncated.db3"
    truncated.write_bytes(data[: len(data) // 3])
    garbage = tmp_path / "garbage.db3"
    garbage.write_bytes(b"this is not a recording\n" * 10)
    for path in (truncated, garbage, tmp_path / "missing.db3", tmp_path / "wrong.mp4"):
        with pytest.raises(SourceError, match=path.name):
            make_source(f"file:{path}").open()


def test_directory_errors(tmp_path, frame_dir):
    with pytest.raises(SourceError, match="does not exist"):
        make_source(f"dir:{tmp_path / 'nope'}").open()
    broken = tmp_path / "broken"
    shutil.copytree(frame_dir, broken)
    (broken / "rgb" / "000001.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with make_source(f"dir:{broken}") as src:
        src.read()
        with pytest.raises(SourceError, match="000001.png"):
            src.read()
    (broken / "camera.json").write_text("{")
    with pytest.raises(SourceError, match="camera.json"):
        make_source(f"dir:{broken}").open()
    (broken / "camera.json").unlink()
    with pytest.raises(SourceError, match="camera.json"):
        make_source(f"dir:{broken}").open()
    shutil.rmtree(broken / "depth_u16")
    with pytest.raises(SourceError, match="depth_u16"):
        make_source(f"dir:{broken}").open()


def test_directory_keeps_labels_and_extrinsics(frame_dir, synthetic_frames):
    with make_source(f"dir:{frame_dir}") as src:
        back = list(read_frames(src))
    for orig, got in zip(synthetic_frames, back):
        np.testing.assert_array_equal(got.label, orig.label)
        assert got.extrinsics == orig.extrinsics


def test_directory_loop(frame_dir):
    with make_source(f"dir:{frame_dir}", SourceOptions(loop=True)) as src:
        frames = list(read_frames(src, N_RECORDED + 2))
    assert [f.seq for f in frames] == list(range(N_RECORDED + 2))
    np.testing.assert_array_equal(frames[N_RECORDED].image, frames[0].image)


@pytest.mark.parametrize(
    "text,message",
    [
        ("webcam", "unknown camera"),
        ("file", "needs a path"),
        ("dir:", "nothing after"),
        ("synthetic:x", "seed"),
        ("", "unknown camera"),
    ],
)
def test_bad_camera_arguments(text, message):
    with pytest.raises(UsageError, match=message):
        parse_camera(text)


def test_camera_arguments_parse():
    assert parse_camera("realsense").argument is None
    assert parse_camera("realsense:123456").argument == "123456"
    assert parse_camera("file:/a/b:c.db3").argument == "/a/b:c.db3"
    assert str(parse_camera("synthetic:4")) == "synthetic:4"


def test_live_realsense_without_camera_says_so():
    import pyrealsense2 as rs

    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected")
    with pytest.raises(SourceError, match="no RealSense camera"):
        make_source("realsense").open()


def test_unknown_filter_is_a_usage_error():
    with pytest.raises(UsageError, match="unknown RealSense filter"):
        make_source("realsense", SourceOptions(filters=("decimation",)))
