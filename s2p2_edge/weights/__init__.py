"""The embedded models, shipped inside the package (package data, found through importlib.resources), so
``s2p2-edge serve``, ``bench`` and ``doctor`` work from any directory once the package is installed.

``--model i3rs`` (the default), ``--model e3rs`` and ``--seg-model segnet`` name them; any other value is a
path to an exported ``.onnx`` file. Their PyTorch checkpoints, for fine-tuning, ship with the training side
(``s2p2_edge_train/checkpoints/``, ``train --init i3rs``).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

#: The embedded models by name.
EMBEDDED = {"i3rs": "i3rs_small.onnx", "e3rs": "e3rs_small.onnx", "segnet": "segnet_small.onnx"}
#: The planner serve, bench, doctor and sim use unless told otherwise.
DEFAULT_MODEL = "i3rs"
#: The camera's learned segmentation, by name.
DEFAULT_SEG_MODEL = "segnet"


def embedded_path(name: str) -> Path:
    """The file of embedded model ``name`` (a KeyError for a name that is not one)."""
    return Path(str(files(__name__) / EMBEDDED[name]))


def model_file(model: str | Path) -> str:
    """``model`` as a file: an embedded model's name becomes its packaged file; anything else (a path to an
    ``.onnx``, a classical planner's name) is returned as it is."""
    text = str(model)
    return str(embedded_path(text)) if text in EMBEDDED else text


def existing_model(value: str | Path | None, flag: str) -> Path | None:
    """``value`` (a file, or an embedded model's name) as the Path of a file that exists, or None for None; a
    one-line UsageError naming ``flag`` for a file that is not there."""
    if value is None:
        return None
    from ..errors import UsageError

    path = Path(model_file(value))
    if not path.is_file():
        raise UsageError(f"{flag}: {path} does not exist")
    return path
