"""Binary mask metrics, batched in torch: IoU, pixel accuracy, precision, recall, F1, Dice.

Every function takes ``pred`` and ``target`` masks of the same shape ``[..., H, W]`` (bool, or numbers where
non-zero means trail) and returns float32 ``[...]``: one value per image, leading dims kept. For a whole
data set, either average the per-image values (macro) or sum :func:`confusion` over the images and call
:func:`from_confusion` once (micro: large trails weigh more).

Zero denominators, defined explicitly:

* **both masks empty** (no trail, and none predicted): IoU = precision = recall = F1 = Dice = 1 (perfect
  agreement), pixel accuracy = 1;
* **exactly one empty**: IoU = F1 = Dice = 0 (their denominators are > 0 anyway); precision = 0 when nothing is
  predicted (0/0, but the trail was missed), recall = 0 when there is no trail (0/0, but all predictions are
  false positives). So a metric is 1 only when prediction and target agree.

For binary masks F1 and Dice are the same number (2·TP / (2·TP + FP + FN)); both names are kept because papers use
both.
"""

from __future__ import annotations

import torch

__all__ = [
    "confusion",
    "dice",
    "f1",
    "from_confusion",
    "iou",
    "mask_metrics",
    "pixel_accuracy",
    "precision",
    "recall",
]


def confusion(pred: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-image pixel counts ``tp, fp, fn, tn`` (int64 ``[...]``)."""
    if pred.shape != target.shape:
        raise ValueError(f"pred and target must have the same shape, got {tuple(pred.shape)} and {tuple(target.shape)}")
    if pred.ndim < 2:
        raise ValueError(f"masks must be [..., H, W], got shape {tuple(pred.shape)}")
    p = pred.to(torch.bool).flatten(-2)
    t = target.to(torch.bool).flatten(-2)
    tp = (p & t).sum(-1)
    fp = (p & ~t).sum(-1)
    fn = (~p & t).sum(-1)
    tn = (~p & ~t).sum(-1)
    return {"tp": tp, "fp": fp, "fn": fn, "tn": tn}


def _ratio(num: torch.Tensor, den: torch.Tensor, both_empty: torch.Tensor) -> torch.Tensor:
    num, den = num.to(torch.float32), den.to(torch.float32)
    value = num / den.clamp_min(1.0)
    return torch.where(den > 0, value, both_empty.to(torch.float32))


def from_confusion(counts: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """All six metrics from ``confusion`` counts (per image, or summed over a data set)."""
    tp, fp, fn, tn = (counts[k] for k in ("tp", "fp", "fn", "tn"))
    both_empty = (tp + fp + fn) == 0
    dice_value = _ratio(2 * tp, 2 * tp + fp + fn, both_empty)
    return {
        "iou": _ratio(tp, tp + fp + fn, both_empty),
        "pixel_accuracy": _ratio(tp + tn, tp + fp + fn + tn, torch.ones_like(both_empty)),
        "precision": _ratio(tp, tp + fp, both_empty),
        "recall": _ratio(tp, tp + fn, both_empty),
        "f1": dice_value,
        "dice": dice_value.clone(),
    }


def mask_metrics(pred: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """All six metrics per image, as a dict of float32 ``[...]``."""
    return from_confusion(confusion(pred, target))


def iou(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Intersection over union TP / (TP + FP + FN)."""
    return mask_metrics(pred, target)["iou"]


def pixel_accuracy(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(TP + TN) / all pixels."""
    return mask_metrics(pred, target)["pixel_accuracy"]


def precision(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """TP / (TP + FP): how much of the predicted trail is trail."""
    return mask_metrics(pred, target)["precision"]


def recall(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """TP / (TP + FN): how much of the trail was found."""
    return mask_metrics(pred, target)["recall"]


def f1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Harmonic mean of precision and recall, 2·TP / (2·TP + FP + FN)."""
    return mask_metrics(pred, target)["f1"]


def dice(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Dice coefficient 2·|P ∩ T| / (|P| + |T|) (equal to F1 for binary masks)."""
    return mask_metrics(pred, target)["dice"]
