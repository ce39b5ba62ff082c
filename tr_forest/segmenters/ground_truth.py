"""The oracle segmenter: the simulator's exact trail mask, for upper-bound runs and for debugging the rest."""

from __future__ import annotations

import torch

__all__ = ["GroundTruthSegmenter"]


class GroundTruthSegmenter:
    """Returns ``trail_mask_gt`` unchanged (as bool), with confidence 1 when any trail pixel is visible, else 0.

    It reads privileged data, so it is an ablation ("perfect perception"), never what a deployed policy sees.
    """

    input_key = "trail_mask_gt"

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if x.ndim < 2:
            raise ValueError(f"trail_mask_gt must be [..., H, W], got shape {tuple(x.shape)}")
        mask = x.to(torch.bool).clone()
        confidence = mask.flatten(-2).any(-1, keepdim=True).to(torch.float32)
        return mask, confidence

    def __repr__(self) -> str:
        return "GroundTruthSegmenter()"
