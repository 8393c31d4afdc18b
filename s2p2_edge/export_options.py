"""export's options, one typed table (:mod:`s2p2_edge.options`), and the request they make
(:class:`ExportRequest`): what ``s2p2-edge export`` offers on its command line and what a TOML file (``export
--config FILE``) may set. Checked here, without torch, so that a mistake is one line before anything loads;
:func:`s2p2_edge_train.export_job.run_export` carries the request out."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from .errors import UsageError
from .model_meta import PRECISIONS
from .options import Option, Options, integer, positive_int

DEFAULT_OPSET = 17
DEFAULT_CALIBRATION_SAMPLES = 64

EXPORT_OPTIONS = Options(
    [
        Option(
            "run",
            "a run folder written by s2p2-edge train (its best.pt, else last.pt); or --checkpoint",
            dest="run_folder",  # not 'run': the CLI sets args.run to the command
            metavar="RUN",
        ),
        Option("checkpoint", "a checkpoint .pt file written by s2p2-edge train; or --run"),
        Option("out", "the .onnx file to write", required=True),
        Option(
            "precision",
            "weights and arithmetic of the graph (default: %(default)s); fp16 and int8 are made from the verified "
            "fp32 graph; int8 needs --calibration",
            default="fp32",
            choices=PRECISIONS,
        ),
        Option(
            "calibration",
            "a PPG dataset folder (s2p2-edge ppg, at the model's input size): verification inputs, and int8 "
            "calibration samples",
            metavar="DATASET",
        ),
        Option(
            "calibration-samples",
            "int8: calibrate on the dataset's first N samples (default: %(default)s)",
            positive_int,
            DEFAULT_CALIBRATION_SAMPLES,
            metavar="N",
        ),
        Option("opset", "ONNX opset, 13..20 (default: %(default)s)", integer, DEFAULT_OPSET),
        Option("threads", "CPU threads for torch and onnxruntime", positive_int),
        Option(
            "release",
            "also write the checkpoint to ship beside the model: fp16 weights and the configuration, no optimiser "
            "state; `s2p2-edge train --init PATH.pt` fine-tunes from it",
            metavar="PATH.pt",
        ),
    ]
)


@dataclass(frozen=True)
class ExportRequest:
    """One export: ``source`` (a run folder or a checkpoint) to ``out``, with the table's settings."""

    source: str
    out: str
    precision: str = "fp32"
    calibration: str | None = None
    calibration_samples: int = DEFAULT_CALIBRATION_SAMPLES
    opset: int = DEFAULT_OPSET
    threads: int | None = None
    release: str | None = None


def export_request(values: Mapping[str, Any]) -> ExportRequest:
    """The :class:`ExportRequest` of :data:`EXPORT_OPTIONS`' values; a one-line UsageError for what export
    refuses (both or neither of --run and --checkpoint, int8 without calibration data, a file given as a run
    folder, a release into a folder that does not exist)."""
    run_folder, checkpoint = values.get("run_folder"), values.get("checkpoint")
    if (run_folder is None) == (checkpoint is None):
        raise UsageError("give one of --run RUN (a run folder) and --checkpoint FILE.pt")
    if values["precision"] == "int8" and not values.get("calibration"):
        raise UsageError(
            "int8 needs calibration data: pass --calibration DATASET (a folder written by s2p2-edge ppg at the "
            "model's input size)"
        )
    if run_folder is not None and Path(run_folder).is_file():
        raise UsageError(f"--run takes a run folder; {run_folder} is a file (pass it with --checkpoint)")
    release = values.get("release")
    if release and not Path(release).parent.is_dir():
        raise UsageError(f"--release: folder {Path(release).parent} does not exist")
    return ExportRequest(
        source=str(run_folder if run_folder is not None else checkpoint),
        out=values["out"],
        precision=values["precision"],
        calibration=values.get("calibration"),
        calibration_samples=values["calibration_samples"],
        opset=values["opset"],
        threads=values.get("threads"),
        release=release,
    )
