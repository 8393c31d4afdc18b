"""Safe labels planned for the chair's body: PPG's point planners rarely give a path that the body check
accepts, so ``--safe-labels`` falls back to A* for the body, straightened under the check itself."""

import math

import numpy as np

from s2p2_edge.footprint import Footprint, footprint_table
from s2p2_edge.geometry import Pose2D, projected_to_body
from s2p2_edge.ppg.path import resample_path
from s2p2_edge.ppg.pipeline import PPGConfig, run_ppg
from s2p2_edge.safety import body_label_path, build_safety_map, check_path, shortcut_path
from s2p2_edge.sources.synthetic import SyntheticConfig, SyntheticSource

from test_safety_seen import MOUNT, flat_ground


def test_body_labels_pass_the_check_where_point_labels_do_not():
    """On synthetic frames with obstacles, most goals get a label the check accepts only from the body's own
    planner; every label passes the check as the runtime builds it from the frame."""
    from dataclasses import replace

    config = PPGConfig(width=192, height=128, safe_labels=True, goals_per_frame=4)
    point = body = failed = 0
    with SyntheticSource(SyntheticConfig(seed=12, frames_per_scene=1)) as source:
        for k in range(8):
            result = run_ppg(source.frame_at(k), config)
            safety = build_safety_map(replace(result.frame, label=result.label), result.extrinsics)
            for sample in result.samples:
                if not sample.ok:
                    failed += 1
                    assert sample.reason
                    continue
                assert check_path(safety, projected_to_body(sample.nodes))[0]
                assert np.allclose(sample.nodes[-1], sample.goal_used)
                point += sample.planner == "astar"
                body += sample.planner == "body astar"
    assert point + body + failed == 32
    assert body >= 8 and point + body >= 26, (point, body, failed)  # measured: 14 + 16 of 32


def test_shortcut_turns_a_staircase_into_straight_segments_the_check_accepts():
    frame = flat_ground()
    safety = build_safety_map(frame, MOUNT)
    # a grid planner's staircase to (3, 1): diagonal moves, then straight ones, 0.1 m cells
    steps = [(0.1 * i, 0.1 * i) for i in range(11)] + [(1.0 + 0.1 * i, 1.0) for i in range(1, 21)]
    cells = np.array(steps)
    out = shortcut_path(safety, cells)
    assert np.allclose(out[0], [0.0, 0.0]) and np.allclose(out[-1], cells[-1])
    assert len(out) <= 3  # open ground: straight to the end (or one bend)
    assert all(any(np.allclose(p, c) for c in cells) for p in out)  # a subset of the grid path's points
    assert check_path(safety, resample_path(out))[0]


def test_a_roomier_contract_is_stricter_and_the_same_contract_changes_nothing():
    from dataclasses import replace

    with SyntheticSource(SyntheticConfig(seed=3, frames_per_scene=1)) as source:
        frame = source.frame_at(0)
    safety = build_safety_map(frame, frame.extrinsics)
    same = safety.with_footprint(safety.footprint)
    assert np.array_equal(same.body_allowed, safety.body_allowed)
    assert np.array_equal(same.body_obstacle, safety.body_obstacle)
    roomy = safety.with_footprint(replace(safety.footprint, margin_m=0.15))
    fine = safety.body_grid
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-0.5, 4.0, 4000), rng.uniform(-2.5, 2.5, 4000)])
    heading = rng.uniform(-math.pi, math.pi, 4000)
    tight = footprint_table(safety.footprint, fine.resolution).clear(safety.body_allowed, points, heading, fine)
    loose = footprint_table(roomy.footprint, fine.resolution).clear(roomy.body_allowed, points, heading, fine)
    assert tight.any() and not (loose & ~tight).any()  # every pose the roomier body may take, the chair may
    assert (tight & ~loose).any()


def test_body_label_reaches_round_a_box_the_body_cannot_pass_straight():
    frame = flat_ground()
    safety = build_safety_map(frame, MOUNT)
    # a box straight ahead, 3.0-3.4 m, 0.4 m wide: put it on the map as the costmap would
    from s2p2_edge.geometry import OCCUPIED
    from s2p2_edge.safety import SafetyMap

    cells = safety.costmap.cells.copy()
    centres = safety.grid.all_centres()
    box = (np.abs(centres[..., 1]) <= 0.2) & (centres[..., 0] >= 3.0) & (centres[..., 0] <= 3.4)
    cells[box] = OCCUPIED
    costmap = replace_cells(safety.costmap, cells)
    boxed = SafetyMap(
        costmap, safety.seen & ~box, safety.traversable & ~box, safety.blind_m, safety.blind, safety.footprint
    )
    goal = Pose2D(4.5, 0.0, 0.0)
    assert not check_path(boxed, resample_path(np.array([[0.0, 0.0], [4.5, 0.0]])))[0]
    path, moved, why = body_label_path(boxed, goal)
    assert path is not None, why
    assert check_path(boxed, resample_path(path))[0]
    assert math.hypot(path[-1, 0] - goal.x, path[-1, 1] - goal.y) <= 0.5
    assert np.abs(path[:, 1]).max() >= 0.5  # it went round the box, with the body's half width to spare


def replace_cells(costmap, cells):
    from s2p2_edge.ppg.costmap import Costmap

    return Costmap(costmap.grid, cells)


def test_a_footprint_of_another_size_gets_its_own_padding():
    frame = flat_ground()
    safety = build_safety_map(frame, MOUNT)
    big = safety.with_footprint(Footprint(length_m=1.4, width_m=0.8))
    pad = footprint_table(big.footprint, big.body_grid.resolution).pad
    assert big.body_allowed.shape == (big.body_grid.rows + 2 * pad, big.body_grid.cols + 2 * pad)
    assert not big.body_allowed[:pad].any() and not big.body_allowed[-pad:].any()  # off the grid: unseen
