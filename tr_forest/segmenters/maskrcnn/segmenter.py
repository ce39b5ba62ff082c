"""`MaskRCNNSegmenter`: the :class:`~tr_forest.segmenters.base.Segmenter` over a trail Mask R-CNN."""

from __future__ import annotations

import os

import cv2
import numpy as np
import torch
from torch import nn
from torchvision.models.detection import MaskRCNN

from tr_forest import validation as V
from tr_forest.segmenters.maskrcnn.checkpoint import load_maskrcnn_checkpoint
from tr_forest.segmenters.maskrcnn.model import pixels_to_model_input


class MaskRCNNSegmenter(nn.Module):
    """Trail segmenter over a Mask R-CNN: union of confident instance masks, cleaned by morphology.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``model`` | (required) | - | a torchvision ``MaskRCNN``, or a checkpoint path loaded with :func:`load_maskrcnn_checkpoint` |
    | ``score_threshold`` | 0.5 | - | instances scoring below this are ignored |
    | ``mask_threshold`` | 0.5 | - | a pixel belongs to an instance when its mask probability reaches this |
    | ``morph_kernel_px`` | 3 | px | side of the elliptical kernel of the opening (drops specks) and closing (fills pin holes) applied to the union mask; 0 or 1 switches the morphology off |
    | ``device`` | None | - | where the network runs (None: where its weights are); outputs come back on the input's device |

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
        score_threshold = V.check_probability("score_threshold", score_threshold)
        mask_threshold = V.check_float("mask_threshold", mask_threshold, 0.0, 1.0, low_open=True, high_open=True)
        morph_kernel_px = V.check_int("morph_kernel_px", morph_kernel_px, low=0)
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
