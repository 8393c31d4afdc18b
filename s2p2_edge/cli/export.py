"""``s2p2-edge export``: a trained E3RS / I3RS checkpoint, or a segmentation network of ``train-seg``, to an ONNX
model for the runtime (needs torch, onnx)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable

from ..errors import MissingDependencyError, UsageError
from ..model_meta import PRECISIONS
from .common import positive_int

#: Defaults, repeated here so that ``--help`` works without torch (s2p2_edge_train.onnx_export holds the same values).
DEFAULT_OPSET = 17
DEFAULT_CALIBRATION_SAMPLES = 64


def add_parser(sub):
    p = sub.add_parser(
        "export",
        help="export a trained model to ONNX for the runtime (needs torch and onnx)",
        description="Trace a checkpoint to ONNX with the input/output names and s2p2.* metadata the "
        "runtime expects, check it with onnx.checker and against PyTorch, and optionally "
        "make a smaller fp16 or int8 (static QDQ) variant.",
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--run",
        dest="run_folder",
        metavar="RUN",  # not 'run': the CLI sets args.run = run
        help="a run folder written by s2p2-edge train (its best.pt, else last.pt)",
    )
    source.add_argument("--checkpoint", help="a checkpoint .pt file written by s2p2-edge train")
    p.add_argument("--out", required=True, help="the .onnx file to write")
    p.add_argument(
        "--precision",
        default="fp32",
        choices=PRECISIONS,
        help="weights and arithmetic of the graph (default: %(default)s); fp16 and int8 are made from "
        "the verified fp32 graph; int8 needs --calibration",
    )
    p.add_argument(
        "--calibration",
        metavar="DATASET",
        help="a PPG dataset folder (s2p2-edge ppg, at the model's input size): verification inputs, "
        "and int8 calibration samples",
    )
    p.add_argument(
        "--calibration-samples",
        type=positive_int,
        default=DEFAULT_CALIBRATION_SAMPLES,
        metavar="N",
        help="int8: calibrate on the dataset's first N samples (default: %(default)s)",
    )
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET, help="ONNX opset, 13..20 (default: %(default)s)")
    p.add_argument("--threads", type=positive_int, help="CPU threads for torch and onnxruntime")
    p.add_argument(
        "--release",
        metavar="PATH.pt",
        help="also write the checkpoint to ship beside the model: fp16 weights and the configuration, "
        "no optimiser state; `s2p2-edge train --init PATH.pt` fine-tunes from it",
    )
    return p


def import_export():
    """The export module, or a one-line MissingDependencyError without torch / onnx."""
    try:
        from s2p2_edge_train import onnx_export
    except ImportError as err:
        raise MissingDependencyError(
            f"export needs the training extra ({err}); install it with: pip install -e '.[train]'"
        ) from None
    return onnx_export


def _progress(message: str) -> None:
    print(f"export: {message}", file=sys.stderr, flush=True)


def run(args) -> int:
    """Export ``args.run_folder`` (``--run``) or ``args.checkpoint``; progress on stderr, one summary line on stdout."""
    if args.precision not in PRECISIONS:
        raise UsageError(f"unknown precision '{args.precision}'; choose from {', '.join(PRECISIONS)}")
    if args.precision == "int8" and not args.calibration:
        raise UsageError(
            "int8 needs calibration data: pass --calibration DATASET (a folder written by "
            "s2p2-edge ppg at the model's input size)"
        )
    if args.run_folder is not None and Path(args.run_folder).is_file():
        raise UsageError(f"--run takes a run folder; {args.run_folder} is a file (pass it with --checkpoint)")
    if args.release and not Path(args.release).parent.is_dir():
        raise UsageError(f"--release: folder {Path(args.release).parent} does not exist")
    onnx_export = import_export()
    source = args.run_folder if args.run_folder is not None else args.checkpoint
    from s2p2_edge_train import seg_export

    segmentation = Path(source).exists() and seg_export.is_segnet_checkpoint(source)
    if segmentation:  # a network of s2p2-edge train-seg
        if args.calibration:
            raise UsageError("--calibration is for E3RS / I3RS; a segmentation network is verified on synthetic frames")
        result = seg_export.export_segnet(
            source, args.out, precision=args.precision, opset=args.opset, threads=args.threads, log=_progress
        )
    else:
        result = onnx_export.export_checkpoint(
            source,
            args.out,
            precision=args.precision,
            calibration=args.calibration,
            calibration_samples=args.calibration_samples,
            opset=args.opset,
            threads=args.threads,
            log=_progress,
        )
    diff = f"max |onnx - torch| {result.max_abs_diff:.3g}"
    if result.precision != "fp32":
        diff += f" (fp32 {result.fp32_max_abs_diff:.3g})"
    print(
        f"wrote {result.path}: {result.kind} {result.precision}, inputs {', '.join(result.inputs)} -> "
        f"{', '.join(result.outputs)}, {result.size_bytes / 1e6:.2f} MB, {diff}, config "
        f"{result.metadata.get('s2p2.config_hash', '')}"
    )
    if args.release:
        save_release: Callable[[str | Path, str | Path], Path]
        if segmentation:
            from s2p2_edge_train.segnet import save_release
        else:
            from s2p2_edge_train.train import save_release

        try:
            path = save_release(source, args.release)
        except ValueError as err:
            raise UsageError(str(err)) from None
        command = "train-seg" if segmentation else "train"
        print(
            f"wrote {path}: fp16 checkpoint, {path.stat().st_size / 1e6:.2f} MB (fine-tune with "
            f"s2p2-edge {command} --init {path})"
        )
    return 0
