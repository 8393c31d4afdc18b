"""Every local planner the paper compares, behind one call: a frame and a goal in, a path in ``pb`` out.

``make_local_planner(name)``:

* ``e3rs``, ``i3rs`` (the embedded small models) or a path to an exported ``.onnx``: S2P2 through the
  runtime (:class:`~s2p2_edge.planner.LearnedPlanner`);
* ``astar``, ``jps``, ``prm``, ``rrtstar``: PPG's pipeline planning directly on the perceived costmap
  (Algorithm 1 on the frame's segmentation); as local planners they go to the reachable cell nearest
  the goal when the goal's free area is not connected to the robot's (``reachable_goal``), as a
  navigation stack's local planner would, instead of giving up;
* ``rcm-0.01``, ``rcm-0.1`` (``rcm-DELTA`` with any bound): A* on the risk-contour map built from the
  same points (:mod:`s2p2_edge.ppg.rcm`);
* ``apf``, ``dwa``: the classical local planners on the perceived costmap (only its OCCUPIED cells
  count as obstacles for them, see :mod:`.apf`, :mod:`.dwa`).

``guarded=True`` (or the name with ``+guard``, e.g. ``i3rs+guard``) runs the planner as serve does
(:class:`~s2p2_edge.safety.GuardedPlanner`: the safety check on the frame's own costmap and the A* fallback);
by default the planner runs alone, so a comparison measures the planner and not the safety net.

Every plan returns a :class:`~.local.LocalPlan` whose path starts at the robot, (0, 0), in the
projected body frame (metres).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..outcomes import Outcome
from ..weights import embedded_path
from ..decode import DecodedPath
from ..errors import UsageError
from ..frame import Frame
from ..geometry import Pose2D
from ..memory import GroundMemory
from ..planner import ClassicalPlanner, LearnedPlanner, PathPlanner, frame_costmap, frame_mounting
from ..ppg.build import CostmapConfig
from ..ppg.path import resample_path
from ..ppg.planners import PLANNERS, make_planner
from ..ppg.rcm import RCMConfig, rcm_costmap
from ..safety import GuardedPlanner
from .apf import APF
from .dwa import DWA
from .local import LocalPlan, LocalPlanner

#: The embedded planning models, by the short names sim and eval-paper take.
EMBEDDED = {name: embedded_path(name) for name in ("e3rs", "i3rs")}
CLASSICAL_LOCAL = {"apf": APF, "dwa": DWA}


class FramePlanner:
    """A local planner that sees the camera frame: ``plan(frame, goal_pb, velocity) -> LocalPlan``.

    ``reactive``: the planner chooses the velocity itself for one control period (DWA): it is run
    every control step and its ``LocalPlan.command`` is executed instead of following its path.
    """

    name = "frame"
    reactive = False

    def plan(
        self, frame: Frame, goal: Pose2D, velocity: tuple[float, float] = (0.0, 0.0), odom: Pose2D | None = None
    ) -> LocalPlan:
        """``odom``: the robot's odometry pose at the frame (a guarded planner remembers what it saw)."""
        raise NotImplementedError

    def can_turn_in_place(self) -> bool:
        """Whether a turn in place that the controller makes on its own toward the goal is clear, by what this
        planner last saw; a planner without a safety check cannot tell and says yes."""
        return True

    def may_recover(self) -> bool:
        """Whether the controller may spin on its own after plans keep failing (a recovery)."""
        return True

    def close(self) -> None:
        """Release worker threads (a guarded planner has one)."""


def _from_decoded(path: DecodedPath | None, reason: str = "", code: Outcome | None = None) -> LocalPlan:
    if path is None or not path.ok:
        return LocalPlan(
            False,
            reason=reason or (path.reason if path is not None else "no path"),
            code=code or (path.code if path is not None else Outcome.NO_PATH),
        )
    return LocalPlan(True, np.vstack([[0.0, 0.0], np.asarray(path.points, dtype=np.float64)[:, :2]]))


class S2P2Local(FramePlanner):
    """A runtime path planner (learned or PPG), optionally guarded as serve runs it."""

    def __init__(self, planner: PathPlanner, name: str, guarded: bool = False) -> None:
        self.planner, self.name = planner, name
        self.guard = GuardedPlanner(planner, ClassicalPlanner("astar"), memory=GroundMemory()) if guarded else None

    def plan(self, frame, goal, velocity=(0.0, 0.0), odom=None) -> LocalPlan:
        if self.guard is not None:
            result = self.guard.plan(frame, goal, odom)
            return _from_decoded(result.path, result.reason, None if result.valid else result.code)
        return _from_decoded(self.planner.plan(frame, goal).path)

    def can_turn_in_place(self) -> bool:
        if self.guard is None or self.guard.last_map is None:
            return True
        return self.guard.last_map.turn_in_place_clear()

    def may_recover(self) -> bool:
        # A guarded chair does not spin on its own: a spin sweeps the ground beside and behind it, which a
        # forward camera does not see (in the simulator such spins hit walls the camera never showed). It
        # stops and plans again, as serve does.
        return self.guard is None

    def close(self) -> None:
        if self.guard is not None:
            self.guard.close()


def perceived_costmap(frame: Frame, config: CostmapConfig = CostmapConfig()):
    """Algorithm 1 on the frame (its own label, else the depth segmentation): the CostmapBuild."""
    return frame_costmap(frame, frame_mounting(frame), config)


class CostmapLocal(FramePlanner):
    """A costmap planner on the frame's perceived costmap: APF / DWA, or a PPG planner on the RCM map."""

    def __init__(self, name: str, planner, rcm: RCMConfig | None = None) -> None:
        self.name, self.planner, self.rcm = name, planner, rcm
        self.reactive = bool(getattr(planner, "gives_command", False))

    def plan(self, frame, goal, velocity=(0.0, 0.0), odom=None) -> LocalPlan:
        build = perceived_costmap(frame)
        if self.rcm is None:
            return self.planner.plan(build.costmap, goal, velocity)
        costmap = rcm_costmap(build.costmap.grid, build.free_raw, build.occupied_raw, build.obstacle_counts, self.rcm)
        result = self.planner.plan(costmap, (0.0, 0.0), goal)
        if not result.ok:
            return LocalPlan(False, reason=result.reason, code=result.code)
        return LocalPlan(True, np.vstack([[0.0, 0.0], resample_path(result.path)]))


def make_local_planner(name: str, guarded: bool = False, start_snap_m: float = 3.0) -> FramePlanner:
    """The local planner called ``name`` (see the module docstring); UsageError for an unknown one."""
    key = str(name).lower()
    planner: FramePlanner | LocalPlanner | LearnedPlanner  # one name for what each branch builds
    if key.endswith("+guard"):
        planner = make_local_planner(name[: -len("+guard")], guarded=True, start_snap_m=start_snap_m)
        if not isinstance(planner, S2P2Local):
            raise UsageError(f"'+guard' applies to S2P2 and PPG planners, not to '{name}'")
        planner.name += "+guard"
        return planner
    if key in CLASSICAL_LOCAL:
        planner = CLASSICAL_LOCAL[key]()
        return CostmapLocal(key, planner)
    if key.startswith("rcm-"):
        try:
            delta = float(key[4:])
        except ValueError:
            raise UsageError(f"an RCM planner is named rcm-DELTA, e.g. rcm-0.01; got '{name}'") from None
        if not 0.0 < delta < 1.0:
            raise UsageError(f"the RCM risk bound must lie in (0, 1), got {delta}")
        return CostmapLocal(
            key, make_planner("astar", max_start_snap_m=start_snap_m, reachable_goal=True), RCMConfig(delta=delta)
        )
    if key in PLANNERS:
        return S2P2Local(ClassicalPlanner(key, start_snap_m=start_snap_m, reachable_goal=True), key, guarded)
    path = EMBEDDED.get(key, Path(name))
    if path.suffix != ".onnx" or not path.is_file():
        choices = ", ".join([*EMBEDDED, *PLANNERS, "rcm-0.01", "rcm-0.1", *CLASSICAL_LOCAL])
        raise UsageError(f"unknown local planner '{name}'; choose from {choices}, or give an exported .onnx file")
    planner = LearnedPlanner(str(path))
    return S2P2Local(planner, key if key in EMBEDDED else path.name, guarded)
