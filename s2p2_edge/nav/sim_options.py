"""sim's options, one typed table (:mod:`s2p2_edge.options`): the episodes to run (planner, how many, from
which) and the world they run in (:class:`~.sim.SimConfig`: scene, seed, noise, global planner, follower).
What ``s2p2-edge sim`` offers on its command line and what a TOML file (``sim --config FILE``,
:meth:`SimConfig.from_toml`) may set; where the results go (``--video``, ``--png``, ``--json``) stays on the
command line."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from ..errors import UsageError
from ..options import FLAG, Option, Options, non_negative_int, numeric, positive_int
from ..planner import FRAME_PLANNERS
from .global_planner import KINDS as GLOBAL_PLANNERS
from .sim import FOLLOWERS, SCENES, SimConfig


@numeric
def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"expected a number in 0..1, got {text.strip()}")
    return value


SIM_OPTIONS = Options(
    [
        Option(
            "planner",
            f"e3rs, i3rs (the embedded models), an .onnx file, or a planner on the frame's costmap "
            f"({', '.join(FRAME_PLANNERS.names())}) (default: %(default)s)",
            default="i3rs",
        ),
        Option(
            "scene",
            "the synthetic world's kind of scene (default: %(default)s)",
            default="indoor",
            choices=tuple(sorted(SCENES)),
        ),
        Option("episodes", "episodes to run (default: %(default)s)", positive_int, 5),
        Option("first", "index of the first episode (default: %(default)s)", non_negative_int, 0),
        Option("seed", "the world's seed (default: %(default)s)", non_negative_int, 0),
        Option("noise", "perception noise on the segmentation, 0..1 (default: %(default)s)", _fraction, 0.0),
        Option(
            "global-planner",
            "global planner on the world map (default: %(default)s)",
            default="prm",
            choices=GLOBAL_PLANNERS,
        ),
        Option(
            "follower",
            "contract: keeps the tracking contract the safety check assumes (turns in place where the path "
            "turns); pursuit: pure pursuit, which cuts corners (default: %(default)s)",
            default=SimConfig.follower,
            choices=tuple(sorted(FOLLOWERS)),
        ),
        Option(
            "guarded",
            "run the planner as serve does: safety check and A* fallback on every plan",
            kind=FLAG,
            default=False,
        ),
    ]
)


@dataclass(frozen=True)
class SimRun:
    """The episodes ``s2p2-edge sim`` runs: ``episodes`` from index ``first`` with ``planner`` (under serve's
    safety check with ``guarded``), in the world ``config``."""

    planner: str
    episodes: int
    first: int
    guarded: bool
    config: SimConfig


def sim_run(values: Mapping[str, Any]) -> SimRun:
    """The :class:`SimRun` of :data:`SIM_OPTIONS`' values; a one-line UsageError for one sim refuses."""
    try:
        config = SimConfig(
            scene=values["scene"],
            seed=values["seed"],
            label_noise=values["noise"],
            global_planner=values["global_planner"],
            follower=values["follower"],
        )
    except ValueError as err:
        raise UsageError(str(err)) from None
    return SimRun(values["planner"], values["episodes"], values["first"], bool(values.get("guarded")), config)
