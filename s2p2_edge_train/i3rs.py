"""I3RS: the intrinsic 3-D reconstruction submodel (S2P2, Section III-C).

A CNN-LSTM that outputs the planned path directly as nodes in the projected body
frame (x forward, y left, metres):

1. Visual vector: the RTFNet encoder on (RGB, depth) (modality 'rgbd'; 'rgb' and
   'depth' use a single ResNet on that input; 'rgbg' is the RTFNet encoder on (RGB, geometry), the
   depth with each pixel's height above the ground, ``s2p2_edge.preprocess.geometry_tensor``), then,
   with ``visual_pool``:

   * ``mean`` (the embedded models so far): global average pooling of the top feature, then a
     Linear layer to ``hidden``. Pooling keeps what the image holds but not where: the vector
     tells that an obstacle is there, hardly whether it lies left or right of the goal.
   * ``spatial``: a 1x1 convolution to ``SPATIAL_CHANNELS`` channels, the top feature's
     (H/32) x (W/32) cells flattened in order, then a Linear layer to ``hidden``: every cell keeps
     its place, so the vector says where things are. Its size fixes the input image size
     (``image_size``).
2. Goal encoding: the goal (x, y, theta) becomes (x/s, y/s, cos theta, sin theta),
   s = ``position_scale`` (10 m), lifted by an MLP to ``coord_dim``.

   With ``visual_relu`` (the first embedded model's layout) the visual vector is Linear + ReLU.
   That ReLU dies: the pooled feature is non-negative with a large common offset, so about
   half of the units are negative on every image at initialisation, and SGD at lr 0.01 pushed
   the rest below zero within the first epoch (docs/training.md). The default leaves the
   ReLU out: the LSTM's gates are the nonlinearity that follows.
3. Heads:

   * ``many_to_many`` (the paper's): ``nodes`` LSTMCell steps; step k's input is
     concat(visual, enc(p_k), goal_enc) where p_0 = (0, 0) and p_k (k >= 1) is step
     k-1's output, fed back differentiably. Each hidden state is decoded by a Linear
     layer to the next position p_{k+1} (absolute, not a step; its weights start small,
     std 0.01, so the untrained loop begins near the origin). Initial (h, c) are zeros.
   * ``one_to_many``: step 0 gets the same combined input; later steps get only the
     fed-back position, concat(0, enc(p_k), 0) (visual and goal slots zeroed).
   * ``fc``: an MLP from concat(visual, goal_enc) to nodes x 2.

4. Modes (``modes`` > 1, the LSTM heads): the loop runs once per mode, each with the goal encoding
   plus a learned mode vector, and a small MLP on (visual, goal encoding) scores the modes;
   ``forward_all`` returns every mode's nodes and the scores, ``forward`` the best-scored mode's
   nodes (so the exported model keeps one path per goal). Regression to one path averages the
   teacher's ways round an obstacle straight ahead (left or right, about equally often) into a path
   through it; trained winner-takes-all (:func:`s2p2_edge_train.losses.i3rs_modes_loss`), each mode can keep
   one way.

Positions inside the network are divided by ``position_scale``; outputs are
multiplied back, so ``forward`` returns metres. The loop over steps is a fixed
Python loop with no data-dependent control flow, so tracing (ONNX) unrolls it.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import cast

import torch
from torch import nn

from s2p2_edge.model_meta import model_kind
from s2p2_edge.train_options import HEADS, MODALITIES, VISUAL_POOLS  # the one list each (the CLI's choices)

from .resnet import ResNetEncoder
from .rtfnet import RTFNetEncoder, check_image

#: The graph's image inputs for each modality (``s2p2_edge.model_meta``'s tensor names): the first goes to
#: ``forward``'s ``rgb``, the second (or a single non-RGB one) to its ``depth`` argument.
MODALITY_INPUTS: dict[str, tuple[str, ...]] = {
    "rgbd": ("rgb", "depth"),
    "rgb": ("rgb",),
    "depth": ("depth",),
    "rgbg": ("rgb", "geometry"),
}
#: Channels per cell of the ``spatial`` visual vector's reduced top feature.
SPATIAL_CHANNELS = 16
#: The encoders' total stride: the top feature is (H / 32) x (W / 32).
ENCODER_STRIDE = 32
#: Standard deviation of the mode vectors at initialisation: different enough that the modes start apart.
MODE_INIT_STD = 0.5
#: Metres per unit of the network's internal position coordinates.
POSITION_SCALE_M = 10.0


def mlp(in_dim: int, hidden: int, out_dim: int, final_relu: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Linear(in_dim, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out_dim)]
    if final_relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class I3RS(nn.Module):
    """CNN-LSTM path regressor.

    Args:
        depth, width: ResNet depth (18/34/50) and channel multiplier of the encoder(s).
        modality: 'rgbd' or 'rgbg' (two-stream RTFNet encoder on RGB and depth, or RGB and geometry), 'rgb'
            or 'depth' (one ResNet).
        head: 'many_to_many', 'one_to_many' or 'fc' (see module doc).
        hidden: size of the visual vector and of the LSTM state.
        coord_dim: size of the position and goal encodings.
        nodes: number of output nodes (25 in the paper, the last one is the goal).
        position_scale: metres per internal unit.
        visual_relu: end the visual vector in a ReLU (the first embedded model's layout, kept to
            load its checkpoints and for comparison; see the module doc).
        coord_relu: end the goal and position encoders in a ReLU (the first layout too; on their
            2- and 4-dimensional inputs a third or more of those units never fire).
        visual_pool: 'mean' or 'spatial' (see module doc).
        image_size: (H, W) of the input images; needed, and then fixed, by ``visual_pool='spatial'``.
        modes: paths per goal (see module doc); 1 is the paper's layout.

    ``forward(rgb, depth, goal)``:
        rgb: (B, 3, H, W) float, normalised (ignored, may be None, for 'depth').
        depth: (B, 1, H, W) float, normalised depth as the dataset provides it
            (e.g. metres / 10, 0 = no measurement; ignored, may be None, for 'rgb'); for 'rgbg' the
            (B, 3, H, W) geometry input instead.
        goal: (B, 3) = (x, y, theta), metres / radians, projected body frame.
        returns nodes (B, nodes, 2), metres, projected body frame (x forward, y left).
    """

    #: Its kind (s2p2_edge_train.kinds.TRAIN_KINDS, s2p2_edge.model_meta.MODEL_KINDS).
    kind = "i3rs"

    def __init__(
        self,
        depth: int = 50,
        width: float = 1.0,
        modality: str = "rgbd",
        head: str = "many_to_many",
        hidden: int = 256,
        coord_dim: int = 64,
        nodes: int = 25,
        position_scale: float = POSITION_SCALE_M,
        visual_relu: bool = False,
        coord_relu: bool = False,
        visual_pool: str = "mean",
        image_size: tuple[int, int] | None = None,
        modes: int = 1,
    ):
        super().__init__()
        if modality not in MODALITIES:
            raise ValueError(f"modality must be one of {MODALITIES}, got {modality!r}")
        if head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {head!r}")
        if visual_pool not in VISUAL_POOLS:
            raise ValueError(f"visual_pool must be one of {VISUAL_POOLS}, got {visual_pool!r}")
        if visual_pool == "spatial" and image_size is None:
            raise ValueError("visual_pool 'spatial' needs the input image_size (H, W)")
        if modes < 1 or (modes > 1 and head == "fc"):
            raise ValueError(f"modes must be >= 1, and 1 with the fc head; got {modes} with {head!r}")
        self.visual_pool = visual_pool
        self.modes = int(modes)
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self.modality, self.head, self.nodes = modality, head, int(nodes)
        self.position_scale = float(position_scale)
        self.visual_relu = bool(visual_relu)
        self.backbone: RTFNetEncoder | ResNetEncoder
        if len(MODALITY_INPUTS[modality]) == 2:
            second = MODALITY_INPUTS[modality][1]  # its channels: the runtime's tensor table
            self.backbone = RTFNetEncoder(
                depth, width, in_channels_a=3, in_channels_b=model_kind(self.kind).inputs[second][1]
            )
        else:
            self.backbone = ResNetEncoder(depth, width, in_channels=3 if modality == "rgb" else 1)
        if visual_pool == "spatial":
            assert self.image_size is not None  # required for 'spatial' (checked above)
            cells = (self.image_size[0] // ENCODER_STRIDE) * (self.image_size[1] // ENCODER_STRIDE)
            self.visual = nn.Sequential(
                nn.Conv2d(self.backbone.out_channels, SPATIAL_CHANNELS, 1),
                nn.Flatten(),
                nn.Linear(SPATIAL_CHANNELS * cells, hidden),
                nn.ReLU(inplace=True) if visual_relu else nn.Identity(),
            )
        else:
            self.visual = nn.Sequential(
                nn.Linear(self.backbone.out_channels, hidden), nn.ReLU(inplace=True) if visual_relu else nn.Identity()
            )
        self.goal_encoder = mlp(4, coord_dim, coord_dim, final_relu=coord_relu)
        if head == "fc":
            self.fc = mlp(hidden + coord_dim, hidden, self.nodes * 2, final_relu=False)
        else:
            self.position_encoder = mlp(2, coord_dim, coord_dim, final_relu=coord_relu)
            self.cell = nn.LSTMCell(hidden + 2 * coord_dim, hidden)
            self.position_decoder = nn.Linear(hidden, 2)
            # Start near "stay at the origin": small outputs keep the fed-back loop stable early on.
            nn.init.normal_(self.position_decoder.weight, std=0.01)
            nn.init.zeros_(self.position_decoder.bias)
        if self.modes > 1:
            self.mode_vectors = nn.Parameter(torch.randn(self.modes, coord_dim) * MODE_INIT_STD)
            self.mode_score = mlp(hidden + coord_dim, hidden, self.modes, final_relu=False)

    # -- what training's instruments watch (s2p2_edge_train.diagnostics) --

    def activation_blocks(self) -> "OrderedDict[str, nn.Module]":
        """The parts whose output is a ReLU's: the image streams' stages (RGB and depth, or the one modality),
        the visual vector, the goal encoder, and the position encoder (or the fc head's hidden layer)."""
        from .diagnostics import stream_blocks

        backbone = self.backbone
        streams = (
            [("rgb", backbone.stream_a), ("depth", backbone.stream_b)]
            if isinstance(backbone, RTFNetEncoder)
            else [(self.modality, backbone)]
        )
        blocks: OrderedDict[str, nn.Module] = OrderedDict()
        for prefix, encoder in streams:
            blocks.update(stream_blocks(prefix, encoder))
        blocks["visual"] = self.visual
        blocks["goal_encoder"] = self.goal_encoder
        if self.head == "fc":
            blocks["fc"] = self.fc[1]  # the ReLU of its hidden layer; the output layer is linear
        else:
            blocks["position_encoder"] = self.position_encoder
        return blocks

    def gradient_blocks(self) -> "OrderedDict[str, nn.Module]":
        blocks = self.activation_blocks()
        if self.head == "fc":
            blocks["fc"] = self.fc
        else:
            blocks["lstm"] = self.cell
            blocks["position_decoder"] = self.position_decoder
        return blocks

    def visual_block_names(self) -> list[str]:
        """The blocks that carry the image: the image streams and the visual vector."""
        return [n for n in self.activation_blocks() if n.split(".")[0] in ("rgb", "depth")] + ["visual"]

    def encode_image(self, rgb: torch.Tensor | None, depth: torch.Tensor | None) -> torch.Tensor:
        """The visual vector (B, hidden)."""
        if isinstance(self.backbone, RTFNetEncoder):
            top = self.backbone(rgb, depth)
        else:
            x = rgb if self.modality == "rgb" else depth
            if x is None:
                raise ValueError(f"modality {self.modality!r} needs its input, got None")
            check_image("rgb" if self.modality == "rgb" else "depth", x, self.backbone.in_channels)
            top = self.backbone(x)
        if self.visual_pool == "mean":
            return self.visual(top.mean(dim=(2, 3)))
        if not torch.jit.is_tracing():
            h, w = cast("tuple[int, int]", self.image_size)  # pooled 'spatial': the image size is set
            if tuple(top.shape[2:]) != (h // ENCODER_STRIDE, w // ENCODER_STRIDE):
                shape = cast(torch.Tensor, rgb if rgb is not None else depth).shape[2:]  # the backbone took one
                raise ValueError(
                    f"this I3RS was built for {h}x{w} images (its spatial visual vector), got {tuple(shape)}"
                )
        return self.visual(top)

    def encode_goal(self, goal: torch.Tensor) -> torch.Tensor:
        """goal (B, 3) (x, y, theta) -> (B, coord_dim) via (x/s, y/s, cos, sin)."""
        if not torch.jit.is_tracing() and (goal.dim() != 2 or goal.shape[1] != 3):
            raise ValueError(f"goal must have shape (B, 3) = (x, y, theta), got {tuple(goal.shape)}")
        s = self.position_scale
        feats = torch.stack([goal[:, 0] / s, goal[:, 1] / s, torch.cos(goal[:, 2]), torch.sin(goal[:, 2])], dim=1)
        return self.goal_encoder(feats)

    def forward(
        self, rgb: torch.Tensor | None, depth: torch.Tensor | None, goal: torch.Tensor, all_modes: bool = False
    ):
        """Nodes (B, nodes, 2), metres: the path, or with several modes the best-scored mode's. ``all_modes``
        (training) returns :meth:`forward_all`'s pair instead."""
        if all_modes:
            return self.forward_all(rgb, depth, goal)
        if self.modes == 1:
            visual, goal_feat = self.encode_image(rgb, depth), self.encode_goal(goal)
            if self.head == "fc":
                return self.fc(torch.cat([visual, goal_feat], dim=1)).view(-1, self.nodes, 2) * self.position_scale
            return self._unroll(visual, goal_feat)
        nodes, scores = self.forward_all(rgb, depth, goal)
        best = scores.argmax(dim=1)
        index = best.view(-1, 1, 1, 1).expand(-1, 1, self.nodes, 2)
        return nodes.gather(1, index).squeeze(1)

    def forward_all(
        self, rgb: torch.Tensor | None, depth: torch.Tensor | None, goal: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Every mode's nodes (B, modes, nodes, 2), metres, and the mode scores (B, modes), logits (a single
        mode scores 0)."""
        if self.modes == 1:
            nodes = self.forward(rgb, depth, goal)
            return nodes[:, None], torch.zeros_like(nodes[:, :1, 0])
        visual, goal_feat = self.encode_image(rgb, depth), self.encode_goal(goal)
        b, k = visual.shape[0], self.modes
        scores = self.mode_score(torch.cat([visual, goal_feat], dim=1))
        visual_k = visual[:, None].expand(b, k, visual.shape[1]).reshape(b * k, -1)
        goal_k = (goal_feat[:, None] + self.mode_vectors[None]).reshape(b * k, -1)
        return self._unroll(visual_k, goal_k).view(b, k, self.nodes, 2), scores

    def _unroll(self, visual: torch.Tensor, goal_feat: torch.Tensor) -> torch.Tensor:
        """The LSTM heads' loop: (B, nodes, 2) metres from the visual vector and the goal encoding."""
        h = torch.zeros_like(visual)
        c = torch.zeros_like(visual)
        pos = torch.zeros_like(visual[:, :2])  # p_0 = (0, 0), internal units
        zero_visual = torch.zeros_like(visual)
        zero_goal = torch.zeros_like(goal_feat)
        outputs = []
        for k in range(self.nodes):
            pos_feat = self.position_encoder(pos)
            if k == 0 or self.head == "many_to_many":
                step_in = torch.cat([visual, pos_feat, goal_feat], dim=1)
            else:
                step_in = torch.cat([zero_visual, pos_feat, zero_goal], dim=1)
            h, c = self.cell(step_in, (h, c))
            pos = self.position_decoder(h)  # next position, fed back next step
            outputs.append(pos)
        return torch.stack(outputs, dim=1) * self.position_scale
