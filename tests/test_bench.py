"""The stage profiler and ``s2p2-edge bench``: real runs on synthetic frames; timings are reported, never judged."""

import argparse
import contextlib
import hashlib
import io
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from s2p2_edge.engine import parse_providers
from s2p2_edge.goals import GoalError, parse_goal_text
from s2p2_edge.cli import bench as bench_cli
from s2p2_edge.errors import S2P2Error, UsageError
from s2p2_edge.profiling import PERCENTILES, FrameProfiler, summarise

REPO = Path(__file__).resolve().parents[1]
I3RS = REPO / "s2p2_edge" / "weights" / "i3rs_small.onnx"
E3RS = REPO / "s2p2_edge" / "weights" / "e3rs_small.onnx"
SUMMARY_KEYS = {"count", "mean_ms", "min_ms", "p50_ms", "p90_ms", "p95_ms", "p99_ms", "max_ms", "fps"}


# -- the profiler --------------------------------------------------------------


def test_summary_matches_numpy_on_known_data():
    rng = np.random.default_rng(3)
    seconds = rng.gamma(2.0, 0.004, size=1000)
    s = summarise(seconds)
    assert s["count"] == 1000
    for p in PERCENTILES:
        assert s[f"p{p}_ms"] == pytest.approx(np.percentile(seconds, p) * 1e3)
    assert s["max_ms"] == pytest.approx(seconds.max() * 1e3)
    assert s["mean_ms"] == pytest.approx(seconds.mean() * 1e3)
    assert s["fps"] == pytest.approx(1.0 / seconds.mean())
    # 1..100 ms: the median is 50.5 ms, and the max 100 ms
    exact = summarise(np.arange(1, 101) / 1e3)
    assert exact["p50_ms"] == pytest.approx(50.5) and exact["max_ms"] == pytest.approx(100.0)
    assert summarise([])["count"] == 0 and summarise([])["p50_ms"] is None


def test_profiler_stages_and_missing_stages():
    prof = FrameProfiler(capacity=16)
    for i in range(10):
        stages = {"preprocess": 0.001 * (i + 1), "inference": 0.002}
        if i % 2:
            stages["publish"] = 0.0005
        prof.record(stages)
    summary = prof.summary()
    assert list(summary) == ["preprocess", "inference", "publish"]
    assert summary["publish"]["count"] == 5 and summary["preprocess"]["count"] == 10
    assert summary["preprocess"]["p50_ms"] == pytest.approx(5.5)
    assert set(summary["inference"]) == SUMMARY_KEYS
    with prof.frame() as timer:
        with timer.stage("decode"):
            pass
    assert prof.summary()["end_to_end"]["count"] == 1 and prof.summary()["decode"]["count"] == 1


def test_ring_buffer_stays_bounded_and_keeps_recent_frames():
    prof = FrameProfiler(capacity=512)
    prof.record({"inference": 0.0, "decode": 0.0})
    size = prof.nbytes
    for i in range(1, 20_000):
        prof.record({"inference": i * 1e-6, "decode": 1e-3})
    assert prof.total == 20_000 and len(prof) == 512
    assert prof.nbytes == size  # no growth however long it runs
    recent = np.arange(20_000 - 512, 20_000) * 1e-6
    np.testing.assert_allclose(prof.values("inference"), recent)  # oldest first, only the last 512
    s = prof.summary()["inference"]
    assert s["count"] == 512
    assert s["p50_ms"] == pytest.approx(np.percentile(recent, 50) * 1e3)
    assert s["p99_ms"] == pytest.approx(np.percentile(recent, 99) * 1e3)
    assert s["min_ms"] == pytest.approx(recent.min() * 1e3)
    assert prof.throughput() is not None and prof.throughput() > 0


def test_json_lines_one_per_frame(tmp_path):
    out = tmp_path / "frames.jsonl"
    with FrameProfiler(capacity=4, jsonl_path=out, extra={"run": "test"}) as prof:
        for i in range(10):  # more than the ring holds: the file keeps every frame
            prof.record({"capture": 0.01, "inference": 0.002 * i}, seq=i)
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(lines) == 10
    assert [d["frame"] for d in lines] == list(range(10)) and [d["seq"] for d in lines] == list(range(10))
    assert all(d["run"] == "test" for d in lines)
    assert lines[3]["stages_ms"] == {"capture": pytest.approx(10.0), "inference": pytest.approx(6.0)}
    times = [d["t"] for d in lines]
    assert times == sorted(times)  # monotonic clock
    with pytest.raises(UsageError):
        FrameProfiler(jsonl_path=tmp_path / "missing" / "x.jsonl")


# -- bench -----------------------------------------------------------------------


def bench_args(*argv):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    bench_cli.add_parser(sub).set_defaults(run=bench_cli.run)
    return parser.parse_args(["bench", *map(str, argv)])


def run_bench(capsys, *argv):
    args = bench_args(*argv)
    assert args.run(args) == 0
    return capsys.readouterr()


@pytest.fixture(scope="module")
def i3rs_run(tmp_path_factory):
    """One small i3rs benchmark with every output, shared by the tests that read it."""
    tmp = tmp_path_factory.mktemp("bench")
    out, err = io.StringIO(), io.StringIO()
    args = bench_args(
        "--model",
        I3RS,
        "--camera",
        "synthetic:1",
        "--frames",
        8,
        "--warmup",
        2,
        "--provider",
        "cpu",
        "--json",
        tmp / "r.json",
        "--plot",
        tmp / "r.png",
        "--profile-out",
        tmp / "r.jsonl",
    )
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        assert args.run(args) == 0
    return tmp, out.getvalue(), err.getvalue()


def test_bench_json_has_every_figure(i3rs_run):
    tmp, _, _ = i3rs_run
    result = json.loads((tmp / "r.json").read_text())
    assert result["status"] == "ok"
    for stage in ("calibration", "preprocess", "inference", "decode", "end_to_end"):
        s = result["stages"][stage]
        assert set(s) == SUMMARY_KEYS and s["count"] == 8
        assert 0 <= s["p50_ms"] <= s["p90_ms"] <= s["p95_ms"] <= s["p99_ms"] <= s["max_ms"]
    assert result["source"]["capture"]["count"] == 10  # warm-up + timed frames, read before timing
    bare = result["bare_inference"]
    assert set(bare) == SUMMARY_KEYS and bare["count"] == 8
    assert result["overhead_ratio"] == pytest.approx(result["stages"]["end_to_end"]["p50_ms"] / bare["p50_ms"])
    # issue 15's floor: what the frame cannot do without, the model or the safety work (its costmap and check)
    assert result["safety_p50_ms"] > 0
    assert result["floor_ms"] == pytest.approx(max(bare["p50_ms"], result["safety_p50_ms"]))
    assert result["floor_ratio"] == pytest.approx(result["stages"]["end_to_end"]["p50_ms"] / result["floor_ms"])
    piped = result["pipelined"]
    assert piped["frames"] == 8 and piped["fps"] > 0 and piped["queue_depth"] == 2
    assert piped["ideal_fps"] == pytest.approx(1e3 / bare["p50_ms"])
    machine = result["machine"]
    assert machine["cpu_count"] >= 1 and machine["platform"] and machine["cpu_model"]
    assert result["versions"]["onnxruntime"] and result["versions"]["numpy"] == np.__version__
    assert result["model"]["sha256"] == hashlib.sha256(I3RS.read_bytes()).hexdigest()
    assert result["model"]["kind"] == "i3rs" and result["model"]["metadata"]["kind"] == "i3rs"
    assert result["model"]["provider"] == "CPUExecutionProvider"
    assert result["config"]["frames"] == 8 and result["config"]["warmup"] == 2
    assert result["config"]["goal"] == [4.0, 0.0, 0.0] and result["config"]["providers"] == ["cpu"]
    assert len(result["per_frame"]["end_to_end_ms"]) == 8 and len(result["per_frame"]["bare_inference_ms"]) == 8


def test_bench_table_plot_profile_and_progress(i3rs_run):
    tmp, out, err = i3rs_run
    header = out.splitlines()[0]
    assert "Model" in header and "Provider" in header and "FPS" in header and "Ratio" in header
    rows = [line for line in out.splitlines() if line.startswith("ok ")]
    assert len(rows) == 3 and all("i3rs_small.onnx" in r and " cpu " in r for r in rows)
    assert "bare inference" in out and "pipelined" in out and "end_to_end" in out
    assert "end-to-end p50 / max(bare inference p50, safety costmap + check p50" in out
    assert "bench: single-stream" in err and "8/8" in err  # progress on stderr
    img = cv2.imread(str(tmp / "r.png"))
    assert img is not None and img.shape[0] >= 400 and img.shape[1] >= 600
    assert img.std() > 10  # something was drawn
    lines = [json.loads(line) for line in (tmp / "r.jsonl").read_text().splitlines()]
    assert [d["run"] for d in lines].count("single_stream") == 8
    assert [d["run"] for d in lines].count("bare_inference") == 8
    assert {"preprocess", "inference", "decode", "end_to_end"} <= set(lines[0]["stages_ms"])


def test_bench_e3rs_and_queue_depth_one(tmp_path, capsys):
    out = run_bench(
        capsys,
        "--model",
        E3RS,
        "--frames",
        4,
        "--warmup",
        1,
        "--provider",
        "cpu",
        "--queue-depth",
        1,
        "--json",
        tmp_path / "e.json",
    ).out
    result = json.loads((tmp_path / "e.json").read_text())
    assert result["model"]["kind"] == "e3rs" and result["pipelined"]["queue_depth"] == 1
    assert result["bare_inference"]["count"] == 4 and "e3rs_small.onnx" in out


def test_bench_classical_astar(tmp_path, capsys):
    out = run_bench(
        capsys,
        "--model",
        "astar",
        "--frames",
        3,
        "--warmup",
        1,
        "--width",
        160,
        "--height",
        112,
        "--json",
        tmp_path / "a.json",
        "--plot",
        tmp_path / "a.png",
    ).out
    result = json.loads((tmp_path / "a.json").read_text())
    assert result["bare_inference"] is None and result["overhead_ratio"] is None
    assert {"costmap", "inference", "end_to_end"} <= set(result["stages"])
    assert result["model"]["sha256"] is None and result["pipelined"]["frames"] == 3
    rows = [line for line in out.splitlines() if line.startswith("ok ")]
    assert len(rows) == 2 and all("astar" in r for r in rows) and not any("bare inference" in r for r in rows)
    assert cv2.imread(str(tmp_path / "a.png")) is not None


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (("--model", "missing.onnx"), "does not exist"),
        (("--provider", "gpu,cpu"), "unknown execution provider"),
        (("--goal", "4,x,0"), "--goal takes"),
        (("--goal", "1,2,3,4"), "--goal takes"),
        (("--camera", "nowhere"), "unknown camera"),
        (("--warmup", "-1"), "--warmup"),
        (("--json", "/nonexistent-folder/r.json"), "does not exist"),
        (("--plot", "out.jpg"), ".png"),
    ],
)
def test_user_errors_are_one_line(argv, fragment):
    args = bench_args("--frames", 2, "--warmup", 0, "--provider", "cpu", *argv)
    with pytest.raises(S2P2Error) as info:
        args.run(args)
    message = str(info.value)
    assert fragment in message and "\n" not in message


def test_corrupt_model_is_one_line(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx model")
    args = bench_args("--model", bad, "--frames", 2, "--provider", "cpu")
    with pytest.raises(S2P2Error) as info:
        args.run(args)
    assert "\n" not in str(info.value)


def test_parsers():
    assert parse_goal_text("4,0,0").x == 4.0 and parse_goal_text(" 1.5, -2 ").theta == 0.0
    assert parse_providers("CUDA, cpu") == ("cuda", "cpu")
    for bad in ("nan,0", "4", "4,0,0,0", "a,b"):
        with pytest.raises(GoalError, match="--goal"):
            parse_goal_text(bad)
    with pytest.raises(ValueError):
        parse_providers(",")


def test_plot_without_matplotlib_is_one_line_before_the_run(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib now raises ImportError
    args = bench_args("--frames", 2, "--warmup", 0, "--provider", "cpu", "--plot", tmp_path / "p.png")
    with pytest.raises(S2P2Error) as info:
        args.run(args)
    assert "pip install 's2p2-edge[plot]'" in str(info.value) and "\n" not in str(info.value)
    assert not (tmp_path / "p.png").exists()
