"""Training and evaluation end to end on a tiny PPG dataset: loss goes down, resume is exact, CLI errors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the training extra (torch) is not installed")

from s2p2_edge_train.config import ModelConfig, build_model  # noqa: E402
from s2p2_edge_train.data import PPGDataset  # noqa: E402
from s2p2_edge.model_meta import model_kind  # noqa: E402
from s2p2_edge_train.diagnostics import mean_images, verdict, visual_block_names  # noqa: E402
from s2p2_edge_train.evaluate import evaluate  # noqa: E402
from s2p2_edge_train.train import TrainConfig, load_checkpoint, train  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def cli(*args, env=None, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
        env={**os.environ, **(env or {})},
    )


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny") / "ds"
    r = cli(
        "ppg",
        "--camera",
        "synthetic:21",
        "--frames",
        24,
        "--goals-per-frame",
        2,
        "--input-size",
        "64x96",
        "--workers",
        1,
        "--out",
        out,
    )
    assert r.returncode == 0, r.stderr
    assert "mix (all):" in r.stdout and "straight" in r.stdout and "detours" in r.stdout
    return out


def _config(dataset, out, kind, epochs, **kw):
    model = ModelConfig(kind=kind, depth=18, width=0.125, input_height=64, input_width=96, hidden=32, coord_dim=16)
    kw = {"lr": 1e-3, **kw}
    return TrainConfig(
        model=model,
        dataset=str(dataset),
        out=str(out),
        epochs=epochs,
        batch_size=4,
        max_steps_per_epoch=3,
        val_samples=6,
        threads=2,
        **kw,
    )


def test_old_run_configs_read_as_what_they_trained_with(tmp_path):
    cfg = _config(tmp_path, tmp_path / "run", "i3rs", epochs=1)
    assert cfg.optimizer == "adamw" and TrainConfig.from_dict(cfg.to_dict()) == cfg
    old = {
        k: v
        for k, v in cfg.to_dict().items()
        if k not in ("optimizer", "warmup_steps", "grad_clip", "detour_weight", "detour_threshold_m")
    }
    old["model"] = {k: v for k, v in old["model"].items() if k != "visual_relu"}
    old = {k: v for k, v in old.items() if k not in ("lr_schedule", "init")}
    old["model"] = {k: v for k, v in old["model"].items() if k != "coord_relu"}
    back = TrainConfig.from_dict(old)
    assert back.optimizer == "sgd" and back.model.visual_relu is True and back.detour_weight == 1.0
    assert back.lr_schedule == "constant" and back.model.coord_relu is True and back.init is None
    with pytest.raises(ValueError, match="optimizer"):
        _config(tmp_path, tmp_path / "run", "i3rs", epochs=1, optimizer="adam")


def test_learning_rate_warms_up_then_follows_a_cosine_to_a_floor(tmp_path):
    from s2p2_edge_train.train import COSINE_FLOOR, learning_rate

    cfg = _config(tmp_path, tmp_path / "run", "i3rs", epochs=1, warmup_steps=10)
    rates = [learning_rate(cfg, step, 100) for step in range(100)]
    assert rates[0] == pytest.approx(1e-4, rel=0.01) and rates[9] == pytest.approx(1e-3, rel=0.03)
    assert all(a >= b for a, b in zip(rates[9:], rates[10:]))
    assert rates[-1] == pytest.approx(COSINE_FLOOR * 1e-3)
    flat = _config(tmp_path, tmp_path / "run", "i3rs", epochs=1, lr_schedule="constant")
    assert {learning_rate(flat, step, 100) for step in range(100)} == {1e-3}
    with pytest.raises(ValueError, match="lr_schedule"):
        _config(tmp_path, tmp_path / "run", "i3rs", epochs=1, lr_schedule="step")


@pytest.mark.parametrize("kind", ["e3rs", "i3rs"])
def test_release_checkpoint_is_fp16_and_fine_tuning_starts_from_it(tiny_dataset, tmp_path, kind):
    from s2p2_edge_train.train import save_release

    train(_config(tiny_dataset, tmp_path / "run", kind, epochs=1))
    full = tmp_path / "run" / "best.pt"
    release = save_release(tmp_path / "run", tmp_path / "release.pt")
    assert release.stat().st_size < 0.6 * full.stat().st_size  # fp16, no optimiser state
    state = torch.load(release, weights_only=False)
    assert all(v.dtype == torch.float16 for v in state["model"].values() if v.is_floating_point())
    model, cfg, loaded = load_checkpoint(release)
    assert all(p.dtype == torch.float32 for p in model.parameters()) and loaded["input_mean"] is not None
    # lr 0: the fine-tuned run holds exactly the released weights (BatchNorm statistics move, so compare params).
    tuned = _config(tiny_dataset, tmp_path / "tuned", kind, epochs=1, lr=0.0, init=str(release))
    train(tuned)
    after, _, _ = load_checkpoint(tmp_path / "tuned" / "last.pt")
    for (name, a), b in zip(after.named_parameters(), model.parameters()):
        assert torch.equal(a, b), name
    other = _config(tiny_dataset, tmp_path / "wide", kind, epochs=1, init=str(release))
    other.model = ModelConfig(**{**other.model.to_dict(), "width": 0.25})
    with pytest.raises(ValueError, match="another network"):
        train(other)
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        (tmp_path / "broken.pt").write_bytes(b"not a checkpoint")
        load_checkpoint(tmp_path / "broken.pt")


def test_train_init_from_the_command_line(tiny_dataset, tmp_path):
    run = tmp_path / "base"
    r = cli(
        "train",
        "--model",
        "i3rs",
        "--dataset",
        tiny_dataset,
        "--out",
        run,
        "--epochs",
        1,
        "--width",
        0.125,
        "--max-steps-per-epoch",
        2,
        "--val-samples",
        4,
        "--batch-size",
        2,
    )
    assert r.returncode == 0, r.stderr
    r = cli(
        "train",
        "--model",
        "i3rs",
        "--dataset",
        tiny_dataset,
        "--out",
        tmp_path / "tuned",
        "--epochs",
        1,
        "--init",
        run,
        "--max-steps-per-epoch",
        2,
        "--val-samples",
        4,
        "--batch-size",
        2,
    )
    assert r.returncode == 0, r.stderr
    assert "fine-tuning from" in r.stdout and "width 0.125" in r.stdout
    assert json.loads((tmp_path / "tuned" / "config.json").read_text())["init"] == str(run)
    for args, message in (
        (("--model", "e3rs"), "is an I3RS checkpoint"),
        (("--model", "i3rs", "--width", 0.5), "leave out the flags"),
        (("--model", "i3rs", "--init", tmp_path / "nothing.pt"), "no checkpoint at"),
    ):
        init = () if "--init" in args else ("--init", run)
        r = cli("train", *args, *init, "--dataset", tiny_dataset, "--out", tmp_path / "x", "--epochs", 1)
        assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_dataset_tensors(tiny_dataset):
    data = PPGDataset(tiny_dataset, "all")
    item = data[0]
    assert item["rgb"].shape == (3, 64, 96) and item["depth"].shape == (1, 64, 96)
    assert item["goal_mask"].shape == (1, 64, 96) and item["path_label"].shape == (64, 96)
    assert item["nodes"].shape == (25, 2) and item["P"].shape == (3, 4) and bool(item["planned"])
    frame = data.frame(int(item["frame_index"]))
    assert item["clearance"].shape == (1, *frame.costmap.grid.shape)
    assert torch.equal(item["clearance"][0] < 0, torch.from_numpy(frame.costmap.occupied))
    assert item["grid"].tolist() == pytest.approx([frame.costmap.grid.x_min, frame.costmap.grid.y_min, 0.1])
    assert 0.0 <= float(item["depth"].min()) and float(item["depth"].max()) <= 1.0


@pytest.mark.parametrize("kind", ["e3rs", "i3rs"])
def test_resume_gives_identical_weights(tiny_dataset, tmp_path, kind):
    # A constant rate: the cosine schedule spans each invocation's --epochs, so 1 + 1 epochs follow another
    # curve than 2 (a run interrupted and resumed with the same --epochs follows the same one).
    straight = tmp_path / "straight"
    train(_config(tiny_dataset, straight, kind, epochs=2, lr_schedule="constant"))
    halves = tmp_path / "halves"
    train(_config(tiny_dataset, halves, kind, epochs=1, lr_schedule="constant"))
    train(_config(tiny_dataset, halves, kind, epochs=2, lr_schedule="constant"), resume=True)
    a = torch.load(straight / "last.pt", weights_only=False)["model"]
    b = torch.load(halves / "last.pt", weights_only=False)["model"]
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
    lines = [json.loads(x) for x in (halves / "metrics.jsonl").read_text().splitlines()]
    assert [m["epoch"] for m in lines] == [0, 1]
    assert {"sr", "tc", "teacher_sr", "loss", "blind_sr", "blind_tc"} <= set(lines[-1]["val"])
    # the instruments: dead units and gradient norms per block, the image-blind ablation, the flags
    last = lines[-1]
    assert {"rgb.stem", "rgb.layer4"} <= set(last["dead"]) and all(0.0 <= v <= 1.0 for v in last["dead"].values())
    assert ("visual" in last["dead"]) == (kind == "i3rs") and ("decoder.0" in last["dead"]) == (kind == "e3rs")
    assert {"rgb.layer4"} <= set(last["grad_norm"]) and last["grad_norm"]["rgb.layer4"] > 0
    assert ("blind_node_diff_m" if kind == "i3rs" else "blind_mask_iou") in last["val"]
    assert isinstance(last["visual_dead"], bool) and isinstance(last["image_blind"], bool)
    assert isinstance(last["warnings"], list)
    model, cfg, _ = load_checkpoint(halves)
    assert cfg.model.kind == kind and not model.training


@pytest.mark.parametrize(
    "kind, field, term, base, other",
    [
        ("i3rs", "lambda_ic", "ic", "ip", "e3rs"),  # the clearance term (nodes)
        ("e3rs", "lambda_eo", "eo", "ep", "i3rs"),  # the obstacle term (the path mask)
    ],
)
def test_a_term_beyond_the_paper_trains_is_logged_and_keeps_old_digests(
    tiny_dataset, tmp_path, kind, field, term, base, other
):
    cfg = _config(tiny_dataset, tmp_path / "run", kind, epochs=1, **{field: 2.0})
    train(cfg)
    line = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[-1])
    assert line["train"][term] >= 0 and line["train"]["loss"] >= line["train"][base]
    # a run without the term keeps the digest it had before the term existed
    before = _config(tiny_dataset, tmp_path / "run", kind, epochs=1)
    assert field not in before.shaping() and field in cfg.shaping()
    with pytest.raises(ValueError, match=kind.upper()):  # the other kind has no such term
        _config(tiny_dataset, tmp_path / "o", other, epochs=1, **{field: 1.0})
    r = cli(
        "train", "--model", kind, "--dataset", tiny_dataset, "--out", tmp_path / "x", "--" + field.replace("_", "-"), -1
    )
    assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr


def test_training_lowers_the_loss(tiny_dataset, tmp_path):
    cfg = _config(tiny_dataset, tmp_path / "run", "i3rs", epochs=6)
    cfg.max_steps_per_epoch = 4
    train(cfg)
    lines = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert lines[-1]["train"]["loss"] < 0.8 * lines[0]["train"]["loss"]


def test_train_and_eval_commands(tiny_dataset, tmp_path):
    run = tmp_path / "cli_run"
    r = cli(
        "train",
        "--model",
        "e3rs",
        "--dataset",
        tiny_dataset,
        "--out",
        run,
        "--epochs",
        1,
        "--width",
        0.125,
        "--max-steps-per-epoch",
        2,
        "--val-samples",
        4,
        "--batch-size",
        2,
    )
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


def test_a_configuration_file_sets_what_the_flags_set(tiny_dataset, tmp_path):
    """`train --config FILE`: the file's settings become the TrainConfig (the flags over the file), a fine-tune
    takes its shape from the --init checkpoint, and a bad file is a one-line error before torch trains."""
    from s2p2_edge.train_options import DEPTHS, TRAIN_OPTIONS
    from s2p2_edge_train.job import train_config
    from s2p2_edge_train.resnet import RESNET_LAYOUTS

    assert set(DEPTHS) == set(RESNET_LAYOUTS)  # the CLI's choices are the depths the encoder builds
    f = tmp_path / "train.toml"
    f.write_text(
        f'model = "i3rs"\ndataset = "{tiny_dataset}"\nout = "{tmp_path / "run"}"\nepochs = 3\nlr = 5e-4\n'
        'init = "i3rs"\nmodality = "rgbg"\nlambda_ic = 2\nwarmup_steps = 100\ndetour_weight = 2\n'
    )
    cfg = train_config(TRAIN_OPTIONS.resolve(f, {"epochs": 4}))
    assert (cfg.epochs, cfg.lr, cfg.lambda_ic, cfg.warmup_steps, cfg.detour_weight) == (4, 5e-4, 2.0, 100, 2.0)
    shipped = load_checkpoint(cfg.init)[1].model
    assert (cfg.model.modality, cfg.model.depth, cfg.model.width) == ("rgbg", shipped.depth, shipped.width)
    assert (cfg.model.input_height, cfg.model.input_width) == (64, 96)  # the dataset's size
    f.write_text(f'model = "i3rs"\ndataset = "{tiny_dataset}"\nout = "x"\nlr = -1\n')
    r = cli("train", "--config", f)
    assert r.returncode == 2 and "lr" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    f.write_text(f'model = "i3rs"\ndataset = "{tiny_dataset}"\nout = "x"\ninit = "e3rs"\n')
    r = cli("train", "--config", f)
    assert r.returncode == 2 and "E3RS checkpoint, not I3RS" in r.stderr and "Traceback" not in r.stderr


def test_train_without_torch_says_how_to_install(tmp_path):
    blocker = tmp_path / "block"
    blocker.mkdir()
    (blocker / "torch.py").write_text("raise ImportError('blocked for this test')\n")
    r = cli(
        "train",
        "--model",
        "i3rs",
        "--dataset",
        tmp_path,
        "--out",
        tmp_path / "x",
        env={"PYTHONPATH": f"{blocker}{os.pathsep}{REPO}"},
    )
    assert r.returncode == 2 and "training extra" in r.stderr and "Traceback" not in r.stderr


def test_distributed_data_parallel_under_torchrun(tiny_dataset, tmp_path):
    """Two CPU processes (gloo) through PyTorch's own launcher train one model; rank 0 writes the run."""
    run = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-port",
        "29581",
        "-m",
        "s2p2_edge",
        "train",
        "--model",
        "i3rs",
        "--dataset",
        str(tiny_dataset),
        "--out",
        str(run),
        "--epochs",
        "1",
        "--width",
        "0.125",
        "--max-steps-per-epoch",
        "2",
        "--val-samples",
        "4",
        "--batch-size",
        "2",
        "--threads",
        "1",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = (run / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 1 and (run / "best.pt").is_file()


# --------------------------------------------------------------------------- instruments (issue 13)


def _lines(run):
    return [json.loads(x) for x in (Path(run) / "metrics.jsonl").read_text().splitlines()]


def test_dead_visual_branch_is_flagged(tiny_dataset, tmp_path, monkeypatch, capsys):
    """A model whose visual vector is zero on every input is reported dead, in metrics and loudly in the epoch line."""
    import s2p2_edge_train.train as train_module

    def dead_model(config):
        model = build_model(config)
        with torch.no_grad():  # the visual vector is 0 whatever the image, and stays so
            model.visual[0].weight.zero_()
            model.visual[0].bias.zero_()
        model.visual.requires_grad_(False)
        return model

    monkeypatch.setattr(train_module, "build_model", dead_model)
    cfg = _config(tiny_dataset, tmp_path / "dead", "i3rs", epochs=1)
    cfg.max_steps_per_epoch = 1
    said = []
    train(cfg, report=said.append)
    line = _lines(tmp_path / "dead")[0]
    assert line["dead"]["visual"] == 1.0 and line["visual_dead"] is True
    assert line["val"]["blind_node_diff_m"] == 0.0 and line["image_blind"] is True
    assert line["grad_norm"]["visual"] == 0.0
    out = "\n".join(said)
    assert "WARNING: visual features dead: visual 100%" in out and "WARNING: image-blind" in out
    assert not capsys.readouterr().out  # the library itself prints nothing


@pytest.mark.parametrize("kind", ["e3rs", "i3rs"])
def test_image_blind_ablation_differs_when_the_model_uses_the_image(tiny_dataset, kind):
    """The ablation replaces the image inputs by the training split's mean: a model that reads the image
    gives other outputs, one that cannot see it (its image streams zeroed) gives the same."""
    torch.manual_seed(0)
    model = build_model(
        ModelConfig(kind=kind, depth=18, width=0.125, input_height=64, input_width=96, hidden=32, coord_dim=16)
    )
    train_set = PPGDataset(tiny_dataset, "train")
    val = PPGDataset(tiny_dataset, "val", planned_only=False, max_samples=6)
    mean = mean_images(train_set, kind)
    assert set(mean) == set(model_kind(kind).image_inputs) and mean["rgb"].shape == (3, 64, 96)
    frames = {index for index, _ in train_set.items}
    want = sum(train_set.frame_tensors(i)["rgb"] for i in frames) / len(frames)
    assert torch.allclose(mean["rgb"], want, atol=1e-5)
    seeing = evaluate(model, kind, val, "cpu", progress_job=None, blind=mean, dead_units=True)
    assert {"blind_sr", "blind_tc"} <= set(seeing) and "rgb.layer4" in seeing["dead"]
    if kind == "i3rs":
        assert seeing["blind_node_diff_m"] > 1e-3
    else:  # E3RS at initialisation paints by the image; some pixels change with the mean RGB
        assert seeing["blind_mask_iou"] < 1.0
    streams = [model.backbone.stream_a, model.backbone.stream_b] if kind == "i3rs" else [model.net.encoder.stream_a]
    with torch.no_grad():  # image streams blind: the last BN of every block outputs 0, so the stream outputs 0
        for stream in streams:
            for m in stream.modules():
                if isinstance(m, torch.nn.BatchNorm2d):
                    m.weight.zero_()
                    m.bias.zero_()
    blind = evaluate(model, kind, val, "cpu", progress_job=None, blind=mean, dead_units=True)
    if kind == "i3rs":
        assert blind["blind_node_diff_m"] == 0.0 and blind["blind_sr"] == blind["sr"]
    else:
        assert blind["blind_mask_iou"] == 1.0 and blind["blind_sr"] == blind["sr"]
    assert blind["dead"]["rgb.layer4"] == 1.0
    flags = verdict(kind, blind["dead"], blind, visual_block_names(model))
    assert flags["visual_dead"] and flags["image_blind"] and len(flags["warnings"]) >= 2


def _write_fake_dataset(root):
    """One frame, an obstacle 2 m ahead, two planned samples: a straight path to (3, 2) and a detour to (4, 0)."""
    from s2p2_edge.geometry import FREE, OCCUPIED, GridSpec
    from s2p2_edge.ppg import dataset as ds

    grid = GridSpec.ahead()
    cells = np.full(grid.shape, FREE, np.int8)
    rows, cols = grid.to_cells(np.array([[1.8, -0.4], [2.2, 0.4]]))
    cells[rows[0] : rows[1] + 1, cols[0] : cols[1] + 1] = OCCUPIED
    (root / "frames").mkdir(parents=True)
    (root / "samples").mkdir()
    np.savez(ds.frame_path(root, 0), cells=cells, truth_cells=cells, grid=json.dumps(grid.__dict__))
    (root / "frames" / "000000.json").write_text(json.dumps({"planned": [True, True]}))
    t = np.linspace(0, 1, 26)[1:, None]
    straight = t * np.array([3.0, 2.0])
    via = np.array([2.0, 1.0])
    detour = np.where(t < 0.5, 2 * t * via, via + (2 * t - 1) * (np.array([4.0, 0.0]) - via))
    shape = np.array([8, 8])
    for k, (goal, nodes) in enumerate([((3.0, 2.0, 0.6), straight), ((4.0, 0.0, 0.0), detour)]):
        np.savez(
            ds.sample_path(root, 0, k),
            goal=np.array(goal),
            nodes=nodes.astype(np.float32),
            ok=True,
            reason="",
            goal_used=np.array(goal[:2]),
            goal_replaced=False,
            path_label=np.packbits(np.zeros(64, np.uint8)),
            goal_label=np.packbits(np.zeros(64, np.uint8)),
            shape=shape,
        )
    (root / "manifest.json").write_text(
        json.dumps(
            {"format": ds.FORMAT_VERSION, "frames": [{"index": 0, "split": "train", "samples": 2, "planned": 2}]}
        )
    )
    return root


def test_mix_counts_straight_and_detour_paths(tmp_path):
    from s2p2_edge.ppg import dataset as ds

    root = _write_fake_dataset(tmp_path / "fake")
    mix = ds.path_mix(root)
    assert (mix["planned"], mix["straight"], mix["detour"], mix["straight_blocked"]) == (2, 1, 1, 1)
    assert mix["straight_line_sr"] == 0.5 and mix["teacher_sr"] == 1.0  # the straight line to (4, 0) hits the box
    (_, _, d0), (_, _, d1) = mix["deviations"]
    assert d0 < 1e-6 and 0.9 < d1 <= 1.0  # the nodes nearest the corner (2, 1), 1 m off the line
    text = ds.format_mix(mix)
    assert "1 straight, 1 detours (50%" in text and "SR of a straight line" in text


def test_detour_oversampling_changes_the_sampling_weights(tmp_path):
    from s2p2_edge_train.train import _sampler

    root = _write_fake_dataset(tmp_path / "fake")
    data = PPGDataset(root, "train")
    assert data.detour_weights(4.0).tolist() == [1.0, 4.0]
    assert data.detour_weights(4.0, threshold_m=1.5).tolist() == [1.0, 1.0]
    cfg = _config(root, tmp_path / "run", "i3rs", epochs=1, detour_weight=4.0)
    sampler = _sampler(data, cfg, epoch=0, rank=0, world=1, weights=data.detour_weights(cfg.detour_weight))
    assert isinstance(sampler, torch.utils.data.WeightedRandomSampler)
    assert sampler.weights.tolist() == [1.0, 4.0]
    uniform = _sampler(data, _config(root, tmp_path / "run", "i3rs", epochs=1), epoch=0, rank=0, world=1, weights=None)
    assert not isinstance(uniform, torch.utils.data.WeightedRandomSampler)
    draws = [i for e in range(200) for i in _sampler(data, cfg, e, 0, 1, data.detour_weights(4.0))]
    assert 0.7 < sum(draws) / len(draws) < 0.9  # the detour (index 1) drawn about 4 times in 5
