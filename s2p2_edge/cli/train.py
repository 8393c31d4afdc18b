"""``s2p2-edge train``: train E3RS or I3RS on a PPG dataset (needs the training extra: torch)."""

from __future__ import annotations

from ..errors import MissingDependencyError
from ..train_options import TRAIN_OPTIONS
from .options import add_options, resolve


def add_parser(sub):
    p = sub.add_parser(
        "train",
        help="train E3RS or I3RS on a PPG dataset (needs torch)",
        description="Train a model on the labels `s2p2-edge ppg` wrote. Run it under torchrun for "
        "several GPUs or machines.",
    )
    add_options(p, TRAIN_OPTIONS, config=True)
    return p


def import_training():
    """The training job's module, or a one-line MissingDependencyError without torch."""
    try:
        from s2p2_edge_train import job
    except ImportError as err:
        raise MissingDependencyError(
            f"training needs the training extra ({err}); install it with: pip install -e '.[train]'"
        ) from None
    return job


def run(args) -> int:
    values = resolve(args, TRAIN_OPTIONS)
    import_training().run_training(values, report=lambda line: print(line, flush=True))
    return 0
