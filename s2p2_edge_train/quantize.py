"""Smaller variants of a verified fp32 ONNX graph: float16 and int8 (static, QDQ).

Both start from the fp32 graph that :mod:`s2p2_edge_train.onnx_export` traced and checked against
PyTorch; neither re-traces the model.

* :func:`to_fp16` converts weights and arithmetic to float16 with onnxruntime's float16 tool
  (``onnxruntime.transformers.float16.convert_float_to_float16``, ``keep_io_types=True``):
  the graph's inputs and outputs stay float32 (Cast nodes at the boundary), so the runtime
  feeds the same tensors to every precision.
* :func:`quantize_int8` runs ``onnxruntime.quantization.shape_inference.quant_pre_process``
  (shape inference and graph clean-up) and then ``quantize_static`` in QDQ format, int8
  activations and per-channel int8 weights, MinMax calibration on dataset samples read
  through :class:`SampleReader`.
"""

from __future__ import annotations

import tempfile
from collections import Counter
from pathlib import Path
from typing import Protocol, Sequence

import numpy as np
import onnx
from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process

#: Node types that make up the QDQ format.
QDQ_OPS = ("QuantizeLinear", "DequantizeLinear")


class Samples(Protocol):
    """Dict samples by index, with a length: a list of dicts, a ``s2p2_edge_train.data.PPGDataset``."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> dict: ...


class SampleReader(CalibrationDataReader):
    """Calibration batches (batch 1) for ``quantize_static`` from a dataset of dict samples.

    ``samples`` is any sequence of dicts holding the graph's inputs as tensors or arrays
    without the batch axis (a ``s2p2_edge_train.data.PPGDataset`` gives exactly that); only
    ``input_names`` are passed on, as float32 arrays with a leading batch axis of 1.
    """

    def __init__(self, samples: Samples, input_names: Sequence[str], max_samples: int) -> None:
        self.samples, self.input_names = samples, tuple(input_names)
        self.count = min(len(samples), int(max_samples))
        self._next = 0

    def __len__(self) -> int:
        return self.count

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self._next >= self.count:
            return None
        item = self.samples[self._next]
        self._next += 1
        return {name: _array(item[name])[None] for name in self.input_names}

    def rewind(self) -> None:
        self._next = 0


def _array(value) -> np.ndarray:
    """A tensor or array as a contiguous float32 numpy array."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.ascontiguousarray(value, dtype=np.float32)


def to_fp16(model: onnx.ModelProto) -> onnx.ModelProto:
    """A float16 copy of ``model`` with float32 inputs and outputs (``model`` is left unchanged).

    The converter appends its boundary Cast nodes at the end of the node list, which
    ``onnx.checker`` rejects (nodes must be topologically sorted), so the result is sorted
    again with onnxruntime's ``OnnxModel.topological_sort``.
    """
    from onnxruntime.transformers.float16 import convert_float_to_float16
    from onnxruntime.transformers.onnx_model import OnnxModel

    copy = onnx.ModelProto()
    copy.CopyFrom(model)
    converted = OnnxModel(convert_float_to_float16(copy, keep_io_types=True))
    converted.topological_sort()
    return converted.model


def quantize_int8(fp32_path: str | Path, out_path: str | Path, reader: CalibrationDataReader) -> dict[str, int]:
    """Statically quantise the fp32 graph at ``fp32_path`` to int8 QDQ at ``out_path``.

    Returns the number of QuantizeLinear / DequantizeLinear nodes written (0 of either
    means nothing was quantised, which :mod:`s2p2_edge_train.onnx_export` treats as a failure).
    """
    with tempfile.TemporaryDirectory(prefix="s2p2-quant-") as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(fp32_path), str(prepared))
        quantize_static(
            str(prepared),
            str(out_path),
            reader,
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
            calibrate_method=CalibrationMethod.MinMax,
        )
    return qdq_counts(onnx.load(str(out_path), load_external_data=False))


def qdq_counts(model: onnx.ModelProto) -> dict[str, int]:
    """How many nodes of each QDQ type ``model``'s main graph has."""
    counts = Counter(node.op_type for node in model.graph.node)
    return {op: counts.get(op, 0) for op in QDQ_OPS}
