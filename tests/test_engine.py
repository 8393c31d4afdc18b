"""The runtime engine and the Planner facade, on ONNX graphs built by hand (no torch needed).

The hand-made "I3RS" maps the goal (x, y) linearly to 25 nodes on the straight line from the
robot to the goal: a real ONNX model with the S2P2 metadata, so loading, checking, preprocessing,
decoding and the depth check all run for real.
"""

import math
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx", reason="onnx (training extra) builds the test graphs")
from onnx import TensorProto, helper  # noqa: E402

from s2p2_edge.engine import EngineConfig, InferenceEngine  # noqa: E402
from s2p2_edge.geometry import Pose2D  # noqa: E402
from s2p2_edge.model_meta import MODEL_KINDS, ModelError, build_metadata  # noqa: E402
from s2p2_edge.planner import make_path_planner  # noqa: E402
from s2p2_edge.sources import make_source, read_frames  # noqa: E402
from s2p2_edge.sources.synthetic import SyntheticConfig, SyntheticSource  # noqa: E402

H, W = 64, 96


def straight_i3rs(path, height=H, width=W, metadata=True, inputs=("rgb", "depth", "goal"), kind="i3rs"):
    k = (np.arange(1, 26) / 25.0).astype(np.float32)
    weights = np.zeros((3, 50), np.float32)
    weights[0, 0::2] = k  # node_k = k/25 * (x, y)
    weights[1, 1::2] = k
    images = [n for n in inputs if n != "goal"]  # each image input reaches the output (times zero)
    nodes = [
        helper.make_node("MatMul", ["goal", "W"], ["flat"]),
        helper.make_node("Reshape", ["flat", "shape"], ["raw_nodes"]),
        *[helper.make_node("ReduceMean", [n], [f"m_{n}"], keepdims=0) for n in images],
        helper.make_node("Sum", [f"m_{n}" for n in images], ["m"]),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["raw_nodes", "z"], ["path_nodes"]),
    ]
    shapes = MODEL_KINDS.get("i3rs").inputs
    graph = helper.make_graph(
        nodes,
        "straight",
        [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["B", shapes[n][1], height, width]) for n in images]
        + [helper.make_tensor_value_info("goal", TensorProto.FLOAT, ["B", 3])],
        [helper.make_tensor_value_info("path_nodes", TensorProto.FLOAT, ["B", 25, 2])],
        [
            helper.make_tensor("W", TensorProto.FLOAT, [3, 50], weights.ravel()),
            helper.make_tensor("shape", TensorProto.INT64, [3], [-1, 25, 2]),
            helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    if metadata:
        props = build_metadata(
            kind,
            list(inputs),
            ["path_nodes"],
            height,
            width,
            config_hash="abc123",
            package_version="test",
            git_commit="deadbeef",
        )
        helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return path


@pytest.fixture
def model_file(tmp_path):
    return straight_i3rs(tmp_path / "straight.onnx")


def test_engine_loads_checks_and_runs(model_file):
    engine = InferenceEngine(model_file, EngineConfig(providers=("tensorrt", "cuda", "cpu"), threads=1))
    assert engine.meta.kind == "i3rs" and engine.meta.raw["config_hash"] == "abc123"
    assert engine.meta.raw["git_commit"] == "deadbeef" and engine.provider == "CPUExecutionProvider"
    engine.warmup()
    feeds = engine.zero_inputs()
    feeds["goal"] = np.array([[5.0, 1.0, 0.0]], np.float32)
    out = engine.run(feeds)
    assert out.shape == (1, 25, 2)
    np.testing.assert_allclose(out[0, -1], [5.0, 1.0], atol=1e-6)


def test_onnxruntime_threads_sleep_between_runs_unless_asked_to_spin(model_file):
    def spinning(config):
        options = InferenceEngine(model_file, config).session.get_session_options()
        try:
            return options.get_session_config_entry("session.intra_op.allow_spinning")
        except RuntimeError:  # not set: onnxruntime's default, which spins
            return "default"

    assert spinning(EngineConfig(providers=("cpu",))) == "0"
    assert spinning(EngineConfig(providers=("cpu",), spin=True)) == "default"


def test_bad_model_files_are_refused_with_a_reason(tmp_path, model_file):
    with pytest.raises(ModelError, match="does not exist"):
        InferenceEngine(tmp_path / "missing.onnx")
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(model_file.read_bytes()[:200])
    with pytest.raises(ModelError, match="corrupt or truncated"):
        InferenceEngine(truncated)
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"not a model at all" * 20)
    with pytest.raises(ModelError, match="cannot load"):
        InferenceEngine(garbage)
    foreign = straight_i3rs(tmp_path / "foreign.onnx", metadata=False)
    with pytest.raises(ModelError, match="not an S2P2 model"):
        InferenceEngine(foreign)
    with pytest.raises(ModelError, match="e3rs model was asked for"):
        InferenceEngine(model_file, expected_kind="e3rs")
    with pytest.raises(ModelError, match="takes 64x96 images"):
        InferenceEngine(model_file, input_size=(224, 320))
    wrong_shape = straight_i3rs(tmp_path / "wrong.onnx", height=H, width=W)
    model = onnx.load(wrong_shape)
    model.graph.input[0].type.tensor_type.shape.dim[2].dim_value = 32  # rgb now 32 rows, metadata says 64
    onnx.save(model, wrong_shape)
    with pytest.raises(ModelError, match="input rgb has shape"):
        InferenceEngine(wrong_shape)
    with pytest.raises(ModelError, match="unknown execution provider"):
        EngineConfig(providers=("gpu",))


def test_a_geometry_input_is_the_depth_with_the_height_above_the_ground(tmp_path):
    """A model that takes ``geometry`` gets, per pixel, the depth input, the height of its point above the ground
    through the frame's mount (0 on the floor, up to the top of what stands on it) and the validity; its metadata
    must say which height range it was trained with."""
    from s2p2_edge import preprocess
    from s2p2_edge.frame import LABEL_DRIVABLE, LABEL_OBSTACLE

    path = straight_i3rs(tmp_path / "geometry.onnx", inputs=("rgb", "geometry", "goal"))
    planner = make_path_planner(str(path))
    with SyntheticSource(SyntheticConfig(seed=3, scene_kinds=("clutter",), depth_noise=False)) as src:
        frame = next(f for f in read_frames(src, 30) if (f.label == LABEL_OBSTACLE).mean() > 0.02)
    small, feeds = planner.preprocess(frame, Pose2D(3.0, 0.0, 0.0), frame.extrinsics)
    geometry = feeds["geometry"][0]
    assert set(feeds) == {"rgb", "geometry", "goal"} and geometry.shape == (3, H, W)
    np.testing.assert_array_equal(geometry[0], preprocess.depth_tensor(small.depth)[0])
    valid = geometry[2] > 0
    assert not geometry[1][~valid].any() and valid.mean() > 0.5
    label = small.label
    assert np.abs(np.median(geometry[1][valid & (label == LABEL_DRIVABLE)])) < 0.02
    assert np.median(geometry[1][valid & (label == LABEL_OBSTACLE)]) > 0.1
    assert planner.plan(frame, Pose2D(3.0, 0.5, 0.0)).path.points.shape == (25, 3)

    model = onnx.load(path)
    for prop in model.metadata_props:
        if prop.key == "s2p2.geometry_height_m":
            prop.value = "[-1.0, 3.0]"
    onnx.save(model, tmp_path / "other.onnx")
    with pytest.raises(ModelError, match="geometry input made with other constants"):
        InferenceEngine(tmp_path / "other.onnx")


def test_learned_planner_on_synthetic_frames(model_file):
    planner = make_path_planner(str(model_file))
    with SyntheticSource(SyntheticConfig(seed=2, scene_kinds=("plaza",))) as src:
        frames = list(read_frames(src, 3))
    for f in frames:
        plan = planner.plan(f, Pose2D(3.0, 0.5, 0.0))
        assert plan.path.points.shape == (25, 3) and np.isfinite(plan.path.points).all()
        assert {"calibration", "preprocess", "inference", "decode"} <= set(plan.timings)
        if plan.path.ok:
            np.testing.assert_allclose(plan.path.points[-1, :2], [3.0, 0.5], atol=1e-5)


def test_depth_check_rejects_a_path_through_an_obstacle(model_file):
    """A straight path into a wall: the camera sees the wall nearer than the ground at the nodes."""
    planner = make_path_planner(str(model_file))
    with SyntheticSource(SyntheticConfig(seed=0, scene_kinds=("corridor",), depth_noise=False)) as src:
        for f in read_frames(src, 60):
            wall_ahead = np.median(f.depth[: f.height // 3, f.width // 3 : 2 * f.width // 3])
            if 1.5 < wall_ahead < 6.0:
                break
    plan = planner.plan(f, Pose2D(9.5, 0.0, 0.0))  # beyond the wall
    assert not plan.path.ok and "nearer surface" in plan.path.reason


def test_classical_planner_through_the_same_call(gmrpd):
    planner = make_path_planner("astar")
    with make_source(f"dir:{gmrpd}") as src:
        frame = src.read().resized(320, 180)
    plan = planner.plan(frame, Pose2D(2.5, 0.0, 0.0))
    assert plan.path.points.shape == (25, 3)
    assert plan.path.ok, plan.path.reason
    assert plan.extrinsics is not None and 0.45 <= plan.extrinsics.height <= 0.6
    assert np.isfinite(plan.path.points).all() and math.isclose(plan.path.points[-1, 0], 2.5, abs_tol=0.2)


def test_learned_planner_on_real_frames(model_file, gmrpd):
    planner = make_path_planner(str(model_file))
    with make_source(f"dir:{gmrpd}") as src:
        for frame in read_frames(src):
            plan = planner.plan(frame, Pose2D(2.0, 0.0, 0.0))
            assert plan.path.points.shape == (25, 3) and np.isfinite(plan.path.points).all()


EMBEDDED = Path(__file__).resolve().parents[1] / "s2p2_edge" / "weights"


@pytest.mark.parametrize("name,kind", [("e3rs_small.onnx", "e3rs"), ("i3rs_small.onnx", "i3rs")])
def test_embedded_models_plan_on_synthetic_and_real_frames(name, kind, gmrpd):
    """The committed default models load, pass their checks and give 25 finite points, or a reason."""
    planner = make_path_planner(str(EMBEDDED / name), engine=EngineConfig(providers=("cpu",), threads=1))
    assert planner.engine.meta.kind == kind
    with SyntheticSource(SyntheticConfig(seed=9)) as src:
        frames = list(read_frames(src, 4))
    with make_source(f"dir:{gmrpd}") as src:
        frames += list(read_frames(src))
    planned = 0
    for f in frames:
        plan = planner.plan(f, Pose2D(3.0, 0.0, 0.0))
        assert plan.path.points.shape == (25, 3)
        if plan.path.ok:
            planned += 1
            assert np.isfinite(plan.path.points).all()
        else:
            assert plan.path.reason
    assert planned >= 2


def test_eval_command_runs_onnx_models_and_classical_planners(tmp_path):
    """`s2p2-edge eval` on an ONNX model and on astar, through the runtime (no torch involved)."""
    import json
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[1]
    data = tmp_path / "ds"

    def run(*a):
        return subprocess.run(
            [sys.executable, "-m", "s2p2_edge", *map(str, a)],
            capture_output=True,  # noqa
            text=True,
            timeout=300,
            cwd=repo,
        )

    r = run(
        "ppg",
        "--camera",
        "synthetic:8",
        "--frames",
        6,
        "--goals-per-frame",
        2,
        "--input-size",
        "64x96",
        "--label-margin",  # the paper's labels: A*'s shortest paths, as astar below plans them
        0,
        "--workers",
        1,
        "--out",
        data,
    )
    assert r.returncode == 0, r.stderr
    model = straight_i3rs(tmp_path / "straight.onnx")
    for name in (model, "astar"):
        out = tmp_path / "result.json"
        r = run("eval", "--model", name, "--dataset", data, "--split", "all", "--json", out)
        assert r.returncode == 0, r.stderr
        assert "PPG A*" in r.stdout and "SR" in r.stdout
        result = json.loads(out.read_text())
        assert result["samples"] == 12 and 0.0 <= result["sr"] <= 1.0
    # astar through the facade plans on the teacher's own costmaps (the stored segmentation): same results
    assert result["sr"] == pytest.approx(result["teacher_sr"], abs=1e-9)
    assert result["tc"] == pytest.approx(result["teacher_tc"], abs=1e-6)  # nodes are stored as float32
    # the same run from a configuration file (eval --config): the same result
    config = tmp_path / "eval.toml"
    config.write_text(f'model = "astar"\ndataset = "{data}"\nsplit = "all"\n')
    r = run("eval", "--config", config, "--json", tmp_path / "from_file.json")
    assert r.returncode == 0, r.stderr
    from_file = json.loads((tmp_path / "from_file.json").read_text())
    assert {k: from_file[k] for k in ("samples", "sr", "tc")} == {k: result[k] for k in ("samples", "sr", "tc")}
    r = run("eval", "--model", tmp_path / "missing.onnx", "--dataset", data)
    assert r.returncode == 2 and "does not exist" in r.stderr


# --------------------------------------------------------------------------- output and input shapes at load (issue 12)


def i3rs_graph(
    path,
    dims=(25, 2),
    declared=None,
    out_type=TensorProto.FLOAT,
    goal_type=TensorProto.FLOAT,
    rgb_shape=("B", 3, H, W),
    nodes=25,
):
    """An I3RS-labelled graph whose path_nodes output is Reshape(goal @ W) to (-1, *dims), declared ``declared``."""
    size = int(np.prod(dims))
    ops = [
        helper.make_node("Cast", ["goal"], ["goal_f"], to=TensorProto.FLOAT),
        helper.make_node("MatMul", ["goal_f", "W"], ["flat"]),
        helper.make_node("Reshape", ["flat", "shape"], ["raw"]),
        helper.make_node("ReduceMean", ["rgb"], ["m_rgb"], keepdims=0),
        helper.make_node("ReduceMean", ["depth"], ["m_depth"], keepdims=0),
        helper.make_node("Add", ["m_rgb", "m_depth"], ["m"]),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["raw", "z"], ["sum"]),
        helper.make_node("Cast", ["sum"], ["path_nodes"], to=out_type),
    ]
    graph = helper.make_graph(
        ops,
        "i3rs_shapes",
        [
            helper.make_tensor_value_info("rgb", TensorProto.FLOAT, list(rgb_shape)),
            helper.make_tensor_value_info("depth", TensorProto.FLOAT, ["B", 1, H, W]),
            helper.make_tensor_value_info("goal", goal_type, ["B", 3]),
        ],
        [helper.make_tensor_value_info("path_nodes", out_type, list(declared or ("B", *dims)))],
        [
            helper.make_tensor("W", TensorProto.FLOAT, [3, size], np.ones(3 * size, np.float32)),
            helper.make_tensor("shape", TensorProto.INT64, [1 + len(dims)], [-1, *dims]),
            helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    helper.set_model_props(model, build_metadata("i3rs", ["rgb", "depth", "goal"], ["path_nodes"], H, W, nodes=nodes))
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return path


def e3rs_graph(path, channels=2, pool=1, image=("B", 3, H, W)):
    """An E3RS-labelled graph: path_logits = the first ``channels`` image channels, average-pooled by ``pool``."""
    ops = [
        helper.make_node("Slice", ["rgb", "starts", "ends", "axes"], ["sliced"]),
        helper.make_node("Mul", ["goal_mask", "zero"], ["z"]),
        helper.make_node("Add", ["sliced", "z"], ["logits"]),
        helper.make_node("AveragePool", ["logits"], ["path_logits"], kernel_shape=[pool, pool], strides=[pool, pool]),
    ]
    graph = helper.make_graph(
        ops,
        "e3rs_shapes",
        [
            helper.make_tensor_value_info("rgb", TensorProto.FLOAT, list(image)),
            helper.make_tensor_value_info("goal_mask", TensorProto.FLOAT, [image[0], 1, *image[2:]]),
        ],
        [helper.make_tensor_value_info("path_logits", TensorProto.FLOAT, ["B", "C", "OH", "OW"])],  # inferred
        [
            helper.make_tensor("starts", TensorProto.INT64, [1], [0]),
            helper.make_tensor("ends", TensorProto.INT64, [1], [channels]),
            helper.make_tensor("axes", TensorProto.INT64, [1], [1]),
            helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0]),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    helper.set_model_props(model, build_metadata("e3rs", ["rgb", "goal_mask"], ["path_logits"], H, W))
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return path


@pytest.mark.parametrize(
    "dims,declared,match",
    [
        ((10, 3), None, r"output path_nodes has shape \(B, 10, 3\), but an i3rs model must output \(batch, 25, 2\)"),
        ((25, 3), None, r"shape \(B, 25, 3\).*\(batch, 25, 2\): 25 path nodes"),
        ((50,), None, r"shape \(B, 50\)"),
        ((25, 2), (4, 25, 2), r"shape \(4, 25, 2\)"),  # a fixed batch of 4: the runtime feeds one frame
    ],
)
def test_i3rs_outputs_of_the_wrong_shape_are_refused_at_load(tmp_path, dims, declared, match):
    """Issue 12: a (B, 10, 3) model loaded, and then every frame silently fell back."""
    model = i3rs_graph(tmp_path / "bad.onnx", dims, declared)
    with pytest.raises(ModelError, match=match):
        InferenceEngine(model, EngineConfig(providers=("cpu",), threads=1))
    with pytest.raises(ModelError, match=match):
        make_path_planner(str(model), engine=EngineConfig(providers=("cpu",), threads=1))


def test_shapes_and_types_that_fit_load(tmp_path):
    cpu = EngineConfig(providers=("cpu",), threads=1)
    for name, kwargs in {
        "plain": {},
        "batch1": dict(declared=(1, 25, 2)),
        "open_image": dict(rgb_shape=("B", 3, "h", "w")),
    }.items():
        engine = InferenceEngine(i3rs_graph(tmp_path / f"{name}.onnx", **kwargs), cpu)
        assert engine.run(engine.zero_inputs()).shape == (1, 25, 2)
    engine = InferenceEngine(e3rs_graph(tmp_path / "e3rs.onnx"), cpu)
    assert engine.run(engine.zero_inputs()).shape == (1, 2, H, W)
    engine = InferenceEngine(e3rs_graph(tmp_path / "e3rs_open.onnx", image=("B", 3, "h", "w")), cpu)  # test run
    assert engine.run(engine.zero_inputs()).shape == (1, 2, H, W)


def test_e3rs_outputs_and_bad_inputs_are_refused_at_load(tmp_path):
    cpu = EngineConfig(providers=("cpu",), threads=1)
    cases = [
        (
            e3rs_graph(tmp_path / "one.onnx", channels=1),
            rf"output path_logits has shape \(B, 1, {H}, {W}\), but an e3rs model must output \(batch, 2, {H}, {W}\): "
            r"two-class path logits at the input resolution",
        ),
        (e3rs_graph(tmp_path / "half.onnx", pool=2), rf"shape \(B, 2, {H // 2}, {W // 2}\)"),
        (
            e3rs_graph(tmp_path / "half_open.onnx", pool=2, image=("B", 3, "h", "w")),
            rf"gave \(on a test run\) shape \(1, 2, {H // 2}, {W // 2}\)",
        ),
        (
            e3rs_graph(tmp_path / "wrong_input.onnx", image=("B", 3, H, 2 * W)),
            rf"input rgb has shape \(B, 3, {H}, {2 * W}\), expected \(batch, 3, {H}, {W}\) for {H}x{W} images",
        ),
        (e3rs_graph(tmp_path / "batch2.onnx", image=(2, 3, H, W)), r"input rgb has shape \(2, 3,"),
        (i3rs_graph(tmp_path / "int_out.onnx", out_type=TensorProto.INT64), r"output path_nodes is tensor\(int64\)"),
        (
            i3rs_graph(tmp_path / "double_in.onnx", goal_type=TensorProto.DOUBLE),
            r"input goal is tensor\(double\); the runtime feeds tensor\(float\)",
        ),
        (
            i3rs_graph(tmp_path / "ten_nodes.onnx", dims=(10, 2), nodes=10),
            r"has 10 path nodes; this runtime decodes 25",
        ),
    ]
    for model, match in cases:
        with pytest.raises(ModelError, match=match):
            InferenceEngine(model, cpu)


def test_shape_checks_agree_with_the_decoder():
    from s2p2_edge.decode import N_POINTS
    from s2p2_edge.model_meta import NODES, model_kind, shape_mismatch

    assert NODES == N_POINTS and model_kind("i3rs").outputs["path_nodes"] == ("B", N_POINTS, 2)
    assert shape_mismatch(["B", 25, 2], ("B", 25, 2)) == (False, False)
    assert shape_mismatch([None, 25, 2], ("B", 25, 2)) == (False, False)
    assert shape_mismatch(["B", None, 2], ("B", 25, 2)) == (False, True)
    assert shape_mismatch([], ("B", 25, 2)) == (True, False)


@pytest.mark.parametrize("name,kind", [("e3rs_small.onnx", "e3rs"), ("i3rs_small.onnx", "i3rs")])
def test_embedded_models_pass_the_shape_checks(name, kind):
    engine = InferenceEngine(EMBEDDED / name, EngineConfig(providers=("cpu",), threads=1), expected_kind=kind)
    out = engine.run(engine.zero_inputs())
    meta = engine.meta
    assert out.shape == ((1, 2, meta.input_height, meta.input_width) if kind == "e3rs" else (1, 25, 2))


def test_a_new_model_kind_is_one_registration_for_the_runtime(tmp_path):
    """A kind the runtime has never seen (here: nodes straight to the goal, decoded as they come), registered
    once (model_meta.MODEL_KINDS): its file loads with its metadata and graph checked against the kind's
    tensors and plans through the kind's decoding; a runtime without the registration refuses it at load."""
    from s2p2_edge.decode import nodes_to_path
    from s2p2_edge.model_meta import MODEL_KINDS, ModelKind, model_kind

    spec = ModelKind(
        "straight",
        inputs=dict(model_kind("i3rs").inputs),
        outputs={"path_nodes": ("B", 25, 2)},
        output_meaning={"path_nodes": "25 nodes to the goal"},
        plans=True,
        extra_metadata=("nodes",),
        image_inputs=("rgb", "depth"),
        decode=lambda out, small, mount, goal: nodes_to_path(out),
        ablation=("blind_node_diff_m", lambda a, b: (float(np.abs(a - b).max()), 1.0), float("nan")),
    )
    MODEL_KINDS.register(spec)
    path = straight_i3rs(tmp_path / "straight.onnx", kind="straight")  # its exporter writes its metadata
    MODEL_KINDS.unregister("straight")
    with pytest.raises(ModelError, match="unknown kind 'straight'"):  # a runtime that does not know it
        make_path_planner(str(path))
    MODEL_KINDS.register(spec)
    try:
        planner = make_path_planner(str(path), engine=EngineConfig(providers=("cpu",), threads=1))
        assert planner.engine.meta.spec is spec and planner.name.startswith("straight:")
        with SyntheticSource(SyntheticConfig(seed=4, width=W, height=H)) as src:
            frame = src.read()
        plan = planner.plan(frame, Pose2D(2.5, 0.5, 0.0))
        assert plan.path.ok and plan.path.nodes[-1] == pytest.approx((2.5, 0.5), abs=1e-5)
    finally:
        MODEL_KINDS.unregister("straight")
