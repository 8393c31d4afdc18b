"""Exporters (training side: needs torch and onnx): trained checkpoints to ONNX models for the runtime.

* :mod:`export.onnx_export`: :func:`~export.onnx_export.export_checkpoint` (trace, check, verify
  against PyTorch, write ``s2p2.*`` metadata) and :func:`~export.onnx_export.report` (size,
  onnxruntime CPU latency and parity, for benchmarks).
* :mod:`export.quantize`: the fp16 and int8 (static QDQ) variants.

The command line is ``s2p2-edge export`` (``s2p2_edge/cli/export.py``).
"""
