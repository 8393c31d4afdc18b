"""From network outputs to paths: E3RS masks rebuilt with depth, I3RS nodes lifted to 3-D."""

import numpy as np
import pytest

from s2p2_edge.decode import mask_to_path, nodes_to_path
from s2p2_edge.geometry import Pose2D
from s2p2_edge.ppg.labels import LabelProjector
from s2p2_edge.ppg.path import resample_path
from s2p2_edge.sources.synthetic import SyntheticConfig, SyntheticSource


@pytest.fixture(scope="module")
def open_frame():
    """A plaza frame without depth noise, with the ground in front of the robot seen."""
    with SyntheticSource(SyntheticConfig(seed=2, depth_noise=False, scene_kinds=("plaza",))) as src:
        return src.read()


def _distance_to(points, polyline):
    best = np.full(len(points), np.inf)
    for a, b in zip(polyline[:-1], polyline[1:]):
        ab = b - a
        t = np.clip((points - a) @ ab / (ab @ ab), 0, 1)
        best = np.minimum(best, np.linalg.norm(points - a - t[:, None] * ab, axis=1))
    return best


@pytest.mark.parametrize("bend", [0.0, 0.8, -1.2])
def test_mask_drawn_from_a_known_path_gives_that_path_back(open_frame, bend):
    f = open_frame
    t = np.linspace(0, 1, 60)
    nodes = resample_path(np.stack([0.4 + 4.5 * t, bend * np.sin(2.5 * t)], axis=1))
    flat_depth = LabelProjector(f.intrinsics, f.extrinsics).ground_depth  # the floor itself, nothing on it
    mask = LabelProjector(f.intrinsics, f.extrinsics).path_label(nodes) > 0
    decoded = mask_to_path(mask, flat_depth, f.intrinsics, f.extrinsics, Pose2D(*nodes[-1], 0.0))
    assert decoded.ok, decoded.reason
    assert decoded.points.shape == (25, 3) and np.all(decoded.points[:, 2] == 0)
    polyline = np.vstack([[0.0, 0.0], nodes])
    assert _distance_to(decoded.nodes, polyline).max() <= 0.1 + 1e-6  # within one 0.1 m cell
    assert np.linalg.norm(decoded.nodes[-1] - nodes[-1]) <= 0.1 + 1e-6


def test_mask_on_an_obstacle_is_not_a_path(open_frame):
    f = open_frame
    mask = np.zeros(f.depth.shape, bool)
    mask[:5, :] = True  # the top rows: sky and facades, nothing on the ground near the robot
    decoded = mask_to_path(mask, f.depth, f.intrinsics, f.extrinsics, Pose2D(4.0, 0.0, 0.0))
    assert not decoded.ok and decoded.reason
    assert not mask_to_path(np.zeros_like(mask), f.depth, f.intrinsics, f.extrinsics, Pose2D(4, 0, 0)).ok


def test_nodes_to_path():
    nodes = np.stack([np.linspace(0.2, 5, 25), np.zeros(25)], axis=1)
    path = nodes_to_path(nodes)
    assert path.ok and path.points.shape == (25, 3)
    bad = nodes.copy()
    bad[3, 1] = np.nan
    assert not nodes_to_path(bad).ok and "non-finite" in nodes_to_path(bad).reason
    assert not nodes_to_path(nodes[:10]).ok
