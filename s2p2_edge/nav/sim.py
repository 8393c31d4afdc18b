"""Closed-loop navigation in the synthetic world: the paper's framework with any local planner.

One episode (deterministic from ``(config.seed, index)``):

1. a world of the scene family (``indoor``: rooms and corridors; ``outdoor``: plazas and
   sidewalks), its whole-world occupancy map (0.05 m cells), a start and a goal pose far apart
   (at least ``min_distance_m``, 6 m by default, anywhere in the world) with a global path between them;
2. the framework: the global path (PRM by default, as the paper) cut into intermediate goals by
   Algorithm 2 with the camera's real intrinsics and mounting (:class:`~.navigator.Navigator`);
3. the loop, every ``dt`` seconds of simulated time: the route follower gives the current goal in
   the projected body frame; every ``plan_period_s`` the camera renders what it sees (RGB-D and
   segmentation, with optional perception noise) and the local planner plans toward that goal;
   the same pure-pursuit controller follows the latest local path for every planner; a goal
   outside the camera's view (e.g. behind the robot at the start) is first turned to in place;
   the differential-drive model moves the wheelchair, whose 1 m x 0.5 m footprint is checked
   against the true world. When local plans keep failing for ``recovery_after_s`` (the camera sees
   only the obstacle in front), the robot turns in place toward the global path's direction a few
   metres ahead, or, already facing it, 45 degrees toward the goal's side: the rotate recovery of
   a navigation stack, the same for every planner.

An episode succeeds when the robot reaches the final goal (within ``final_reach_m``) without a
collision inside the time limit (``time_limit_s``, by default 30 s plus 2.5 times the global
path's length at the cruise speed). It fails on a collision, on the time limit, or when stuck
(less than 0.3 m of progress over ``stuck_s``).

Turning cost of a driven trajectory: the paper's TC (:func:`~s2p2_edge.ppg.path.turning_cost`) on
the trajectory resampled every 0.5 m, so it measures the same thing as on a 25-node path: mean
absolute turn per node, in units of 90 degrees.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from ..errors import UsageError
from ..frame import Frame
from ..geometry import DEFAULT_DEPTH_SCALE_M, Extrinsics, Intrinsics, Pose2D, wrap_angle
from ..footprint import DIRECTION_HOP_M, Footprint, segment_headings
from ..ppg.path import turning_cost
from ..sources.synthetic.config import SyntheticConfig
from ..world import Renderer, RenderSettings, World, make_scene, perturb_labels
from .global_planner import GlobalPlanner
from .local import LocalPlan
from .local_planners import ClosedLoopPlanner
from .maps import OccupancyMap
from .navigator import Navigator, Route, RouteError
from .robot import ContractFollower, DiffDrive, PurePursuit, RobotModel

SCENES = {"indoor": ("indoor_room", "corridor"), "outdoor": ("plaza", "sidewalk")}
#: Path followers by name: (config, robot model) -> an object with ``command(path_pb, final) -> (v, w)``.
FOLLOWERS: dict[str, Callable[[SimConfig, RobotModel], ContractFollower | PurePursuit]] = {
    "contract": lambda config, model: ContractFollower(
        speed=config.speed, max_yaw_rate=model.max_yaw_rate, max_accel=model.max_accel, dt=config.dt
    ),
    "pursuit": lambda config, model: PurePursuit(
        lookahead_m=config.lookahead_m, speed=config.speed, max_yaw_rate=model.max_yaw_rate
    ),
}
#: The simulator's camera is the synthetic source's: the wheelchair's D415 the models were trained on,
#: mounted in the middle of the ranges its real frames show.
_CAMERA = SyntheticConfig()


@dataclass(frozen=True)
class SimConfig:
    """Everything an episode depends on (metres, seconds, radians unless a name says degrees)."""

    scene: str = "indoor"
    seed: int = 0
    dt: float = 0.1
    plan_period_s: float = 0.3
    time_limit_s: float | None = None  # None: 30 s + 2.5 x global path length / speed
    min_distance_m: float = 6.0
    label_noise: float = 0.0  # perception noise on the segmentation (the PPG's --noise)
    depth_noise: bool = True
    width: int = _CAMERA.width
    height: int = _CAMERA.height
    hfov_deg: float = _CAMERA.hfov_deg
    camera_height_m: float = sum(_CAMERA.camera_height_m) / 2.0
    camera_pitch_deg: float = sum(_CAMERA.camera_pitch_deg) / 2.0
    global_planner: str = "prm"
    range_m: float = 10.0
    reach_m: float = 0.6
    final_reach_m: float = 0.5
    speed: float = 0.8
    turn_in_place_rad: float = 0.5  # a goal farther off the heading than this is turned to first
    lookahead_m: float = 0.8  # pure pursuit's
    #: How the robot follows a path: "contract" (:class:`~.robot.ContractFollower`: keeps the tracking contract
    #: the safety check assumes) or "pursuit" (pure pursuit, which cuts corners).
    follower: str = "contract"
    #: A new path that starts with a turn in place waits this long at most while the last one is followed.
    hold_path_s: float = 1.0
    stuck_s: float = 20.0
    recovery_after_s: float = 1.0

    def __post_init__(self) -> None:
        if self.scene not in SCENES:
            raise UsageError(f"unknown scene '{self.scene}'; choose from {', '.join(SCENES)}")
        for name in (
            "dt",
            "plan_period_s",
            "min_distance_m",
            "range_m",
            "reach_m",
            "final_reach_m",
            "speed",
            "stuck_s",
        ):
            if not getattr(self, name) > 0:
                raise UsageError(f"{name} must be positive, got {getattr(self, name)}")
        if self.follower not in FOLLOWERS:
            raise UsageError(f"unknown follower '{self.follower}'; choose from {', '.join(FOLLOWERS)}")
        if not 0.0 <= self.label_noise <= 1.0:
            raise UsageError(f"label_noise must lie in [0, 1], got {self.label_noise}")

    @classmethod
    def from_toml(cls, path, overrides=None) -> "SimConfig":
        """The world a sim TOML file gives (its keys: ``s2p2-edge sim``'s option names with underscores,
        :data:`s2p2_edge.nav.sim_options.SIM_OPTIONS`), with ``overrides`` (option values by name) on top."""
        from .sim_options import SIM_OPTIONS, sim_run

        return sim_run(SIM_OPTIONS.resolve(path, overrides)).config

    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_fov(self.width, self.height, math.radians(self.hfov_deg))

    def mount(self) -> Extrinsics:
        return Extrinsics(height=self.camera_height_m, pitch=math.radians(self.camera_pitch_deg))


@dataclass
class Episode:
    index: int
    kind: str
    world: World
    map: OccupancyMap
    start: Pose2D
    goal: Pose2D
    route: Route


@dataclass
class EpisodeResult:
    index: int
    scene: str
    planner: str
    success: bool
    outcome: str  # 'success', 'collision', 'timeout', 'stuck'
    time_s: float
    path_length_m: float
    turning_cost: float
    global_length_m: float
    goals: int
    plans: int
    failed_plans: int
    #: How well the controller kept the tracking contract the safety check assumes (while following a path):
    #: the largest distance of the reference point from the path, the largest heading error, and the
    #: share of steps outside the contract (:class:`~s2p2_edge.footprint.Footprint`).
    max_offset_m: float = 0.0
    max_heading_error_deg: float = 0.0
    off_contract: float = 0.0
    collided_while: str = ""  # what the robot was doing when it collided
    trace: dict | None = field(default=None, repr=False)  # with record=True: what the pictures need

    def to_dict(self) -> dict:
        data = asdict(self)
        data.pop("trace")
        return data


def make_episode(config: SimConfig, index: int, max_tries: int = 50) -> Episode:
    """The world, start, goal and route of episode ``index``: a pure function of (config, index)."""
    rng = np.random.default_rng([config.seed, index])
    kinds = SCENES[config.scene]
    for _ in range(max_tries):
        kind = kinds[int(rng.integers(len(kinds)))]
        world = make_scene(kind, rng)
        occupancy = OccupancyMap.from_world(world, 0.05)
        navigator = Navigator(
            occupancy,
            GlobalPlanner(config.global_planner, seed=index, time_limit_s=2.0),
            config.range_m,
            config.reach_m,
            config.final_reach_m,
        )
        for _ in range(20):
            try:
                start = world.sample_free_pose(rng, clearance=1.0, within_spawn=False)
                goal = world.sample_free_pose(rng, clearance=1.0, within_spawn=False)
            except ValueError:  # no place with that clearance in this world: draw another
                break
            if math.hypot(goal.x - start.x, goal.y - start.y) < config.min_distance_m:
                continue
            try:
                route = navigator.plan(start, goal, config.intrinsics(), config.mount())
            except RouteError:
                continue
            return Episode(index, kind, world, occupancy, start, goal, route)
    raise UsageError(
        f"no start and goal {config.min_distance_m} m apart with a global path found in "
        f"{max_tries} {config.scene} worlds"
    )


def render_frame(
    config: SimConfig,
    renderer: Renderer,
    world: World,
    pose: Pose2D,
    seq: int,
    rng: np.random.Generator,
    t: float = 0.0,
) -> Frame:
    """What the camera sees at ``pose``; the label is the perceived segmentation (noisy when asked)."""
    mount = config.mount()
    settings = RenderSettings(depth_noise=RenderSettings().depth_noise if config.depth_noise else None)
    out = renderer.render(world, pose, mount, rng, settings)
    label = perturb_labels(out.label, config.label_noise, rng) if config.label_noise > 0 else out.label
    return Frame(
        image=out.image,
        depth=out.depth,
        intrinsics=renderer.intrinsics,
        timestamp_ns=int(round(t * 1e9)),
        seq=seq,
        label=label,
        extrinsics=mount,
        depth_scale=DEFAULT_DEPTH_SCALE_M,
        truth=world.truth(pose, mount),
    )


def run_episode(planner: ClosedLoopPlanner, config: SimConfig, index: int, record: bool = False) -> EpisodeResult:
    """One closed-loop episode with ``planner`` as the local planner (see the module docstring)."""
    planner.reset()
    ep = make_episode(config, index)
    model = RobotModel()
    drive, follow = DiffDrive(model), FOLLOWERS[config.follower](config, model)
    renderer = Renderer(config.intrinsics())
    rng = np.random.default_rng([config.seed, index, 1])
    global_length = ep.route.length_m
    limit = config.time_limit_s or 30.0 + 2.5 * global_length / config.speed
    pose, velocity = ep.start, (0.0, 0.0)
    path_w: np.ndarray | None = None
    planned_theta, path_since = pose.theta, 0.0
    chosen: tuple[float, float] | None = None  # a reactive planner's velocity for this step
    plans = failed = 0
    t, next_plan = 0.0, 0.0
    failing_since: float | None = None
    recovery: float | None = None  # the heading a rotate recovery turns to
    trajectory = [(pose.x, pose.y)]
    contract = Footprint(length_m=model.length, width_m=model.width)
    tracked = off = 0
    max_offset = max_heading = 0.0
    trace: dict[str, Any] | None = (
        {"poses": [], "local_paths": [], "plan_times": [], "images": [], "reasons": [], "goals_pb": []}
        if record
        else None
    )
    progress_at, progress_pose = 0.0, pose
    outcome, collided_while = "timeout", ""
    while t < limit:
        state = ep.route.update(pose)
        if state.done:
            outcome = "success"
            break
        final = state.index == state.count - 1
        bearing = math.atan2(state.goal_pb.y, state.goal_pb.x)
        # (a guarded planner's last safety map must show the turn clear; else it plans, and its check decides)
        turning = abs(bearing) > config.turn_in_place_rad and planner.can_turn_in_place()
        if t >= next_plan - 1e-9:
            next_plan = t + (config.dt if planner.reactive else config.plan_period_s)
            if turning:
                path_w, chosen = None, None
            else:
                frame = render_frame(config, renderer, ep.world, pose, plans, rng, t)
                # (odometry is the simulator's true pose: a guarded planner remembers what it saw)
                plan: LocalPlan = planner.plan(frame, state.goal_pb, velocity, odom=pose)
                plans += 1
                failed += not plan.ok
                failing_since = None if plan.ok else (t if failing_since is None else failing_since)
                new_w = pose.to_world(plan.path) if plan.ok and len(plan.path) >= 2 else None
                # A follower keeping the contract turns in place where a path starts off its heading; a new
                # path every plan period that starts off again would keep it turning on the spot. So a valid
                # new path that starts with a turn waits while the robot follows the last one (checked on an
                # earlier frame) for at most ``hold_path_s``; a stop (no valid path) always takes effect.
                hold = (
                    new_w is not None
                    and path_w is not None
                    and t - path_since < config.hold_path_s
                    and follow.turns_first(plan.path)
                    and _remaining_m(pose.to_local(path_w)) > 0.3
                )
                if not hold:
                    path_w, path_since = new_w, t
                    planned_theta = pose.theta  # the heading the check tested the path's start turn from
                chosen = plan.command if planner.reactive else None
                if trace is not None:
                    trace["local_paths"].append(path_w)
                    trace["plan_times"].append(t)
                    trace["images"].append(frame.image)
                    trace["reasons"].append(plan.reason)
                    trace["goals_pb"].append(state.goal_pb)
        if (
            recovery is None
            and failing_since is not None
            and t - failing_since >= config.recovery_after_s
            and planner.may_recover()
            and planner.can_turn_in_place()
        ):
            recovery = recovery_heading(ep.route.global_path, pose, bearing)
            failing_since = None
        if recovery is not None and abs(wrap_angle(recovery - pose.theta)) < 0.05:
            recovery = None
        phase = (
            "recovery"
            if recovery is not None
            else "turning to the goal"
            if turning
            else "reactive"
            if planner.reactive
            else "following a path"
            if path_w is not None
            else "stopped"
        )
        if recovery is not None:
            error = float(wrap_angle(recovery - pose.theta))
            command = (0.0, math.copysign(min(model.max_yaw_rate, 2.0 * abs(error)), error))
        elif turning:
            command = (0.0, math.copysign(min(model.max_yaw_rate, 2.0 * abs(bearing)), bearing))
        elif planner.reactive:
            command = chosen if chosen is not None else (0.0, 0.0)
        elif path_w is not None:
            local = pose.to_local(path_w)
            offset, heading_error = tracking_error(local, float(wrap_angle(planned_theta - pose.theta)))
            command = follow.command(local, final=final)
            tracked += 1
            off += offset > contract.margin_m or heading_error > math.radians(contract.heading_tol_deg)
            max_offset, max_heading = max(max_offset, offset), max(max_heading, heading_error)
        else:
            command = (0.0, 0.0)
        pose, velocity = drive.step(pose, velocity, command, config.dt)
        t += config.dt
        trajectory.append((pose.x, pose.y))
        if trace is not None:
            trace["poses"].append(pose)
        if ep.world.footprint_in_collision(pose, model.footprint()):
            outcome = "collision"
            collided_while = phase
            break
        if math.hypot(pose.x - progress_pose.x, pose.y - progress_pose.y) > 0.3:
            progress_at, progress_pose = t, pose
        elif t - progress_at > config.stuck_s:
            outcome = "stuck"
            break
    traj = np.array(trajectory)
    length = float(np.sum(np.hypot(*np.diff(traj, axis=0).T)))
    if trace is not None:
        trace.update(episode=ep, trajectory=traj, outcome=outcome, dt=config.dt, planner=planner.name)
    return EpisodeResult(
        index=index,
        scene=ep.kind,
        planner=planner.name,
        success=outcome == "success",
        outcome=outcome,
        time_s=round(t, 3),
        path_length_m=round(length, 3),
        turning_cost=round(trajectory_turning_cost(traj, ep.start.theta), 4),
        global_length_m=round(global_length, 3),
        goals=len(ep.route.goals),
        plans=plans,
        failed_plans=failed,
        max_offset_m=round(max_offset, 3),
        max_heading_error_deg=round(math.degrees(max_heading), 1),
        off_contract=round(off / tracked, 4) if tracked else 0.0,
        collided_while=collided_while,
        trace=trace,
    )


def _remaining_m(path_pb: np.ndarray) -> float:
    """What is left of a path ahead of the robot, roughly: its length from its point nearest the robot."""
    pts = np.asarray(path_pb, dtype=np.float64)
    if len(pts) < 2:
        return 0.0
    seg = np.hypot(*np.diff(pts, axis=0).T)
    k = int(np.argmin(np.hypot(pts[:, 0], pts[:, 1])))
    return float(seg[k:].sum())


def tracking_error(
    path_pb: np.ndarray, start_heading: float | None = None, node_m: float = Footprint.margin_m
) -> tuple[float, float]:
    """How far the robot (the origin, facing +x) is from the (N, 2) path, and its heading error (radians) to the
    direction of the path's segment there, as the safety check takes it (:func:`~s2p2_edge.footprint.
    segment_headings`). At a node any heading between the directions before and after it is on the contract
    (it turns in place there), and so is, at the path's start, any heading between ``start_heading`` (the
    robot's when the path was planned, in this frame; None: none) and the first segment's. A robot within
    ``node_m`` (the contract's margin) of a node is at it: the check tested the turn there."""
    pts = np.asarray(path_pb, dtype=np.float64)
    if len(pts) < 2:
        return (float(np.hypot(*pts[0])) if len(pts) else 0.0), 0.0
    heading = segment_headings(pts, DIRECTION_HOP_M, 0.0 if start_heading is None else start_heading)
    d = np.diff(pts, axis=0)
    length = np.hypot(d[:, 0], d[:, 1])
    keep = np.flatnonzero(length > 1e-6)
    if not len(keep):
        return float(np.hypot(*pts[0])), 0.0
    a, dk, lk = pts[:-1][keep], d[keep], length[keep]
    u = np.clip(-np.einsum("ij,ij->i", a, dk) / lk**2, 0.0, 1.0)
    near = a + u[:, None] * dk
    dist = np.hypot(near[:, 0], near[:, 1])
    k = int(np.argmin(dist))
    here = float(heading[keep[k]])
    to_start, to_end = float(np.hypot(*a[k])), float(np.hypot(*(a[k] + dk[k])))
    if min(to_start, to_end) <= node_m:  # at the segment's nearer node
        u = u.copy()
        u[k] = 0.0 if to_start <= to_end else 1.0
    if 0.0 < u[k] < 1.0:
        return float(dist[k]), abs(float(wrap_angle(here)))
    # at a node: between the headings before and after it (at the start, the robot's when it was planned)
    if u[k] == 0.0:
        before = heading[keep[k - 1]] if k > 0 else start_heading
        lo, hi = (here, here) if before is None else (float(before), here)
    else:
        after = heading[keep[k + 1]] if k + 1 < len(keep) else here
        lo, hi = here, float(after)
    turn = float(wrap_angle(hi - lo))
    rel = float(wrap_angle(0.0 - lo))
    if (turn >= 0 and 0.0 <= rel <= turn) or (turn < 0 and turn <= rel <= 0.0):
        return float(dist[k]), 0.0
    return float(dist[k]), min(abs(rel), abs(float(wrap_angle(0.0 - hi))))


def recovery_heading(global_path: np.ndarray, pose: Pose2D, goal_bearing: float, ahead_m: float = 3.0) -> float:
    """Where a rotate recovery turns (world heading, radians): toward the global path ``ahead_m`` beyond its
    point nearest the robot; when the robot already faces that way, 45 degrees toward the goal's side."""
    pts = np.asarray(global_path, dtype=np.float64)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    k = int(np.argmin(np.hypot(pts[:, 0] - pose.x, pts[:, 1] - pose.y)))
    s = min(arc[k] + ahead_m, arc[-1])
    target = np.array([np.interp(s, arc, pts[:, 0]), np.interp(s, arc, pts[:, 1])])
    heading = math.atan2(target[1] - pose.y, target[0] - pose.x)
    if abs(float(wrap_angle(heading - pose.theta))) < 0.2:
        heading = pose.theta + math.copysign(math.pi / 4, goal_bearing)
    return float(wrap_angle(heading))


def trajectory_turning_cost(trajectory: np.ndarray, start_heading: float, spacing: float = 0.5) -> float:
    """The paper's TC of a driven (N, 2) world trajectory resampled every ``spacing`` metres."""
    pts = np.asarray(trajectory, dtype=np.float64)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] < spacing:
        return 0.0
    s = np.arange(0.0, arc[-1], spacing)[1:]
    keep = np.concatenate([[True], seg > 0])
    nodes = np.stack([np.interp(s, arc[keep], pts[keep, 0]), np.interp(s, arc[keep], pts[keep, 1])], axis=1)
    local = Pose2D(pts[0, 0], pts[0, 1], start_heading).to_local(nodes)
    return turning_cost(local)


def summarise(results: list[EpisodeResult]) -> dict:
    """SR, collision rate, and the means over successful episodes (time, length, TC)."""
    n = len(results)
    ok = [r for r in results if r.success]

    def mean(key: str) -> float:
        return float(np.mean([getattr(r, key) for r in ok])) if ok else float("nan")

    return {
        "episodes": n,
        "sr": len(ok) / n if n else float("nan"),
        "collision_rate": sum(r.outcome == "collision" for r in results) / n if n else float("nan"),
        "timeouts": sum(r.outcome in ("timeout", "stuck") for r in results),
        "time_s": mean("time_s"),
        "path_length_m": mean("path_length_m"),
        "turning_cost": mean("turning_cost"),
        "off_contract": float(np.mean([r.off_contract for r in results])) if n else float("nan"),
    }
