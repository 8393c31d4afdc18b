"""RTFNet (Sun, Zuo and Liu, RA-L 2019), written from scratch, no pretrained weights.

Two ResNet encoders: stream A (RGB, 3 channels) and stream B (originally thermal;
here a depth image or a goal mask, 1 or n channels). Stream B's features are
*added* into stream A after the stem (conv1/BN/ReLU) and after each of layer1..layer4.
As in RTFNet, stream A's maxpool runs on the fused feature and stream B's on its own
(unfused) feature:

    a = stem_A(a); b = stem_B(b); a = a + b
    a = maxpool_A(a); b = maxpool_B(b)
    for k in 1..4: a = layer_k_A(a); b = layer_k_B(b); a = a + b
    fused top feature = a                                  (B, C, H/32, W/32)

The decoder is RTFNet's: five stages of :class:`TransBottleneck` blocks (two per
stage), each stage upsampling x2 with a transposed convolution, halving the channels
(C -> C/2 -> C/4 -> C/8 -> C/16, at least 8 each) and ending in ``n_classes`` at
full input resolution. One deliberate change: the very last block omits the final
ReLU (RTFNet applies it, which makes its logits non-negative).

Inputs must have H and W divisible by 32 (the default is 224 x 320).
"""

from __future__ import annotations

from typing import cast

import torch
from torch import nn

from .resnet import ResNetEncoder, init_weights

#: Total stride of the encoder; input sizes must be multiples of it.
STRIDE = 32


def check_image_size(height: int, width: int) -> None:
    """Raise ValueError unless both sizes are positive multiples of 32."""
    if height <= 0 or width <= 0 or height % STRIDE or width % STRIDE:
        raise ValueError(
            f"input height and width must be positive multiples of {STRIDE} (e.g. 224 x 320), got {height} x {width}"
        )


def check_image(name: str, x: torch.Tensor, channels: int) -> None:
    """Validate a (B, channels, H, W) image tensor (skipped while tracing for export)."""
    if torch.jit.is_tracing():
        return
    if x.dim() != 4 or x.shape[1] != channels:
        raise ValueError(f"{name} must have shape (B, {channels}, H, W), got {tuple(x.shape)}")
    check_image_size(int(x.shape[2]), int(x.shape[3]))


class TransBottleneck(nn.Module):
    """RTFNet's decoder block: 1x1, 3x3, then a 2x2 transposed conv (x2 upsample) or a 3x3.

    x (B, in_ch, h, w) -> (B, planes, h*stride, w*stride). ``upsample`` maps the
    residual to the output shape when needed. ``final_relu=False`` returns the raw
    sum (used for the logits).
    """

    def __init__(
        self, in_ch: int, planes: int, stride: int = 1, upsample: nn.Module | None = None, final_relu: bool = True
    ):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, planes, kernel_size=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, kernel_size=3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3: nn.ConvTranspose2d | nn.Conv2d
        if upsample is not None and stride != 1:
            self.conv3 = nn.ConvTranspose2d(planes, planes, kernel_size=2, stride=stride, bias=False)
        else:
            self.conv3 = nn.Conv2d(planes, planes, kernel_size=3, stride=stride, padding=1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.upsample = upsample
        self.final_relu = final_relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        residual = x if self.upsample is None else self.upsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out)) + residual
        return self.relu(out) if self.final_relu else out


def make_transpose_stage(in_ch: int, planes: int, n_blocks: int = 2, final_relu: bool = True) -> nn.Sequential:
    """RTFNet's ``_make_transpose_layer`` with stride 2: (n_blocks-1) blocks at in_ch, then one upsampling."""
    upsample = nn.Sequential(
        nn.ConvTranspose2d(in_ch, planes, kernel_size=2, stride=2, bias=False),
        nn.BatchNorm2d(planes),
    )
    layers = [TransBottleneck(in_ch, in_ch) for _ in range(1, n_blocks)]
    layers.append(TransBottleneck(in_ch, planes, stride=2, upsample=upsample, final_relu=final_relu))
    return nn.Sequential(*layers)


class RTFNetEncoder(nn.Module):
    """The two-stream fused encoder.

    ``forward(a, b)``: a (B, in_channels_a, H, W), b (B, in_channels_b, H, W) ->
    fused top feature (B, out_channels, H/32, W/32).
    """

    def __init__(self, depth: int = 50, width: float = 1.0, in_channels_a: int = 3, in_channels_b: int = 1):
        super().__init__()
        self.stream_a = ResNetEncoder(depth, width, in_channels_a)
        self.stream_b = ResNetEncoder(depth, width, in_channels_b)
        self.out_channels = self.stream_a.out_channels

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        check_image("stream A input", a, self.stream_a.in_channels)
        check_image("stream B input", b, self.stream_b.in_channels)
        if not torch.jit.is_tracing() and a.shape[2:] != b.shape[2:]:
            raise ValueError(f"both streams need the same H x W, got {tuple(a.shape)} and {tuple(b.shape)}")
        sa, sb = self.stream_a, self.stream_b
        a = sa.stem(a)
        b = sb.stem(b)
        a = a + b
        a = sa.maxpool(a)
        b = sb.maxpool(b)
        for layer_a, layer_b in (
            (sa.layer1, sb.layer1),
            (sa.layer2, sb.layer2),
            (sa.layer3, sb.layer3),
            (sa.layer4, sb.layer4),
        ):
            a = layer_a(a)
            b = layer_b(b)
            a = a + b
        return a


class RTFNet(nn.Module):
    """RTFNet encoder-decoder.

    Args:
        n_classes: channels of the output logits.
        depth: ResNet depth of both encoders (18, 34, 50; the paper's RTFNet-50 is 50).
        width: channel multiplier of the encoders (the decoder follows from the top channels).
        in_channels_a, in_channels_b: input channels of the two streams.

    ``forward(a, b)`` -> logits (B, n_classes, H, W); ``encode(a, b)`` -> the fused top
    feature (B, C, H/32, W/32).
    """

    def __init__(
        self, n_classes: int = 2, depth: int = 50, width: float = 1.0, in_channels_a: int = 3, in_channels_b: int = 1
    ):
        super().__init__()
        self.encoder = RTFNetEncoder(depth, width, in_channels_a, in_channels_b)
        ch = self.encoder.out_channels
        stages = []
        for _ in range(4):
            nxt = max(8, ch // 2)
            stages.append(make_transpose_stage(ch, nxt))
            ch = nxt
        stages.append(make_transpose_stage(ch, n_classes, final_relu=False))
        self.decoder = nn.Sequential(*stages)
        self.decoder_channels = tuple(cast(nn.BatchNorm2d, s[-1].bn3).num_features for s in stages)
        init_weights(self.decoder)

    def encode(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return self.encoder(a, b)

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(a, b))
