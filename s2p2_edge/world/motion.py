"""A wandering wheelchair: smooth, collision-free pose sequences through a world.

Poses are :class:`~s2p2_edge.geometry.Pose2D` in the world frame. The driver
starts at a roomy spot facing open space, then keeps going: each step it
scores candidate headings by their free run ahead (from the world's clearance
map) and by closeness to a slowly drifting preferred turn, turns towards the
best at a bounded rate, slows down near obstacles and turns on the spot when
blocked. It never steps to a place with less than ``radius`` clearance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry import Pose2D, wrap_angle
from .scene import World


@dataclass(frozen=True)
class DriveParams:
    """Motion limits in metres, seconds and radians."""

    radius: float = 0.35  # robot footprint radius: required clearance
    speed: float = 0.8  # cruise speed, m/s
    turn_rate: float = 1.2  # rad/s
    dt: float = 1.0 / 30.0  # time between poses, s
    lookahead: float = 3.0  # m of free run wanted ahead
    headings: int = 24  # candidate directions considered
    wander: float = 0.5  # rad, typical size of the drifting preferred turn
    wander_time: float = 3.0  # s, how long that preference persists
    start_margin: float = 0.4  # m of clearance beyond ``radius`` wanted at the start


def free_run(
    world: World, position: np.ndarray, headings: np.ndarray, radius: float, lookahead: float, step: float = 0.1
) -> np.ndarray:
    """For each heading, how far (m, up to ``lookahead``) a disc of ``radius`` can go straight from ``position``."""
    s = np.arange(step, lookahead + step / 2, step)
    pts = position[None, None, :] + s[None, :, None] * np.stack([np.cos(headings), np.sin(headings)], -1)[:, None, :]
    ok = world.clearance(pts.reshape(-1, 2)).reshape(len(headings), len(s)) >= radius
    blocked = ~ok
    first = np.where(blocked.any(axis=1), blocked.argmax(axis=1), len(s))  # index of the first blocked sample
    return np.where(first > 0, s[np.maximum(first - 1, 0)], 0.0)


def wander(
    world: World, rng: np.random.Generator, count: int, params: DriveParams = DriveParams(), start: Pose2D | None = None
) -> list[Pose2D]:
    """``count`` consecutive poses (``params.dt`` apart) of a robot driving around ``world``."""
    if start is None:
        start = _start_pose(world, rng, params)
    pos = np.array([start.x, start.y])
    theta = start.theta
    max_turn = params.turn_rate * params.dt
    offsets = np.linspace(-math.pi, math.pi, params.headings, endpoint=False)
    decay = math.exp(-params.dt / params.wander_time)
    bias = float(rng.normal(0.0, params.wander))
    poses = []
    for _ in range(count):
        poses.append(Pose2D(float(pos[0]), float(pos[1]), float(wrap_angle(theta))))
        bias = bias * decay + math.sqrt(1.0 - decay * decay) * float(rng.normal(0.0, params.wander))
        run = free_run(world, pos, theta + offsets, params.radius, params.lookahead)
        score = run / params.lookahead - 0.5 * np.abs(offsets - bias) / math.pi
        turn = float(np.clip(offsets[int(np.argmax(score))], -max_turn, max_turn))
        # A unicycle at constant speed and turn rate moves along the chord of its arc: the mean heading.
        chord = theta + turn / 2.0
        theta += turn
        ahead = free_run(world, pos, np.array([chord]), params.radius, params.lookahead)[0]
        speed = params.speed * float(np.clip((ahead - 0.4) / 1.0, 0.0, 1.0))
        nxt = pos + speed * params.dt * np.array([math.cos(chord), math.sin(chord)])
        if speed > 0 and world.clearance(nxt[None, :])[0] >= params.radius:
            pos = nxt
    return poses


def _start_pose(world: World, rng: np.random.Generator, params: DriveParams) -> Pose2D:
    """A roomy collision-free spot, facing (one of) the most open directions."""
    attempts = [(params.radius + params.start_margin, True), (params.radius, True), (params.radius, False)]
    for k, (clearance, within_spawn) in enumerate(attempts):
        try:
            pose = world.sample_free_pose(rng, clearance, within_spawn=within_spawn)
            break
        except ValueError:
            if k == len(attempts) - 1:
                raise
    cands = pose.theta + np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
    run = free_run(world, np.array([pose.x, pose.y]), cands, params.radius, 2.0 * params.lookahead)
    best = np.flatnonzero(run >= 0.9 * run.max())
    return Pose2D(pose.x, pose.y, float(wrap_angle(cands[best[int(rng.integers(len(best)))]])))
