"""Export a trained E3RS / I3RS checkpoint to an ONNX model the runtime can load.

The graph is traced with PyTorch's TorchScript-based exporter (``torch.onnx.export(...,
dynamo=False)``). That exporter is deprecated since PyTorch 2.9 (it warns so on every call;
the warning is silenced here) but works in this torch and turns the I3RS ``LSTMCell`` loop,
which tracing unrolls, into plain Gemm / Sigmoid / Tanh nodes that any ONNX runtime runs.

Contract (``s2p2_edge.model_meta``): input and output names per kind, a dynamic batch axis
``B`` on every input and output, and the ``s2p2.*`` metadata (kind, inputs, input size,
channel order and normalisation, nodes, frames, precision, model configuration, training
configuration hash, package version, git commit). A single-modality I3RS ('rgb' or
'depth') has only the inputs it uses; the metadata ``inputs`` list is read back from the
graph, so it always names exactly the graph's inputs.

Every export is checked: ``onnx.checker.check_model`` on the result, and onnxruntime (CPU)
against PyTorch on inputs of batch 1 and 2, taken from a PPG dataset when one is given,
else deterministic random inputs shaped like real ones (:func:`synthetic_batch`). An fp32
graph must agree within ``tolerance * max(1, max |PyTorch output|)`` (``tolerance`` = 1e-4):
1e-4 absolute for outputs of order one (I3RS nodes in metres), relative to the output's
peak for large outputs such as an untrained E3RS's logits (O(100)), where float32 rounding
alone exceeds 1e-4. fp16 / int8 variants report their measured difference instead.
"""

from __future__ import annotations

import math
import os
import pickle
import subprocess
import tempfile
import time
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence, cast

import numpy as np
import onnx
import onnxruntime as ort
import torch
from torch import nn

from s2p2_edge_train.config import ModelConfig
from s2p2_edge_train.data import PPGDataset
from s2p2_edge_train.train import TrainConfig, load_checkpoint
from s2p2_edge import __version__, model_meta, preprocess
from s2p2_edge.errors import S2P2Error, UsageError
from s2p2_edge.export_options import DEFAULT_CALIBRATION_SAMPLES, DEFAULT_OPSET

from . import quantize
from .kinds import TRAIN_KINDS, train_kind

#: Opsets accepted: per-channel QDQ needs 13; 20 is the TorchScript exporter's newest.
OPSETS = range(13, 21)
DEFAULT_TOLERANCE = 1e-4
REPO = Path(__file__).resolve().parents[1]
BATCH_AXIS = "B"


class ExportError(S2P2Error):
    """The exported graph failed a check (parity with PyTorch, non-finite outputs, nothing quantised)."""


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_checkpoint` wrote and measured."""

    path: Path
    kind: str
    precision: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    size_bytes: int
    max_abs_diff: float  # onnxruntime vs PyTorch (fp32), over the verification batches
    reference_max_abs: float  # max |PyTorch output| over the same batches
    fp32_max_abs_diff: float  # the fp32 graph's difference (equal to max_abs_diff for fp32)
    bound: float  # the fp32 parity bound that was applied
    verified_on: str  # 'dataset DIR' or 'synthetic inputs'
    metadata: dict = field(default_factory=dict)
    qdq_nodes: int = 0


# --- inputs ---------------------------------------------------------------------------------------------------


def graph_inputs(config: ModelConfig) -> list[str]:
    """The graph's input names for ``config``, in the order of its kind's inputs (``model_meta.MODEL_KINDS``)."""
    return train_kind(config.kind).graph_inputs(config)


class GraphModule(nn.Module):
    """``model`` with exactly the graph's inputs as positional arguments (what gets traced)."""

    def __init__(self, model: nn.Module, kind: str, input_names: Sequence[str]) -> None:
        super().__init__()
        self.model, self.kind, self.input_names = model, kind, tuple(input_names)

    def forward(self, *tensors: torch.Tensor) -> torch.Tensor:
        return train_kind(self.kind).forward(self.model, dict(zip(self.input_names, tensors)))


def torch_output(model: nn.Module, inputs: dict) -> np.ndarray:
    """PyTorch's output for one batch; ``model`` is a network of a trainable kind (its class names its
    ``kind``: its TrainKind's forward calls it), or a module that names its positional inputs in
    ``input_names`` (a :class:`GraphModule`, the segmentation network)."""
    x = {k: torch.as_tensor(_array(v)) for k, v in inputs.items()}
    kind = getattr(model, "kind", None)
    with torch.no_grad():
        if getattr(model, "input_names", None) is not None:
            out = model(*(x[n] for n in cast("Sequence[str]", model.input_names)))
        elif isinstance(kind, str) and TRAIN_KINDS.get(kind) is not None:
            out = train_kind(kind).forward(model, x)
        else:
            raise TypeError(
                f"expected a network of a trainable kind ({', '.join(TRAIN_KINDS.names())}) or a module "
                f"with input_names, got {type(model).__name__}"
            )
    return out.detach().cpu().numpy()


def synthetic_batch(height: int, width: int, batch: int = 1, seed: int = 0) -> dict[str, np.ndarray]:
    """Deterministic random inputs shaped and scaled like real ones (every input name, float32).

    rgb: a noisy vertical gradient in [0, 1] normalised with ``preprocess.RGB_MEAN/STD``;
    depth: a ground-plane-like ramp in [0, 1] (far at the top) with 5% holes (0); geometry: that depth, heights
    of 0 with a fifth of the pixels up to 0.6 m, and the validity; goal_mask:
    a filled disk in the lower half; goal: (x, y, theta) 2-8 m ahead, within 2 m to the side.
    """
    g = torch.Generator().manual_seed(seed)
    rows = torch.linspace(0.0, 1.0, height).view(1, 1, height, 1)
    image = (0.5 * rows + 0.5 * torch.rand(batch, 3, height, width, generator=g)).clamp(0.0, 1.0)
    mean = torch.tensor(preprocess.RGB_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(preprocess.RGB_STD).view(1, 3, 1, 1)
    depth = (0.05 + 0.6 * (1.0 - rows) + 0.05 * torch.rand(batch, 1, height, width, generator=g)).clamp(0.0, 1.0)
    depth = depth * (torch.rand(batch, 1, height, width, generator=g) > 0.05)
    ys, xs = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    centre_y = height * (0.5 + 0.25 * torch.rand(batch, generator=g))
    centre_x = width * (0.25 + 0.5 * torch.rand(batch, generator=g))
    radius = max(2.0, height / 16)
    mask = ((ys[None] - centre_y.view(-1, 1, 1)) ** 2 + (xs[None] - centre_x.view(-1, 1, 1)) ** 2) <= radius**2
    u = torch.rand(batch, 3, generator=g)
    goal = torch.stack([2.0 + 6.0 * u[:, 0], 4.0 * u[:, 1] - 2.0, u[:, 2] - 0.5], dim=1)
    valid = (depth > 0).float()
    raised = torch.rand(batch, 1, height, width, generator=g) > 0.8
    rise = valid * raised * 0.6 * torch.rand(batch, 1, height, width, generator=g)
    return {
        "rgb": ((image - mean) / std).numpy(),
        "depth": depth.numpy(),
        "geometry": torch.cat([depth, rise, valid], dim=1).numpy(),
        "goal_mask": mask[:, None].float().numpy(),
        "goal": goal.numpy(),
    }


def dataset_batches(dataset: quantize.Samples, sizes: Sequence[int] = (1, 2)) -> list[dict[str, np.ndarray]]:
    """Consecutive samples of ``dataset`` stacked into batches of ``sizes`` (as far as it reaches)."""
    names = ("rgb", "depth", "geometry", "goal_mask", "goal")
    batches, start = [], 0
    for size in sizes:
        items = [dataset[i] for i in range(start, min(start + size, len(dataset)))]
        if not items:
            break
        batches.append({n: np.stack([_array(item[n]) for item in items]) for n in names})
        start += len(items)
    return batches


def open_dataset(root: str | Path, config: ModelConfig, max_samples: int | None = None) -> PPGDataset:
    """A PPG dataset for verification / calibration, checked against the model's input size."""
    root = Path(root)
    if not (root / "manifest.json").is_file():
        raise UsageError(f"{root} is not a PPG dataset (no manifest.json); make one with s2p2-edge ppg")
    data = PPGDataset(root, "all", planned_only=False, max_samples=max_samples)
    if len(data) == 0:
        raise UsageError(f"{root} holds no samples")
    size = tuple(data[0]["rgb"].shape[-2:])
    if size != (config.input_height, config.input_width):
        raise UsageError(
            f"{root} has {size[0]}x{size[1]} inputs but the model takes {config.input_height}x{config.input_width}"
        )
    return data


def _array(value) -> np.ndarray:
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.ascontiguousarray(value, dtype=np.float32)


# --- checkpoints and provenance --------------------------------------------------------------------------------


def load_model(source: str | Path) -> tuple[nn.Module, TrainConfig, Path]:
    """(model in eval mode, its TrainConfig, the .pt file) from a run folder or a checkpoint file.

    Raises UsageError with a one-line reason for a missing path, a folder without
    best.pt / last.pt, or a file that is not an s2p2-edge training checkpoint.
    """
    path = Path(source)
    if not path.exists():
        raise UsageError(f"{path} does not exist")
    if path.is_dir():
        found = [path / n for n in ("best.pt", "last.pt") if (path / n).is_file()]
        if not found:
            raise UsageError(f"{path} is not a run folder (no best.pt or last.pt); train one with s2p2-edge train")
        path = found[0]
    try:
        model, cfg, _ = load_checkpoint(path)
    except KeyError as err:
        raise UsageError(f"{path} is not an s2p2-edge checkpoint (it has no {err} entry)") from None
    except (
        pickle.UnpicklingError,
        zipfile.BadZipFile,
        OSError,
        EOFError,
        RuntimeError,
        TypeError,
        ValueError,
        AttributeError,
        IndexError,
        ImportError,
    ) as err:
        reason = (str(err).strip().splitlines() or [""])[0][:160]
        raise UsageError(f"{path} is not an s2p2-edge checkpoint ({type(err).__name__}: {reason})") from None
    return model.eval(), cfg, path


def git_commit(repo: Path = REPO) -> str:
    """``git rev-parse HEAD`` of the exporting checkout, or 'unknown' (no git, not a checkout)."""
    try:
        done = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    commit = done.stdout.strip()
    return commit if done.returncode == 0 and commit else "unknown"


def metadata_for(cfg: TrainConfig, inputs: Sequence[str], precision: str, commit: str) -> dict[str, str]:
    """The ``s2p2.*`` metadata_props for a model trained with ``cfg``."""
    m = cfg.model
    return model_meta.build_metadata(
        m.kind,
        list(inputs),
        list(model_meta.model_kind(m.kind).outputs),
        m.input_height,
        m.input_width,
        precision=precision,
        model_config=m.to_dict(),
        config_hash=cfg.digest(),
        package_version=__version__,
        git_commit=commit,
        nodes=m.nodes,
    )


def set_metadata(model: onnx.ModelProto, props: dict[str, str]) -> None:
    """Replace ``model``'s s2p2.* metadata_props with ``props`` (other entries are kept)."""
    kept = [(p.key, p.value) for p in model.metadata_props if not p.key.startswith(model_meta.PREFIX)]
    del model.metadata_props[:]
    for key, value in kept + sorted(props.items()):
        model.metadata_props.add(key=key, value=value)


def check_target(opset: int, out: str | Path, threads: int | None) -> Path:
    """The checks every export makes before it loads anything: a supported opset, ``out`` a file path (returned
    as a Path); and torch's CPU threads set."""
    if opset not in OPSETS:
        raise UsageError(f"opset {opset} is not supported; use {OPSETS.start}..{OPSETS.stop - 1}")
    out = Path(out)
    if out.is_dir():
        raise UsageError(f"{out} is a folder; --out names the .onnx file to write")
    if threads:
        torch.set_num_threads(threads)
    return out


def write_model(graph: Path, props: dict[str, str], doc: str, out: Path) -> None:
    """The verified ``graph`` with the metadata ``props`` (checked by the runtime's own parser) and ``doc`` as
    ``out``: written beside it, checked by onnx.checker, then moved into place (never a half-written model)."""
    final = onnx.load(str(graph))
    set_metadata(final, props)
    final.doc_string = doc
    model_meta.parse_metadata({p.key: p.value for p in final.metadata_props}, str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".tmp")
    try:
        onnx.save(final, str(partial))
        onnx.checker.check_model(str(partial))
        os.replace(partial, out)
    finally:
        partial.unlink(missing_ok=True)


def read_metadata(path: str | Path) -> dict[str, str]:
    """An ONNX file's metadata_props as a dict."""
    return {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}


# --- tracing, sessions, parity -----------------------------------------------------------------------------------


def trace_to_onnx(module: GraphModule, example: dict, path: Path, opset: int = DEFAULT_OPSET) -> None:
    """Trace ``module`` on ``example`` into an fp32 ONNX file (TorchScript exporter, dynamic batch)."""
    outputs = list(model_meta.model_kind(module.kind).outputs)
    names = list(module.input_names)
    args = tuple(torch.from_numpy(example[n]) for n in names)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*legacy TorchScript-based ONNX export")
        warnings.filterwarnings("ignore", message=r"The feature will be removed")
        torch.onnx.export(
            module,
            args,
            str(path),
            input_names=names,
            output_names=outputs,
            opset_version=opset,
            dynamic_axes={n: {0: BATCH_AXIS} for n in names + outputs},
            do_constant_folding=True,
            dynamo=False,
        )


def session(path: str | Path, threads: int | None = None) -> ort.InferenceSession:
    """An onnxruntime CPU session (``threads`` intra-op threads; None = onnxruntime's default)."""
    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def compare(sess: ort.InferenceSession, model: nn.Module, batches: Sequence[dict]) -> tuple[float, float]:
    """(max |onnxruntime - PyTorch|, max |PyTorch|) over ``batches`` (NaN/inf give an infinite difference)."""
    names = [i.name for i in sess.get_inputs()]
    diff, scale = 0.0, 0.0
    for batch in batches:
        ref = torch_output(model, batch)
        got = sess.run(None, {n: _array(batch[n]) for n in names})[0]
        if got.shape != ref.shape:
            raise ExportError(f"onnxruntime output has shape {got.shape}, PyTorch {ref.shape}")
        delta = np.abs(got.astype(np.float64) - ref.astype(np.float64))
        diff = max(diff, float(delta.max()) if np.isfinite(delta).all() else math.inf)
        scale = max(scale, float(np.abs(ref).max()))
    return diff, scale


def report(
    onnx_path: str | Path,
    torch_model: nn.Module,
    inputs: dict | Sequence[dict],
    runs: int = 20,
    warmup: int = 2,
    threads: int | None = None,
) -> dict:
    """File size, onnxruntime CPU latency and parity of an exported model (for benchmarks).

    ``torch_model`` is the PyTorch model (E3RS, I3RS or :class:`GraphModule`); ``inputs`` one
    batch (dict name -> array or tensor, may hold more names than the graph takes) or a list
    of them. Latency is the median of ``runs`` timed runs of the first batch after ``warmup``.
    """
    batches = [inputs] if isinstance(inputs, dict) else list(inputs)
    sess = session(onnx_path, threads)
    diff, scale = compare(sess, torch_model, batches)
    names = [i.name for i in sess.get_inputs()]
    feed = {n: _array(batches[0][n]) for n in names}
    for _ in range(warmup):
        sess.run(None, feed)
    times = []
    for _ in range(max(1, runs)):
        t0 = time.perf_counter()
        sess.run(None, feed)
        times.append(time.perf_counter() - t0)
    props = read_metadata(onnx_path)
    size = os.path.getsize(onnx_path)
    return {
        "path": str(onnx_path),
        "precision": props.get(model_meta.PREFIX + "precision", "unknown"),
        "size_bytes": size,
        "size_mb": size / 1e6,
        "latency_ms": 1e3 * float(np.median(times)),
        "runs": len(times),
        "batch": int(feed[names[0]].shape[0]),
        "threads": threads,
        "provider": "CPUExecutionProvider",
        "max_abs_diff": diff,
        "reference_max_abs": scale,
    }


# --- the export ------------------------------------------------------------------------------------------------


def export_checkpoint(
    source: str | Path,
    out: str | Path,
    *,
    precision: str = "fp32",
    calibration: str | Path | None = None,
    calibration_samples: int = DEFAULT_CALIBRATION_SAMPLES,
    opset: int = DEFAULT_OPSET,
    tolerance: float = DEFAULT_TOLERANCE,
    threads: int | None = None,
    log: Callable[[str], None] | None = None,
) -> ExportResult:
    """Export the checkpoint at ``source`` (run folder or .pt) to ``out`` at ``precision``.

    ``calibration`` (a PPG dataset folder) supplies the verification inputs and, for int8,
    the first ``calibration_samples`` samples to calibrate on; int8 requires it. fp16 and
    int8 are made from the verified fp32 graph (:mod:`s2p2_edge_train.quantize`). Nothing is written
    to ``out`` unless every check passes. Raises UsageError for user mistakes and
    ExportError when the exported graph fails a check.
    """
    say = log or (lambda _message: None)
    if precision not in model_meta.PRECISIONS:
        raise UsageError(f"unknown precision '{precision}'; choose from {', '.join(model_meta.PRECISIONS)}")
    if precision == "int8" and calibration is None:
        raise UsageError(
            "int8 needs calibration data: pass --calibration DATASET (a folder written by "
            "s2p2-edge ppg at the model's input size)"
        )
    if calibration_samples < 1:
        raise UsageError(f"calibration samples must be a positive number, got {calibration_samples}")
    out = check_target(opset, out, threads)

    model, cfg, ckpt = load_model(source)
    m = cfg.model
    say(
        f"loaded {ckpt}: {m.kind}"
        + (f" {m.modality} {m.head}" if "modality" in train_kind(m.kind).supports else "")
        + f", ResNet-{m.depth} width {m.width}, {m.input_height}x{m.input_width}, config {cfg.digest()}"
    )
    data = open_dataset(calibration, m, max_samples=calibration_samples) if calibration is not None else None
    batches = (
        dataset_batches(data)
        if data is not None
        else [
            synthetic_batch(m.input_height, m.input_width, 1, seed=0),
            synthetic_batch(m.input_height, m.input_width, 2, seed=1),
        ]
    )
    verified_on = f"dataset {calibration}" if data is not None else "synthetic inputs"
    module = GraphModule(model, m.kind, graph_inputs(m)).eval()

    with tempfile.TemporaryDirectory(prefix="s2p2-export-") as tmp:
        fp32 = Path(tmp) / "fp32.onnx"
        say(f"tracing to ONNX (opset {opset}, TorchScript exporter, inputs {', '.join(module.input_names)})")
        trace_to_onnx(module, batches[0], fp32, opset)
        onnx.checker.check_model(str(fp32))
        traced = onnx.load(str(fp32))
        inputs = tuple(i.name for i in traced.graph.input)
        if not inputs or any(n not in module.input_names for n in inputs):
            raise ExportError(
                f"the traced graph has inputs {list(inputs)}, expected a subset of {list(module.input_names)}"
            )
        fp32_diff, scale = compare(session(fp32, threads), module, batches)
        bound = tolerance * max(1.0, scale)
        sizes = "+".join(str(len(b["goal"])) for b in batches)
        say(
            f"onnx.checker passed; fp32 onnxruntime vs PyTorch on batches {sizes} ({verified_on}): "
            f"max |diff| {fp32_diff:.3g} (bound {bound:.3g}, max |output| {scale:.3g})"
        )
        if not fp32_diff <= bound:
            raise ExportError(
                f"the exported graph differs from PyTorch by {fp32_diff:.3g} (bound {bound:.3g} = "
                f"{tolerance:g} x max(1, max |output| {scale:.3g})); nothing written"
            )

        diff, qdq = fp32_diff, 0
        final_path = fp32
        if precision == "fp16":
            say("converting to fp16 (weights and arithmetic; float32 inputs and outputs)")
            final_path = Path(tmp) / "fp16.onnx"
            onnx.save(quantize.to_fp16(traced), str(final_path))
        elif precision == "int8":
            assert data is not None  # int8 requires calibration data (checked above)
            reader = quantize.SampleReader(data, inputs, calibration_samples)
            say(f"quantising to int8 (static, QDQ, per-channel weights; calibrating on {len(reader)} samples)")
            final_path = Path(tmp) / "int8.onnx"
            counts = quantize.quantize_int8(fp32, final_path, reader)
            qdq = sum(counts.values())
            if not all(counts.values()):
                raise ExportError(f"int8 quantisation produced no QDQ nodes ({counts}); nothing written")
        if precision != "fp32":
            onnx.checker.check_model(str(final_path))
            diff, _ = compare(session(final_path, threads), module, batches)
            if not math.isfinite(diff):
                raise ExportError(f"the {precision} graph gives non-finite outputs; nothing written")
            say(
                f"{precision} onnxruntime vs PyTorch: max |diff| {diff:.3g} (max |output| {scale:.3g}; "
                f"fp32 was {fp32_diff:.3g})" + (f", {qdq} QDQ nodes" if qdq else "")
            )

        props = metadata_for(cfg, inputs, precision, git_commit())
        write_model(
            final_path,
            props,
            f"S2P2 {m.kind.upper()} exported by s2p2-edge {__version__} from {ckpt.name} (config {cfg.digest()})",
            out,
        )
    return ExportResult(
        path=out,
        kind=m.kind,
        precision=precision,
        inputs=inputs,
        outputs=tuple(model_meta.model_kind(m.kind).outputs),
        size_bytes=out.stat().st_size,
        max_abs_diff=diff,
        reference_max_abs=scale,
        fp32_max_abs_diff=fp32_diff,
        bound=bound,
        verified_on=verified_on,
        metadata=props,
        qdq_nodes=qdq,
    )
