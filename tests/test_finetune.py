"""A wheelchair owner's own route, end to end: record -> ppg (no labels: the camera's segmentation) ->
train --init <the shipped checkpoint> -> export -> bench, with progress on every step."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch", reason="the training extra (torch) is not installed")

REPO = Path(__file__).resolve().parents[1]
SHIPPED = {
    "i3rs": REPO / "s2p2_edge_train" / "checkpoints" / "i3rs_small.pt",
    "e3rs": REPO / "s2p2_edge_train" / "checkpoints" / "e3rs_small.pt",
}


def cli(*args, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
        env=dict(os.environ),
    )


def test_shipped_checkpoints_are_small_fp16_and_match_the_embedded_models():
    import onnx

    from s2p2_edge_train.train import load_checkpoint
    from s2p2_edge.model_meta import parse_metadata

    for kind, path in SHIPPED.items():
        assert path.is_file() and path.stat().st_size <= 20e6, path
        state = torch.load(path, weights_only=False)
        assert state.get("release") and "optimizer" not in state
        assert all(v.dtype == torch.float16 for v in state["model"].values() if v.is_floating_point())
        _, cfg, _ = load_checkpoint(path)
        model = onnx.load(REPO / "s2p2_edge" / "weights" / f"{kind}_small.onnx")
        props = {p.key: p.value for p in model.metadata_props}
        meta = parse_metadata(props)
        assert cfg.model.kind == meta.kind == kind and meta.raw["config_hash"] == cfg.digest(), kind
        # the same network: the ONNX model and the fp16 checkpoint agree on one input (to fp16 rounding)
        import onnxruntime as ort

        from s2p2_edge_train.kinds import train_kind
        from s2p2_edge_train.onnx_export import synthetic_batch

        model, _, _ = load_checkpoint(path)
        feeds = {k: v for k, v in synthetic_batch(meta.input_height, meta.input_width).items() if k in meta.inputs}
        with torch.no_grad():
            want = train_kind(kind).forward(model, {k: torch.from_numpy(v) for k, v in feeds.items()}).numpy()
        session = ort.InferenceSession(
            str(REPO / "s2p2_edge" / "weights" / f"{kind}_small.onnx"), providers=["CPUExecutionProvider"]
        )
        got = session.run(None, feeds)[0]
        assert abs(got - want).max() < 0.05, (kind, abs(got - want).max())


def test_fine_tuning_on_a_users_own_recording(tmp_path):
    rec = tmp_path / "my_route.db3"
    r = cli("record", "--camera", "synthetic:31", "--scene-frames", 4, "--frames", 8, "--out", rec)
    assert r.returncode == 0, r.stderr
    data = tmp_path / "my_labels"
    r = cli(
        "ppg",
        "--camera",
        f"file:{rec}",
        "--segmentation",
        "geometric",
        "--goals-per-frame",
        3,
        "--input-size",
        "128x192",
        "--workers",
        1,
        "--out",
        data,
    )
    assert r.returncode == 0, r.stderr
    assert "ppg: 8 frames" in r.stderr  # progress (a recording's length is known only at its end)
    run = tmp_path / "my_i3rs"
    r = cli(
        "train",
        "--model",
        "i3rs",
        "--dataset",
        data,
        "--out",
        run,
        "--init",
        SHIPPED["i3rs"],
        "--epochs",
        1,
        "--max-steps-per-epoch",
        3,
        "--batch-size",
        2,
        "--val-samples",
        4,
        "--threads",
        1,
    )
    assert r.returncode == 0, r.stderr
    assert "fine-tuning from" in r.stdout and "train i3rs epoch 1/1" in r.stderr
    assert json.loads((run / "config.json").read_text())["init"] == str(SHIPPED["i3rs"])
    # three steps from the shipped weights stay near them; a fresh network is far from both
    from s2p2_edge_train.config import build_model
    from s2p2_edge_train.train import load_checkpoint

    tuned, cfg, _ = load_checkpoint(run / "last.pt")
    shipped, _, _ = load_checkpoint(SHIPPED["i3rs"])
    fresh = build_model(cfg.model)

    def distance(a, b):
        return sum(float((p - q).norm()) for p, q in zip(a.parameters(), b.parameters()))

    assert 0 < distance(tuned, shipped) < 0.2 * distance(fresh, shipped)
    onnx = tmp_path / "my_i3rs.onnx"
    r = cli("export", "--run", run, "--out", onnx, "--release", tmp_path / "my_i3rs.pt", "--threads", 1)
    assert r.returncode == 0, r.stderr
    assert "export:" in r.stderr and (tmp_path / "my_i3rs.pt").stat().st_size < 20e6
    r = cli("bench", "--model", onnx, "--camera", f"file:{rec}", "--frames", 6, "--warmup", 1, "--threads", 1)
    assert r.returncode == 0, r.stderr
    assert "end_to_end" in r.stdout or "end to end" in r.stdout
