"""Mask R-CNN architectures: :class:`MaskRCNNConfig` and the two named presets of :data:`MASKRCNN_CONFIGS`.

The paper segments the trail with Mask R-CNN (ResNet-50-FPN, 256 RPN proposals per image, Adam 1e-3, 40
epochs) and turns its instance masks into one binary trail mask. ``paper`` is that network; ``realtime`` is a
compact one that runs at the control rate on a CPU.

| field | ``paper`` | ``realtime`` | what it sets |
|---|---|---|---|
| ``backbone`` | ``resnet50``, FPN P2-P6 | ``mobilenet_v3_small``, FPN strides 8, 16, 32 + pool | extractor |
| ``norm`` | ``groupnorm`` | ``batchnorm`` | backbone normalisation |
| ``fpn_channels`` | 256 | 64 | FPN and RPN width |
| ``min_size`` / ``max_size`` | 240 / 320 px | 120 / 160 px | size the frame is resized to inside the model |
| ``anchor_sizes`` | 32, 64, 128, 256, 512 px | 32, 64, 128, 256 px | one per FPN level, ratios 0.5, 1, 2 |
| ``rpn_batch_size_per_image`` | 256 | 64 | anchors sampled for the RPN loss |
| ``rpn_post_nms_top_n_train`` / ``_test`` | 256 / 256 | 64 / 32 | proposals per image after NMS |
| ``box_batch_size_per_image`` | 512 | 64 | proposals sampled for the box and mask losses |
| ``box_head_dim`` | 1024 | 256 | width of the two-layer box MLP |
| ``mask_head_layers`` | 256 x 4 | 64 x 4 | mask head conv widths |
| ``box_detections_per_img`` | 100 | 10 | instances kept at inference |
| parameters / fp16 file | 44.0 M / 88 MB | 2.15 M / 4.4 MB | |

Both train from scratch (nothing is downloaded). torchvision uses ``FrozenBatchNorm2d`` only with pretrained
weights; here it would freeze the random initial statistics. ``paper`` puts GroupNorm in the ResNet-50, as He
et al. ("Rethinking ImageNet Pre-training") do to train Mask R-CNN from scratch, because detection batches
hold only a few images. ``realtime`` uses BatchNorm in train mode: its batches of eight small frames give
stable statistics, and at inference BatchNorm is a fixed per-channel affine map where GroupNorm computes
statistics on every frame.

``paper`` runs at 240 x 320 px, twice our 160 x 120 camera, because torchvision's anchors (32-512 px) are
sized for larger images; the paper's 640 x 480 would cost four times more again on a CPU. ``realtime`` keeps
160 x 120 frames at their own size (a 320 x 240 frame is shrunk to it): upsampling adds compute but no
information.

A trail frame holds one to three trail instances (the trail, split by occluders), so ``realtime`` samples few
proposals and RoIs and keeps at most 10 detections: that bounds the mask head and mask pasting at inference.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any


@dataclass(frozen=True)
class MaskRCNNConfig:
    """Every architecture choice of a trail Mask R-CNN; see the module docstring for the two named presets."""

    name: str
    backbone: str
    norm: str
    fpn_channels: int
    min_size: int
    max_size: int
    anchor_sizes: tuple[int, ...]
    aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    rpn_pre_nms_top_n_train: int = 2000
    rpn_pre_nms_top_n_test: int = 1000
    rpn_post_nms_top_n_train: int = 2000
    rpn_post_nms_top_n_test: int = 1000
    rpn_batch_size_per_image: int = 256
    box_batch_size_per_image: int = 512
    box_detections_per_img: int = 100
    box_score_thresh: float = 0.05
    box_head_dim: int = 1024
    mask_head_layers: tuple[int, ...] = (256, 256, 256, 256)
    num_classes: int = 2  # background + trail

    def __post_init__(self):
        if self.backbone not in _BACKBONES:
            raise ValueError(f"backbone must be one of {sorted(_BACKBONES)}, got {self.backbone!r}")
        if self.norm not in ("batchnorm", "groupnorm"):
            raise ValueError(f"norm must be 'batchnorm' or 'groupnorm', got {self.norm!r}")
        if self.backbone == "resnet50" and self.fpn_channels != 256:
            # resnet_fpn_backbone fixes 256 FPN channels.
            raise ValueError(f"fpn_channels must be 256 with backbone='resnet50', got {self.fpn_channels}")
        if len(self.anchor_sizes) != _BACKBONES[self.backbone]:
            raise ValueError(
                f"anchor_sizes needs one size per FPN level ({_BACKBONES[self.backbone]} for "
                f"{self.backbone}), "
                f"got {len(self.anchor_sizes)}: {self.anchor_sizes}"
            )
        if not (16 <= self.min_size <= self.max_size):
            raise ValueError(
                f"need 16 <= min_size <= max_size, got min_size={self.min_size}, max_size={self.max_size}"
            )
        if self.num_classes != 2:
            raise ValueError(f"num_classes must be 2 (background, trail), got {self.num_classes}")
        if not self.mask_head_layers:
            raise ValueError("mask_head_layers must name at least one conv layer width")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MaskRCNNConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(
                f"unknown MaskRCNNConfig fields {sorted(unknown)}; known fields: {sorted(known)}"
            )
        tuples = {"anchor_sizes", "aspect_ratios", "mask_head_layers"}
        return cls(**{k: tuple(v) if k in tuples else v for k, v in d.items()})


# FPN levels each backbone feeds the RPN (its anchor_sizes need one entry per level).
_BACKBONES = {"resnet50": 5, "mobilenet_v3_small": 4}

MASKRCNN_CONFIGS: dict[str, MaskRCNNConfig] = {
    "paper": MaskRCNNConfig(
        name="paper",
        backbone="resnet50",
        norm="groupnorm",
        fpn_channels=256,
        min_size=240,
        max_size=320,
        anchor_sizes=(32, 64, 128, 256, 512),
        rpn_post_nms_top_n_train=256,  # "the RPN was configured to generate 256 proposals per image"
        rpn_post_nms_top_n_test=256,
        rpn_batch_size_per_image=256,
    ),
    "realtime": MaskRCNNConfig(
        name="realtime",
        backbone="mobilenet_v3_small",
        norm="batchnorm",
        fpn_channels=64,
        min_size=120,
        max_size=160,
        anchor_sizes=(32, 64, 128, 256),
        rpn_pre_nms_top_n_train=300,
        rpn_pre_nms_top_n_test=100,
        rpn_post_nms_top_n_train=64,
        rpn_post_nms_top_n_test=32,
        rpn_batch_size_per_image=64,
        box_batch_size_per_image=64,
        box_detections_per_img=10,
        box_head_dim=256,
        mask_head_layers=(64, 64, 64, 64),
    ),
}


def resolve_config(config: str | MaskRCNNConfig | Mapping[str, Any], **overrides: Any) -> MaskRCNNConfig:
    """A :class:`MaskRCNNConfig` from a preset name, a config or a checkpoint's dict, plus field overrides."""
    if isinstance(config, str):
        if config not in MASKRCNN_CONFIGS:
            raise ValueError(f"config must be one of {sorted(MASKRCNN_CONFIGS)}, got {config!r}")
        cfg = MASKRCNN_CONFIGS[config]
    elif isinstance(config, MaskRCNNConfig):
        cfg = config
    elif isinstance(config, Mapping):
        cfg = MaskRCNNConfig.from_dict(config)
    else:
        raise TypeError(
            f"config must be a preset name, a MaskRCNNConfig or a mapping, got {type(config).__name__}"
        )
    if overrides:
        cfg = MaskRCNNConfig.from_dict({**cfg.to_dict(), **overrides})
    return cfg
