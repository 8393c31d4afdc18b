"""The closed-loop simulation: every local planner drives a short episode; outcomes are real and reproducible."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from s2p2_edge.errors import UsageError
from s2p2_edge.geometry import Pose2D
from s2p2_edge.outcomes import Outcome
from s2p2_edge.decode import nodes_to_path
from s2p2_edge.nav.local_planners import ClosedLoopPlanner, make_local_planner
from s2p2_edge.nav.robot import RobotModel
from s2p2_edge.planner import PathPlanner
from s2p2_edge.ppg.path import resample_path
from s2p2_edge.nav.sim import SimConfig, make_episode, run_episode, trajectory_turning_cost

REPO = Path(__file__).resolve().parents[1]
SHORT = SimConfig(scene="indoor", time_limit_s=6.0, width=192, height=128)


class Straight(PathPlanner):
    """Drives straight ahead whatever it sees: the sim must catch it hitting a wall."""

    name = "straight"

    def plan_mounted(self, frame, goal, mount, timings=None):
        return nodes_to_path(resample_path(np.array([[0.0, 0.0], [8.0, 0.0]])))


@pytest.mark.parametrize("name", ["astar", "rcm-0.1", "e3rs", "i3rs", "i3rs+guard", "apf", "dwa"])
def test_a_short_episode_per_planner_ends_within_bounds(name):
    planner = make_local_planner(name)
    try:
        r = run_episode(planner, SHORT, 2, record=True)
    finally:
        planner.close()
    assert r.outcome in ("success", "collision", "timeout", "stuck")
    assert 0 < r.time_s <= SHORT.time_limit_s + SHORT.dt + 1e-9 and r.plans > 0
    poses = r.trace["poses"]
    steps = np.hypot(np.diff([p.x for p in poses]), np.diff([p.y for p in poses]))
    assert steps.max() <= RobotModel().max_speed * SHORT.dt + 1e-9  # kinematics respected
    if r.outcome != "collision":
        ep = r.trace["episode"]
        assert not any(ep.world.footprint_in_collision(p, RobotModel().footprint()) for p in poses[::5])


def test_episodes_are_deterministic_and_a_classical_planner_reaches_the_goal():
    a = run_episode(make_local_planner("astar"), SimConfig(scene="indoor"), 3)
    b = run_episode(make_local_planner("astar"), SimConfig(scene="indoor"), 3)
    assert a.to_dict() == b.to_dict()
    assert a.success and a.goals >= 2  # a route through at least one intermediate goal
    assert a.path_length_m >= 0.9 * a.global_length_m


def test_an_episode_does_not_depend_on_the_episodes_run_before_it():
    """A guarded planner remembers what it saw (its last map decides whether the chair may turn in place at
    the start); a new episode is another world, so it starts with nothing remembered."""
    config = SimConfig(scene="indoor", time_limit_s=8.0, width=192, height=128)
    fresh = make_local_planner("astar+guard")
    used = make_local_planner("astar+guard")
    try:
        run_episode(used, config, 1)
        assert used.guard.last_map is not None
        assert run_episode(used, config, 2).to_dict() == run_episode(fresh, config, 2).to_dict()
    finally:
        fresh.close()
        used.close()


def test_driving_blindly_straight_collides():
    outcomes = [
        run_episode(ClosedLoopPlanner(Straight()), SimConfig(scene="indoor", time_limit_s=20), i).outcome
        for i in (1, 2)
    ]
    assert outcomes == ["collision", "collision"]


def test_episode_setup_is_far_apart_and_reachable():
    for scene in ("indoor", "outdoor"):
        ep = make_episode(SimConfig(scene=scene), 0)
        assert math.hypot(ep.goal.x - ep.start.x, ep.goal.y - ep.start.y) >= 6.0
        assert (
            ep.route.goals[-1] == ep.goal
            and ep.kind in {"indoor": ("indoor_room", "corridor"), "outdoor": ("plaza", "sidewalk")}[scene]
        )


def test_trajectory_turning_cost():
    straight = np.stack([np.linspace(0, 5, 50), np.zeros(50)], axis=1)
    assert trajectory_turning_cost(straight, 0.0) == pytest.approx(0.0, abs=1e-9)
    ell = np.vstack([straight, np.stack([np.full(50, 5.0), np.linspace(0, 5, 50)], axis=1)])
    tc = trajectory_turning_cost(ell, 0.0)
    assert 0.0 < tc < 0.2  # one 90-degree turn over about 20 nodes: about 1/20


def test_unknown_planner_and_bad_config_are_usage_errors():
    with pytest.raises(UsageError, match="unknown local planner"):
        make_local_planner("teleport")
    with pytest.raises(UsageError, match="scene"):
        SimConfig(scene="moon")


def test_every_frame_planner_runs_in_the_closed_loop_through_the_runtimes_interface():
    """The simulator's planners are the runtime's (serve's, bench's) by the same names: DWA chooses the
    velocity itself alone and its checked path is followed under the guard, as serve publishes it."""
    from s2p2_edge.planner import FRAME_PLANNERS, LocalCostmapPlanner, RCMPlanner

    for name in FRAME_PLANNERS.names():
        planner = make_local_planner(name)
        assert isinstance(planner.planner, PathPlanner) and planner.name == name
        planner.close()
    dwa, guarded = make_local_planner("dwa"), make_local_planner("dwa+guard")
    try:
        assert isinstance(dwa.planner, LocalCostmapPlanner) and dwa.reactive
        assert guarded.guard is not None and not guarded.reactive and guarded.name == "dwa+guard"
        assert isinstance(make_local_planner("rcm-0.1").planner, RCMPlanner)
        from s2p2_edge.nav.sim import render_frame
        from s2p2_edge.world import Renderer

        ep = make_episode(SHORT, 2)  # the frame of its first pose, as the loop renders it
        image = render_frame(SHORT, Renderer(SHORT.intrinsics()), ep.world, ep.start, 0, np.random.default_rng(0), 0.0)
        moving = dwa.plan(image, Pose2D(3.0, 0.0, 0.0), (0.5, 0.0))
        assert moving.ok and moving.command is not None and moving.code == Outcome.OK
        # the robot's velocity reaches DWA: its dynamic window, so its command, depends on it
        assert dwa.plan(image, Pose2D(3.0, 0.0, 0.0), (0.0, 0.0)).command != moving.command
        checked = guarded.plan(image, Pose2D(3.0, 0.0, 0.0), (0.5, 0.0), odom=ep.start)
        assert checked.command is None and (checked.ok or checked.code != Outcome.OK)
    finally:
        dwa.close()
        guarded.close()


def test_sim_cli_writes_json_and_pictures(tmp_path):
    out = tmp_path / "sim.json"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "s2p2_edge",
            "sim",
            "--planner",
            "astar",
            "--episodes",
            "1",
            "--first",
            "3",
            "--json",
            str(out),
            "--video",
            str(tmp_path / "episode.mp4"),
            "--png",
            str(tmp_path / "png"),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert data["summary"]["episodes"] == 1 and data["episodes"][0]["outcome"] == "success"
    import cv2

    video, frames = cv2.VideoCapture(str(tmp_path / "episode.mp4")), 0
    while video.read()[0]:
        frames += 1
    assert frames > 10
    assert (tmp_path / "png" / "episode_0003.png").is_file()
    assert "SR 100.0%" in r.stdout


def test_the_simulator_sees_through_the_cameras_the_models_were_trained_on():
    from s2p2_edge.sources.synthetic.config import SyntheticConfig

    cfg, cam = SimConfig(), SyntheticConfig()
    assert cfg.intrinsics() == cam.intrinsics()
    assert cam.camera_height_m[0] <= cfg.camera_height_m <= cam.camera_height_m[1]
    assert cam.camera_pitch_deg[0] <= cfg.camera_pitch_deg <= cam.camera_pitch_deg[1]


def test_tracking_error_measures_the_contract():
    from s2p2_edge.nav.sim import tracking_error

    path = np.array([[0.0, 0.1], [2.0, 0.1]])
    offset, heading = tracking_error(path)
    assert offset == pytest.approx(0.1) and heading == pytest.approx(0.0)
    offset, heading = tracking_error(np.array([[0.0, 0.0], [1.0, 1.0]]))
    assert offset == pytest.approx(0.0) and heading == pytest.approx(math.pi / 4)
    # At a node any heading between the directions before and after it is on the contract.
    corner = np.array([[-1.0, -1.0], [0.0, 0.0], [1.0, 0.0]])
    assert tracking_error(corner) == (pytest.approx(0.0), pytest.approx(0.0))
    # ... and within the contract's margin of the node, where the check tested that turn
    offset, heading = tracking_error(corner + [0.0, 0.03])
    assert offset < 0.05 and heading == pytest.approx(0.0)
    assert tracking_error(corner + [0.0, 0.08])[1] > 0.5
    # At the path's start, any heading between the one it was planned from and its first direction.
    assert tracking_error(np.array([[0.0, 0.0], [1.0, 1.0]]), start_heading=0.0) == (0.0, 0.0)
    assert tracking_error(np.array([[0.0, 0.0], [1.0, 1.0]]), start_heading=1.2)[1] == pytest.approx(math.pi / 4)
    # A short path's 25 nodes, all closer than a cell, give its direction (as the check takes it).
    from s2p2_edge.ppg.path import resample_path

    short = np.vstack([[0.0, 0.0], resample_path(np.array([[0.0, 0.0], [1.0, 1.0]]))]) + [0.0, -0.3]
    assert tracking_error(short)[1] == pytest.approx(math.pi / 4, abs=0.02)


def _follow(follower, path, steps=400):
    """Drive ``path`` (world = the start's pb frame) with ``follower``: (steps taken, steps off the contract,
    where the robot ended)."""
    from s2p2_edge.geometry import Pose2D
    from s2p2_edge.nav.robot import DiffDrive, RobotModel
    from s2p2_edge.nav.sim import tracking_error

    drive, pose, velocity, off = DiffDrive(RobotModel()), Pose2D(0.0, 0.0, 0.0), (0.0, 0.0), 0
    for step in range(steps):  # noqa: B007 - the last step is returned
        local = pose.to_local(path)
        offset, heading = tracking_error(local, start_heading=-pose.theta)
        off += offset > 0.05 or heading > math.radians(10.0)
        command = follower.command(local, final=True)
        if command == (0.0, 0.0):
            break
        pose, velocity = drive.step(pose, velocity, command, 0.1)
    return step, off, np.array([pose.x, pose.y])


@pytest.mark.parametrize("shape", ["corner", "diagonal", "curve"])
def test_the_contract_follower_keeps_the_contract_that_pure_pursuit_breaks(shape):
    from s2p2_edge.nav.robot import ContractFollower, PurePursuit
    from s2p2_edge.ppg.path import resample_path

    xs = np.linspace(0.0, 3.0, 40)
    raw = {
        "corner": np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.5], [3.5, 1.5]]),
        "diagonal": np.array([[0.0, 0.0], [1.5, 1.5]]),
        "curve": np.column_stack([xs, 0.5 * np.sin(xs)]),
    }[shape]
    path = np.vstack([[0.0, 0.0], resample_path(raw)])  # 25 nodes, as a planner publishes them
    steps, off, end = _follow(ContractFollower(), path)
    assert off == 0, (shape, off, steps)
    assert np.hypot(*(end - path[-1])) <= 0.35  # it gets there (within the goal tolerance)
    _, off_pursuit, _ = _follow(PurePursuit(), path)
    assert off_pursuit >= 10, off_pursuit


@pytest.mark.parametrize("index", [1, 5, 6])
def test_the_guarded_learned_planner_does_not_collide_where_the_disk_check_let_it(index):
    """Indoor episodes where the guarded I3RS drove into walls while the check tested a 0.5 m disk per path
    point (the chair is a 1 m x 0.5 m rectangle): with the body checked it stops or gets through instead."""
    result = run_episode(make_local_planner("i3rs+guard"), SimConfig(scene="indoor", label_noise=0.05), index)
    assert result.outcome != "collision", result
    assert 0.0 <= result.off_contract <= 1.0 and result.max_offset_m >= 0.0
