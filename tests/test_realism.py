"""The synthetic world looks like the wheelchair's D415: its frames' statistics against the real frames'."""

from __future__ import annotations

import math

import numpy as np
import pytest

from s2p2_edge.geometry import GeometryError
from s2p2_edge.sources import make_source, read_frames
from s2p2_edge.sources.synthetic import SyntheticConfig, SyntheticSource
from s2p2_edge.world.realism import RANGE_BINS, compare, format_checks, frame_stats, summarize

#: The real frames are outdoor walkways, so they are compared with the outdoor kinds.
OUTDOOR = ("plaza", "sidewalk", "clutter")


def _synthetic_summary(count: int = 18, kinds=OUTDOOR) -> dict:
    config = SyntheticConfig(seed=11, scene_kinds=kinds, frames_per_scene=30)
    with SyntheticSource(config) as source:
        stats = [frame_stats(source.frame_at(k * config.frames_per_scene + 5)) for k in range(count)]
    return summarize(stats)


@pytest.fixture(scope="module")
def synthetic() -> dict:
    return _synthetic_summary()


def test_synthetic_frames_have_the_d415_shape_and_mounts(synthetic):
    config = SyntheticConfig()
    k = config.intrinsics()
    assert (k.width, k.height) == (320, 180) and k.fx == pytest.approx(911.777 / 4, rel=1e-6) and k.fx == k.fy
    assert 0.49 <= synthetic["height_m_range"][0] and synthetic["height_m_range"][1] <= 0.56
    lo, hi = (math.degrees(v) for v in synthetic["pitch_rad_range"])
    assert 4.0 <= lo and hi <= 16.0 and hi - lo > 5.0
    # The stereo law holds in the ground's own residuals: the error in the 3.5-5 m bin is (4.2/2)^2 that at 2 m.
    sig = dict(zip(RANGE_BINS, synthetic["depth_sigma_m"]))
    assert 2.5 < sig[(3.5, 5.0)] / sig[(1.5, 2.5)] < 7.0


def test_the_statistics_tell_a_clean_camera_from_a_d415():
    clean = SyntheticConfig(seed=11, scene_kinds=OUTDOOR, frames_per_scene=30, depth_noise=False)
    with SyntheticSource(clean) as source:
        s = summarize([frame_stats(source.frame_at(k * 30 + 5)) for k in range(4)])
    noisy = _synthetic_summary(4)
    assert s["noise_k"] < 0.05 * noisy["noise_k"]
    assert s["left_band"] == 0 and s["right_band"] == 0 and noisy["right_band"] > 0.02
    assert not all(c.ok for c in compare(noisy, s))


def test_statistics_need_a_label_and_ground(synthetic):
    with SyntheticSource(SyntheticConfig(seed=1)) as source:
        frame = source.frame_at(0)
    with pytest.raises(GeometryError, match="no label"):
        frame_stats(frame.__class__(**{**frame.__dict__, "label": None}))
    with pytest.raises(GeometryError, match="drivable ground"):
        frame_stats(frame.__class__(**{**frame.__dict__, "label": np.zeros_like(frame.label)}))


def test_synthetic_statistics_match_the_real_d415_frames(gmrpd, synthetic):
    with make_source(f"dir:{gmrpd}") as source:
        real = summarize([frame_stats(f) for f in read_frames(source)])
    assert real["frames"] == 3
    checks = compare(real, synthetic)
    table = format_checks(checks)
    assert all(c.ok for c in checks), "\n" + table
    # The real numbers, for the record (docs/training.md quotes them).
    assert 0.4 < real["noise_k"] / 0.0051 < 2.5 and 0.50 < real["height_m"] < 0.55
