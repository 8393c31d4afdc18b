"""Running an exported S2P2 model with onnxruntime: loading and checking it, execution providers, warm-up.

Providers are tried in the configured order of preference, keeping those this onnxruntime
build offers: ``tensorrt`` (FP16, engine and timing caches in ``trt_cache_dir`` under a
folder keyed by the model file's hash, so a changed model never reuses an engine; onnxruntime
itself keys the engines by TensorRT version and GPU, so those rebuild too), ``cuda``, ``cpu``.
Only the CPU provider exists in the PyPI onnxruntime; onnxruntime-gpu on a Jetson offers the
other two, and choosing them is configuration, not code.
"""

from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .model_meta import (
    INPUT_TYPES,
    OUTPUT_TYPES,
    ModelError,
    ModelMeta,
    expected_shape,
    parse_metadata,
    shape_mismatch,
    shape_text,
)
from .weights import model_file

log = logging.getLogger(__name__)

PROVIDERS = {"tensorrt": "TensorrtExecutionProvider", "cuda": "CUDAExecutionProvider", "cpu": "CPUExecutionProvider"}


def parse_providers(text: str) -> tuple[str, ...]:
    """``cpu`` or ``tensorrt,cuda,cpu`` -> a tuple of provider names (in order of preference), or a ValueError
    naming the ones that are not."""
    names = tuple(n.strip().lower() for n in str(text).split(",") if n.strip())
    unknown = [n for n in names if n not in PROVIDERS]
    if not names or unknown:
        raise ValueError(
            f"unknown execution provider(s) '{text}'; choose from {', '.join(PROVIDERS)} "
            "(comma-separated, in order of preference)"
        )
    return names


@dataclass
class EngineConfig:
    providers: tuple[str, ...] = ("tensorrt", "cuda", "cpu")
    threads: int | None = None  # intra-op threads for the CPU provider (None: onnxruntime's default)
    # onnxruntime's intra-op threads spin-wait for the next run by default, holding their cores while this
    # process preprocesses, builds the safety costmap and checks the path on the same cores: off, they sleep
    # (bench on real frames here: end-to-end p50 -17 to -27 %, bare inference about 1 ms slower)
    spin: bool = False
    trt_fp16: bool = True
    trt_cache_dir: Path = field(
        default_factory=lambda: Path(
            os.environ.get("S2P2_TRT_CACHE", Path.home() / ".cache" / "s2p2-edge" / "tensorrt")
        )
    )
    warmup_runs: int = 2
    profile_prefix: str | None = None  # onnxruntime's own per-operator profiler, written on close()

    def __post_init__(self) -> None:
        unknown = [p for p in self.providers if p not in PROVIDERS]
        if unknown:
            raise ModelError(f"unknown execution provider(s) {', '.join(unknown)}; choose from {', '.join(PROVIDERS)}")


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class InferenceEngine:
    """One loaded model. ``run(feeds)`` returns the single output array."""

    def __init__(
        self,
        path: str | Path,
        config: EngineConfig | None = None,
        expected_kind: str | None = None,
        input_size: tuple[int, int] | None = None,
    ) -> None:
        import onnxruntime as ort

        self.path = Path(model_file(path))  # an embedded model's name, or a file
        self.config = config or EngineConfig()
        if not self.path.is_file():
            raise ModelError(f"model {self.path} does not exist")
        self.digest = file_digest(self.path)
        options = ort.SessionOptions()
        if self.config.threads:
            options.intra_op_num_threads = self.config.threads
        if not self.config.spin:
            options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        if self.config.profile_prefix:
            options.enable_profiling = True
            options.profile_file_prefix = self.config.profile_prefix
        providers = self._providers(ort)
        try:
            self.session = ort.InferenceSession(str(self.path), sess_options=options, providers=providers)
        except Exception as err:  # noqa: BLE001 - onnxruntime raises several unrelated types for unreadable files
            reason = " ".join(str(err).split())[:200]
            raise ModelError(f"cannot load model {self.path} (corrupt or truncated?): {reason}") from None
        self.meta: ModelMeta = parse_metadata(self.session.get_modelmeta().custom_metadata_map, str(self.path))
        self._check_graph(expected_kind, input_size)
        self.provider = self.session.get_providers()[0]

    def _providers(self, ort) -> list:
        available = set(ort.get_available_providers())
        chosen: list[str | tuple[str, dict[str, object]]] = []  # a provider, or one with its options
        for name in self.config.providers:
            provider = PROVIDERS[name]
            if provider not in available:
                continue
            if name == "tensorrt":
                cache = self.config.trt_cache_dir / self.digest[:16]
                cache.mkdir(parents=True, exist_ok=True)
                log.warning("building or loading the TensorRT engine in %s; a first build can take minutes", cache)
                chosen.append(
                    (
                        provider,
                        {
                            "trt_fp16_enable": self.config.trt_fp16,
                            "trt_engine_cache_enable": True,
                            "trt_engine_cache_path": str(cache),
                            "trt_timing_cache_enable": True,
                            "trt_timing_cache_path": str(cache),
                        },
                    )
                )
            else:
                chosen.append(provider)
        if not chosen:
            raise ModelError(
                f"none of the providers {', '.join(self.config.providers)} is available in this "
                f"onnxruntime (it offers {', '.join(sorted(available))})"
            )
        return chosen

    def _check_graph(self, expected_kind: str | None, input_size: tuple[int, int] | None) -> None:
        meta, where = self.meta, str(self.path)
        if expected_kind is not None and meta.kind != expected_kind:
            raise ModelError(f"{where} is an {meta.kind} model, but an {expected_kind} model was asked for")
        if input_size is not None and tuple(input_size) != (meta.input_height, meta.input_width):
            raise ModelError(
                f"{where} takes {meta.input_height}x{meta.input_width} images, the configuration "
                f"feeds {input_size[0]}x{input_size[1]}"
            )
        graph_inputs = {i.name: i for i in self.session.get_inputs()}
        if set(graph_inputs) != set(meta.inputs):
            raise ModelError(
                f"{where}: the graph's inputs {sorted(graph_inputs)} differ from its metadata {sorted(meta.inputs)}"
            )
        for name, arg in graph_inputs.items():
            want = expected_shape(meta, name)
            mismatch, _ = shape_mismatch(arg.shape, want)  # symbolic sizes are fine: the runtime feeds these
            if mismatch:
                raise ModelError(
                    f"{where}: input {name} has shape {shape_text(arg.shape)}, expected (batch, "
                    f"{', '.join(map(str, want[1:]))}) for {meta.input_height}x{meta.input_width} "
                    f"images"
                )
            if arg.type not in INPUT_TYPES:
                raise ModelError(f"{where}: input {name} is {arg.type}; the runtime feeds {INPUT_TYPES[0]}")
        outputs = self.session.get_outputs()
        if [o.name for o in outputs] != list(meta.outputs):
            raise ModelError(f"{where}: outputs {[o.name for o in outputs]} differ from {list(meta.outputs)}")
        unresolved = []
        for arg in outputs:
            mismatch, unknown = shape_mismatch(arg.shape, expected_shape(meta, arg.name))
            if mismatch:
                raise ModelError(self._output_problem(arg.name, shape_text(arg.shape)))
            if arg.type not in OUTPUT_TYPES:
                raise ModelError(
                    f"{where}: output {arg.name} is {arg.type}, expected a floating-point tensor "
                    f"({', '.join(OUTPUT_TYPES)})"
                )
            if unknown:
                unresolved.append(arg.name)
        if unresolved:  # sizes the graph leaves open: one run on blank inputs tells
            self._check_output_run(unresolved)

    def _output_problem(self, name: str, shape: str, seen: str = "has") -> str:
        want = expected_shape(self.meta, name)
        return (
            f"{self.path}: output {name} {seen} shape {shape}, but an {self.meta.kind} model must output "
            f"(batch, {', '.join(map(str, want[1:]))}): {self.meta.spec.output_meaning[name]}"
        )

    def _check_output_run(self, names: list[str]) -> None:
        """Run once on blank inputs and check the named outputs' actual shapes (batch 1)."""
        try:
            values = self.session.run(names, self.zero_inputs())
        except Exception as err:  # noqa: BLE001 - onnxruntime raises several unrelated types when a graph cannot run
            reason = " ".join(str(err).split())[:200]
            raise ModelError(f"cannot run model {self.path} on blank inputs: {reason}") from None
        for name, value in zip(names, values):
            want = (1, *expected_shape(self.meta, name)[1:])
            if tuple(value.shape) != want:
                raise ModelError(self._output_problem(name, shape_text(value.shape), seen="gave (on a test run)"))

    def run(self, feeds: dict[str, np.ndarray]) -> np.ndarray:
        return self.session.run([self.meta.output], {k: feeds[k] for k in self.meta.inputs})[0]

    def zero_inputs(self) -> dict[str, np.ndarray]:
        """Inputs of the right shapes, for warm-up and bare-inference benchmarks."""
        sizes = {"B": 1, "H": self.meta.input_height, "W": self.meta.input_width}
        return {
            name: np.zeros([sizes.get(d, d) for d in self.meta.spec.inputs[name]], dtype=np.float32)
            for name in self.meta.inputs
        }

    def warmup(self) -> None:
        feeds = self.zero_inputs()
        for _ in range(self.config.warmup_runs):
            self.run(feeds)

    def close(self) -> str | None:
        """End the session; returns the onnxruntime profile file when profiling was on."""
        if self.config.profile_prefix:
            return self.session.end_profiling()
        return None
