"""The classical local planners (APF, DWA) on hand-built costmaps, single plans and closed loops."""

import math

import numpy as np
import pytest

from s2p2_edge.errors import UsageError
from s2p2_edge.geometry import FREE, OCCUPIED, UNKNOWN, GridSpec, Pose2D
from s2p2_edge.nav.apf import APF, APFConfig
from s2p2_edge.nav.dwa import DWA, DWAConfig
from s2p2_edge.nav.local import LocalPlan, ObstacleField
from s2p2_edge.nav.robot import DiffDrive, RobotModel
from s2p2_edge.ppg.costmap import Costmap
from s2p2_edge.ppg.path import pad_mask, segments_free

# --------------------------------------------------------------------------- costmaps


def open_costmap() -> Costmap:
    """All FREE, except the first metre (the camera cannot see it): UNKNOWN."""
    cm = Costmap.filled(GridSpec.ahead(), FREE)
    cm.cells[:10, :] = UNKNOWN
    return cm


def block(cm: Costmap, x0, x1, y0, y1, value=OCCUPIED) -> Costmap:
    """Set the cells whose centres lie in [x0, x1] x [y0, y1] (metres) to ``value``."""
    centres = cm.grid.all_centres()
    inside = (centres[..., 0] >= x0) & (centres[..., 0] <= x1) & (centres[..., 1] >= y0) & (centres[..., 1] <= y1)
    cm.cells[inside] = value
    return cm


def wall_with_gap() -> Costmap:
    """A wall across the way at x = 4..4.3 m with a 1 m gap at y = 0.5..1.5 m."""
    cm = block(open_costmap(), 4.0, 4.3, -5.0, 5.0)
    return block(cm, 4.0, 4.3, 0.5, 1.5, FREE)


def cluttered(seed: int, grid: GridSpec | None = None, n_blocks: int = 40, keep_clear=(0.0, 0.0)) -> Costmap:
    """Random rectangular blocks (0.2 .. 1 m), none within 1 m of ``keep_clear``."""
    rng = np.random.default_rng(seed)
    cm = Costmap.filled(grid or GridSpec.ahead(), FREE)
    g = cm.grid
    for _ in range(n_blocks):
        w, h = rng.uniform(0.2, 1.0, 2)
        x, y = rng.uniform(g.x_min, g.x_max), rng.uniform(g.y_min, g.y_max)
        if math.hypot(x - keep_clear[0], y - keep_clear[1]) > 1.0 + max(w, h):
            block(cm, x - w / 2, x + w / 2, y - h / 2, y + h / 2)
    return cm


def u_trap(x_back: float, arm_from: float, half_width: float = 1.5) -> Costmap:
    """A U open towards the robot: a back wall at x_back across |y| <= half_width, arms from arm_from."""
    cm = block(open_costmap(), x_back, x_back + 0.3, -half_width - 0.3, half_width + 0.3)
    block(cm, arm_from, x_back + 0.3, half_width, half_width + 0.3)
    return block(cm, arm_from, x_back + 0.3, -half_width - 0.3, -half_width)


def crosses_no_obstacle(cm: Costmap, path: np.ndarray) -> bool:
    """Every segment of ``path`` avoids OCCUPIED cells (unknown and off-grid are passable)."""
    pts = np.asarray(path).reshape(-1, 2)
    if len(pts) == 1:
        pts = np.vstack([pts, pts])
    return bool(segments_free(pad_mask(cm.cells != OCCUPIED, outside=True), cm.grid, pts[:-1], pts[1:]).all())


# ----------------------------------------------------------------- world -> pb costmaps for closed loops

_SAMPLES = np.array([(a, b) for a in (-0.45, 0.0, 0.45) for b in (-0.45, 0.0, 0.45)])


def local_costmap(world: Costmap, pose: Pose2D) -> Costmap:
    """The robot's pb costmap (GridSpec.ahead()) sampled from a world-frame costmap at ``pose``.

    A pb cell is OCCUPIED when any of 9 points spread over it falls in an OCCUPIED
    world cell (conservative, so rotation does not thin walls); otherwise it takes
    the world value at its centre, UNKNOWN off the world.
    """
    grid = GridSpec.ahead()
    centres = grid.all_centres().reshape(-1, 1, 2)
    pts_pb = centres + _SAMPLES[None] * grid.resolution
    rows, cols = world.grid.to_cells(pose.to_world(pts_pb.reshape(-1, 2)))
    inside = world.grid.contains(rows, cols)
    values = np.full(rows.shape, UNKNOWN, dtype=np.int8)
    values[inside] = world.cells[rows[inside], cols[inside]]
    values = values.reshape(-1, len(_SAMPLES))
    cells = np.where((values == OCCUPIED).any(axis=1), OCCUPIED, values[:, len(_SAMPLES) // 2])
    return Costmap(grid, cells.reshape(grid.shape))


WORLD = GridSpec(x_min=-10.0, y_min=-10.0, rows=300, cols=200)


def run_dwa(world: Costmap, goal, start=Pose2D(0.0, 0.0, 0.0), steps: int = 300, dwa: DWA | None = None):
    """Plan in the robot's pb frame and drive the command, until within tolerance of ``goal`` (world)."""
    dwa = dwa or DWA()
    drive = DiffDrive(dwa.config.model)
    pose, vel, poses, commands = start, (0.0, 0.0), [start], []
    for _ in range(steps):
        if math.hypot(goal[0] - pose.x, goal[1] - pose.y) <= dwa.config.goal_tolerance_m:
            return poses, commands, True
        plan = dwa.plan(local_costmap(world, pose), pose.to_local(np.asarray(goal, dtype=float)), vel)
        commands.append(plan.command)
        pose, vel = drive.step(pose, vel, plan.command, dwa.config.dt)
        assert vel == pytest.approx(plan.command)  # the command lies in the dynamic window
        poses.append(pose)
    return poses, commands, False


def world_track_free(world: Costmap, poses) -> bool:
    xy = np.array([[p.x, p.y] for p in poses])
    return crosses_no_obstacle(world, xy)


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize("planner", [APF(), DWA()])
def test_invalid_goal_and_velocity(planner):
    cm = open_costmap()
    for goal in [(math.nan, 1.0), (1.0, math.inf), "x", (1.0,), Pose2D(1.0, math.nan)]:
        plan = planner.plan(cm, goal)
        assert isinstance(plan, LocalPlan) and not plan.ok and plan.reason == "invalid goal"
        assert plan.path.shape == (1, 2) and np.all(plan.path == 0.0)
        assert plan.command == ((0.0, 0.0) if planner.name == "dwa" else None)
    assert planner.plan(cm, (3.0, 0.0), velocity=(math.nan, 0.0)).reason == "invalid velocity"
    with pytest.raises(UsageError):
        planner.plan(np.zeros((10, 10)), (3.0, 0.0))


@pytest.mark.parametrize(
    "make",
    [
        lambda: APFConfig(step_m=0.0),
        lambda: APFConfig(max_steps=0),
        lambda: APFConfig(influence_m=math.nan),
        lambda: DWAConfig(v_samples=0),
        lambda: DWAConfig(dt=-0.1),
        lambda: DWAConfig(horizon_s=0.05),
        lambda: DWAConfig(heading_weight=-1.0),
        lambda: DWAConfig(model="chair"),
    ],
)
def test_bad_configs_raise(make):
    with pytest.raises(UsageError):
        make()


def test_obstacle_field_distances():
    cm = block(Costmap.filled(GridSpec.ahead(), FREE), 3.01, 3.09, 0.01, 0.09)  # one cell: [3.0, 3.1) x [0, 0.1)
    field = ObstacleField(cm)
    d, q = field.nearest(np.array([[1.0, 0.05], [3.05, 0.05], [3.2, 0.3]]))
    assert d == pytest.approx([2.0, 0.0, math.hypot(0.1, 0.2)])
    assert q[0] == pytest.approx([3.0, 0.05])
    assert np.isinf(ObstacleField(open_costmap()).nearest(np.zeros((1, 2)))[0][0])


# --------------------------------------------------------------------------- APF


@pytest.mark.parametrize("goal", [(6.0, 0.0), (5.0, 3.0), (8.0, -4.0), (2.0, 0.5), (-2.0, 1.0)])
def test_apf_reaches_goals_in_an_open_world(goal):
    cfg = APFConfig()
    plan = APF(cfg).plan(open_costmap(), goal)
    assert plan.ok and plan.reason == ""
    assert np.all(plan.path[0] == 0.0)
    assert math.hypot(*(plan.path[-1] - goal)) <= cfg.goal_tolerance_m
    straight = math.hypot(*goal)
    length = float(np.hypot(*np.diff(plan.path, axis=0).T).sum())
    assert straight - cfg.goal_tolerance_m <= length <= straight + 1e-9  # a straight descent


def test_apf_goes_through_a_gap_in_line_with_the_goal_and_not_through_the_wall():
    cm = wall_with_gap()
    plan = APF().plan(cm, (8.0, 1.0))
    assert plan.ok and plan.reason == ""
    assert crosses_no_obstacle(cm, plan.path)
    # behind the wall with the gap out of line: APF gets stuck in front of it, honestly
    stuck = APF().plan(cm, (8.0, -2.0))
    assert crosses_no_obstacle(cm, stuck.path)
    assert stuck.reason in ("partial: local minimum", "local minimum")
    assert float(stuck.path[:, 0].max()) < 4.0


def test_apf_u_trap_is_a_local_minimum():
    cm = u_trap(x_back=5.0, arm_from=3.0)
    goal = np.array([8.0, 0.0])
    plan = APF().plan(cm, goal)
    assert crosses_no_obstacle(cm, plan.path)
    assert "local minimum" in plan.reason
    assert math.hypot(*(plan.path[-1] - goal)) > 3.0  # stuck inside the U, not at the goal
    assert 3.5 < plan.path[-1][0] < 5.0 and abs(plan.path[-1][1]) < 0.5
    assert plan.ok  # it did progress more than 0.5 m towards the goal: a partial path
    # a U right around the robot: no progress at all -> not ok
    trapped = APF().plan(u_trap(x_back=0.6, arm_from=0.0, half_width=0.8), goal)
    assert not trapped.ok and trapped.reason == "local minimum"
    assert crosses_no_obstacle(u_trap(x_back=0.6, arm_from=0.0, half_width=0.8), trapped.path)


def test_apf_never_crosses_an_obstacle_in_clutter():
    rng = np.random.default_rng(11)
    outcomes = set()
    for seed in range(12):
        cm = cluttered(seed)
        for _ in range(5):
            goal = (float(rng.uniform(1.0, 10.0)), float(rng.uniform(-5.0, 5.0)))
            plan = APF().plan(cm, goal)
            assert crosses_no_obstacle(cm, plan.path), (seed, goal)
            assert np.all(plan.path[0] == 0.0)
            outcomes.add(plan.reason.split(": ")[-1] or "reached")
    assert "reached" in outcomes  # the test worlds are passable often enough to mean something


def test_apf_start_inside_an_obstacle():
    cm = block(open_costmap(), -0.1, 0.1, -0.1, 0.1)
    plan = APF().plan(cm, (5.0, 0.0))
    assert not plan.ok and plan.reason == "start in obstacle"


# --------------------------------------------------------------------------- DWA


def test_dwa_single_plan_in_an_open_world():
    cfg = DWAConfig()
    plan = DWA(cfg).plan(open_costmap(), (6.0, 0.0), velocity=(0.5, 0.0))
    assert plan.ok and plan.command[0] == pytest.approx(0.58)  # as fast as the window allows
    assert abs(plan.command[1]) < 1e-12
    assert plan.path.shape == (cfg.horizon_steps + 1, 2) and np.all(plan.path[0] == 0.0)
    left = DWA(cfg).plan(open_costmap(), (3.0, 3.0))
    assert left.ok and left.command[1] > 0.0


def test_dwa_turns_in_place_towards_a_goal_behind():
    plan = DWA().plan(open_costmap(), (-3.0, 0.5))
    assert plan.ok and plan.command[0] == 0.0 and plan.command[1] > 0.0


@pytest.mark.parametrize("goal", [(7.0, 0.0), (6.0, 4.0), (-3.0, -2.0)])
def test_dwa_closed_loop_reaches_goals_in_an_open_world(goal):
    world = Costmap.filled(WORLD, FREE)
    poses, commands, reached = run_dwa(world, goal, steps=250)
    assert reached, poses[-1]
    assert all(c[0] >= 0.0 for c in commands)


def test_dwa_closed_loop_through_a_gap():
    world = block(Costmap.filled(WORLD, FREE), 4.0, 4.3, -10.0, 10.0)
    block(world, 4.0, 4.3, 0.3, 1.7, FREE)
    poses, _, reached = run_dwa(world, (7.0, 1.0), steps=300)
    assert world_track_free(world, poses)
    assert reached, poses[-1]


def test_dwa_never_crosses_an_obstacle_in_clutter():
    rng = np.random.default_rng(5)
    model = RobotModel()
    for seed in range(10):
        cm = cluttered(100 + seed)
        for _ in range(5):
            goal = (float(rng.uniform(1.0, 10.0)), float(rng.uniform(-5.0, 5.0)))
            velocity = (float(rng.uniform(0.0, 1.0)), float(rng.uniform(-1.2, 1.2)))
            plan = DWA().plan(cm, goal, velocity)
            assert crosses_no_obstacle(cm, plan.path), (seed, goal, velocity)
            v_lo, v_hi, w_lo, w_hi = model.window(velocity, 0.1)
            if plan.ok:
                assert v_lo - 1e-12 <= plan.command[0] <= v_hi + 1e-12
                assert w_lo - 1e-12 <= plan.command[1] <= w_hi + 1e-12
            else:
                assert plan.command == (0.0, 0.0) and plan.reason == "no admissible velocity"


def test_dwa_closed_loop_in_clutter_stays_collision_free():
    reached = 0
    for seed in range(4):
        world = cluttered(200 + seed, grid=WORLD, n_blocks=60)
        goal = (8.0, [-3.0, 0.0, 3.0, 1.0][seed])
        poses, _, ok = run_dwa(world, goal, steps=200)
        assert world_track_free(world, poses), seed
        reached += ok
    # Without a global planner DWA gets stuck in front of obstacles that lie on the line to the goal
    # (its classic failure); in these seeded worlds it gets through half of the time.
    assert reached >= 2


def test_dwa_stops_when_boxed_in():
    # moving at 0.6 m/s with a wall 0.3 m ahead: every reachable arc hits it
    box = block(open_costmap(), 0.3, 0.6, -5.0, 5.0)
    plan = DWA().plan(box, (8.0, 0.0), velocity=(0.6, 0.0))
    assert not plan.ok and plan.reason == "no admissible velocity" and plan.command == (0.0, 0.0)
    assert plan.path.shape == (1, 2)
    # inside an (inflated) obstacle nothing is admissible either
    inside = Costmap.filled(GridSpec.ahead(), OCCUPIED)
    assert DWA().plan(inside, (8.0, 0.0)).command == (0.0, 0.0)
    # boxed in from rest in a world: it may turn and creep, but never leaves the box
    world = Costmap.filled(WORLD, FREE)
    block(world, -1.0, 1.0, -1.0, 1.0, OCCUPIED)
    block(world, -0.4, 0.4, -0.4, 0.4, FREE)
    poses, _, reached = run_dwa(world, (6.0, 0.0), steps=80)
    assert not reached and world_track_free(world, poses)
    assert all(abs(p.x) < 0.4 and abs(p.y) < 0.4 for p in poses)
