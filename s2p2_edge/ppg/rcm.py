"""The risk-contour-map baseline (RCM, after Jasour et al. 2019) as a chance-constrained costmap.

Obstacles are uncertain: a cell holding ``n`` obstacle points is occupied with probability
``1 - exp(-n / points_for_certainty)``, and where an obstacle really is scatters around
where it was seen (a Gaussian of ``position_sigma_m``, for depth noise and calibration
error), which spreads each cell's probability over its neighbourhood. The risk of the
robot standing at a cell is the probability that any obstacle lies under its footprint
(a disk of the robot's radius), cells taken as independent: ``1 - prod(1 - p)``. Cells
of the PPG costmap's free area whose risk exceeds the bound ``delta`` are blocked, and the
same planners run on the result. A small bound (0.01) keeps wide margins and makes detours;
a larger one (0.1) comes close to the deterministic inflation, as in the paper's Table II.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..geometry import FREE, OCCUPIED, UNKNOWN, GridSpec
from .build import disk
from .costmap import Costmap


@dataclass(frozen=True)
class RCMConfig:
    delta: float = 0.01  # risk bound
    points_for_certainty: float = 1.0  # n0: one point makes a cell occupied with p = 0.63
    position_sigma_m: float = 0.1
    robot_radius_m: float = 0.5


def occupancy_probability(
    obstacle_counts: np.ndarray, resolution: float, config: RCMConfig = RCMConfig()
) -> np.ndarray:
    """Per-cell probability that an obstacle occupies it, position uncertainty included."""
    p: np.ndarray = 1.0 - np.exp(-obstacle_counts.astype(np.float64) / config.points_for_certainty)
    sigma = config.position_sigma_m / resolution
    if sigma > 0:
        p = cv2.GaussianBlur(p, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
    return np.clip(p, 0.0, 1.0 - 1e-9)


def collision_risk(probability: np.ndarray, resolution: float, robot_radius_m: float) -> np.ndarray:
    """P(any cell under a disk of ``robot_radius_m`` around each cell is occupied)."""
    kernel = disk(robot_radius_m / resolution).astype(np.float64)
    summed = cv2.filter2D(np.log1p(-probability), -1, kernel, borderType=cv2.BORDER_CONSTANT)
    return 1.0 - np.exp(summed)


def rcm_costmap(
    grid: GridSpec,
    free_raw: np.ndarray,
    occupied_raw: np.ndarray,
    obstacle_counts: np.ndarray,
    config: RCMConfig = RCMConfig(),
) -> Costmap:
    """The chance-constrained costmap: free where the footprint lies in known space and the risk is within delta.

    ``free_raw`` and ``occupied_raw`` are Algorithm 1's hulls before constriction and inflation
    (``CostmapBuild.free_raw``, ``.occupied_raw``): the robot's footprint must lie inside what was
    seen (free or obstacle), as in Algorithm 1's constriction, and obstacles are then kept at a
    distance by the risk bound instead of by a fixed inflation.
    """
    res = grid.resolution
    footprint = disk(config.robot_radius_m / res)
    known = (
        cv2.erode((free_raw | occupied_raw).astype(np.uint8), footprint, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        > 0
    )
    risk = collision_risk(occupancy_probability(obstacle_counts, res, config), res, config.robot_radius_m)
    cells = np.full(grid.shape, UNKNOWN, dtype=np.int8)
    base = known & free_raw & ~occupied_raw
    cells[base] = FREE
    cells[occupied_raw | (base & (risk > config.delta))] = OCCUPIED
    return Costmap(grid, cells)
