"""The protocol every trail segmenter follows, so `TrailSegmentation` takes any of them unchanged."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class Segmenter(Protocol):
    """A trail segmenter.

    ``input_key`` names the tensordict entry it reads: ``"pixels"`` (uint8 ``[..., H, W, 3]``) for real
    segmenters, ``"trail_mask_gt"`` (bool ``[..., H, W]``) for the ground-truth oracle.

    ``__call__(x)`` returns ``(mask, confidence)``: ``mask`` bool ``[..., H, W]`` with the same leading dims and
    image size as the input, ``confidence`` float32 ``[..., 1]`` in ``[0, 1]`` (how sure the segmenter is that
    the mask shows the trail; 0 when it found none).
    """

    input_key: str

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...
