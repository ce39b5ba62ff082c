"""Mask R-CNN exported to ONNX, run with onnxruntime: the graph up to the 28 x 28 mask probabilities of each
detection, then pasting, the union of the confident instances and the morphology in numpy/OpenCV, as
``MaskRCNNSegmenter`` does after the network (``perception.segmenter=onnx``). How the file is made:
``tr_forest.export``."""

from __future__ import annotations

import os

import cv2
import numpy as np
import torch

MASKRCNN_OUTPUTS = ("boxes", "scores", "mask_probs")


def _onnxruntime():
    try:
        import onnxruntime
    except ImportError as exc:  # pragma: no cover - depends on the optional extra
        raise ImportError("onnxruntime is needed to run the exported models: pip install 'tr-forest[export]'") from exc
    return onnxruntime


def onnx_session(path: str | os.PathLike, threads: int):
    ort = _onnxruntime()
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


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
        self.session = onnx_session(model, threads)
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
