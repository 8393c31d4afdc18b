"""eval's options, one typed table (:mod:`s2p2_edge.options`): what ``s2p2-edge eval`` offers on its command line
and what a TOML file (``eval --config FILE``) may set. Where the result goes (``--json``) belongs to the run and
stays on the command line."""

from __future__ import annotations

from .options import FLAG, Option, Options, positive_int
from .planner import FRAME_PLANNERS
from .ppg.dataset import SPLITS as DATASET_SPLITS

#: The splits a command may score: a dataset's own (:data:`s2p2_edge.ppg.dataset.SPLITS`), or all of them.
SPLITS = (*(name for name, _ in DATASET_SPLITS), "all")

EVAL_OPTIONS = Options(
    [
        Option(
            "model",
            "a run folder (its best.pt), a checkpoint .pt, an exported .onnx, an embedded model (i3rs, e3rs) or a "
            f"planner on the frame's costmap ({', '.join(FRAME_PLANNERS.names())})",
            required=True,
        ),
        Option("dataset", "a folder written by s2p2-edge ppg", required=True),
        Option("split", "the dataset's split to score (default: %(default)s)", default="test", choices=SPLITS),
        Option("max-samples", "score at most this many samples", positive_int),
        Option("batch-size", "samples per batch for a checkpoint (default: %(default)s)", positive_int, 8),
        Option(
            "no-ablation",
            "skip the image-blind ablation of a learned model (it runs the model a second time on every sample, "
            "with its image inputs replaced by the split's mean image)",
            kind=FLAG,
            default=False,
        ),
    ]
)
