"""E3RS: the extrinsic 3-D reconstruction submodel (S2P2, Section III-C).

Path planning as segmentation: RTFNet takes the RGB image (stream A) and the binary
goal label L_G (stream B, one channel) and predicts the binary path label L_P. The
path in the projected body frame is reconstructed from L_P and the depth image
afterwards (outside this module).
"""

from __future__ import annotations

from collections import OrderedDict
from typing import cast

import torch
from torch import nn

from .rtfnet import RTFNet

#: Class indices of the logits.
BACKGROUND, PATH = 0, 1


class E3RS(nn.Module):
    """RTFNet on (RGB, goal mask) -> 2-class path logits.

    Args:
        depth: ResNet depth (18, 34, 50; the paper uses 50).
        width: channel multiplier (1.0 = RTFNet; e.g. 0.25 for CPU training).

    ``forward(rgb, goal_mask)``:
        rgb: (B, 3, H, W) float, already normalised.
        goal_mask: (B, 1, H, W) float in {0, 1}, the goal label L_G.
        returns logits (B, 2, H, W); class 1 (``PATH``) is the path label L_P.
    H and W must be multiples of 32 (ValueError otherwise).
    """

    #: Its kind (s2p2_edge_train.kinds.TRAIN_KINDS, s2p2_edge.model_meta.MODEL_KINDS).
    kind = "e3rs"

    def __init__(self, depth: int = 50, width: float = 1.0):
        super().__init__()
        self.net = RTFNet(n_classes=2, depth=depth, width=width, in_channels_a=3, in_channels_b=1)

    # -- what training's instruments watch (s2p2_edge_train.diagnostics) --

    def activation_blocks(self) -> "OrderedDict[str, nn.Module]":
        """The parts whose output is a ReLU's: the RGB and goal streams' stages and the decoder's stages but
        the last (it ends in the logits, no ReLU)."""
        from .diagnostics import stream_blocks

        enc = self.net.encoder
        blocks: OrderedDict[str, nn.Module] = OrderedDict(
            stream_blocks("rgb", enc.stream_a) + stream_blocks("goal", enc.stream_b)
        )
        for i, stage in enumerate(cast(nn.Sequential, self.net.decoder[:-1])):  # a Sequential's slice is one
            blocks[f"decoder.{i}"] = stage
        return blocks

    def gradient_blocks(self) -> "OrderedDict[str, nn.Module]":
        blocks = self.activation_blocks()
        blocks[f"decoder.{len(self.net.decoder) - 1}"] = self.net.decoder[-1]
        return blocks

    def visual_block_names(self) -> list[str]:
        """The blocks that carry the image: the RGB stream (not the goal's)."""
        return [n for n in self.activation_blocks() if n.startswith("rgb.")]

    def forward(self, rgb: torch.Tensor, goal_mask: torch.Tensor) -> torch.Tensor:
        return self.net(rgb, goal_mask)
