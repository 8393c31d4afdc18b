"""E3RS / I3RS / RTFNet / ResNet: shapes, input checks, fusion, feedback, trainability, size, export."""

import pytest
import torch

from s2p2_edge_train.config import ModelConfig, build_model  # noqa: E402
from s2p2_edge_train.e3rs import E3RS  # noqa: E402
from s2p2_edge.train_options import HEADS, MODALITIES  # noqa: E402
from s2p2_edge_train.i3rs import I3RS  # noqa: E402
from s2p2_edge_train.losses import e3rs_loss, i3rs_loss  # noqa: E402
from s2p2_edge_train.onnx_export import GraphModule  # noqa: E402
from s2p2_edge_train.resnet import ResNetEncoder, scale_channels  # noqa: E402
from s2p2_edge_train.rtfnet import RTFNet  # noqa: E402

H, W = 64, 96  # smallest handy multiple-of-32 input
TINY = 0.125  # width multiplier for fast tests


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """Tiny models run about as fast on one thread, while two OpenMP threads on a busy
    2-core machine spin-wait and run ~10x slower; restore the setting afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def count(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def inputs(batch: int = 2, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randn(batch, 3, H, W, generator=g)
    depth = torch.rand(batch, 1, H, W, generator=g)
    goal_mask = torch.zeros(batch, 1, H, W)
    goal_mask[:, :, 10:14, 40:44] = 1.0
    goal = torch.tensor([[4.0, 1.0, 0.2], [3.0, -1.5, -0.5]])[:batch]
    return rgb, depth, goal_mask, goal


# --------------------------------------------------------------------------- shapes / config


@pytest.mark.parametrize("depth", [18, 50])
def test_e3rs_forward_shape(depth):
    torch.manual_seed(0)
    model = build_model(ModelConfig(kind="e3rs", depth=depth, width=TINY, input_height=H, input_width=W))
    rgb, _, goal_mask, _ = inputs()
    logits = model(rgb, goal_mask)
    assert logits.shape == (2, 2, H, W)
    assert torch.isfinite(logits).all()


@pytest.mark.parametrize("modality", MODALITIES)
@pytest.mark.parametrize("head", HEADS)
def test_i3rs_forward_shape(modality, head):
    torch.manual_seed(0)
    model = build_model(
        ModelConfig(kind="i3rs", depth=18, width=TINY, modality=modality, head=head, hidden=32, coord_dim=16)
    )
    rgb, depth, _, goal = inputs()
    if modality == "rgbg":  # its second stream takes the 3-channel geometry input
        depth = torch.cat([depth, torch.rand_like(depth), (depth > 0).float()], dim=1)
    nodes = model(rgb, depth, goal)
    assert nodes.shape == (2, 25, 2)
    assert torch.isfinite(nodes).all()


def test_i3rs_depth50_and_node_count():
    torch.manual_seed(0)
    model = I3RS(depth=50, width=TINY, nodes=7, hidden=32, coord_dim=16)
    rgb, depth, _, goal = inputs()
    assert model(rgb, depth, goal).shape == (2, 7, 2)


@pytest.mark.parametrize("size", [(60, 96), (64, 100), (48, 320)])
def test_input_size_not_multiple_of_32_rejected(size):
    torch.manual_seed(0)
    h, w = size
    with pytest.raises(ValueError, match="multiples of 32"):
        E3RS(18, TINY)(torch.randn(1, 3, h, w), torch.zeros(1, 1, h, w))
    for modality in MODALITIES:
        with pytest.raises(ValueError, match="multiples of 32"):
            I3RS(18, TINY, modality=modality)(torch.randn(1, 3, h, w), torch.rand(1, 1, h, w), torch.zeros(1, 3))
    with pytest.raises(ValueError, match="multiples of 32"):
        ModelConfig(kind="e3rs", input_height=h, input_width=w)


def test_wrong_channels_and_goal_shape_rejected():
    torch.manual_seed(0)
    with pytest.raises(ValueError, match=r"\(B, 1, H, W\)"):
        E3RS(18, TINY)(torch.randn(1, 3, H, W), torch.zeros(1, 3, H, W))
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        I3RS(18, TINY)(torch.randn(1, 3, H, W), torch.rand(1, 1, H, W), torch.zeros(1, 2))


def test_config_roundtrip_and_validation():
    cfg = ModelConfig(kind="i3rs", depth=34, width=0.25, modality="depth", head="fc", hidden=128)
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.to_dict()["input_height"] == 224 and cfg.to_dict()["input_width"] == 320
    bad = [
        dict(kind="segnet"),
        dict(depth=101),
        dict(width=0.0),
        dict(width="1"),
        dict(nodes=0),
        dict(modality="thermal"),
        dict(head="gru"),
        dict(hidden=1.5),
    ]
    for changes in bad:
        with pytest.raises(ValueError):
            ModelConfig(**changes)
    with pytest.raises(ValueError, match="unknown ModelConfig keys"):
        ModelConfig.from_dict({"kind": "e3rs", "colour": True})
    assert isinstance(build_model(ModelConfig(kind="i3rs", depth=18, width=TINY, head="fc")), I3RS)
    # a configuration written before visual_relu existed was trained with the ReLU
    old = {k: v for k, v in ModelConfig(kind="i3rs").to_dict().items() if k != "visual_relu"}
    assert ModelConfig.from_dict(old).visual_relu is True and ModelConfig().visual_relu is False
    with pytest.raises(ValueError):
        ModelConfig(visual_relu=1)


def test_visual_vector_cannot_die():
    """The pooled top feature is a mean of ReLU outputs: non-negative, with an offset far larger than its
    variation across images. Behind Linear + ReLU (the first embedded I3RS) about half the units are then
    zero on every image from the start; the default visual vector ends in the Linear layer."""
    torch.manual_seed(0)
    pooled = 2.0 + 0.3 * torch.randn(64, 64).abs()  # 64 "images" x 64 channels, as measured: mean ~2, std ~0.3
    old = I3RS(18, TINY, hidden=256, visual_relu=True)
    new = I3RS(18, TINY, hidden=256)
    assert old.visual[0].in_features == 64 and isinstance(new.visual[1], torch.nn.Identity)
    with torch.no_grad():
        dead_old = (old.visual(pooled) == 0).all(dim=0).float().mean()
        dead_new = (new.visual(pooled) == 0).all(dim=0).float().mean()
    assert 0.3 < dead_old < 0.7 and dead_new == 0


def test_resnet_stages_channels_and_strides():
    assert [scale_channels(64, w) for w in (1.0, 0.25, 0.125, 0.05)] == [64, 16, 8, 8]
    assert scale_channels(100, 1.0) == 104  # 12.5 rounds half-up to 13 x 8
    torch.manual_seed(0)
    enc = ResNetEncoder(depth=50, width=0.25, in_channels=5)
    assert enc.stem_channels == 16 and enc.channels == (64, 128, 256, 512)
    x = torch.randn(1, 5, H, W)
    s = enc.stem(x)
    assert s.shape == (1, 16, H // 2, W // 2)
    x = enc.maxpool(s)
    assert x.shape[2:] == (H // 4, W // 4)
    for layer, ch, stride in zip((enc.layer1, enc.layer2, enc.layer3, enc.layer4), enc.channels, (4, 8, 16, 32)):
        x = layer(x)
        assert x.shape == (1, ch, H // stride, W // stride)
    assert ResNetEncoder(18, 1.0).out_channels == 512


# --------------------------------------------------------------------------- RTFNet fusion


def test_rtfnet_second_stream_changes_output():
    torch.manual_seed(0)
    net = RTFNet(n_classes=2, depth=18, width=TINY).eval()
    a = torch.randn(1, 3, H, W)
    b1, b2 = torch.zeros(1, 1, H, W), torch.zeros(1, 1, H, W)
    b2[:, :, 20:30, 30:50] = 1.0
    with torch.no_grad():
        out1, out2 = net(a, b1), net(a, b2)
        top1, top2 = net.encode(a, b1), net.encode(a, b2)
        same = net(a, b1.clone())
    assert torch.equal(out1, same)  # deterministic in eval mode
    assert (out1 - out2).abs().max() > 1e-3 * out1.abs().max()
    assert (top1 - top2).abs().max() > 1e-3 * top1.abs().max()
    assert out1.shape == (1, 2, H, W) and top1.shape == (1, net.encoder.out_channels, H // 32, W // 32)


def test_rtfnet_fuses_after_stem_and_after_layer4():
    """Stream A's maxpool sees stem_A(a) + stem_B(b); stream B's layer4 output reaches the top feature."""
    torch.manual_seed(0)
    net = RTFNet(n_classes=2, depth=18, width=TINY).eval()
    enc = net.encoder
    a, b = torch.randn(1, 3, H, W), torch.rand(1, 1, H, W)
    seen = {}
    handle = enc.stream_a.maxpool.register_forward_hook(lambda m, inp, out: seen.update(pool_in=inp[0]))
    with torch.no_grad():
        top = net.encode(a, b)
        expected = enc.stream_a.stem(a) + enc.stream_b.stem(b)
    handle.remove()
    assert torch.allclose(seen["pool_in"], expected)

    handle = enc.stream_b.layer4.register_forward_hook(lambda m, inp, out: out + 1.0)
    with torch.no_grad():
        top_shifted = net.encode(a, b)
    handle.remove()
    assert torch.allclose(top_shifted, top + 1.0, atol=1e-5)  # the top fusion is a plain sum


# --------------------------------------------------------------------------- I3RS behaviour


def test_i3rs_inputs_that_matter():
    torch.manual_seed(0)
    rgb, depth, _, goal = inputs()
    depth2 = torch.rand_like(depth)
    rgb2 = torch.randn_like(rgb)
    goal2 = goal + torch.tensor([1.0, -2.0, 0.5])
    with torch.no_grad():
        m = I3RS(18, TINY, modality="rgbd").eval()
        assert not torch.allclose(m(rgb, depth, goal), m(rgb, depth2, goal))
        assert not torch.allclose(m(rgb, depth, goal), m(rgb, depth, goal2))
        m = I3RS(18, TINY, modality="rgb").eval()
        assert torch.equal(m(rgb, depth, goal), m(rgb, depth2, goal))
        assert torch.equal(m(rgb, depth, goal), m(rgb, None, goal))
        assert not torch.allclose(m(rgb, depth, goal), m(rgb2, depth, goal))
        m = I3RS(18, TINY, modality="depth").eval()
        assert torch.equal(m(rgb, depth, goal), m(rgb2, depth, goal))
        assert not torch.allclose(m(rgb, depth, goal), m(rgb, depth2, goal))


@pytest.mark.parametrize("head", ["many_to_many", "one_to_many"])
def test_lstm_heads_feed_back_their_outputs(head):
    """Step k's position input is step k-1's output; perturbing step 0's output moves later steps."""
    torch.manual_seed(0)
    model = I3RS(18, TINY, head=head).eval()
    rgb, depth, _, goal = inputs()
    fed = []
    handle = model.position_encoder.register_forward_hook(lambda m, inp, out: fed.append(inp[0].clone()))
    with torch.no_grad():
        nodes = model(rgb, depth, goal)
    handle.remove()
    assert len(fed) == 25
    assert torch.equal(fed[0], torch.zeros(2, 2))
    for k in range(1, 25):
        assert torch.allclose(fed[k] * model.position_scale, nodes[:, k - 1], atol=1e-5)

    # what each LSTM step sees besides the position: visual and goal every step, or only at step 0
    step_inputs = []
    handle = model.cell.register_forward_hook(lambda m, inp, out: step_inputs.append(inp[0].clone()))
    with torch.no_grad():
        visual = model.encode_image(rgb, depth)
        goal_feat = model.encode_goal(goal)
        model(rgb, depth, goal)
    handle.remove()
    hid = visual.shape[1]
    for k, x in enumerate(step_inputs):
        context = torch.cat([x[:, :hid], x[:, -goal_feat.shape[1] :]], dim=1)
        if k == 0 or head == "many_to_many":
            assert torch.allclose(context, torch.cat([visual, goal_feat], dim=1))
        else:
            assert torch.equal(context, torch.zeros_like(context))

    calls = []

    def nudge_first(module, inp, out):
        calls.append(1)
        return out + 0.05 if len(calls) == 1 else out

    handle = model.position_decoder.register_forward_hook(nudge_first)
    with torch.no_grad():
        nudged = model(rgb, depth, goal)
    handle.remove()
    assert torch.allclose(nudged[:, 0], nodes[:, 0] + 0.05 * model.position_scale, atol=1e-5)
    later_change = (nudged[:, 1:] - nodes[:, 1:]).abs().amax(dim=(1, 2))
    assert (later_change > 1e-4).all()

    # and the feedback is differentiable: step 1 has a gradient w.r.t. step 0's output
    out0 = {}

    def keep_first(module, inp, out):
        if "p" not in out0:
            out0["p"] = out
        return out

    handle = model.position_decoder.register_forward_hook(keep_first)
    nodes = model(rgb, depth, goal)
    handle.remove()
    (grad,) = torch.autograd.grad(nodes[:, 1].sum(), out0["p"])
    assert grad.abs().sum() > 0


# --------------------------------------------------------------------------- training


def _ground_batch(batch: int = 2):
    inv_depth = torch.linspace(0.1, 1.0, H).view(1, 1, H, 1).expand(batch, 1, H, W).contiguous()
    valid = torch.ones(batch, 1, H, W, dtype=torch.bool)
    # an affine "camera": u = 48 - 20 y, v = 60 - 10 x (pixels), w = 1
    P = torch.tensor([[0.0, -20.0, 0.0, 48.0], [-10.0, 0.0, 0.0, 60.0], [0.0, 0.0, 0.0, 1.0]]).expand(batch, 3, 4)
    return inv_depth, valid, P


def test_e3rs_few_steps_lower_loss():
    torch.manual_seed(0)
    model = E3RS(18, TINY)
    rgb, _, goal_mask, _ = inputs()
    target = torch.zeros(2, H, W, dtype=torch.long)
    target[:, 14:, 40:56] = 1
    inv_depth, valid, _ = _ground_batch()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(15):
        loss, parts = e3rs_loss(model(rgb, goal_mask), target, inv_depth, valid)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(torch.isfinite(v) for v in parts.values())
    assert sum(losses[-3:]) / 3 < 0.6 * losses[0]


@pytest.mark.parametrize("head", HEADS)
def test_i3rs_few_steps_lower_loss(head):
    torch.manual_seed(0)
    model = I3RS(18, TINY, head=head)
    rgb, depth, _, goal = inputs()
    target = torch.linspace(0, 1, 26)[1:].view(1, 25, 1) * goal[:, None, :2]  # straight line to the goal
    inv_depth, valid, P = _ground_batch()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(40):
        loss, parts = i3rs_loss(model(rgb, depth, goal), target, inv_depth, valid, P)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(torch.isfinite(v) for v in parts.values())
    assert sum(losses[-5:]) / 5 < 0.5 * losses[0], losses


# --------------------------------------------------------------------------- size and export

#: Parameter counts at width 1.0 (computed once with this code; see the report).
E3RS_50_PARAMS = 185_232_964
I3RS_50_PARAMS = 48_201_090  # rgbd, many_to_many, hidden 256, coord_dim 64
RESNET50_ENCODER = 23_508_032  # torchvision's resnet50 (25,557,032) minus its fc (2,049,000)
RESNET18_ENCODER = 11_176_512  # torchvision's resnet18 (11,689,512) minus its fc (513,000)


def test_rtfnet50_parameter_counts():
    with torch.device("meta"):  # full-size models without allocating their weights
        e3rs = E3RS(depth=50, width=1.0)
        i3rs = I3RS(depth=50, width=1.0)
        r18 = ResNetEncoder(18, 1.0)
    assert count(e3rs.net.encoder.stream_a) == RESNET50_ENCODER
    assert count(e3rs.net.encoder.stream_b) == RESNET50_ENCODER - 64 * 2 * 49  # 1-channel first conv
    assert count(r18) == RESNET18_ENCODER
    assert e3rs.net.decoder_channels == (1024, 512, 256, 128, 2)
    assert 180e6 < count(e3rs) < 190e6 and count(e3rs) == E3RS_50_PARAMS
    assert 47e6 < count(i3rs) < 50e6 and count(i3rs) == I3RS_50_PARAMS


def test_spatial_visual_vector_keeps_the_cells_and_the_image_size():
    """visual_pool='spatial' flattens the top feature's cells in place: its vector changes when a cell's
    content moves to another cell, and it takes only the image size it was built for."""
    torch.manual_seed(0)
    rgb, depth, _, goal = inputs()
    m = I3RS(18, TINY, visual_pool="spatial", image_size=(H, W)).eval()
    with torch.no_grad():
        assert m(rgb, depth, goal).shape == (2, 25, 2)
        top = m.backbone(rgb, depth)
        swapped = top.flip(dims=(3,))  # the same cells, left and right exchanged
        assert not torch.allclose(m.visual(top), m.visual(swapped), atol=1e-4)
        pooled = I3RS(18, TINY, image_size=(H, W)).eval()  # mean pooling cannot tell them apart
        assert torch.allclose(pooled.visual(top.mean(dim=(2, 3))), pooled.visual(swapped.mean(dim=(2, 3))), atol=1e-5)
    with pytest.raises(ValueError, match="built for 64x96"):
        m(torch.zeros(1, 3, H + 32, W), torch.zeros(1, 1, H + 32, W), goal[:1])
    with pytest.raises(ValueError, match="image_size"):
        I3RS(18, TINY, visual_pool="spatial")
    with pytest.raises(ValueError, match="visual_pool"):
        ModelConfig(kind="e3rs", depth=18, input_height=H, input_width=W, visual_pool="spatial")
    cfg = ModelConfig(kind="i3rs", depth=18, width=TINY, input_height=H, input_width=W, visual_pool="spatial")
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    assert ModelConfig.from_dict({k: v for k, v in cfg.to_dict().items() if k != "visual_pool"}).visual_pool == "mean"


def test_i3rs_modes_score_their_paths_and_forward_returns_the_best_scored():
    torch.manual_seed(0)
    rgb, depth, _, goal = inputs()
    m = I3RS(18, TINY, modes=3).eval()
    with torch.no_grad():
        nodes, scores = m.forward_all(rgb, depth, goal)
        assert nodes.shape == (2, 3, 25, 2) and scores.shape == (2, 3)
        assert (nodes[:, 0] - nodes[:, 1]).norm(dim=-1).mean() > 0.01  # the mode vectors start them apart
        best = m(rgb, depth, goal)
        assert torch.equal(best, nodes[torch.arange(2), scores.argmax(dim=1)])
        one = I3RS(18, TINY).eval()
        all_one, zero = one.forward_all(rgb, depth, goal)
        assert torch.equal(all_one[:, 0], one(rgb, depth, goal)) and not zero.any()
    for bad in ({"head": "fc", "modes": 2}, {"modes": 0}):
        with pytest.raises(ValueError, match="modes"):
            I3RS(18, TINY, **bad)
    with pytest.raises(ValueError, match="modes"):
        ModelConfig(kind="e3rs", depth=18, input_height=H, input_width=W, modes=2)


def test_the_modes_loss_trains_the_mode_nearest_the_label_and_the_scores_to_pick_it():
    from s2p2_edge_train.losses import OTHER_MODES_WEIGHT, i3rs_modes_loss

    torch.manual_seed(0)
    target = torch.cumsum(torch.full((2, 25, 2), 0.1), dim=1)
    nodes = torch.stack([target + 1.0, target + 0.01, target - 2.0], dim=1).requires_grad_(True)
    scores = torch.zeros(2, 3, requires_grad=True)
    valid = torch.zeros(2, 1, H, W, dtype=torch.bool)  # no depth: the plane term is zero
    total, terms = i3rs_modes_loss(nodes, scores, target, torch.zeros(2, 1, H, W), valid, torch.zeros(2, 3, 4))
    assert abs(float(terms["ip"]) - 0.01 * 2**0.5) < 1e-4  # mode 1 won
    total.backward()
    per_mode = nodes.grad.abs().sum(dim=(0, 2, 3))
    assert per_mode[1] > 5 * per_mode[0] and per_mode[0] > 0  # the winner gets the pull; the others a little
    assert scores.grad[:, 1].max() < 0 < scores.grad[:, 0].min()  # descending raises mode 1's score
    assert OTHER_MODES_WEIGHT < 0.1


def test_fine_tuning_into_spatial_pooling_loads_every_other_weight(tmp_path):
    from s2p2_edge_train.train import TrainConfig, _save, load_weights

    torch.manual_seed(0)
    base = ModelConfig(kind="i3rs", depth=18, width=TINY, input_height=H, input_width=W)
    source = build_model(base)
    ckpt = tmp_path / "mean.pt"
    _save({"model": source.state_dict(), "config": TrainConfig(model=base, dataset="d", out="o").to_dict()}, ckpt)
    spatial = ModelConfig(**{**base.to_dict(), "visual_pool": "spatial"})
    model = build_model(spatial)
    state = load_weights(model, ckpt, spatial)
    assert state["fresh_layers"] == ["visual.0.bias", "visual.0.weight", "visual.2.bias", "visual.2.weight"]
    mine, theirs = model.state_dict(), source.state_dict()
    assert all(torch.equal(mine[k], theirs[k]) for k in mine if not k.startswith("visual."))
    assert load_weights(build_model(base), ckpt, base)["fresh_layers"] == []
    with pytest.raises(ValueError, match="another network"):  # other differences still refuse
        load_weights(
            build_model(ModelConfig(**{**base.to_dict(), "head": "fc"})),
            ckpt,
            ModelConfig(**{**base.to_dict(), "head": "fc"}),
        )


def test_widening_rgbd_into_rgbg_starts_as_the_rgbd_model_and_learns_from_the_height(tmp_path):
    """rgbd -> rgbg: the depth stream's first convolution keeps its weights on the geometry's first channel (the
    depth input itself) and starts at zero on the height and the validity, so the fine-tune starts exactly where
    the checkpoint was; the height then gets a gradient."""
    from s2p2_edge_train.kinds import train_kind
    from s2p2_edge_train.train import TrainConfig, _save, load_weights

    torch.manual_seed(0)
    base = ModelConfig(kind="i3rs", depth=18, width=TINY, input_height=H, input_width=W)
    source = build_model(base).eval()
    ckpt = tmp_path / "rgbd.pt"
    _save({"model": source.state_dict(), "config": TrainConfig(model=base, dataset="d", out="o").to_dict()}, ckpt)
    wide = ModelConfig(**{**base.to_dict(), "modality": "rgbg"})
    model = build_model(wide)
    assert load_weights(model, ckpt, wide)["fresh_layers"] == []
    model.eval()
    rgb, depth, _, goal = inputs()
    height = torch.rand_like(depth)
    batch = {"rgb": rgb, "depth": depth, "geometry": torch.cat([depth, height, (depth > 0).float()], 1), "goal": goal}
    kind = train_kind("i3rs")
    assert kind.graph_inputs(wide) == ["rgb", "geometry", "goal"]
    with torch.no_grad():
        assert torch.equal(kind.forward(model, batch), kind.forward(source, batch))
    conv = model.backbone.stream_b.stem[0].weight
    assert conv.shape[1] == 3 and not conv[:, 1:].any()
    kind.forward(model, batch).sum().backward()
    assert conv.grad[:, 1].abs().sum() > 0  # the height channel learns
    with pytest.raises(ValueError, match="another network"):  # only rgbd -> rgbg widens
        narrow = ModelConfig(**{**base.to_dict(), "modality": "depth"})
        load_weights(build_model(narrow), ckpt, narrow)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # the legacy exporter announces its removal
@pytest.mark.parametrize("kind", ["e3rs", "i3rs", "i3rs_spatial", "i3rs_modes"])
def test_onnx_export_matches_torch(kind, tmp_path):
    onnx = pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    rgb, depth, goal_mask, goal = inputs(batch=1)
    if kind == "e3rs":
        model, args, names = E3RS(18, TINY).eval(), (rgb, goal_mask), ["rgb", "goal_mask"]
    else:
        pool = "spatial" if kind == "i3rs_spatial" else "mean"
        model = I3RS(18, TINY, visual_pool=pool, image_size=(H, W), modes=3 if kind == "i3rs_modes" else 1).eval()
        args, names = (rgb, depth, goal[:1]), ["rgb", "depth", "goal"]
    path = tmp_path / f"{kind}.onnx"
    # through the exporter's own wrapper: the graph's inputs positional, I3RS's all_modes left at its default
    traced = GraphModule(model, "e3rs" if kind == "e3rs" else "i3rs", names).eval()
    torch.onnx.export(
        traced,
        args,
        str(path),
        dynamo=False,
        opset_version=17,
        input_names=names,
        output_names=["out"],
        dynamic_axes={n: {0: "batch"} for n in names + ["out"]},
    )
    onnx.checker.check_model(onnx.load(str(path)))
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {n: a.numpy() for n, a in zip(names, args)})[0]
    with torch.no_grad():
        want = model(*args).numpy()
    assert got.shape == want.shape
    assert abs(got - want).max() <= 1e-4 * max(1.0, abs(want).max())
