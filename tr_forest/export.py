"""The deployable pipeline: Mask R-CNN segmenter and deterministic policy chain as ONNX, run with onnxruntime.

Both go through ``torch.export`` and then ``torch.onnx.export(..., dynamo=True)``; onnxruntime runs them
(``pip install 'tr-forest[export]'``). What a deployment needs besides the two files is numpy, OpenCV and the
perception transforms (centerline, carry-over, features), which are not networks.

**Segmenter.** A torchvision Mask R-CNN does not ``torch.export`` as it is: its NMS (``batched_nms``) and its
multi-scale RoIAlign branch on data-dependent sizes (the number of boxes left after score filtering), and its
mask pasting loops in Python over the detections. What works (``export_maskrcnn``):

* the image size is fixed at export (one file per camera size); the number of detections stays dynamic;
* while exporting, ``batched_nms`` is swapped for torchvision's own coordinate-offset trick without its two
  size branches (empty input, more than 4000 boxes), and the multi-scale RoIAlign for one that pools every RoI
  at every level and keeps the RoI's own level with a mask (the same numbers, no data-dependent indexing);
* the exported graph stops at the 28 x 28 mask probabilities of each detection (``MaskRCNNCore``): pasting them
  into the frame, the union of the confident instances and the morphology run in numpy/OpenCV
  (``union_trail_mask``, ``OnnxMaskRCNNSegmenter``), as ``MaskRCNNSegmenter`` does after the network.

**Policy.** ``export_policy`` exports the deterministic policy chain (the actor, Pure Pursuit inside the
residual actor or after the plain one, the blend) as one graph whose inputs are the observation keys the chain
reads (``policy.in_keys``) and whose outputs are ``POLICY_OUTPUTS``.
``OnnxPolicy`` runs it on a TensorDict, so it drops into ``env.rollout``.
"""

from __future__ import annotations

import contextlib
import copy
import os
from collections.abc import Sequence

import cv2
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

POLICY_OUTPUTS = ("action", "sac_action", "pp_action", "blend_lambda")
MASKRCNN_OUTPUTS = ("boxes", "scores", "mask_probs")


def _onnxruntime():
    try:
        import onnxruntime
    except ImportError as exc:  # pragma: no cover - depends on the optional extra
        raise ImportError("onnxruntime is needed to run the exported models: pip install 'tr-forest[export]'") from exc
    return onnxruntime


def _session(path: str | os.PathLike, threads: int):
    ort = _onnxruntime()
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def input_name(key) -> str:
    """The ONNX input name of a TensorDict key: nested keys joined by "_" (as TorchRL's export tutorial)."""
    return "_".join(key) if isinstance(key, tuple) else key


# ------------------------------------------------------------------------------------------------- policy
def export_policy(policy: nn.Module, example: TensorDictBase, path: str | os.PathLike,
                  outputs: Sequence[str] = POLICY_OUTPUTS) -> list[str]:
    """Write the deterministic ``policy`` (a TensorDictModule chain, e.g. ``make_policy_parts(...)[1]``) to
    ``path`` as ONNX; ``example`` is one (unbatched) TensorDict holding its ``in_keys``. Returns the input names.

    The chain runs under ``ExplorationType.DETERMINISTIC`` (the actor's ``tanh(loc)``), as in evaluation. The
    policy itself is left as it was (a copy is exported)."""
    module = copy.deepcopy(policy).select_out_keys(*outputs)
    kwargs = {input_name(k): example.get(k) for k in policy.in_keys}
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        program = torch.export.export(module, args=(), kwargs=kwargs, strict=False)
        onnx_program = torch.onnx.export(program, kwargs=kwargs, dynamo=True, output_names=list(outputs))
    onnx_program.save(str(path))
    return list(kwargs)


class OnnxPolicy(TensorDictModuleBase):
    """An exported policy chain as a TorchRL policy (so ``env.rollout`` and collectors take it): reads the ONNX
    file's inputs from an unbatched TensorDict (``in_keys``: the top-level observation keys) and writes
    ``POLICY_OUTPUTS`` back as tensors."""

    def __init__(self, path: str | os.PathLike, threads: int = 1):
        super().__init__()
        self.session = _session(path, threads)
        self.input_names = [i.name for i in self.session.get_inputs()]
        self.output_names = [o.name for o in self.session.get_outputs()]
        self.in_keys, self.out_keys = list(self.input_names), list(self.output_names)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        feed = {name: td.get(name).numpy() for name in self.input_names}
        for name, value in zip(self.output_names, self.session.run(None, feed), strict=True):
            td.set(name, torch.from_numpy(value))
        return td


# ------------------------------------------------------------------------------------------------- Mask R-CNN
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


def union_trail_mask(boxes: np.ndarray, scores: np.ndarray, mask_probs: np.ndarray, image_hw: tuple[int, int],
                     score_threshold: float = 0.5, mask_threshold: float = 0.5) -> tuple[np.ndarray, float]:
    """The union of the confident instances' masks, pasted as torchvision's ``paste_masks_in_image`` does
    (28 x 28 probabilities padded by one pixel, box grown to match, bilinear resize with half-pixel centres),
    and the best kept score (0 when none passed ``score_threshold``)."""
    h, w = image_hw
    union = np.zeros((h, w), dtype=bool)
    keep = scores >= score_threshold
    if not keep.any():
        return union, 0.0
    m = mask_probs.shape[-1]
    scale = np.float32((m + 2) / m)
    for box, probs in zip(boxes[keep].astype(np.float32), mask_probs[keep], strict=True):
        half_w, half_h = (box[2] - box[0]) * np.float32(0.5) * scale, (box[3] - box[1]) * np.float32(0.5) * scale
        cx, cy = (box[2] + box[0]) * np.float32(0.5), (box[3] + box[1]) * np.float32(0.5)
        x0, y0, x1, y1 = np.array([cx - half_w, cy - half_h, cx + half_w, cy + half_h]).astype(np.int64)
        bw, bh = max(int(x1 - x0 + 1), 1), max(int(y1 - y0 + 1), 1)
        pasted = cv2.resize(np.pad(probs.astype(np.float32), 1), (bw, bh), interpolation=cv2.INTER_LINEAR)
        xa, xb, ya, yb = max(x0, 0), min(x1 + 1, w), max(y0, 0), min(y1 + 1, h)
        if xb > xa and yb > ya:
            union[ya:yb, xa:xb] |= pasted[ya - y0:yb - y0, xa - x0:xb - x0] >= mask_threshold
    return union, float(scores[keep].max())


class OnnxMaskRCNNSegmenter:
    """``MaskRCNNSegmenter`` from an exported ``MaskRCNNCore`` (a :class:`~tr_forest.segmenters.Segmenter`, so
    ``TrailSegmentation`` takes it): the same thresholds and morphology, with onnxruntime instead of torch.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``model`` | – | – | the exported ``segmenter_<H>x<W>.onnx`` (``recipes/export_policy.py``); frames must have its size |
    | ``score_threshold`` | 0.5 | – | as ``MaskRCNNSegmenter`` |
    | ``mask_threshold`` | 0.5 | – | as ``MaskRCNNSegmenter`` |
    | ``morph_kernel_px`` | 3 | px | as ``MaskRCNNSegmenter`` |
    | ``threads`` | 1 | – | onnxruntime intra-op threads |

    ``model`` is named as ``MaskRCNNSegmenter``'s, so ``perception.onnx`` is a block of keyword arguments."""

    input_key = "pixels"

    def __init__(self, model: str | os.PathLike, score_threshold: float = 0.5, mask_threshold: float = 0.5,
                 morph_kernel_px: int = 3, threads: int = 1):
        self.session = _session(model, threads)
        shape = self.session.get_inputs()[0].shape
        self.image_hw = (int(shape[0]), int(shape[1]))
        self.score_threshold, self.mask_threshold = float(score_threshold), float(mask_threshold)
        self._kernel = (cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (morph_kernel_px, morph_kernel_px))
                        if morph_kernel_px > 1 else None)

    def segment(self, frame: np.ndarray) -> tuple[np.ndarray, float]:
        """One uint8 ``[H, W, 3]`` frame -> (bool mask [H, W], confidence)."""
        if frame.shape[:2] != self.image_hw:
            raise ValueError(f"this model was exported for {self.image_hw} frames, got {frame.shape[:2]}")
        boxes, scores, probs = self.session.run(None, {"pixels": np.ascontiguousarray(frame)})
        mask, conf = union_trail_mask(boxes, scores, probs, self.image_hw, self.score_threshold,
                                      self.mask_threshold)
        if self._kernel is not None and conf > 0:
            m = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, self._kernel)
            mask = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._kernel).astype(bool)
        return mask, conf

    def __call__(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        lead, (h, w) = pixels.shape[:-3], pixels.shape[-3:-1]
        flat = pixels.reshape(-1, h, w, 3).cpu().numpy()
        out = [self.segment(f) for f in flat]
        masks = torch.from_numpy(np.stack([m for m, _ in out])) if out else torch.zeros(0, h, w, dtype=torch.bool)
        conf = torch.tensor([[c] for _, c in out], dtype=torch.float32).reshape(-1, 1)
        return masks.reshape(*lead, h, w), conf.reshape(*lead, 1)


# ------------------------------------------------------------------------------------------------- parity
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
    """Mask IoU (``tr_forest.metrics.iou``) and |confidence| gap of ``exported`` against ``eager`` per frame."""
    from tr_forest.metrics import iou

    ious, gaps = [], []
    for frame in frames:
        (m_e, c_e), (m_x, c_x) = eager(frame[None]), exported(frame[None])
        ious.append(float(iou(m_x[0], m_e[0])))
        gaps.append(float((c_x - c_e).abs().max()))
    return {"frames": len(frames), "iou_min": min(ious), "iou_mean": float(np.mean(ious)),
            "confidence_gap_max": max(gaps)}


def policy_parity(policy: nn.Module, exported: OnnxPolicy, tds: Sequence[TensorDictBase]) -> dict:
    """Largest |exported - eager| of each of ``POLICY_OUTPUTS`` over the TensorDicts ``tds`` (deterministic)."""
    gaps = dict.fromkeys(exported.output_names, 0.0)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for td in tds:
            eager, onnx = policy(td.clone()), exported(td.clone())
            for key in gaps:
                gaps[key] = max(gaps[key], float((onnx.get(key) - eager.get(key)).abs().max()))
    return {"states": len(tds), "max_abs_diff": gaps}
