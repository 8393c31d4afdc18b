"""The command line as a user meets it: real subprocesses, one-line errors, exit codes."""

import json
import os
import subprocess

import pytest
import sys
from pathlib import Path

import cv2

REPO = Path(__file__).resolve().parents[1]


def cli(*args, timeout=120, env_extra=None):
    env = {**os.environ, **(env_extra or {})}
    return subprocess.run(
        [sys.executable, "-m", "s2p2_edge", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
        env=env,
    )


def assert_user_error(result, *fragments):
    assert result.returncode == 2, result
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_info_json_synthetic():
    r = cli("info", "--camera", "synthetic:2", "--width", "160", "--height", "112", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["kind"] == "synthetic" and data["width"] == 160 and data["height"] == 112
    assert data["frames"] is None and data["intrinsics"]["fx"] > 0 and data["depth_scale"] == 0.001


def test_preview_record_and_replay(tmp_path):
    rec = tmp_path / "run.db3"
    r = cli("record", "--camera", "synthetic:5", "--frames", "4", "--width", "160", "--height", "112", "--out", rec)
    assert r.returncode == 0, r.stderr
    assert "record: 4/4 frames" in r.stderr  # progress is shown
    r = cli("info", "--camera", f"file:{rec}", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["width"] == 160
    png = tmp_path / "preview.png"
    r = cli("preview", "--camera", f"file:{rec}", "--frames", "2", "--out", png)
    assert r.returncode == 0, r.stderr
    img = cv2.imread(str(png))
    assert img.shape == (2 * 112, 3 * 160, 3)


def test_record_to_folder_and_preview_real_frames(tmp_path, gmrpd):
    out = tmp_path / "copy"
    r = cli("record", "--camera", f"dir:{gmrpd}", "--out", out)
    assert r.returncode == 0, r.stderr
    assert len(list((out / "rgb").glob("*.png"))) == 3
    png = tmp_path / "p.png"
    r = cli("preview", "--camera", f"dir:{out}", "--out", png)
    assert r.returncode == 0, r.stderr
    assert cv2.imread(str(png)).shape[1] == 3 * 640


def test_user_errors_are_one_line(tmp_path):
    assert_user_error(cli("info", "--camera", "webcam"), "unknown camera 'webcam'")
    assert_user_error(cli("info", "--camera", f"dir:{tmp_path / 'missing'}"), "does not exist")
    bad = tmp_path / "bad.db3"
    bad.write_bytes(b"\0" * 4096)
    assert_user_error(cli("info", "--camera", f"file:{bad}"), "bad.db3")
    assert_user_error(cli("preview", "--camera", "synthetic", "--out", tmp_path / "x.jpg"), ".png")
    assert_user_error(cli("record", "--camera", "synthetic", "--out", tmp_path / "x.db3"), "--frames")
    assert_user_error(
        cli("record", "--camera", "synthetic", "--frames", "0", "--out", tmp_path / "x.db3"), "positive integer"
    )
    assert_user_error(cli("info", "--camera", "synthetic", "--filters", "decimation"), "unknown filter")


def test_corrupt_png_is_a_clear_error(tmp_path, gmrpd):
    import shutil

    copy = tmp_path / "g"
    shutil.copytree(gmrpd, copy)
    target = copy / "depth_u16" / "example01.png"
    target.chmod(0o644)
    target.write_bytes(target.read_bytes()[:500])
    assert_user_error(cli("preview", "--camera", f"dir:{copy}", "--out", tmp_path / "p.png"), "example01.png")


def test_without_pyrealsense2(tmp_path):
    """Synthetic frames and folders work where pyrealsense2 cannot be imported; RealSense says why."""
    blocker = tmp_path / "block"
    blocker.mkdir()
    (blocker / "pyrealsense2.py").write_text("raise ImportError('blocked for this test')\n")
    env = {"PYTHONPATH": f"{blocker}{os.pathsep}{REPO}"}
    r = cli("info", "--camera", "synthetic", "--json", env_extra=env)
    assert r.returncode == 0, r.stderr
    assert_user_error(cli("info", "--camera", "realsense", env_extra=env), "needs pyrealsense2", "pip install")


def test_runtime_imports_neither_torch_nor_pyrealsense2():
    """The runtime package works with torch impossible to import (blocked in sys.modules)."""
    code = (
        "import sys; sys.modules['torch'] = None; "
        "import s2p2_edge.cli, s2p2_edge.sources, s2p2_edge.geometry, s2p2_edge.viz, s2p2_edge.engine, "
        "s2p2_edge.planner, s2p2_edge.decode, s2p2_edge.ppg.pipeline, s2p2_edge.world.render; "
        "print(sorted(m for m in ('torch', 'pyrealsense2') if sys.modules.get(m) is not None))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


@pytest.mark.parametrize("goal", ["4,0", "4,0,0"])
def test_bench_and_serve_take_the_same_goals(goal):
    """One goal parser: x,y and x,y,theta on both; a goal outside the planning window, or not finite, refused
    by both in one line."""
    for command in ("bench", "serve"):
        assert_user_error(cli(command, "--goal", "40,0", "--frames", 1), "planning window")
        assert_user_error(cli(command, "--goal", "nan,0", "--frames", 1), "finite")
    r = cli("bench", "--goal", goal, "--model", "astar", "--camera", "synthetic:1", "--frames", 2, "--warmup", 0)
    assert r.returncode == 0, r.stderr


def test_a_bad_mounting_or_provider_is_one_line():
    assert_user_error(cli("serve", "--mount", "9,10", "--frames", 1), "--mount")
    assert_user_error(cli("serve", "--provider", "tpu", "--frames", 1), "provider")
    assert_user_error(cli("bench", "--provider", "tpu", "--frames", 1), "provider")
