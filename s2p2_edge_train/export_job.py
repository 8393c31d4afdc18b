"""``s2p2-edge export``'s job: an :class:`~s2p2_edge.export_options.ExportRequest` carried out, a trained E3RS /
I3RS checkpoint or a segmentation network of ``train-seg`` to ONNX, and with ``release`` the checkpoint to ship
beside it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from s2p2_edge.errors import UsageError
from s2p2_edge.export_options import ExportRequest

from . import seg_export
from .onnx_export import ExportResult, export_checkpoint


@dataclass
class ExportDone:
    """What an export wrote: the model (``result``), whether it is a segmentation network, and the release
    checkpoint (None without one)."""

    result: ExportResult
    segmentation: bool
    release: Path | None = None


def run_export(request: ExportRequest, log: Callable[[str], None] | None = None) -> ExportDone:
    """Export ``request.source``: a segmentation network (verified on synthetic frames) or a planner (verified
    on ``request.calibration``'s samples); then, with ``request.release``, its release checkpoint."""
    segmentation = Path(request.source).exists() and seg_export.is_segnet_checkpoint(request.source)
    if segmentation:
        if request.calibration:
            raise UsageError("--calibration is for E3RS / I3RS; a segmentation network is verified on synthetic frames")
        result = seg_export.export_segnet(
            request.source,
            request.out,
            precision=request.precision,
            opset=request.opset,
            threads=request.threads,
            log=log,
        )
    else:
        result = export_checkpoint(
            request.source,
            request.out,
            precision=request.precision,
            calibration=request.calibration,
            calibration_samples=request.calibration_samples,
            opset=request.opset,
            threads=request.threads,
            log=log,
        )
    done = ExportDone(result, segmentation)
    if request.release:
        save_release: Callable[[str | Path, str | Path], Path]
        if segmentation:
            from .segnet import save_release
        else:
            from .train import save_release
        try:
            done.release = save_release(request.source, request.release)
        except ValueError as err:
            raise UsageError(str(err)) from None
    return done
