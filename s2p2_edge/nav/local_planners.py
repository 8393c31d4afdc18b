"""Every local planner the paper compares, in the closed loop: the runtime's one planner interface
(:class:`~s2p2_edge.planner.PathPlanner`) with what a simulated robot asks of it besides a path.

``make_local_planner(name)`` makes the planner as serve and bench do (:func:`~s2p2_edge.planner.make_path_planner`):

* ``e3rs``, ``i3rs`` (the embedded small models) or a path to an exported ``.onnx``: S2P2 through the
  runtime;
* a name of :data:`~s2p2_edge.planner.FRAME_PLANNERS`: ``astar``, ``jps``, ``prm``, ``rrtstar`` (PPG's pipeline
  planning directly on the perceived costmap), ``rcm-0.01``, ``rcm-0.1`` (A* on the risk-contour map built from
  the same points); as local planners PPG's searches go to the reachable cell nearest the goal when the goal's
  free area is not connected to the robot's (``reachable_goal``), as a navigation stack's local planner would,
  instead of giving up; ``apf``, ``dwa``, the classical local planners on the perceived costmap (only its
  OCCUPIED cells count as obstacles for them, see :mod:`.apf`, :mod:`.dwa`); DWA is reactive: it chooses the
  velocity every control step from the robot's own.

``guarded=True`` (or the name with ``+guard``, e.g. ``i3rs+guard``) runs the planner as serve does
(:class:`~s2p2_edge.safety.GuardedPlanner`: the safety check on the frame's own costmap, the A* fallback, the
memory of what earlier frames saw, with the simulator's pose as odometry); a guarded planner's checked path is
followed, as serve publishes it, also for DWA. By default the planner runs alone, so a comparison measures the
planner and not the safety net.

Every plan returns a :class:`~.local.LocalPlan` whose path starts at the robot, (0, 0), in the projected body
frame (metres), with the planner's typed outcome and, from a reactive planner, its command.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..decode import DecodedPath
from ..errors import UsageError
from ..frame import Frame
from ..geometry import Pose2D
from ..memory import GroundMemory
from ..outcomes import Outcome
from ..planner import FRAME_PLANNERS, ClassicalPlanner, PathPlanner, make_path_planner
from ..safety import GuardedPlanner
from ..weights import embedded_path
from .local import LocalPlan

#: The embedded planning models, by the short names sim and eval-paper take.
EMBEDDED = {name: embedded_path(name) for name in ("e3rs", "i3rs")}


def _local_plan(
    path: DecodedPath | None, reason: str = "", code: Outcome | None = None, command: tuple[float, float] | None = None
) -> LocalPlan:
    if path is None or not path.ok:
        return LocalPlan(
            False,
            reason=reason or (path.reason if path is not None else "no path"),
            command=command,
            code=code or (path.code if path is not None else Outcome.NO_PATH),
        )
    points = np.asarray(path.points, dtype=np.float64)[:, :2]
    return LocalPlan(True, np.vstack([[0.0, 0.0], points]), reason or path.reason, command)


class ClosedLoopPlanner:
    """A :class:`~s2p2_edge.planner.PathPlanner` in the closed loop: ``plan(frame, goal_pb, velocity, odom) ->
    LocalPlan``, alone or guarded as serve runs it.

    ``reactive``: the planner chooses the velocity itself for one control period (DWA, unguarded): it is run
    every control step and its ``LocalPlan.command`` is executed instead of following its path.
    """

    def __init__(self, planner: PathPlanner, name: str | None = None, guarded: bool = False) -> None:
        self.planner, self.name = planner, name or planner.name
        self.guard = GuardedPlanner(planner, ClassicalPlanner("astar"), memory=GroundMemory()) if guarded else None
        self.reactive = planner.reactive and self.guard is None

    def plan(
        self, frame: Frame, goal: Pose2D, velocity: tuple[float, float] = (0.0, 0.0), odom: Pose2D | None = None
    ) -> LocalPlan:
        """``odom``: the robot's odometry pose at the frame (a guarded planner remembers what it saw)."""
        if self.guard is not None:
            result = self.guard.plan(frame, goal, odom)
            return _local_plan(result.path, result.reason, None if result.valid else result.code)
        plan = self.planner.plan(frame, goal, velocity)
        return _local_plan(plan.path, command=plan.command)

    def reset(self) -> None:
        """A new episode: forget what the last one's frames showed (a guarded planner's last map and memory), so
        that an episode's outcome does not depend on the episodes run before it with the same planner."""
        if self.guard is not None:
            self.guard.reset()

    def can_turn_in_place(self) -> bool:
        """Whether a turn in place that the controller makes on its own toward the goal is clear, by what this
        planner last saw; a planner without a safety check cannot tell and says yes."""
        if self.guard is None or self.guard.last_map is None:
            return True
        return self.guard.last_map.turn_in_place_clear()

    def may_recover(self) -> bool:
        """Whether the controller may spin on its own after plans keep failing (a recovery). A guarded chair
        does not: a spin sweeps the ground beside and behind it, which a forward camera does not see (in the
        simulator such spins hit walls the camera never showed). It stops and plans again, as serve does."""
        return self.guard is None

    def close(self) -> None:
        """Release worker threads (a guarded planner has one)."""
        if self.guard is not None:
            self.guard.close()


def make_local_planner(name: str, guarded: bool = False, start_snap_m: float = 3.0) -> ClosedLoopPlanner:
    """The local planner called ``name`` (see the module docstring); UsageError for an unknown one."""
    key = str(name).lower()
    if key.endswith("+guard"):
        planner = make_local_planner(name[: -len("+guard")], guarded=True, start_snap_m=start_snap_m)
        planner.name += "+guard"
        return planner
    spec = FRAME_PLANNERS.get(key)
    if spec is not None:
        options = {"start_snap_m": start_snap_m, "reachable_goal": True} if spec.searches else {}
        return ClosedLoopPlanner(spec.build(**options), key, guarded)
    path = EMBEDDED.get(key, Path(name))
    if path.suffix != ".onnx" or not path.is_file():
        choices = ", ".join([*EMBEDDED, *FRAME_PLANNERS.names()])
        raise UsageError(f"unknown local planner '{name}'; choose from {choices}, or give an exported .onnx file")
    return ClosedLoopPlanner(make_path_planner(str(path)), key if key in EMBEDDED else path.name, guarded)
