"""Model configuration and the one factory that builds E3RS / I3RS from it."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from torch import nn

from s2p2_edge.train_options import HEADS, MODALITIES, VISUAL_POOLS
from .resnet import RESNET_LAYOUTS
from .rtfnet import check_image_size


@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to rebuild a model (stored beside checkpoints and ONNX files).

    Attributes:
        kind: 'e3rs' (segmentation of the path label) or 'i3rs' (CNN-LSTM node regression).
        depth: ResNet depth, 18, 34 or 50 (50 = the paper's RTFNet-50).
        width: channel multiplier of the encoders (1.0 = full size; 0.25 trains on a CPU).
        input_height, input_width: the image size the model is trained and exported at,
            pixels; both multiples of 32.
        nodes: number of path nodes I3RS outputs (the paper's 25, goal included).
        modality: I3RS input, 'rgbd', 'rgb' or 'depth' (E3RS always takes RGB + goal mask).
        head: I3RS head, 'many_to_many', 'one_to_many' or 'fc'.
        hidden: I3RS visual vector / LSTM state size.
        coord_dim: I3RS position and goal encoding size.
        visual_relu: I3RS's visual vector ends in a ReLU (the first embedded model's layout, whose
            visual ReLUs all died; configurations written before this field existed read as True).
            False, the default, ends it in its Linear layer.
        coord_relu: I3RS's goal and position encoders end in a ReLU (the first layout: on their
            low-dimensional inputs 30-45 % of those units are zero on every sample from the start;
            configurations written before this field existed read as True). False, the default,
            ends them in their Linear layer.
        visual_pool: how I3RS makes its visual vector from the encoder's top feature: 'mean' (global
            average pooling, the layout of the models shipped before it existed) or 'spatial' (the
            cells flattened in place, so the vector says where things are; the model then takes only
            ``input_height`` x ``input_width`` images). See :mod:`s2p2_edge_train.i3rs`.
        modes: I3RS paths per goal, scored, the best one its output (1, the default: the paper's one path;
            see :mod:`s2p2_edge_train.i3rs`).
    """

    kind: str = "e3rs"
    depth: int = 50
    width: float = 1.0
    input_height: int = 224
    input_width: int = 320
    nodes: int = 25
    modality: str = "rgbd"
    head: str = "many_to_many"
    hidden: int = 256
    coord_dim: int = 64
    visual_relu: bool = False
    coord_relu: bool = False
    visual_pool: str = "mean"
    modes: int = 1

    def __post_init__(self) -> None:
        from .kinds import train_kind

        supports = train_kind(self.kind).supports  # a ValueError naming the kinds there are
        if isinstance(self.depth, bool) or self.depth not in RESNET_LAYOUTS:
            raise ValueError(f"depth must be one of {sorted(RESNET_LAYOUTS)}, got {self.depth!r}")
        if isinstance(self.width, bool) or not isinstance(self.width, (int, float)) or not self.width > 0:
            raise ValueError(f"width must be a number > 0 (channel multiplier), got {self.width!r}")
        for name in ("input_height", "input_width", "nodes", "hidden", "coord_dim"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        check_image_size(self.input_height, self.input_width)
        if self.modality not in MODALITIES:
            raise ValueError(f"modality must be one of {MODALITIES}, got {self.modality!r}")
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {self.head!r}")
        if self.visual_pool not in VISUAL_POOLS:
            raise ValueError(f"visual_pool must be one of {VISUAL_POOLS}, got {self.visual_pool!r}")
        if self.visual_pool != "mean" and "visual_pool" not in supports:
            raise ValueError(f"visual_pool is an I3RS setting ({self.kind.upper()} has no visual vector)")
        if isinstance(self.modes, bool) or not isinstance(self.modes, int) or self.modes < 1:
            raise ValueError(f"modes must be a positive integer, got {self.modes!r}")
        if self.modes > 1 and ("modes" not in supports or self.head == "fc"):
            raise ValueError("modes > 1 is for I3RS with an LSTM head (many_to_many or one_to_many)")
        for name in ("visual_relu", "coord_relu"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")

    #: Fields added after models were shipped, with the value every earlier model has: at that value they are
    #: left out of :meth:`shaping`, so an earlier configuration keeps its digest.
    LATER_FIELDS = {"visual_pool": "mean", "modes": 1}

    def to_dict(self) -> dict:
        return asdict(self)

    def shaping(self) -> dict:
        """:meth:`to_dict` without the :data:`LATER_FIELDS` at their earlier value (what digests hash)."""
        return {k: v for k, v in self.to_dict().items() if k not in self.LATER_FIELDS or v != self.LATER_FIELDS[k]}

    @classmethod
    def from_dict(cls, data: dict) -> "ModelConfig":
        from .kinds import TRAIN_KINDS

        kind = TRAIN_KINDS.get(str(data.get("kind")))
        if kind is not None:  # the values of the fields written after this kind's first models
            data = {**kind.legacy, **data}
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown ModelConfig keys {unknown}; known keys are {sorted(known)}")
        return cls(**data)


def build_model(config: ModelConfig) -> nn.Module:
    """A freshly initialised (no pretrained weights) model of ``config.kind`` (s2p2_edge_train.kinds)."""
    from .kinds import train_kind

    return train_kind(config.kind).build(config)
