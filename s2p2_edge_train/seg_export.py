"""Export a trained segmentation network (``s2p2-edge train-seg``) to an ONNX ``segnet`` model.

The same contract as the planners' exporter (:mod:`s2p2_edge_train.onnx_export`): the names and metadata of
:mod:`s2p2_edge.model_meta` (kind ``segnet``, inputs ``rgb`` and ``depth``, output ``seg_logits``, the
classes, the preprocessing constants, the configuration's hash, version and commit), ``onnx.checker``,
and onnxruntime against PyTorch on frames of the synthetic world, batches 1 and 2; nothing is written
unless every check passes. fp16 halves the file; int8 is not offered for it (the network is 1.2 MB).
"""

from __future__ import annotations

import hashlib
import json
import math
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np
import onnx
import torch

from s2p2_edge_train import segnet
from s2p2_edge import __version__, model_meta
from s2p2_edge.errors import UsageError
from s2p2_edge.ppg.learned_segmentation import DEFAULT_THRESHOLD, net_inputs

from . import quantize
from .onnx_export import (
    DEFAULT_OPSET,
    DEFAULT_TOLERANCE,
    ExportError,
    ExportResult,
    check_target,
    compare,
    git_commit,
    session,
    write_model,
)

PRECISIONS = ("fp32", "fp16")


def is_segnet_checkpoint(source: str | Path) -> bool:
    """Whether ``source`` (a run folder or .pt) holds a segmentation network (not E3RS / I3RS)."""
    path = Path(source)
    if path.is_dir():
        return (path / "config.json").is_file() and "channels" in json.loads((path / "config.json").read_text()).get(
            "model", {}
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception:  # noqa: BLE001 - not a checkpoint at all: the planners' exporter says why
        return False
    return isinstance(state, dict) and "channels" in (state.get("config") or {}).get("model", {})


def example_batches(height: int, width: int) -> list[dict[str, np.ndarray]]:
    """Inputs of batch 1 and 2 from frames of the synthetic world (what the network sees)."""
    from s2p2_edge.sources import make_source, read_frames

    with make_source("synthetic:7") as source:
        frames = list(read_frames(source, 3))
    feeds = [net_inputs(f.image, f.depth, height, width) for f in frames]
    return [feeds[0], {k: np.concatenate([feeds[1][k], feeds[2][k]]) for k in feeds[0]}]


def _digest(cfg: segnet.SegTrainConfig) -> str:
    return hashlib.sha256(json.dumps(cfg.to_dict(), sort_keys=True).encode()).hexdigest()[:12]


def export_segnet(
    source: str | Path,
    out: str | Path,
    *,
    precision: str = "fp32",
    opset: int = DEFAULT_OPSET,
    tolerance: float = DEFAULT_TOLERANCE,
    threads: int | None = None,
    threshold: float = DEFAULT_THRESHOLD,
    log: Callable[[str], None] | None = None,
) -> ExportResult:
    say = log or (lambda _message: None)
    if precision not in PRECISIONS:
        raise UsageError(f"a segmentation network exports at {' or '.join(PRECISIONS)}, not {precision}")
    out = check_target(opset, out, threads)
    try:
        model, cfg, _ = segnet.load(source)
    except ValueError as err:
        raise UsageError(str(err)) from None
    m = cfg.model
    say(
        f"loaded {source}: segnet channels {list(m.channels)}, {m.input_height}x{m.input_width}, "
        f"{cfg.labels} labels from {cfg.source}"
    )
    batches = example_batches(m.input_height, m.input_width)
    names = list(model.input_names)
    outputs = list(model_meta.model_kind("segnet").outputs)

    with tempfile.TemporaryDirectory(prefix="s2p2-export-") as tmp:
        fp32 = Path(tmp) / "fp32.onnx"
        say(f"tracing to ONNX (opset {opset}, inputs {', '.join(names)})")
        torch.onnx.export(
            model,
            tuple(torch.from_numpy(batches[0][n]) for n in names),
            str(fp32),
            input_names=names,
            output_names=outputs,
            opset_version=opset,
            do_constant_folding=True,
            dynamo=False,
            dynamic_axes={n: {0: "B"} for n in names + outputs},
        )
        onnx.checker.check_model(str(fp32))
        fp32_diff, scale = compare(session(fp32, threads), model, batches)
        bound = tolerance * max(1.0, scale)
        say(
            f"onnx.checker passed; fp32 onnxruntime vs PyTorch on synthetic frames (batches 1+2): max |diff| "
            f"{fp32_diff:.3g} (bound {bound:.3g})"
        )
        if not fp32_diff <= bound:
            raise ExportError(
                f"the exported graph differs from PyTorch by {fp32_diff:.3g} (bound {bound:.3g}); nothing written"
            )
        final_path, diff = fp32, fp32_diff
        if precision == "fp16":
            final_path = Path(tmp) / "fp16.onnx"
            onnx.save(quantize.to_fp16(onnx.load(str(fp32))), str(final_path))
            onnx.checker.check_model(str(final_path))
            diff, _ = compare(session(final_path, threads), model, batches)
            if not math.isfinite(diff):
                raise ExportError("the fp16 graph gives non-finite outputs; nothing written")
            say(f"fp16 onnxruntime vs PyTorch: max |diff| {diff:.3g} (fp32 was {fp32_diff:.3g})")
        props = model_meta.build_metadata(
            "segnet",
            names,
            outputs,
            m.input_height,
            m.input_width,
            precision=precision,
            model_config=m.to_dict(),
            config_hash=_digest(cfg),
            package_version=__version__,
            git_commit=git_commit(),
        )
        props[model_meta.PREFIX + "obstacle_threshold"] = repr(float(threshold))
        props[model_meta.PREFIX + "labels"] = cfg.labels
        write_model(final_path, props, f"S2P2 RGB-D segmentation network exported by s2p2-edge {__version__}", out)
    return ExportResult(
        path=out,
        kind="segnet",
        precision=precision,
        inputs=tuple(names),
        outputs=tuple(outputs),
        size_bytes=out.stat().st_size,
        max_abs_diff=diff,
        reference_max_abs=scale,
        fp32_max_abs_diff=fp32_diff,
        bound=bound,
        verified_on="synthetic frames",
        metadata=props,
    )
