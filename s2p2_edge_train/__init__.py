"""The training side of s2p2-edge (needs torch; ``pip install '.[train]'``): the S2P2 models (E3RS, I3RS
on an RTFNet backbone) and the camera's segmentation network, their losses, data and training, and the
exporters that turn checkpoints into the ONNX models the runtime (:mod:`s2p2_edge`, which never imports
torch) loads.

* models: :mod:`.config` (:class:`ModelConfig`, :func:`build_model`), :mod:`.e3rs`, :mod:`.i3rs`,
  :mod:`.rtfnet`, :mod:`.resnet`, :mod:`.segnet`; :mod:`.losses`;
* training: :mod:`.data` (PPG datasets), :mod:`.train`, :mod:`.evaluate`, :mod:`.diagnostics`;
* export: :mod:`.onnx_export` (trace, check, verify against PyTorch, write ``s2p2.*`` metadata),
  :mod:`.seg_export`, :mod:`.quantize` (fp16, int8);
* ``checkpoints/``: the PyTorch weights of the embedded models, for fine-tuning (``train --init i3rs``).

The command line is ``s2p2-edge train``, ``train-seg`` and ``export``.
"""

from importlib.resources import files

#: The embedded models' checkpoints by name: ``train --init i3rs``, ``train-seg --init segnet``.
CHECKPOINTS = {"i3rs": "i3rs_small.pt", "e3rs": "e3rs_small.pt", "segnet": "segnet_small.pt"}


def checkpoint_file(init: str) -> str:
    """``init`` as a file: a shipped checkpoint's name becomes its packaged file; a path is returned as is."""
    return str(files(__name__) / "checkpoints" / CHECKPOINTS[init]) if init in CHECKPOINTS else init


from .config import ModelConfig, build_model  # noqa: E402 - the names above need no torch
from .e3rs import E3RS  # noqa: E402
from .i3rs import I3RS  # noqa: E402
from .rtfnet import RTFNet, RTFNetEncoder  # noqa: E402
from .resnet import ResNetEncoder  # noqa: E402

__all__ = [
    "CHECKPOINTS",
    "E3RS",
    "I3RS",
    "ModelConfig",
    "RTFNet",
    "RTFNetEncoder",
    "ResNetEncoder",
    "build_model",
    "checkpoint_file",
]
