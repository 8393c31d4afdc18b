"""The live RealSense path through the real SDK, on a software camera."""

import time

import numpy as np
import pytest

from s2p2_edge.sources import SourceError, SourceUnavailable
from s2p2_edge.sources.realsense import RealSenseConfig, RealSenseSource
from software_camera import SoftwareCamera


@pytest.fixture
def camera():
    cam = SoftwareCamera().start()
    yield cam
    cam.stop()


def _config(**kw):
    return RealSenseConfig(
        width=64, height=48, depth_width=32, depth_height=24, fps=30, frame_timeout_s=0.5, reconnect_initial_s=0.1, **kw
    )


def test_live_frames_are_aligned_and_fresh(camera):
    with RealSenseSource(_config(), device=camera.device) as src:
        info = src.info()
        assert (info.width, info.height) == (64, 48) and info.extra["registered_here"]
        assert info.extra["serial"] == "SW-LIVE-1"
        frames = []
        for _ in range(5):
            frames.append(src.read())
            time.sleep(0.15)  # a slow consumer: frames in between are dropped, not queued
    for f in frames:
        assert f.depth.shape == (48, 64)  # depth upsampled to colour by the SDK's align
        valid = f.depth > 0
        assert valid.mean() > 0.9
        # the depth and colour of one frame belong to the same instant: colour i pairs with depth 1500 + i mm
        i = int(f.image[24, 32, 0])
        assert np.median(f.depth[valid]) == pytest.approx((1500 + i) / 1000.0, abs=1e-4)
        age_s = time.time() - f.timestamp_ns / 1e9
        assert age_s < 1.0
    # newest frame wins: after a 150 ms pause the next frame is several frames later, not the next one
    steps = np.diff([int(f.image[0, 0, 0]) for f in frames])
    assert np.all(steps >= 2)


def test_camera_that_disappears_is_reconnected(camera):
    with RealSenseSource(_config(), device=camera.device) as src:
        src.read()
        camera.pause()
        with pytest.raises(SourceUnavailable, match="no frame"):
            for _ in range(50):  # frames already in flight may still arrive
                src.read()
        assert not src.connected
        camera.resume()
        frame = src.read()  # reconnects
        assert frame.depth.shape == (48, 64)
        assert src.reconnects == 1 and src.connected


def test_unsupported_mode_lists_what_the_camera_offers(camera):
    with pytest.raises(SourceError, match="no depth stream at 640x480@30; it offers 32x24@30"):
        RealSenseSource(RealSenseConfig(width=640, height=480, fps=30), device=camera.device).open()


def test_filters_run_on_live_frames(camera):
    with RealSenseSource(_config(filters=("spatial", "temporal", "hole_filling")), device=camera.device) as src:
        frame = src.read()
    assert np.count_nonzero(frame.depth) > 0.9 * frame.depth.size
