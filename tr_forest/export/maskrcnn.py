"""Mask R-CNN through ``torch.export`` to ONNX (``export_maskrcnn``), and the parity check of the exported
segmenter against the eager one on recorded frames. See ``tr_forest.export`` for what is swapped and why."""

from __future__ import annotations

import contextlib
import copy
import os
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from tr_forest.segmenters.onnx import MASKRCNN_OUTPUTS, OnnxMaskRCNNSegmenter


def _batched_nms_static(boxes, scores, idxs, iou_threshold):
    """torchvision's ``_batched_nms_coordinate_trick`` without its branch on an empty input (offsets per class
    so that one NMS never suppresses across classes)."""
    from torchvision.ops import boxes as box_ops

    offsets = idxs.to(boxes) * (boxes.max() + torch.tensor(1).to(boxes))
    return box_ops.nms(boxes + offsets[:, None], scores, iou_threshold)


def _multiscale_roi_align_static(x_filtered, boxes, output_size, sampling_ratio, scales, mapper):
    """torchvision's ``_multiscale_roi_align`` without data-dependent indexing: every RoI is pooled at every
    level and keeps the level its size maps it to (the same numbers; 3-4x the RoIAlign work on <= 32 RoIs)."""
    from torchvision.ops import poolers, roi_align

    rois = poolers._convert_to_roi_format(boxes)
    levels = mapper(boxes)
    result = 0
    for level, (features, scale) in enumerate(zip(x_filtered, scales, strict=True)):
        pooled = roi_align(features, rois, output_size=output_size, spatial_scale=scale,
                           sampling_ratio=sampling_ratio)
        result = result + pooled * (levels == level).to(pooled.dtype)[:, None, None, None]
    return result


@contextlib.contextmanager
def exportable_maskrcnn():
    """Swap torchvision's two export-hostile functions (see the module docstring) while exporting."""
    from torchvision.ops import boxes as box_ops
    from torchvision.ops import poolers

    saved = box_ops.batched_nms, poolers._multiscale_roi_align
    box_ops.batched_nms, poolers._multiscale_roi_align = _batched_nms_static, _multiscale_roi_align_static
    try:
        yield
    finally:
        box_ops.batched_nms, poolers._multiscale_roi_align = saved


class MaskRCNNCore(nn.Module):
    """uint8 frame ``[H, W, 3]`` -> ``boxes`` [N, 4] (frame pixels, x0 y0 x1 y1), ``scores`` [N] and
    ``mask_probs`` [N, 28, 28]: a torchvision ``MaskRCNN`` in eval mode up to, not including, mask pasting."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model.eval()

    def forward(self, pixels: torch.Tensor):
        from torchvision.models.detection.transform import resize_boxes

        h, w = pixels.shape[0], pixels.shape[1]
        images, _ = self.model.transform([pixels.permute(2, 0, 1).float() / 255.0])
        features = self.model.backbone(images.tensors)
        proposals, _ = self.model.rpn(images, features)
        detections, _ = self.model.roi_heads(features, proposals, images.image_sizes)
        d = detections[0]
        return resize_boxes(d["boxes"], images.image_sizes[0], (h, w)), d["scores"], d["masks"][:, 0]


def export_maskrcnn(model: nn.Module, path: str | os.PathLike, image_hw: tuple[int, int]) -> None:
    """Write ``MaskRCNNCore(model)`` for frames of ``image_hw`` = (H, W) to ``path`` as ONNX."""
    example = torch.zeros(*image_hw, 3, dtype=torch.uint8)
    core = MaskRCNNCore(copy.deepcopy(model)).eval()
    with exportable_maskrcnn(), torch.no_grad():
        program = torch.export.export(core, (example,), strict=False)
        onnx_program = torch.onnx.export(program, (example,), dynamo=True, input_names=["pixels"],
                                         output_names=list(MASKRCNN_OUTPUTS))
    onnx_program.save(str(path))


def record_frames(image_hw: tuple[int, int], maps: Sequence[str] = ("A", "B", "C"), per_map: int = 4,
                  map_seed: int = 300000, every: int = 5) -> list[torch.Tensor]:
    """uint8 camera frames ``[H, W, 3]`` rendered along the route of one held-out world per map (every
    ``every``-th control step, the first at the start pose): the recorded frames of the parity checks."""
    from tr_forest.envs import ForestTrailEnv

    frames = []
    for name in maps:
        env = ForestTrailEnv(map=name, map_seeds=[map_seed],
                             camera={"height_px": int(image_hw[0]), "width_px": int(image_hw[1])})
        env.set_seed(0)
        td = env.reset()
        for step in range(per_map * every):
            if step % every == 0:
                frames.append(td["pixels"].clone())
            td["action"] = env.route_follow_action()
            td = env.step_and_maybe_reset(td)[1]
        env.close()
    return frames


def segmenter_parity(eager, exported: OnnxMaskRCNNSegmenter, frames: Sequence[torch.Tensor]) -> dict:
    """Mask IoU (``tr_forest.segmenters.metrics.iou``) and |confidence| gap of ``exported`` against ``eager`` per frame."""
    from tr_forest.segmenters.metrics import iou

    ious, gaps = [], []
    for frame in frames:
        (m_e, c_e), (m_x, c_x) = eager(frame[None]), exported(frame[None])
        ious.append(float(iou(m_x[0], m_e[0])))
        gaps.append(float((c_x - c_e).abs().max()))
    return {"frames": len(frames), "iou_min": min(ious), "iou_mean": float(np.mean(ious)),
            "confidence_gap_max": max(gaps)}
