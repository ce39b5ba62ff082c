"""Build a trail Mask R-CNN from a :class:`~tr_forest.segmenters.maskrcnn.config.MaskRCNNConfig`, and convert
between our tensors and the model's: binary trail masks to instance targets, uint8 frames to model input."""

from __future__ import annotations

import math
from collections.abc import Mapping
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

from tr_forest.segmenters.maskrcnn.config import MaskRCNNConfig, resolve_config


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


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


# ----------------------------------------------------------------------------------------------------------
# Targets and inputs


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
