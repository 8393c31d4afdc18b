"""The pipeline's overhead over bare inference, for the small embedded models and RTFNet-50-size models.

Builds untrained full-size (ResNet-50, width 1.0, 224x320) E3RS / I3RS models, exports them to ONNX
in a temporary folder (weights do not change latency), then runs ``s2p2-edge bench``'s
measurement on each model side by side in this one process and prints one row per model:
end-to-end p50 (the guarded pipeline serve runs: preprocess, inference, decode, safety check,
fallback) against bare ``InferenceSession.run`` p50, their ratio, p99/p50 and the pipelined FPS
against 1 / inference time.

    python benchmarks/pipeline_overhead.py --frames 60 [--big i3rs,e3rs] [--threads 2]

Needs the training extras (torch, onnx) for the export of the big models.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from s2p2_edge.bench import BenchConfig, run_benchmark  # noqa: E402


def export_untrained(kind: str, folder: Path) -> Path:
    import torch

    from s2p2_edge_train.onnx_export import export_checkpoint
    from s2p2_edge_train.config import ModelConfig, build_model
    from s2p2_edge_train.train import TrainConfig

    cfg = TrainConfig(
        model=ModelConfig(kind=kind, depth=50, width=1.0, input_height=224, input_width=320),
        dataset="-",
        out=str(folder),
    )
    torch.manual_seed(0)
    model = build_model(cfg.model)
    ckpt = folder / f"{kind}50.pt"
    torch.save({"config": cfg.to_dict(), "model": model.state_dict(), "epoch": 0}, ckpt)
    out = folder / f"{kind}50.onnx"
    export_checkpoint(ckpt, out, log=lambda m: print(f"export {kind}: {m}", file=sys.stderr))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--big", default="i3rs,e3rs", help="full-size kinds to export and time ('' for none)")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="s2p2-overhead-") as tmp:
        models = [
            str(REPO / "s2p2_edge" / "weights" / "i3rs_small.onnx"),
            str(REPO / "s2p2_edge" / "weights" / "e3rs_small.onnx"),
        ]
        models += [str(export_untrained(k, Path(tmp))) for k in args.big.split(",") if k]
        for model in models:
            cfg = BenchConfig(model=model, frames=args.frames, warmup=args.warmup, threads=args.threads)
            r = run_benchmark(cfg, stream=sys.stderr)
            e2e, bare, piped = r["stages"]["end_to_end"], r["bare_inference"], r["pipelined"]
            rows.append(
                (
                    Path(model).name,
                    e2e["p50_ms"],
                    bare["p50_ms"],
                    r["overhead_ratio"],
                    r["tail_ratio"],
                    piped["fps"],
                    piped["efficiency"],
                )
            )
    print(
        f"{'model':18} {'e2e p50 ms':>10} {'bare p50 ms':>11} {'ratio':>6} {'p99/p50':>7} "
        f"{'piped FPS':>9} {'piped/ideal':>11}"
    )
    for name, e2e, bare, ratio, tail, fps, eff in rows:
        print(f"{name:18} {e2e:10.2f} {bare:11.2f} {ratio:6.2f} {tail:7.2f} {fps:9.1f} {eff:11.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
