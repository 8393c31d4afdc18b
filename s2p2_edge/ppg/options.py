"""ppg's options, one typed table (:mod:`s2p2_edge.options`), and their translation into a
:class:`~s2p2_edge.ppg.pipeline.PPGConfig`: what ``s2p2-edge ppg`` offers on its command line and what a TOML
file (``ppg --config FILE``) may set. Merging shard folders (``--merge``) is another job, not a setting, and
stays on the command line."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

from ..errors import UsageError
from ..options import FLAG, Option, Options, bounded_float, integer, positive_int
from ..sources.options import seg_model_option, source_options
from ..weights import existing_model
from .build import CostmapConfig
from .pipeline import GoalSampling, PPGConfig
from .planners import PLANNERS, seed_options
from .segmentation import SegmentationConfig

PPG_OPTIONS = Options(
    [
        *source_options(frames_default=None),
        Option("out", "dataset folder (created; an existing one is resumed)", required=True),
        Option("planner", "planner (default: %(default)s)", default="astar", choices=lambda: sorted(PLANNERS)),
        Option("goals-per-frame", "random goals per frame (default: %(default)s)", positive_int, 4),
        Option(
            "detour-goals",
            "share of feasible goals drawn behind or beside obstacles, where a straight line from the robot is "
            "blocked and the path must bend: data that needs the image (0..1, default: %(default)s)",
            bounded_float(0.0, 1.0),
            0.0,
            metavar="FRACTION",
        ),
        Option(
            "safe-labels",
            "plan on the runtime safety check's traversable cells (ground seen free in the frame, the robot's "
            "footprint on it, the blind zone ahead) instead of Algorithm 1's free cells: every label is then a "
            "path serve's check accepts on the frame as PPG saw it (others are dropped)",
            kind=FLAG,
            default=False,
        ),
        Option(
            "label-margin",
            "plan first with M metres of room to the inflated obstacles (with --safe-labels: M metres inside "
            "the traversable cells), then, where that finds no path to the goal itself (or none the check "
            "accepts), without: labels a model can deviate from a little and stay clear (0..1, default: "
            "%(default)s; 0: the paper's shortest paths, along the obstacles' edge)",
            bounded_float(0.0, 1.0),
            0.2,
            metavar="M",
        ),
        Option(
            "split-group",
            "every N consecutive frames share a split: a synthetic source's --scene-frames, or about 150 "
            "(five seconds) for a recording, so that near-duplicate frames are never both trained on and "
            "tested on (default: %(default)s, by frame)",
            positive_int,
            1,
            metavar="N",
        ),
        Option(
            "segmentation",
            "drivable/obstacle pixels from: label (the source's), depth (depth only, as SSLG: what a camera "
            "uses), fused (depth plus --seg-model's obstacles), geometric (the first depth heuristic, for "
            "comparison) or folder:PATH (label PNGs NNNNNN.png by frame number) (default: %(default)s)",
            default="label",
        ),
        seg_model_option(),
        Option(
            "noise",
            "perception-noise strength in [0, 1] on the segmentation (default: %(default)s)",
            bounded_float(0.0, 1.0),
            0.0,
        ),
        Option(
            "input-size", "HxW the labels are made at (the model's input) (default: %(default)s)", default="224x320"
        ),
        Option("seed", "seed of goals, planners, noise and split (default: %(default)s)", integer, 0),
        Option("workers", "processes (default: all cores)", positive_int, os.cpu_count() or 1),
        Option(
            "shard", "i/n: this machine's share, every n-th frame from the i-th (default: %(default)s)", default="0/1"
        ),
    ]
)


def input_size(text: str) -> tuple[int, int]:
    """``HxW`` (e.g. ``224x320``) as (height, width); a UsageError otherwise."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--input-size takes HxW, e.g. 224x320, got '{text}'") from None
    if h <= 0 or w <= 0:
        raise UsageError(f"--input-size takes a positive HxW, got '{text}'")
    return h, w


def ppg_config(values: Mapping[str, Any]) -> PPGConfig:
    """The :class:`PPGConfig` of :data:`PPG_OPTIONS`' values; a one-line UsageError naming the option for a value
    ppg refuses."""
    h, w = input_size(values["input_size"])
    origin, _, folder = values["segmentation"].partition(":")
    net = existing_model(values.get("seg_model"), "--seg-model")
    if net is not None and origin != "fused":
        raise UsageError("--seg-model is used by --segmentation fused only")
    seed = values["seed"]
    seg = SegmentationConfig(
        origin=origin, folder=Path(folder) if folder else None, noise=values["noise"], noise_seed=seed, net=net
    )
    try:
        goals = GoalSampling(detour_fraction=values["detour_goals"])
    except ValueError as err:
        raise UsageError(f"--detour-goals: {err}") from None
    return PPGConfig(
        width=w,
        height=h,
        planner=values["planner"],
        planner_options=seed_options(values["planner"], seed),
        goals_per_frame=values["goals_per_frame"],
        seed=seed,
        costmap=CostmapConfig(),
        segmentation=seg,
        goals=goals,
        safe_labels=bool(values["safe_labels"]),
        label_margin_m=values["label_margin"],
        split_group=values["split_group"],
    )
