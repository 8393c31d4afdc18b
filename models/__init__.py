"""S2P2 models (E3RS, I3RS on an RTFNet backbone) and losses; training-side only (needs torch)."""

from .config import ModelConfig, build_model
from .e3rs import E3RS
from .i3rs import I3RS
from .rtfnet import RTFNet, RTFNetEncoder
from .resnet import ResNetEncoder

__all__ = ["E3RS", "I3RS", "ModelConfig", "RTFNet", "RTFNetEncoder", "ResNetEncoder", "build_model"]
