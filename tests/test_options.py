"""The typed option tables (s2p2_edge.options): every command's table reads a TOML file as its command line
reads flags, and ServeConfig, BenchConfig and SimConfig come from a TOML file without argparse."""

from __future__ import annotations

import json
import math

import pytest

from s2p2_edge.bench import BenchConfig
from s2p2_edge.bench_options import BENCH_OPTIONS
from s2p2_edge.cli.serve import ECHO_OPTIONS
from s2p2_edge.errors import UsageError
from s2p2_edge.nav.sim import SimConfig
from s2p2_edge.nav.sim_options import SIM_OPTIONS
from s2p2_edge.options import FLAG, LIST, OPTIONAL, Option, Options
from s2p2_edge.serve import ServeConfig
from s2p2_edge.serve.options import SERVE_OPTIONS

TABLES = {"serve": SERVE_OPTIONS, "bench": BENCH_OPTIONS, "sim": SIM_OPTIONS, "echo": ECHO_OPTIONS}


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(str(value))  # a TOML basic string


@pytest.mark.parametrize("command", sorted(TABLES))
def test_every_default_written_in_a_file_reads_back_as_itself(command, tmp_path):
    """A file that writes each option's default as it would be typed (a number as a TOML number) is read
    back to the same values: a numeric option that refused a TOML number, or a list that lost its items,
    fails here."""
    table = TABLES[command]
    lines = []
    for option in table:
        if option.default is None or option.kind == OPTIONAL:
            continue
        value = option.default
        if option.kind == LIST or isinstance(value, tuple):
            value = list(value) if option.kind == LIST else ",".join(value)
        lines.append(f"{option.key} = {_toml(value)}")
    f = tmp_path / "all.toml"
    f.write_text("\n".join(lines) + "\n")
    read = table.from_toml(f)
    defaults = table.defaults()
    for target, value in read.items():
        expected = defaults[target]
        assert value == (list(expected) if isinstance(expected, list) else expected), target


def test_a_file_s_values_are_checked_and_the_command_line_wins(tmp_path):
    table = Options(
        [
            Option("deadline", parse=float, default=None),
            Option("listen", kind=LIST, default=()),
            Option("insecure", kind=FLAG, default=False),
            Option("mode", choices=("peer", "client")),
        ]
    )
    f = tmp_path / "c.toml"
    f.write_text('deadline = 0.3\nlisten = ["a", "b"]\ninsecure = true\nmode = "client"\n')
    assert table.resolve(f, {"listen": ["c"]}) == {"deadline": 0.3, "listen": ["c"], "insecure": True, "mode": "client"}
    for line, words in (
        ('mode = "router"', "not one of"),
        ("deadline = true", "number"),
        ('listen = "a"', "array"),
        ("insecure = 1", "boolean"),
        ("unknown = 1", "unknown key"),
    ):
        f.write_text(line + "\n")
        with pytest.raises(UsageError, match=words):
            table.from_toml(f)
    with pytest.raises(ValueError, match="twice"):
        Options([Option("a"), Option("a")])


def test_bench_and_sim_configurations_come_from_a_file(tmp_path):
    f = tmp_path / "bench.toml"
    f.write_text(
        'model = "astar"\ncamera = "synthetic:2"\nframes = 3\nwarmup = 0\ngoal = "3,1"\nprovider = "cpu"\n'
        "no_overlap = true\n"
    )
    config = BenchConfig.from_toml(f, {"frames": 5})
    assert (config.model, config.camera, config.frames, config.warmup) == ("astar", "synthetic:2", 5, 0)
    assert (config.goal.x, config.goal.y, config.providers, config.overlap) == (3.0, 1.0, ("cpu",), False)
    f.write_text('goal = "40,0"\n')
    with pytest.raises(UsageError, match="planning window"):
        BenchConfig.from_toml(f)
    f = tmp_path / "sim.toml"
    f.write_text('scene = "outdoor"\nseed = 3\nnoise = 0.05\nfollower = "pursuit"\nglobal_planner = "astar"\n')
    world = SimConfig.from_toml(f)
    assert (world.scene, world.seed, world.label_noise, world.follower, world.global_planner) == (
        "outdoor",
        3,
        0.05,
        "pursuit",
        "astar",
    )
    f.write_text("noise = 2\n")
    with pytest.raises(UsageError, match="noise"):
        SimConfig.from_toml(f)


def test_serve_config_from_a_file_refuses_what_serve_refuses(tmp_path):
    f = tmp_path / "serve.toml"
    f.write_text('listen = ["tcp/0.0.0.0:7447"]\n')
    with pytest.raises(UsageError, match="tcp/0.0.0.0:7447"):
        ServeConfig.from_toml(f)
    f.write_text("deadline = 100\n")
    with pytest.raises(UsageError, match="deadline"):
        ServeConfig.from_toml(f)
    f.write_text('goal = "3,0"\ngoal_world = "10,0"\n')
    with pytest.raises(UsageError, match="not both"):
        ServeConfig.from_toml(f)
    f.write_text('mount = "0.52,10"\nfootprint = "1.1,0.6"\n')
    config = ServeConfig.from_toml(f)
    assert config.mount.height == 0.52 and math.isclose(config.mount.pitch, math.radians(10))
    assert config.footprint.length_m == 1.1 and config.footprint.width_m == 0.6


def test_ppg_eval_and_export_configurations_come_from_a_file(tmp_path):
    from s2p2_edge.eval_options import EVAL_OPTIONS
    from s2p2_edge.export_options import EXPORT_OPTIONS, export_request
    from s2p2_edge.ppg.options import PPG_OPTIONS, ppg_config

    f = tmp_path / "ppg.toml"
    f.write_text(
        'camera = "synthetic:3"\nout = "ds"\ninput_size = "128x192"\nsafe_labels = true\nlabel_margin = 0.3\n'
        "detour_goals = 0.6\nnoise = 0.05\n"
    )
    values = PPG_OPTIONS.resolve(f, {"goals_per_frame": 2})
    config = ppg_config(values)
    assert (config.height, config.width, config.safe_labels, config.label_margin_m) == (128, 192, True, 0.3)
    assert (config.goals_per_frame, config.goals.detour_fraction, config.segmentation.noise) == (2, 0.6, 0.05)
    assert values["camera"] == "synthetic:3" and values["out"] == "ds"
    f.write_text('out = "ds"\nlabel_margin = 2\n')
    with pytest.raises(UsageError, match="label_margin"):
        PPG_OPTIONS.resolve(f)
    f.write_text('out = "ds"\ninput_size = "128"\n')
    with pytest.raises(UsageError, match="input-size"):
        ppg_config(PPG_OPTIONS.resolve(f))
    with pytest.raises(UsageError, match="--out"):
        PPG_OPTIONS.resolve(None, {})

    f = tmp_path / "eval.toml"
    f.write_text('model = "astar"\ndataset = "ds"\nsplit = "all"\nno_ablation = true\n')
    values = EVAL_OPTIONS.resolve(f, {"max_samples": 5})
    assert (values["model"], values["split"], values["no_ablation"], values["max_samples"]) == ("astar", "all", True, 5)
    f.write_text('model = "astar"\ndataset = "ds"\nsplit = "everything"\n')
    with pytest.raises(UsageError, match="split"):
        EVAL_OPTIONS.resolve(f)

    f = tmp_path / "export.toml"
    f.write_text('checkpoint = "x.pt"\nout = "x.onnx"\nprecision = "fp16"\nopset = 18\n')
    request = export_request(EXPORT_OPTIONS.resolve(f))
    assert (request.source, request.out, request.precision, request.opset) == ("x.pt", "x.onnx", "fp16", 18)
    f.write_text('checkpoint = "x.pt"\nout = "x.onnx"\nprecision = "int8"\n')
    with pytest.raises(UsageError, match="calibration"):
        export_request(EXPORT_OPTIONS.resolve(f))
    f.write_text('run = "runs/a"\ncheckpoint = "x.pt"\nout = "x.onnx"\n')
    with pytest.raises(UsageError, match="one of --run"):
        export_request(EXPORT_OPTIONS.resolve(f))
