"""`s2p2-edge ppg` and `eval-ppg` end to end: workers, resume, shards and merge, the Table II printout."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from s2p2_edge.ppg import dataset as ds

REPO = Path(__file__).resolve().parents[1]
FRAMES = 12


def cli(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
        env=dict(os.environ),
    )


def _ppg(out, *extra):
    r = cli("ppg", "--camera", "synthetic:4", "--frames", FRAMES, "--goals-per-frame", 3, "--out", out, *extra)
    assert r.returncode == 0, r.stderr
    return r


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppg") / "ds"
    r = _ppg(out, "--workers", 2)
    assert "ppg: 12/12 frames" in r.stderr  # progress
    return out


def test_dataset_layout_and_contents(dataset):
    manifest = ds.read_manifest(dataset)
    assert manifest["total_samples"] == FRAMES * 3
    assert sum(manifest["samples"].values()) == FRAMES * 3
    assert (dataset / "preview.png").is_file()
    entry = manifest["frames"][0]
    frame = ds.read_frame(dataset, entry["index"])
    assert frame.image.shape == (224, 320, 3) and frame.depth.shape == (224, 320)
    assert frame.truth is not None and frame.costmap.grid.shape == (100, 100)
    planned = 0
    for k in range(entry["samples"]):
        s = ds.read_sample(dataset, entry["index"], k)
        assert s.goal.shape == (3,) and s.goal_label.shape == (224, 320)
        if s.ok:
            planned += 1
            assert s.nodes.shape == (25, 2) and s.path_label.any()
    assert planned >= 1


def test_resume_does_not_duplicate(dataset):
    before = sorted(p.name for p in (dataset / "samples").iterdir())
    r = _ppg(dataset, "--workers", 1)
    assert f"{FRAMES} frames skipped" in r.stdout
    assert sorted(p.name for p in (dataset / "samples").iterdir()) == before
    assert ds.read_manifest(dataset)["total_samples"] == FRAMES * 3


def test_interrupted_run_resumes(tmp_path, dataset):
    out = tmp_path / "partial"
    _ppg(out, "--workers", 1)
    victim = ds.frame_path(out, 5)
    victim.unlink()  # as if the run died before frame 5 was complete
    r = _ppg(out, "--workers", 1)
    assert f"{FRAMES - 1} frames skipped" in r.stdout
    assert victim.is_file()


def test_shards_merge_into_the_same_dataset(tmp_path, dataset):
    parts = [tmp_path / f"shard{i}" for i in range(2)]
    for i, part in enumerate(parts):
        _ppg(part, "--workers", 1, "--shard", f"{i}/2")
    frames0 = {p.name for p in (parts[0] / "frames").iterdir()}
    frames1 = {p.name for p in (parts[1] / "frames").iterdir()}
    assert frames0 and frames1 and not frames0 & frames1
    merged = tmp_path / "merged"
    r = cli("ppg", "--camera", "synthetic:4", "--out", merged, "--merge", *parts)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (merged / "samples").iterdir()) == sorted(
        p.name for p in (dataset / "samples").iterdir()
    )
    a, b = ds.read_manifest(merged), ds.read_manifest(dataset)
    assert a["frames"] == b["frames"]  # same frames, same splits
    s_merged, s_single = ds.read_sample(merged, 3, 1), ds.read_sample(dataset, 3, 1)
    np.testing.assert_array_equal(s_merged.goal, s_single.goal)  # deterministic across processes


def test_other_configuration_is_refused(dataset):
    r = cli("ppg", "--camera", "synthetic:4", "--frames", 2, "--goals-per-frame", 5, "--out", dataset)
    assert r.returncode == 2 and "another configuration" in r.stderr and "Traceback" not in r.stderr


def test_a_configuration_file_sets_what_the_flags_set(dataset, tmp_path):
    """`ppg --config FILE`: the file's settings are the flags' (the fixture's dataset resumes as done, where
    another configuration is refused), the command line overrides the file, and a bad key is one line."""
    f = tmp_path / "ppg.toml"
    f.write_text(f'camera = "synthetic:4"\nframes = {FRAMES}\ngoals_per_frame = 5\nout = "{dataset}"\nworkers = 1\n')
    r = cli("ppg", "--config", f, "--goals-per-frame", 3)
    assert r.returncode == 0, r.stderr
    assert f"{FRAMES} frames skipped" in r.stdout
    r = cli("ppg", "--config", f)
    assert r.returncode == 2 and "another configuration" in r.stderr and "Traceback" not in r.stderr
    f.write_text('camera = "synthetic:4"\nout = "x"\ngoal_per_frame = 3\n')
    r = cli("ppg", "--config", f)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "goal_per_frame" in r.stderr and "goals_per_frame" in r.stderr  # the valid keys are listed
    f.write_text('label_margin = 3\nout = "x"\n')
    r = cli("ppg", "--config", f)
    assert r.returncode == 2 and "label_margin" in r.stderr and "Traceback" not in r.stderr


def test_split_proportions():
    splits = [ds.split_of(i, 0) for i in range(20000)]
    for name, share in ds.SPLITS:
        assert abs(splits.count(name) / len(splits) - share) < 0.02


def test_split_groups_keep_a_scene_on_one_side():
    """--split-group N: every N consecutive frames (a synthetic scene, seconds of a recording) share a split,
    in the same proportions, so near-duplicates are never both trained on and tested on."""
    splits = [ds.split_of(i, 0, 10) for i in range(50000)]
    for g in range(0, 50000, 10):
        assert len(set(splits[g : g + 10])) == 1
    for name, share in ds.SPLITS:
        assert abs(splits.count(name) / len(splits) - share) < 0.03
    assert [ds.split_of(i, 0, 1) for i in range(100)] == [ds.split_of(i, 0) for i in range(100)]


def test_eval_ppg_prints_table_ii(dataset, tmp_path):
    out = tmp_path / "eval.json"
    r = cli("eval-ppg", "--dataset", dataset, "--split", "all", "--planners", "astar,jps", "--json", out)
    assert r.returncode == 0, r.stderr
    assert "PPG" in r.stdout and "RCM (0.01)" in r.stdout and "SR" in r.stdout and "TC" in r.stdout
    results = json.loads(out.read_text())["results"]
    by = {(x["group"], x["planner"]): x for x in results}
    # A* and JPS plan equal-cost paths on the same costmaps, so they succeed on the same samples
    assert by[("PPG", "astar")]["sr"] == pytest.approx(by[("PPG", "jps")]["sr"], abs=0.1)
    assert 0.0 <= by[("PPG", "astar")]["sr"] <= 1.0


def test_eval_ppg_errors(tmp_path):
    r = cli("eval-ppg", "--dataset", tmp_path)
    assert r.returncode == 2 and "not a PPG dataset" in r.stderr


def test_eval_ppg_refuses_a_dataset_without_ground_truth(tmp_path):
    """Frames from an unlabelled recording have no truth to score on: one line, not a meaningless 100 %."""
    rec = tmp_path / "run.db3"
    assert cli("record", "--camera", "synthetic:2", "--frames", 2, "--out", rec).returncode == 0
    ds_dir = tmp_path / "ds"
    r = cli("ppg", "--camera", f"file:{rec}", "--segmentation", "geometric", "--goals-per-frame", 2, "--out", ds_dir)
    assert r.returncode == 0, r.stderr
    r = cli("eval-ppg", "--dataset", ds_dir, "--split", "all")
    assert r.returncode == 2 and "no ground-truth costmaps" in r.stderr and "Traceback" not in r.stderr
