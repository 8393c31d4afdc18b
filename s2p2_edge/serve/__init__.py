"""serve: source -> plan -> safety check -> publish, for every frame, over zenoh.

What a controller can rely on:

* A path message is published for every planned frame, in order, with ``valid`` true only when the
  path passed the safety check against **that frame** (:mod:`s2p2_edge.safety`): from the robot
  through all 25 nodes it stays on the planning grid in front of the robot (never off the grid or
  behind it), out of every cell the frame's depth shows occupied (PPG's Algorithm 1, obstacles
  inflated by the robot's radius), and, with the robot's whole footprint, on ground the camera saw
  free in that frame; the only exception is the blind zone just ahead of the robot, below the
  image's lower edge (at most 2 m deep). A learned path that fails it is replaced by the fallback
  (``--fallback astar``: A* on the check's own traversable cells, toward the goal or, when the goal
  lies in unseen ground, to the nearest seen ground the robot can reach; itself checked) or
  published invalid (``--fallback blocked``).
* Every path message carries ``age_ns``, the age of its frame when it was published. A frame older
  than the deadline (a frozen or stalled process) is never planned on as valid: its path goes out
  invalid ('frame too old').
* If no valid path has gone out for ``deadline`` seconds (3 frame periods, at least 0.25 s, by
  default), an explicitly invalid path (a stop) is published, and again every deadline until valid
  paths resume. The deadline is fixed, not derived from the pipeline's speed: it bounds how far the
  chair drives on its last valid path (see :data:`MIN_DEFAULT_DEADLINE_S`); status reports
  ``pipeline_slower_than_deadline`` when the end-to-end p99 exceeds it.
* Without a goal, status says 'no goal' and no path is published. Goals outside the planning window
  (the costmap's grid, not at the robot) are refused at the command line and on the goal topic, and
  world goals farther than ``max_world_goal_m`` from the robot; every rejected goal or odometry
  message is counted by reason on status (``rejected``), with at most one note per topic every 0.5 s,
  and none can stop goal handling.
* World goals (``"frame": "world"`` or ``--goal-world``) need the robot's pose on the ``odom`` topic.
  Serve plans a route (on ``--map`` with the global planner, else the straight line), cuts it into
  intermediate goals in the camera's view (Algorithm 2), plans locally toward the current one in
  the projected body frame, switches to the next when it is reached and reports progress in status.
  When odometry is older than ``odom_timeout_s`` every frame's path goes out invalid ('odometry
  stale'), and so does every frame's while the route is planned on its own thread ('planning the
  route') or while its current goal lies behind the robot ('turn toward it'); a route that cannot be
  planned (bounded in time and memory) is reported in status ('route failed: ...', ``route.failed``
  the outcome's code) and the goal dropped; reaching the final goal publishes one invalid path with
  the reason 'goal reached' and ends the route.
* A thread that fails (capture, watchdog, the planning loop) makes serve publish a stop, report it on
  status (``failure``) and exit 1, so that systemd restarts it.
* A controller must still enforce its own deadline on the ``path`` topic (a frozen process publishes
  nothing, not even a stop): stop when no valid path arrived within the deadline, when a valid
  path's ``age_ns`` plus its time in transit and since arrival exceeds it, or when the liveliness
  token disappears.

The parts, one job each, share one :class:`~.state.ServeState`: :mod:`.capture` (the frame source into a
one-frame queue), :mod:`.inbox` (goals and odometry from the network), :mod:`.route` (a world goal's route,
Algorithm 2), :mod:`.planning` (each frame's guarded plan), :mod:`.publisher` (every path message, and the
counters) and :mod:`.watchdog` (the deadline's stops, status). :mod:`.server` opens the zenoh session and
runs them.
"""

from .capture import Arrival
from .config import (
    BOUNDS,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    MIN_DEFAULT_DEADLINE_S,
    REJECT_NOTE_PERIOD_S,
    SAME_CLOCK_S,
    ServeConfig,
)
from .planning import latency_origin
from .server import Server, install_signal_handlers
from .state import ServeState

__all__ = [
    "Arrival",
    "BOUNDS",
    "EXIT_FAILED",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "MIN_DEFAULT_DEADLINE_S",
    "REJECT_NOTE_PERIOD_S",
    "SAME_CLOCK_S",
    "ServeConfig",
    "ServeState",
    "Server",
    "install_signal_handlers",
    "latency_origin",
]
