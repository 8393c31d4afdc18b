"""``s2p2-edge export``: a trained E3RS / I3RS checkpoint, or a segmentation network of ``train-seg``, to an ONNX
model for the runtime (needs torch, onnx)."""

from __future__ import annotations

import sys

from ..errors import MissingDependencyError
from ..export_options import EXPORT_OPTIONS, export_request
from .options import add_options, resolve


def add_parser(sub):
    p = sub.add_parser(
        "export",
        help="export a trained model to ONNX for the runtime (needs torch and onnx)",
        description="Trace a checkpoint to ONNX with the input/output names and s2p2.* metadata the "
        "runtime expects, check it with onnx.checker and against PyTorch, and optionally "
        "make a smaller fp16 or int8 (static QDQ) variant.",
    )
    add_options(p, EXPORT_OPTIONS, config=True)
    return p


def import_export():
    """The export job's module, or a one-line MissingDependencyError without torch / onnx."""
    try:
        from s2p2_edge_train import export_job
    except ImportError as err:
        raise MissingDependencyError(
            f"export needs the training extra ({err}); install it with: pip install -e '.[train]'"
        ) from None
    return export_job


def _progress(message: str) -> None:
    print(f"export: {message}", file=sys.stderr, flush=True)


def run(args) -> int:
    """Export ``--run`` or ``--checkpoint``; progress on stderr, one summary line on stdout (two with --release)."""
    request = export_request(resolve(args, EXPORT_OPTIONS))  # checked before torch loads
    done = import_export().run_export(request, log=_progress)
    result = done.result
    diff = f"max |onnx - torch| {result.max_abs_diff:.3g}"
    if result.precision != "fp32":
        diff += f" (fp32 {result.fp32_max_abs_diff:.3g})"
    print(
        f"wrote {result.path}: {result.kind} {result.precision}, inputs {', '.join(result.inputs)} -> "
        f"{', '.join(result.outputs)}, {result.size_bytes / 1e6:.2f} MB, {diff}, config "
        f"{result.metadata.get('s2p2.config_hash', '')}"
    )
    if done.release is not None:
        command = "train-seg" if done.segmentation else "train"
        print(
            f"wrote {done.release}: fp16 checkpoint, {done.release.stat().st_size / 1e6:.2f} MB (fine-tune with "
            f"s2p2-edge {command} --init {done.release})"
        )
    return 0
