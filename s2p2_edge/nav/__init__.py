"""Navigation: robot model, local planners (APF, DWA) and route following in the projected body frame.

Re-exported here: the global side of the map-based framework (S2P2 Sec. III-D):

* :mod:`.maps`: world-frame occupancy maps (:class:`OccupancyMap`, ROS map files);
* :mod:`.global_planner`: collision-free world paths (:class:`GlobalPlanner`);
* :mod:`.route`: Algorithm 2's intermediate goals and the :class:`RouteFollower`.

The local-planning modules (robot, local, apf, dwa) are imported from their own modules.
"""

from .global_planner import GlobalPath, GlobalPlanner
from .maps import OccupancyMap, load_map, save_ros_map
from .route import RouteFollower, RouteState, Visibility, densify, intermediate_goals, plan_route

__all__ = [
    "GlobalPath",
    "GlobalPlanner",
    "OccupancyMap",
    "RouteFollower",
    "RouteState",
    "Visibility",
    "densify",
    "intermediate_goals",
    "load_map",
    "plan_route",
    "save_ros_map",
]
