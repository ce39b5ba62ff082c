"""Mask R-CNN trail segmenter (torchvision), trained from scratch on simulator frames.

The paper segments the trail with Mask R-CNN (ResNet-50-FPN, 256 RPN proposals per image, Adam 1e-3, 40
epochs) and turns its instance masks into one binary trail mask. This module holds the two architectures we
build, the conversion between a binary trail mask and Mask R-CNN's instance targets, the segmenter that
implements the :class:`~tr_forest.segmenters.base.Segmenter` protocol, and the checkpoint format.

Named configurations (:data:`MASKRCNN_CONFIGS`)
-----------------------------------------------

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

import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torchvision
from torch import nn
from torchvision.models.detection import MaskRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.backbone_utils import BackboneWithFPN, resnet_fpn_backbone
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.ops import MultiScaleRoIAlign

from tr_forest.io import save_torch

CHECKPOINT_FORMAT = "tr_forest.maskrcnn"
CHECKPOINT_VERSION = 1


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


def _group_norm(num_channels: int) -> nn.GroupNorm:
    # 32 groups where the width allows (Wu & He); MobileNet widths such as 24 or 40 take the largest divisor.
    return nn.GroupNorm(math.gcd(num_channels, 32), num_channels)


def _norm_layer(norm: str):
    # torch's default BatchNorm momentum (0.1), not MobileNet's 0.01: from scratch the weights move fast and
    # the running statistics used at inference must follow them.
    return _group_norm if norm == "groupnorm" else nn.BatchNorm2d


def build_maskrcnn(
    config: str | MaskRCNNConfig | Mapping[str, Any] = "realtime", **overrides: Any
) -> MaskRCNN:
    """Build a randomly initialised torchvision :class:`MaskRCNN` for trail segmentation (2 classes).

    ``config`` is a preset name (``"paper"``, ``"realtime"``), a :class:`MaskRCNNConfig` or its dict; keyword
    ``overrides`` replace single fields (``build_maskrcnn("realtime", min_size=160)``). The resolved config is
    kept on the model as ``model.maskrcnn_config`` so checkpoints can record it.
    """
    cfg = resolve_config(config, **overrides)
    norm_layer = _norm_layer(cfg.norm)
    if cfg.backbone == "resnet50":
        # What maskrcnn_resnet50_fpn(weights=None) builds, all five stages trainable, with our norm layer.
        backbone = resnet_fpn_backbone(
            backbone_name="resnet50", weights=None, norm_layer=norm_layer, trainable_layers=5
        )
        featmaps = ["0", "1", "2", "3"]
    else:
        features = torchvision.models.mobilenet_v3_small(weights=None, norm_layer=norm_layer).features
        # The last block of each stride (8, 16, 32): its output has seen the whole stage, unlike the first
        # (strided) block that torchvision's mobilenet extractor returns. Stride 4 would cost the most and
        # trails are large objects.
        return_layers = {"3": "0", "8": "1", "12": "2"}
        in_channels = [features[int(i)].out_channels for i in return_layers]
        backbone = BackboneWithFPN(features, return_layers, in_channels, cfg.fpn_channels)
        featmaps = ["0", "1", "2"]
    c = backbone.out_channels
    anchors = AnchorGenerator(
        tuple((s,) for s in cfg.anchor_sizes), (tuple(cfg.aspect_ratios),) * len(cfg.anchor_sizes)
    )
    model = MaskRCNN(
        backbone,
        num_classes=None,  # the predictors below fix it
        min_size=cfg.min_size,
        max_size=cfg.max_size,
        rpn_anchor_generator=anchors,
        rpn_pre_nms_top_n_train=cfg.rpn_pre_nms_top_n_train,
        rpn_pre_nms_top_n_test=cfg.rpn_pre_nms_top_n_test,
        rpn_post_nms_top_n_train=cfg.rpn_post_nms_top_n_train,
        rpn_post_nms_top_n_test=cfg.rpn_post_nms_top_n_test,
        rpn_batch_size_per_image=cfg.rpn_batch_size_per_image,
        box_roi_pool=MultiScaleRoIAlign(featmaps, output_size=7, sampling_ratio=2),
        box_head=TwoMLPHead(c * 7 * 7, cfg.box_head_dim),
        box_predictor=FastRCNNPredictor(cfg.box_head_dim, cfg.num_classes),
        box_batch_size_per_image=cfg.box_batch_size_per_image,
        box_detections_per_img=cfg.box_detections_per_img,
        box_score_thresh=cfg.box_score_thresh,
        mask_roi_pool=MultiScaleRoIAlign(featmaps, output_size=14, sampling_ratio=2),
        mask_head=MaskRCNNHeads(c, list(cfg.mask_head_layers), 1),
        mask_predictor=MaskRCNNPredictor(cfg.mask_head_layers[-1], cfg.mask_head_layers[-1], cfg.num_classes),
    )
    model.maskrcnn_config = cfg
    return model


def model_config(model: nn.Module) -> MaskRCNNConfig:
    cfg = getattr(model, "maskrcnn_config", None)
    if not isinstance(cfg, MaskRCNNConfig):
        raise TypeError(
            "model has no maskrcnn_config: build it with build_maskrcnn() or load it from a checkpoint"
        )
    return cfg


# ----------------------------------------------------------------------------------------------------------
# Targets


def mask_to_instance_targets(
    mask: torch.Tensor | np.ndarray, min_area_px: int = 16
) -> dict[str, torch.Tensor]:
    """Turn a binary trail mask ``[H, W]`` into Mask R-CNN targets: one instance per connected component.

    Components smaller than ``min_area_px`` pixels are dropped (specks carry no box worth regressing and would
    teach the RPN tiny anchors). Boxes are ``[x1, y1, x2, y2]`` in pixel edges (``x2 = last column + 1``), so
    a one-pixel-wide component still has a positive width. A mask without trail gives zero instances
    (``boxes`` ``[0, 4]``), which torchvision trains on as an all-background image.
    """
    m = mask.detach().cpu().numpy() if isinstance(mask, torch.Tensor) else np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be [H, W], got shape {tuple(m.shape)}")
    h, w = m.shape
    # 8-connectivity: a trail seen at an angle touches itself diagonally and is still one trail.
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    keep = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_area_px]
    boxes = np.array(
        [
            [
                stats[i, cv2.CC_STAT_LEFT],
                stats[i, cv2.CC_STAT_TOP],
                stats[i, cv2.CC_STAT_LEFT] + stats[i, cv2.CC_STAT_WIDTH],
                stats[i, cv2.CC_STAT_TOP] + stats[i, cv2.CC_STAT_HEIGHT],
            ]
            for i in keep
        ],
        dtype=np.float32,
    ).reshape(-1, 4)
    masks = np.stack([labels == i for i in keep]) if keep else np.zeros((0, h, w), dtype=bool)
    return {
        "boxes": torch.from_numpy(boxes),
        "labels": torch.ones(len(keep), dtype=torch.int64),
        "masks": torch.from_numpy(masks.astype(np.uint8)),
    }


def pixels_to_model_input(pixels: torch.Tensor) -> list[torch.Tensor]:
    """uint8 ``[N, H, W, 3]`` frames to the list of float ``[3, H, W]`` images in [0, 1] MaskRCNN takes."""
    return list(pixels.permute(0, 3, 1, 2).float().div_(255.0).unbind(0))


# ----------------------------------------------------------------------------------------------------------
# Checkpoints


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used: the message names the file and what is wrong with it."""


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """The checkpoint file does not exist (catchable as either parent)."""


def save_maskrcnn_checkpoint(
    path: str | os.PathLike,
    model: nn.Module,
    metrics: Mapping[str, Any] | None = None,
    half: bool = False,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a deployable checkpoint: config name and fields, state dict (fp16 with ``half``), metrics.

    fp16 halves the file (the realtime model is ~4 MB instead of ~9 MB); weights are cast back to fp32 on
    load, which loses nothing a trail mask notices. The file is written beside ``path`` and renamed over it,
    so an interrupted save never leaves a truncated checkpoint behind.
    """
    cfg = model_config(model)
    state = {
        k: (v.detach().half() if half and v.is_floating_point() else v.detach()).cpu()
        for k, v in model.state_dict().items()
    }
    blob = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config_name": cfg.name,
        "model_kwargs": cfg.to_dict(),
        "state_dict": state,
        "dtype": "float16" if half else "float32",
        "metrics": dict(metrics or {}),
        "torchvision_version": torchvision.__version__,
        **dict(extra or {}),
    }
    return save_torch(blob, path)


def read_checkpoint(path: str | os.PathLike, expected_format: str = CHECKPOINT_FORMAT) -> dict[str, Any]:
    """Load a checkpoint dict safely (``weights_only``) and check its format tag; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointNotFoundError(f"checkpoint {str(path)!r} does not exist (or is not a file)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for truncated / foreign files
        raise CheckpointError(
            f"checkpoint {str(path)!r} is corrupt or not a torch file: {type(e).__name__}: {e}"
        ) from e
    if not isinstance(blob, dict) or blob.get("format") != expected_format:
        found = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise CheckpointError(
            f"checkpoint {str(path)!r} is not a {expected_format!r} checkpoint (format tag: {found!r}); "
            "write it with save_maskrcnn_checkpoint() / train_segmenter()"
        )
    if blob.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has version {blob.get('version')!r}, "
            f"this code reads {CHECKPOINT_VERSION}"
        )
    return blob


def model_from_state(
    path: str | os.PathLike, model_kwargs: Mapping[str, Any], state_dict: Mapping
) -> MaskRCNN:
    """Rebuild the model a checkpoint describes and load its weights; errors name the file."""
    try:
        cfg = resolve_config(model_kwargs)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {str(path)!r} holds an invalid model config: {e}") from e
    model = build_maskrcnn(cfg)
    try:
        model.load_state_dict(state_dict, strict=True)
    except RuntimeError as e:
        raise CheckpointError(
            f"checkpoint {str(path)!r}: its weights do not fit the {cfg.name!r} architecture it names "
            f"(edited config or a foreign state dict): {e}"
        ) from e
    return model


def load_maskrcnn_checkpoint(
    path: str | os.PathLike, expected_config: str | None = None
) -> tuple[MaskRCNN, dict[str, Any]]:
    """Load ``(model in eval mode, info)``; ``expected_config`` rejects a checkpoint of another preset.

    Raises :class:`CheckpointNotFoundError` (a ``FileNotFoundError``) for a missing file and
    :class:`CheckpointError` (a ``ValueError``) for a corrupt file, a foreign file, or weights that do not
    match the recorded architecture.
    """
    blob = read_checkpoint(path)
    if expected_config is not None and blob["config_name"] != expected_config:
        raise CheckpointError(
            f"checkpoint {str(path)!r} holds a {blob['config_name']!r} model, expected {expected_config!r}"
        )
    model = model_from_state(path, blob["model_kwargs"], blob["state_dict"])
    info = {k: v for k, v in blob.items() if k != "state_dict"}
    return model.eval(), info


# ----------------------------------------------------------------------------------------------------------
# Segmenter


class MaskRCNNSegmenter(nn.Module):
    """Trail segmenter over a Mask R-CNN: union of confident instance masks, cleaned by morphology.

    Parameters
    ----------
    model : MaskRCNN, or a checkpoint path
        The network; a path is loaded with :func:`load_maskrcnn_checkpoint`.
    score_threshold : float, default 0.5
        Instances scoring below this are ignored.
    mask_threshold : float, default 0.5
        A pixel belongs to an instance when its mask probability reaches this.
    morph_kernel_px : int, default 3
        Side of the elliptical kernel of the opening (drops specks) and closing (fills pin holes) applied to
        the union mask; 0 or 1 switches the morphology off.
    device : torch.device or str, optional
        Where the network runs (default: where its weights are). Outputs come back on the input's device.

    ``__call__(pixels)`` takes uint8 ``[..., H, W, 3]`` and returns ``(mask bool [..., H, W], confidence
    float32 [..., 1])``; confidence is the best kept instance score, 0 when none passed ``score_threshold``.
    The network always runs in eval mode (a parent module's ``.train()`` would otherwise send MaskRCNN down
    its target-requiring training branch) and gets its own mode back after each call, so the training loop can
    validate with a segmenter over the model it is training.
    """

    input_key = "pixels"

    def __init__(
        self,
        model: nn.Module | str | os.PathLike,
        score_threshold: float = 0.5,
        mask_threshold: float = 0.5,
        morph_kernel_px: int = 3,
        device: torch.device | str | None = None,
    ):
        super().__init__()
        if not 0.0 <= score_threshold <= 1.0:
            raise ValueError(f"score_threshold must be in [0, 1], got {score_threshold}")
        if not 0.0 < mask_threshold < 1.0:
            raise ValueError(f"mask_threshold must be in (0, 1), got {mask_threshold}")
        if morph_kernel_px < 0:
            raise ValueError(f"morph_kernel_px must be >= 0, got {morph_kernel_px}")
        if isinstance(model, (str, os.PathLike)):
            model, _ = load_maskrcnn_checkpoint(model)
        if not isinstance(model, MaskRCNN):
            raise TypeError(
                f"model must be a torchvision MaskRCNN or a checkpoint path, got {type(model).__name__}"
            )
        self.model = model if device is None else model.to(device)
        self.score_threshold = float(score_threshold)
        self.mask_threshold = float(mask_threshold)
        self.morph_kernel_px = int(morph_kernel_px)
        self._kernel = (
            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (morph_kernel_px, morph_kernel_px))
            if morph_kernel_px > 1
            else None
        )

    @classmethod
    def from_checkpoint(
        cls, path: str | os.PathLike, expected_config: str | None = None, **kwargs
    ) -> MaskRCNNSegmenter:
        model, _ = load_maskrcnn_checkpoint(path, expected_config=expected_config)
        return cls(model, **kwargs)

    def forward(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if pixels.dtype != torch.uint8 or pixels.ndim < 3 or pixels.shape[-1] != 3:
            raise ValueError(
                f"pixels must be uint8 [..., H, W, 3], got dtype {pixels.dtype} shape {tuple(pixels.shape)}"
            )
        lead, (h, w) = pixels.shape[:-3], pixels.shape[-3:-1]
        flat = pixels.reshape(-1, h, w, 3)
        masks = torch.zeros(flat.shape[0], h, w, dtype=torch.bool)
        conf = torch.zeros(flat.shape[0], 1, dtype=torch.float32)
        if flat.shape[0] > 0:
            device = next(self.model.parameters()).device
            was_training = self.model.training
            self.model.eval()
            try:
                with torch.no_grad():
                    outputs = self.model(pixels_to_model_input(flat.to(device)))
            finally:
                self.model.train(was_training)
            for i, out in enumerate(outputs):
                keep = out["scores"] >= self.score_threshold
                if keep.any():
                    conf[i, 0] = out["scores"][keep].max().cpu()
                    union = (out["masks"][keep, 0] >= self.mask_threshold).any(0).cpu()
                    masks[i] = self._clean(union)
        return masks.reshape(*lead, h, w).to(pixels.device), conf.reshape(*lead, 1).to(pixels.device)

    def _clean(self, mask: torch.Tensor) -> torch.Tensor:
        if self._kernel is None:
            return mask
        m = mask.numpy().astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._kernel)
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._kernel)
        return torch.from_numpy(m.astype(bool))

    def extra_repr(self) -> str:
        cfg = getattr(self.model, "maskrcnn_config", None)
        return (
            f"config={cfg.name if cfg else '?'}, score_threshold={self.score_threshold}, "
            f"mask_threshold={self.mask_threshold}, morph_kernel_px={self.morph_kernel_px}"
        )


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


__all__ = [
    "MASKRCNN_CONFIGS",
    "CheckpointError",
    "CheckpointNotFoundError",
    "MaskRCNNConfig",
    "MaskRCNNSegmenter",
    "build_maskrcnn",
    "count_parameters",
    "load_maskrcnn_checkpoint",
    "mask_to_instance_targets",
    "model_config",
    "pixels_to_model_input",
    "resolve_config",
    "save_maskrcnn_checkpoint",
]
