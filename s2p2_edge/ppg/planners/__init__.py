"""The PPG's path planners: A*, JPS, PRM and RRT* behind one interface (:class:`Planner`).

    from s2p2_edge.ppg.planners import make_planner
    result = make_planner("jps").plan(costmap, (0.0, 0.0), goal)   # -> PlanResult

Everything is in the projected body frame (metres); see :mod:`.base` for the
validation and the goal / start fallbacks that all planners share.
"""

from __future__ import annotations

from ...errors import UsageError
from .astar import AStar
from .base import DEFAULT_MAX_START_SNAP_M, Planner, PlanResult, Search, nearest_traversable_cell
from .jps import JPS
from .prm import PRM
from .rrtstar import RRTStar

#: Planner classes by name.
PLANNERS = {"astar": AStar, "jps": JPS, "prm": PRM, "rrtstar": RRTStar}
#: The planners that draw random samples, and so take a ``seed``.
SAMPLING_PLANNERS = ("prm", "rrtstar")


def seed_options(name: str, seed: int) -> dict:
    """``make_planner``'s options that seed planner ``name``: ``{"seed": seed}`` for a sampling planner, else none."""
    return {"seed": seed} if str(name).lower() in SAMPLING_PLANNERS else {}


def make_planner(name: str, **options) -> Planner:
    """A planner by name (one of :data:`PLANNERS`) with its options (e.g. ``seed=3``).

    Raises :class:`~s2p2_edge.errors.UsageError` for an unknown name or option.
    """
    cls = PLANNERS.get(str(name).lower())
    if cls is None:
        raise UsageError(f"unknown planner {name!r}; expected one of {', '.join(PLANNERS)}")
    try:
        return cls(**options)
    except TypeError as err:
        raise UsageError(f"bad options for planner {name!r}: {err}") from None


__all__ = [
    "AStar",
    "DEFAULT_MAX_START_SNAP_M",
    "JPS",
    "PLANNERS",
    "PRM",
    "PlanResult",
    "Planner",
    "RRTStar",
    "SAMPLING_PLANNERS",
    "Search",
    "make_planner",
    "seed_options",
    "nearest_traversable_cell",
]
