"""train's options, one typed table (:mod:`s2p2_edge.options`): what ``s2p2-edge train`` offers on its command
line and what a TOML file (``train --config FILE``) may set. The table needs no torch (``--help`` and a bad
file are answered without it); :func:`s2p2_edge_train.job.train_config` turns its values into a
:class:`~s2p2_edge_train.train.TrainConfig`. The lists of choices are the training side's own (it imports them
from here)."""

from __future__ import annotations

from .model_meta import MODEL_KINDS
from .options import FLAG, Option, Options, finite_float, integer, positive_float, positive_int

OPTIMIZERS = ("adamw", "sgd")
LR_SCHEDULES = ("cosine", "constant")
VISUAL_POOLS = ("mean", "spatial")
MODALITIES = ("rgbd", "rgb", "depth", "rgbg")
HEADS = ("many_to_many", "one_to_many", "fc")
DEPTHS = (18, 34, 50)


def _planning_kinds() -> list[str]:
    """The model kinds that plan (the runtime's registry, :data:`s2p2_edge.model_meta.MODEL_KINDS`)."""
    return sorted(k.name for k in MODEL_KINDS.entries() if k.plans)


TRAIN_OPTIONS = Options(
    [
        Option("model", "the kind of model to train", required=True, choices=_planning_kinds),
        Option("dataset", "a folder written by s2p2-edge ppg", required=True),
        Option("out", "run folder (config.json, metrics.jsonl, last.pt, best.pt)", required=True),
        Option("resume", "continue the run in --out from its last.pt", kind=FLAG, default=False),
        Option("epochs", "epochs (default: %(default)s)", positive_int, 10),
        Option("batch-size", "samples per batch (default: %(default)s)", positive_int, 8),
        Option("optimizer", "adamw (default) or sgd (the paper's; with momentum)", default="adamw", choices=OPTIMIZERS),
        Option(
            "lr",
            "learning rate (default 1e-3, for adamw; the paper's SGD used 1e-4; SGD at 0.01 killed the first "
            "embedded I3RS's visual features, see docs/training.md)",
            positive_float,
            1e-3,
        ),
        Option("momentum", "SGD momentum (default: %(default)s)", finite_float, 0.9),
        Option("weight-decay", "weight decay (default: %(default)s)", finite_float, 0.0),
        Option("warmup-steps", "linear learning-rate warm-up over this many steps", integer, 0),
        Option(
            "lr-schedule",
            "cosine (default: down to 1/20 of --lr by the last epoch; it spans --epochs, so resume with the same "
            "--epochs) or constant",
            default="cosine",
            choices=LR_SCHEDULES,
        ),
        Option(
            "init",
            "fine-tune: start from these weights (i3rs or e3rs: the shipped checkpoints, a .pt or a run folder); "
            "the network's shape (depth, width, modality, head) comes from the checkpoint",
            metavar="CHECKPOINT",
        ),
        Option("grad-clip", "clip the gradients' total L2 norm to this", positive_float),
        Option(
            "detour-weight",
            "draw detour samples (PPG path > --detour-threshold off the straight line) this many times as often "
            "as straight ones (default 1: uniform)",
            positive_float,
            1.0,
        ),
        Option("detour-threshold", "metres (default: %(default)s)", positive_float, 0.3),
        Option(
            "visual-relu",
            "I3RS: end the visual vector in a ReLU, as the first embedded model did (its visual ReLUs died; for "
            "comparison only)",
            kind=FLAG,
            default=False,
        ),
        Option(
            "visual-pool",
            "I3RS: how the visual vector comes from the encoder's top feature: mean (global average pooling; the "
            "default, and the shipped models') or spatial (every cell in its place, so the model knows where "
            "obstacles are; with --init the other layers are loaded and this one starts new)",
            choices=VISUAL_POOLS,
        ),
        Option(
            "modes",
            "I3RS: paths per goal, each with a learned mode vector, scored; the best-scored one is the output "
            "(default 1, the paper's; trained winner-takes-all, so an obstacle straight ahead is passed on one "
            "side instead of the average of both; with --init the other weights are loaded)",
            positive_int,
        ),
        Option("workers", "data-loading processes", integer, 0),
        Option("seed", "seed (default: %(default)s)", integer, 0),
        Option("depth", "ResNet depth (default 18; the paper: 50)", integer, choices=DEPTHS),
        Option("width", "channel width multiplier (default 0.25; 1.0 = RTFNet)", positive_float),
        Option(
            "modality",
            "I3RS inputs: rgbd (the default), rgb or depth (ablations), or rgbg: RGB and the depth's geometry "
            "(each pixel's height above the ground, through the camera's mount; --init from an rgbd checkpoint "
            "widens its depth input)",
            choices=MODALITIES,
        ),
        Option("head", "I3RS path head (default many_to_many; ablation)", choices=HEADS),
        Option("lambda-er", "E3RS: weight of the regression plane loss (default: %(default)s)", finite_float, 0.10),
        Option("lambda-ir", "I3RS: weight of the regression plane loss (default: %(default)s)", finite_float, 0.15),
        Option(
            "lambda-ic",
            "I3RS: weight of the clearance term, not the paper's (default 0: off): a path pays where it runs "
            "less clear of the labelled costmap's obstacles than its label, so a path straight through an "
            "obstacle is pushed out to one side instead of averaging both (docs/training.md)",
            finite_float,
            0.0,
        ),
        Option(
            "clearance-margin",
            "metres of clearance the term asks for, at most the label's own (default: %(default)s)",
            finite_float,
            0.2,
        ),
        Option(
            "lambda-eo",
            "E3RS: weight of the obstacle term, not the paper's (default 0: off): the mask pays for its mean "
            "probability on the pixels PPG's segmentation marked obstacle, so a band drawn straight into an "
            "obstacle costs what the image shows (docs/training.md)",
            finite_float,
            0.0,
        ),
        Option("val-samples", "validation samples per epoch (default: %(default)s)", positive_int, 200),
        Option("max-steps-per-epoch", "stop each epoch after this many steps", positive_int),
        Option("device", "auto, cpu, cuda or cuda:N (default: %(default)s)", default="auto"),
        Option("threads", "CPU threads for torch", positive_int),
    ]
)
