"""The committed RealSense recording, played through the real pyrealsense2 code paths."""

import sys
from pathlib import Path

import numpy as np
import pytest

from s2p2_edge.geometry import depth_to_raw
from s2p2_edge.sources import END_OF_STREAM, SourceOptions, make_source, read_frames

DATA = Path(__file__).with_name("data")
sys.path.insert(0, str(DATA))
from make_pattern_recording import FRAMES, INTRINSICS, PERIOD_NS, T0_NS, pattern  # noqa: E402

FIXTURE = DATA / "pattern_64x48.db3"


def test_committed_recording_plays_back_exactly():
    with make_source(f"file:{FIXTURE}") as src:
        info = src.info()
        frames = list(read_frames(src))
        assert src.read() is END_OF_STREAM
    assert (info.width, info.height, info.fps) == (64, 48, 30.0)
    assert info.extra["serial"] == "S2P2-SOFTWARE" and not info.extra["registered_here"]
    assert info.intrinsics == INTRINSICS  # exactly representable in float32
    assert len(frames) == FRAMES
    for i, f in enumerate(frames):
        image, raw = pattern(i)
        np.testing.assert_array_equal(f.image, image)
        np.testing.assert_array_equal(depth_to_raw(f.depth, 0.001), raw)
        assert abs(f.timestamp_ns - (T0_NS + i * PERIOD_NS)) < 1000


def test_sdk_filters_run_in_order_on_playback():
    with make_source(f"file:{FIXTURE}", SourceOptions(filters=("hole_filling", "spatial"))) as src:
        assert src.info().extra["filters"] == ["spatial", "hole_filling"]  # the SDK's order
        frames = list(read_frames(src))
    assert len(frames) == FRAMES
    _, raw = pattern(0)
    # hole filling (from the left, the SDK's default) fills the hole but not the band at the left edge
    got_zero = frames[0].depth == 0
    assert not got_zero[20:23, 30:34].any()
    assert got_zero[:, :3].all()
    # and the smooth ramp stays close to what was recorded (in millimetres)
    got = depth_to_raw(frames[0].depth, 0.001).astype(int)
    valid = raw > 0
    assert np.median(np.abs(got[valid] - raw[valid].astype(int))) <= 5


@pytest.mark.parametrize("suffix", [".db3", ".bag"])
def test_missing_recording_names_the_file(tmp_path, suffix):
    from s2p2_edge.sources import SourceError

    with pytest.raises(SourceError, match=f"missing{suffix}"):
        make_source(f"file:{tmp_path / ('missing' + suffix)}").open()


def test_a_looped_recording_does_not_keep_every_reader_it_closed():
    """Each loop reopens the playback; the source keeps one finalizer (and so one reader) for the one open,
    not one per reopening (which grew serve's memory over 20,000 frames of a short looped recording)."""
    import gc
    import weakref

    from s2p2_edge.sources.realsense.playback import PlaybackReader

    with make_source(f"file:{FIXTURE}", SourceOptions(loop=True)) as src:
        frames = list(read_frames(src, FRAMES * 6))  # five reopenings
        gc.collect()
        readers = [o for o in gc.get_objects() if isinstance(o, PlaybackReader)]
        mine = [f for f, info in weakref.finalize._registry.items() if info.weakref() is src]  # noqa: SLF001
    assert [f.seq for f in frames] == list(range(FRAMES * 6))
    assert len(readers) == 1 and len(mine) == 1, (len(readers), len(mine))
