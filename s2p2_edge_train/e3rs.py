"""E3RS: the extrinsic 3-D reconstruction submodel (S2P2, Section III-C).

Path planning as segmentation: RTFNet takes the RGB image (stream A) and the binary
goal label L_G (stream B, one channel) and predicts the binary path label L_P. The
path in the projected body frame is reconstructed from L_P and the depth image
afterwards (outside this module).
"""

from __future__ import annotations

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

    def __init__(self, depth: int = 50, width: float = 1.0):
        super().__init__()
        self.net = RTFNet(n_classes=2, depth=depth, width=width, in_channels_a=3, in_channels_b=1)

    def forward(self, rgb: torch.Tensor, goal_mask: torch.Tensor) -> torch.Tensor:
        return self.net(rgb, goal_mask)
