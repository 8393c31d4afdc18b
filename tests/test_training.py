"""Training and evaluation end to end on a tiny PPG dataset: loss goes down, resume is exact, CLI errors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch", reason="the training extra (torch) is not installed")

from models.config import ModelConfig  # noqa: E402
from models.data import PPGDataset  # noqa: E402
from models.train import TrainConfig, load_checkpoint, train  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def cli(*args, env=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "s2p2_edge", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env={**os.environ, **(env or {})})


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny") / "ds"
    r = cli("ppg", "--camera", "synthetic:21", "--frames", 24, "--goals-per-frame", 2, "--input-size", "64x96",
            "--workers", 1, "--out", out)
    assert r.returncode == 0, r.stderr
    return out


def _config(dataset, out, kind, epochs, **kw):
    model = ModelConfig(kind=kind, depth=18, width=0.125, input_height=64, input_width=96, hidden=32, coord_dim=16)
    return TrainConfig(model=model, dataset=str(dataset), out=str(out), epochs=epochs, batch_size=4, lr=0.01,
                       max_steps_per_epoch=3, val_samples=6, threads=2, **kw)


def test_dataset_tensors(tiny_dataset):
    data = PPGDataset(tiny_dataset, "all")
    item = data[0]
    assert item["rgb"].shape == (3, 64, 96) and item["depth"].shape == (1, 64, 96)
    assert item["goal_mask"].shape == (1, 64, 96) and item["path_label"].shape == (64, 96)
    assert item["nodes"].shape == (25, 2) and item["P"].shape == (3, 4) and bool(item["planned"])
    assert 0.0 <= float(item["depth"].min()) and float(item["depth"].max()) <= 1.0


@pytest.mark.parametrize("kind", ["e3rs", "i3rs"])
def test_resume_gives_identical_weights(tiny_dataset, tmp_path, kind):
    straight = tmp_path / "straight"
    train(_config(tiny_dataset, straight, kind, epochs=2))
    halves = tmp_path / "halves"
    train(_config(tiny_dataset, halves, kind, epochs=1))
    train(_config(tiny_dataset, halves, kind, epochs=2), resume=True)
    a = torch.load(straight / "last.pt", weights_only=False)["model"]
    b = torch.load(halves / "last.pt", weights_only=False)["model"]
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    lines = [json.loads(x) for x in (halves / "metrics.jsonl").read_text().splitlines()]
    assert [m["epoch"] for m in lines] == [0, 1]
    assert {"sr", "tc", "teacher_sr", "loss"} <= set(lines[-1]["val"])
    model, cfg, _ = load_checkpoint(halves)
    assert cfg.model.kind == kind and not model.training


def test_training_lowers_the_loss(tiny_dataset, tmp_path):
    cfg = _config(tiny_dataset, tmp_path / "run", "i3rs", epochs=6)
    cfg.max_steps_per_epoch = 4
    train(cfg)
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert lines[-1]["train"]["loss"] < 0.8 * lines[0]["train"]["loss"]


def test_train_and_eval_commands(tiny_dataset, tmp_path):
    run = tmp_path / "cli_run"
    r = cli("train", "--model", "e3rs", "--dataset", tiny_dataset, "--out", run, "--epochs", 1, "--width", 0.125,
            "--max-steps-per-epoch", 2, "--val-samples", 4, "--batch-size", 2)
    assert r.returncode == 0, r.stderr
    assert "train e3rs epoch 1/1" in r.stderr and (run / "best.pt").is_file()
    r = cli("eval", "--model", run, "--dataset", tiny_dataset, "--split", "all", "--max-samples", 6)
    assert r.returncode == 0, r.stderr
    assert "PPG A*" in r.stdout and "E3RS A*" in r.stdout and "SR" in r.stdout


def test_user_errors(tiny_dataset, tmp_path):
    r = cli("train", "--model", "e3rs", "--dataset", tmp_path, "--out", tmp_path / "x")
    assert r.returncode == 2 and "not a PPG dataset" in r.stderr and "Traceback" not in r.stderr
    r = cli("train", "--model", "e3rs", "--dataset", tiny_dataset, "--out", tmp_path / "none", "--resume")
    assert r.returncode == 2 and "nothing to resume" in r.stderr


def test_train_without_torch_says_how_to_install(tmp_path):
    blocker = tmp_path / "block"
    blocker.mkdir()
    (blocker / "torch.py").write_text("raise ImportError('blocked for this test')\n")
    r = cli("train", "--model", "i3rs", "--dataset", tmp_path, "--out", tmp_path / "x",
            env={"PYTHONPATH": f"{blocker}{os.pathsep}{REPO}"})
    assert r.returncode == 2 and "training extra" in r.stderr and "Traceback" not in r.stderr


def test_distributed_data_parallel_under_torchrun(tiny_dataset, tmp_path):
    """Two CPU processes (gloo) through PyTorch's own launcher train one model; rank 0 writes the run."""
    run = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", "29581",
           "-m", "s2p2_edge", "train", "--model", "i3rs", "--dataset", str(tiny_dataset), "--out", str(run),
           "--epochs", "1", "--width", "0.125", "--max-steps-per-epoch", "2", "--val-samples", "4",
           "--batch-size", "2", "--threads", "1"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = (run / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 1 and (run / "best.pt").is_file()
