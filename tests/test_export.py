"""ONNX export: tiny E3RS / I3RS checkpoints exported, checked by onnx.checker, validated by the runtime's
metadata parser and run by onnxruntime against PyTorch; fp16 / int8 variants; one-line user errors."""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the training extra (torch) is not installed")
onnx = pytest.importorskip("onnx", reason="the training extra (onnx) is not installed")

import onnxruntime as ort  # noqa: E402

from s2p2_edge_train import onnx_export  # noqa: E402
from s2p2_edge_train.config import ModelConfig, build_model  # noqa: E402
from s2p2_edge_train.train import TrainConfig  # noqa: E402
from s2p2_edge import __version__, model_meta  # noqa: E402
from s2p2_edge.cli import export as export_cli  # noqa: E402
from s2p2_edge.errors import UsageError  # noqa: E402

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]
H, W = 64, 96
#: fp32 parity: 1e-4, scaled by the output's peak when that exceeds 1 (see s2p2_edge_train.onnx_export).
TOL = 1e-4


def tiny_config(kind="i3rs", modality="rgbd", head="many_to_many") -> ModelConfig:
    return ModelConfig(
        kind=kind,
        depth=18,
        width=0.125,
        input_height=H,
        input_width=W,
        hidden=32,
        coord_dim=16,
        modality=modality,
        head=head,
    )


def save_checkpoint(folder: Path, config: ModelConfig, seed: int = 0) -> TrainConfig:
    """A run folder with best.pt laid out as s2p2_edge_train/train.py writes it."""
    torch.manual_seed(seed)
    model = build_model(config)
    cfg = TrainConfig(model=config, dataset="tiny", out=str(folder), epochs=1)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps(cfg.to_dict()))
    torch.save(
        {
            "model": model.state_dict(),
            "optimizer": {},
            "epoch": 0,
            "config": cfg.to_dict(),
            "best": {"sr": -1.0, "loss": 1.0, "epoch": 0},
            "metrics": {},
        },
        folder / "best.pt",
    )
    return cfg


def onnx_vs_torch(path: Path, run: Path, batches) -> tuple[float, float]:
    model, _, _ = onnx_export.load_model(run)
    return onnx_export.compare(onnx_export.session(path, threads=1), model, batches)


def random_batches(seed: int = 7) -> list[dict]:
    """Plain Gaussian / uniform inputs of batch 1 and 2 (not the exporter's own verification inputs)."""
    g = torch.Generator().manual_seed(seed)
    batches = []
    for b in (1, 2):
        batches.append(
            {
                "rgb": torch.randn(b, 3, H, W, generator=g).numpy(),
                "depth": torch.rand(b, 1, H, W, generator=g).numpy(),
                "goal_mask": (torch.rand(b, 1, H, W, generator=g) > 0.97).float().numpy(),
                "goal": (
                    torch.rand(b, 3, generator=g) * torch.tensor([6.0, 4.0, 1.0]) + torch.tensor([2.0, -2.0, -0.5])
                ).numpy(),
            }
        )
    for batch in batches:  # drawn last, so the other inputs stay what they were
        depth = batch["depth"]
        batch["geometry"] = np.concatenate(
            [depth, torch.rand(depth.shape, generator=g).numpy(), (depth > 0.05).astype(np.float32)], axis=1
        )
    return batches


def cli_args(*argv: str) -> argparse.Namespace:
    """Parsed as s2p2_edge.cli registers a subcommand (``set_defaults(run=module.run)``)."""
    parser = argparse.ArgumentParser(prog="s2p2-edge")
    export_cli.add_parser(parser.add_subparsers(dest="command")).set_defaults(run=export_cli.run)
    return parser.parse_args(["export", *argv])


def cli(*argv: str) -> int:
    args = cli_args(*argv)
    return args.run(args)


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppg") / "ds"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "s2p2_edge",
            "ppg",
            "--camera",
            "synthetic:3",
            "--frames",
            "6",
            "--goals-per-frame",
            "2",
            "--input-size",
            f"{H}x{W}",
            "--workers",
            "1",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def i3rs_export(tmp_path_factory):
    """One fp32 I3RS (rgbd, many_to_many) export shared by the metadata and report tests."""
    root = tmp_path_factory.mktemp("i3rs")
    cfg = save_checkpoint(root / "run", tiny_config())
    result = onnx_export.export_checkpoint(root / "run", root / "model.onnx", threads=1)
    return root, cfg, result


CASES = [
    ("e3rs", "rgbd", "many_to_many"),
    ("i3rs", "rgbd", "many_to_many"),
    ("i3rs", "rgb", "many_to_many"),
    ("i3rs", "depth", "many_to_many"),
    ("i3rs", "rgbd", "fc"),
    ("i3rs", "rgbd", "one_to_many"),
    ("i3rs", "rgbg", "many_to_many"),
]


@pytest.mark.parametrize("kind,modality,head", CASES)
def test_export_matches_pytorch(tmp_path, kind, modality, head):
    config = tiny_config(kind, modality, head)
    save_checkpoint(tmp_path / "run", config)
    out = tmp_path / "model.onnx"
    result = onnx_export.export_checkpoint(tmp_path / "run", out, threads=1)
    onnx.checker.check_model(str(out))
    meta = model_meta.parse_metadata(onnx_export.read_metadata(out), str(out))
    expected = (
        {
            "rgbd": ("rgb", "depth", "goal"),
            "rgb": ("rgb", "goal"),
            "depth": ("depth", "goal"),
            "rgbg": ("rgb", "geometry", "goal"),
        }[modality]
        if kind == "i3rs"
        else ("rgb", "goal_mask")
    )
    graph = onnx.load(str(out))
    assert tuple(i.name for i in graph.graph.input) == expected == meta.inputs == result.inputs
    assert meta.kind == kind and meta.outputs == tuple(model_meta.model_kind(kind).outputs)
    assert (meta.input_height, meta.input_width, meta.nodes, meta.precision) == (H, W, 25, "fp32")
    sess = onnx_export.session(out, threads=1)
    assert all(i.shape[0] == "B" for i in sess.get_inputs()) and sess.get_outputs()[0].shape[0] == "B"
    diff, scale = onnx_vs_torch(out, tmp_path / "run", random_batches())
    assert diff <= TOL * max(1.0, scale), (diff, scale)
    if kind == "i3rs":  # outputs of order one: the plain 1e-4 absolute bound
        assert diff <= TOL and not any(n.op_type in ("Loop", "Scan") for n in graph.graph.node)


def test_metadata_round_trip(i3rs_export):
    root, cfg, result = i3rs_export
    meta = model_meta.parse_metadata(onnx_export.read_metadata(root / "model.onnx"))
    done = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True)
    commit = done.stdout.strip() if done.returncode == 0 else "unknown"
    assert meta.raw["config_hash"] == cfg.digest() == result.metadata["s2p2.config_hash"]
    assert meta.raw["package_version"] == __version__
    assert meta.raw["git_commit"] == commit and meta.precision == "fp32"
    assert json.loads(meta.raw["model_config"]) == cfg.model.to_dict()
    assert meta.raw["frames"] == model_meta.FRAMES


def test_parity_failure_writes_nothing(tmp_path):
    save_checkpoint(tmp_path / "run", tiny_config("e3rs"))
    with pytest.raises(onnx_export.ExportError, match="differs from PyTorch"):
        onnx_export.export_checkpoint(tmp_path / "run", tmp_path / "m.onnx", tolerance=0.0, threads=1)
    assert not (tmp_path / "m.onnx").exists() and not list(tmp_path.glob("*.tmp"))


def test_report(i3rs_export):
    root, _, _ = i3rs_export
    model, _, _ = onnx_export.load_model(root / "run")
    batch = onnx_export.synthetic_batch(H, W, batch=1, seed=3)
    rep = onnx_export.report(root / "model.onnx", model, batch, runs=3, threads=1)
    assert rep["size_bytes"] == os.path.getsize(root / "model.onnx") and rep["precision"] == "fp32"
    assert rep["latency_ms"] > 0 and rep["runs"] == 3 and rep["batch"] == 1
    assert rep["max_abs_diff"] <= TOL


@pytest.mark.parametrize("kind", ["e3rs", "i3rs"])
def test_fp16(tmp_path, kind):
    """fp16 weights and arithmetic, float32 I/O. Measured on these tiny models: E3RS 0.14 on logits up to 107
    (1.3e-3 of the peak), I3RS 1.7e-4 m on nodes up to 0.11 m; asserted: 2e-2 x max(1, max|output|)."""
    save_checkpoint(tmp_path / "run", tiny_config(kind))
    fp32 = onnx_export.export_checkpoint(tmp_path / "run", tmp_path / "fp32.onnx", threads=1)
    fp16 = onnx_export.export_checkpoint(tmp_path / "run", tmp_path / "fp16.onnx", precision="fp16", threads=1)
    graph = onnx.load(str(tmp_path / "fp16.onnx"))
    onnx.checker.check_model(graph)
    assert model_meta.parse_metadata(onnx_export.read_metadata(tmp_path / "fp16.onnx")).precision == "fp16"
    f32, f16 = onnx.TensorProto.FLOAT, onnx.TensorProto.FLOAT16
    assert all(v.type.tensor_type.elem_type == f32 for v in list(graph.graph.input) + list(graph.graph.output))
    assert any(t.data_type == f16 for t in graph.graph.initializer)
    assert fp16.size_bytes < 0.7 * fp32.size_bytes
    diff, scale = onnx_vs_torch(tmp_path / "fp16.onnx", tmp_path / "run", random_batches())
    assert np.isfinite(diff) and diff <= 2e-2 * max(1.0, scale), (diff, scale)


@pytest.mark.parametrize("kind", ["e3rs", "i3rs"])
def test_int8_command(tmp_path, tiny_dataset, capsys, kind):
    save_checkpoint(tmp_path / "run", tiny_config(kind))
    out = tmp_path / "int8.onnx"
    assert (
        cli(
            "--run",
            str(tmp_path / "run"),
            "--out",
            str(out),
            "--precision",
            "int8",
            "--calibration",
            str(tiny_dataset),
            "--calibration-samples",
            "8",
            "--threads",
            "1",
        )
        == 0
    )
    printed = capsys.readouterr()
    assert f"wrote {out}: {kind} int8" in printed.out and "QDQ nodes" in printed.err
    assert "export: tracing to ONNX" in printed.err and "Traceback" not in printed.err
    graph = onnx.load(str(out))
    onnx.checker.check_model(graph)
    ops = [n.op_type for n in graph.graph.node]
    assert ops.count("QuantizeLinear") > 0 and ops.count("DequantizeLinear") > 0
    assert model_meta.parse_metadata(onnx_export.read_metadata(out)).precision == "int8"
    batches = onnx_export.dataset_batches(onnx_export.open_dataset(tiny_dataset, tiny_config(kind)))
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    got = sess.run(None, {i.name: batches[1][i.name] for i in sess.get_inputs()})[0]
    assert got.shape[0] == 2 and np.isfinite(got).all()


def test_user_errors_are_one_line(tmp_path):
    save_checkpoint(tmp_path / "run", tiny_config())
    (tmp_path / "empty").mkdir()
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    torch.save({"weights": {}}, tmp_path / "foreign.pt")
    out = str(tmp_path / "m.onnx")
    run = str(tmp_path / "run")
    cases = [
        (("--run", str(tmp_path / "nope"), "--out", out), "does not exist"),
        (("--run", str(tmp_path / "empty"), "--out", out), "not a run folder"),
        (("--run", str(tmp_path / "junk.pt"), "--out", out), "is a file"),
        (("--checkpoint", str(tmp_path / "junk.pt"), "--out", out), "not an s2p2-edge checkpoint"),
        (("--checkpoint", str(tmp_path / "foreign.pt"), "--out", out), "not an s2p2-edge checkpoint"),
        (("--run", run, "--out", out, "--precision", "int8"), "int8 needs calibration"),
        (("--run", run, "--out", out, "--calibration", str(tmp_path / "empty")), "not a PPG dataset"),
        (("--run", run, "--out", out, "--opset", "9"), "opset 9"),
    ]
    for argv, expected in cases:
        with pytest.raises(UsageError) as err:
            cli(*argv)
        assert expected in str(err.value) and "\n" not in str(err.value), str(err.value)
    with pytest.raises(SystemExit):  # argparse's choices (one line in s2p2-edge's own parser)
        cli_args("--run", run, "--out", out, "--precision", "int4")
    bad = cli_args("--run", run, "--out", out)
    bad.precision = "int4"
    with pytest.raises(UsageError, match="unknown precision 'int4'"):
        bad.run(bad)
    with pytest.raises(UsageError, match="int8 needs calibration"):
        onnx_export.export_checkpoint(tmp_path / "run", out, precision="int8")
    assert not Path(out).exists()


def test_calibration_at_another_size_is_refused(tmp_path, tiny_dataset):
    config = ModelConfig(kind="i3rs", depth=18, width=0.125, input_height=H, input_width=2 * W, hidden=32, coord_dim=16)
    save_checkpoint(tmp_path / "run", config)
    with pytest.raises(UsageError, match="inputs but the model takes"):
        onnx_export.export_checkpoint(tmp_path / "run", tmp_path / "m.onnx", calibration=tiny_dataset)
