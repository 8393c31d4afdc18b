"""ResNet encoders (He et al., 2016) written from scratch, no pretrained weights.

Depths 18 and 34 use :class:`BasicBlock`, depth 50 uses :class:`Bottleneck` (stride on
the 3x3 convolution, the "ResNet v1.5" layout). A width multiplier scales every
channel count (rounded to a multiple of 8, at least 8), and the first convolution
takes any number of input channels.

The stages are exposed separately because RTFNet fuses two encoders stage by stage:

    x (B, C_in, H, W)
      stem     conv7x7/2 + BN + ReLU  -> (B, stem_channels, H/2,  W/2)
      maxpool  3x3/2                  -> (B, stem_channels, H/4,  W/4)
      layer1                          -> (B, channels[0],   H/4,  W/4)
      layer2                          -> (B, channels[1],   H/8,  W/8)
      layer3                          -> (B, channels[2],   H/16, W/16)
      layer4                          -> (B, channels[3],   H/32, W/32)
"""

from __future__ import annotations

import torch
from torch import nn

#: depth -> (block type name, blocks per stage)
RESNET_LAYOUTS = {
    18: ("basic", (2, 2, 2, 2)),
    34: ("basic", (3, 4, 6, 3)),
    50: ("bottleneck", (3, 4, 6, 3)),
}
#: Channel counts of the unscaled ResNet: stem, then the "planes" of each stage.
STEM_CHANNELS = 64
STAGE_PLANES = (64, 128, 256, 512)


def scale_channels(channels: int, width: float) -> int:
    """``channels * width`` rounded half-up to a multiple of 8, at least 8."""
    if width <= 0:
        raise ValueError(f"width multiplier must be > 0, got {width}")
    return max(8, int(channels * width / 8.0 + 0.5) * 8)


def conv3x3(in_ch: int, out_ch: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_ch, out_ch, kernel_size=3, stride=stride, padding=1, bias=False)


def conv1x1(in_ch: int, out_ch: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_ch, out_ch, kernel_size=1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual connection; output has ``planes`` channels."""

    expansion = 1

    def __init__(self, in_ch: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = conv3x3(in_ch, planes, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (strided), 1x1 expand; output has ``planes * 4`` channels."""

    expansion = 4

    def __init__(self, in_ch: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = conv1x1(in_ch, planes)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv3x3(planes, planes, stride)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = conv1x1(planes, planes * self.expansion)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNetEncoder(nn.Module):
    """ResNet-18/34/50 without the classifier.

    Args:
        depth: 18, 34 or 50.
        width: channel multiplier (1.0 = the standard ResNet).
        in_channels: channels of the input image (3 for RGB, 1 for depth or a goal mask).

    Attributes:
        stem, maxpool, layer1..layer4: the stages, callable separately (see module doc).
        stem_channels: channels after the stem.
        channels: tuple of the output channels of layer1..layer4.
        out_channels: ``channels[-1]``, the channels of the top (stride-32) feature.

    ``forward(x)`` with x (B, in_channels, H, W) returns the top feature
    (B, out_channels, H/32, W/32).
    """

    def __init__(self, depth: int = 18, width: float = 1.0, in_channels: int = 3):
        super().__init__()
        if depth not in RESNET_LAYOUTS:
            raise ValueError(f"ResNet depth must be one of {sorted(RESNET_LAYOUTS)}, got {depth!r}")
        if int(in_channels) < 1:
            raise ValueError(f"in_channels must be >= 1, got {in_channels!r}")
        kind, blocks = RESNET_LAYOUTS[depth]
        block = BasicBlock if kind == "basic" else Bottleneck
        self.depth = depth
        self.width = float(width)
        self.in_channels = int(in_channels)
        self.stem_channels = scale_channels(STEM_CHANNELS, width)

        self.stem = nn.Sequential(
            nn.Conv2d(self.in_channels, self.stem_channels, kernel_size=7, stride=2, padding=3, bias=False),
            nn.BatchNorm2d(self.stem_channels),
            nn.ReLU(inplace=True),
        )
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)

        in_ch = self.stem_channels
        stages = []
        for i, (planes, n) in enumerate(zip(STAGE_PLANES, blocks)):
            stage, in_ch = _make_stage(block, in_ch, scale_channels(planes, width), n, stride=1 if i == 0 else 2)
            stages.append(stage)
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        self.channels = tuple(scale_channels(p, width) * block.expansion for p in STAGE_PLANES)
        self.out_channels = self.channels[-1]
        init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.stem(x))
        x = self.layer1(x)
        x = self.layer2(x)
        x = self.layer3(x)
        return self.layer4(x)


def _make_stage(block, in_ch: int, planes: int, n_blocks: int, stride: int) -> tuple[nn.Sequential, int]:
    out_ch = planes * block.expansion
    downsample = None
    if stride != 1 or in_ch != out_ch:
        downsample = nn.Sequential(conv1x1(in_ch, out_ch, stride), nn.BatchNorm2d(out_ch))
    layers = [block(in_ch, planes, stride, downsample)]
    layers += [block(out_ch, planes) for _ in range(1, n_blocks)]
    return nn.Sequential(*layers), out_ch


def init_weights(module: nn.Module) -> None:
    """Kaiming-normal (fan_out) convolutions, BN weight 1 / bias 0, as torchvision does."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
