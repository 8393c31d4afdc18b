"""bench's options, one typed table (:mod:`s2p2_edge.options`), and their translation into a
:class:`~s2p2_edge.bench.BenchConfig`: what ``s2p2-edge bench`` offers on its command line and what a TOML
file (``bench --config FILE``, :meth:`BenchConfig.from_toml`) may set. Where the results go (``--json``,
``--plot``, ``--profile-out``) belongs to the run, not to the configuration, and stays on the command line."""

from __future__ import annotations

from typing import Any, Mapping

from .engine import parse_providers
from .errors import UsageError
from .goals import check_local_goal, parse_goal_text
from .options import FLAG, Option, Options, integer, positive_int
from .planner import FRAME_PLANNERS
from .safety import SAFETY_COSTMAP
from .sources.options import seg_model_option, source_options, source_options_from
from .weights import DEFAULT_MODEL, existing_model


BENCH_OPTIONS = Options(
    [
        Option(
            "model",
            "an exported .onnx model, an embedded model (i3rs, e3rs) or a planner on the frame's costmap "
            f"({', '.join(FRAME_PLANNERS.names())}) (default: %(default)s, the embedded I3RS)",
            default=DEFAULT_MODEL,
        ),
        *source_options(frames_default=100),
        Option("warmup", "untimed plans before each timed run (default: %(default)s)", integer, 10),
        Option(
            "provider",
            "execution providers in order of preference, comma-separated (default: %(default)s)",
            default="tensorrt,cuda,cpu",
        ),
        Option("threads", "intra-op threads for the CPU provider", positive_int),
        Option(
            "ort-spin",
            "let onnxruntime's CPU threads spin-wait between runs (its own default; off, they sleep and "
            "leave the cores to the rest of the pipeline)",
            kind=FLAG,
            default=False,
        ),
        Option(
            "goal",
            "goal x,y[,theta] in the projected body frame, metres and radians, inside the planning window as "
            "serve's (default: %(default)s)",
            default="4,0,0",
        ),
        Option(
            "fallback",
            "as serve's: the PPG planner run when a path fails the safety check, or 'blocked' (default: %(default)s)",
            default="astar",
        ),
        seg_model_option(),
        Option(
            "no-overlap",
            "build the safety costmap after the planner instead of beside it on a worker thread",
            kind=FLAG,
            default=False,
        ),
        Option(
            "queue-depth",
            "queue between the pipelined run's two threads (default: %(default)s)",
            int,
            2,
            choices=(1, 2),
        ),
        Option(
            "pool",
            "distinct frames held in memory; longer runs cycle through them (default: %(default)s)",
            positive_int,
            64,
        ),
    ]
)


def bench_config(values: Mapping[str, Any]):
    """The :class:`~s2p2_edge.bench.BenchConfig` of :data:`BENCH_OPTIONS`' values; a one-line UsageError naming
    the option for a value bench refuses."""
    from .bench import BenchConfig

    if values["warmup"] < 0:
        raise UsageError(f"--warmup must be 0 or more, got {values['warmup']}")
    try:
        providers = parse_providers(values["provider"])
        goal = parse_goal_text(values["goal"])
        check_local_goal(goal, SAFETY_COSTMAP.grid)  # as serve's --goal: the grid the path is checked on
    except ValueError as err:
        raise UsageError(str(err)) from None
    seg_model = existing_model(values.get("seg_model"), "--seg-model")
    return BenchConfig(
        model=values["model"],
        camera=values["camera"],
        frames=values["frames"],
        warmup=values["warmup"],
        providers=providers,
        threads=values.get("threads"),
        ort_spin=bool(values.get("ort_spin")),
        goal=goal,
        queue_depth=values["queue_depth"],
        pool=values["pool"],
        source=source_options_from(values),
        fallback=values["fallback"],
        overlap=not values.get("no_overlap"),
        seg_model=None if seg_model is None else str(seg_model),
    )
