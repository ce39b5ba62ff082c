"""Train a Mask R-CNN trail segmenter from scratch, and score any segmenter on a trail dataset.

Training follows the paper (Adam, lr 1e-3, 40 epochs) with three additions that keep a from-scratch detector
stable: a short linear learning-rate warm-up (Adam's first steps at full rate make the RPN's box regression
diverge from random weights), gradient-norm clipping, and left-right flips (a trail bending left is as likely
as one bending right). Everything random (shuffle order, flips, torchvision's proposal sampling) is seeded,
and the RNG state is checkpointed, so a resumed run continues the same run.

Checkpoints in ``checkpoint_dir``: ``last.pt`` (the full training state, for ``resume``) after every epoch,
and ``best.pt`` (a deployable :func:`~tr_forest.segmenters.maskrcnn.save_maskrcnn_checkpoint` file, fp16 by
default) whenever the validation IoU improves.

Metrics (:func:`evaluate_segmenter`), each per map and overall, from :mod:`tr_forest.segmenters.metrics`
---------------------------------------------------------------------------------------------
``iou``, ``pixel_accuracy``, ``precision``, ``recall``, ``f1``, ``dice``: from the pixel counts TP/FP/FN/TN
summed over the frames of the group (micro: a frame weighs by its pixels; F1 and Dice are then one number).
``frame_iou`` and ``frame_dice``: means over frames of the per-frame values (macro: every frame weighs the
same, which is how a paper can report Dice apart from F1). Zero denominators follow :mod:`tr_forest.segmenters.metrics`:
a frame with no trail and none predicted scores 1.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset
from tqdm.auto import tqdm

from tr_forest.io import save_figure, save_torch
from tr_forest.segmenters import metrics
from tr_forest.segmenters.base import Segmenter
from tr_forest.segmenters.maskrcnn import (
    CHECKPOINT_VERSION,
    CheckpointError,
    MaskRCNNSegmenter,
    mask_to_instance_targets,
    model_config,
    pixels_to_model_input,
    read_checkpoint,
    save_maskrcnn_checkpoint,
)

TRAIN_STATE_FORMAT = "tr_forest.maskrcnn_train_state"


def _epoch_generator(seed: int, epoch: int) -> torch.Generator:
    # One generator per (seed, epoch): the shuffle and flips of epoch e do not depend on how we got there.
    return torch.Generator().manual_seed(int(seed) * 1_000_003 + int(epoch))


def _make_batch(ds: Dataset, indices: list[int], flips: torch.Tensor, device: torch.device, min_area_px: int):
    pixels, targets = [], []
    for i, flip in zip(indices, flips.tolist(), strict=True):
        image, mask = ds[i]
        if flip:
            image, mask = image.flip(-2), mask.flip(-1)
        pixels.append(image)
        targets.append({k: v.to(device) for k, v in mask_to_instance_targets(mask, min_area_px).items()})
    return pixels_to_model_input(torch.stack(pixels).to(device)), targets


def train_segmenter(
    model: torch.nn.Module,
    train_ds: Dataset,
    val_ds: Dataset | None,
    epochs: int = 40,
    lr: float = 1e-3,
    batch_size: int = 8,
    *,
    seed: int = 0,
    weight_decay: float = 0.0,
    warmup_steps: int = 100,
    grad_clip_norm: float | None = 10.0,
    hflip: bool = True,
    min_instance_area_px: int = 16,
    segmenter_kwargs: Mapping[str, Any] | None = None,
    val_batch_size: int = 16,
    logger=None,
    log_every: int = 10,
    checkpoint_dir: str | Path | None = None,
    resume: bool = False,
    save_half: bool = True,
    max_steps: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train ``model`` (from :func:`~tr_forest.segmenters.maskrcnn.build_maskrcnn`) on ``train_ds``.

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``model`` | (required) | - | Trained in place, on the device its weights are on. |
    | ``train_ds`` / ``val_ds`` | (required) / (required) | - | Items ``(pixels uint8 [H, W, 3], mask bool [H, W])`` (:class:`~tr_forest.segmenters.dataset.TrailSegDataset`); ``val_ds`` (or None) is scored with :func:`evaluate_segmenter` after every epoch. |
    | ``epochs`` / ``lr`` / ``batch_size`` | 40 / 0.001 / 8 | - | Paper: 40 epochs, Adam at 1e-3. Batch size is not stated there. |
    | ``seed`` | 0 | - | Seeds the global torch RNG (torchvision samples anchors and RoIs with it), the shuffles and the flips. |
    | ``weight_decay`` | 0.0 | - | Adam's (L2) weight decay. |
    | ``warmup_steps`` | 100 | - | Steps of linear learning-rate warm-up from lr/1000; 0 disables. |
    | ``grad_clip_norm`` | 10.0 | - | Clip the gradient's global norm; None disables. |
    | ``hflip`` | True | - | Flip each training frame left-right with probability 1/2. |
    | ``min_instance_area_px`` | 16 | px | Smallest connected trail component that becomes an instance target. |
    | ``segmenter_kwargs`` | None | - | ``score_threshold`` / ``mask_threshold`` / ``morph_kernel_px`` of the validation segmenter. |
    | ``logger`` | None | - | Receives ``train/*`` losses every ``log_every`` steps and ``val/*`` metrics every epoch. |
    | ``checkpoint_dir`` | None | - | Where ``last.pt`` and ``best.pt`` go; None saves nothing. |
    | ``resume`` | False | - | Continue from ``checkpoint_dir/last.pt`` if it exists (its architecture must match ``model``'s). |
    | ``save_half`` | True | - | Store ``best.pt`` in fp16. |
    | ``max_steps`` | None | - | Stop after this many optimiser steps in total (short smoke runs); the cut epoch still validates and checkpoints, and a resumed run starts at the next one. |

    Returns the history: ``{"epochs": [per-epoch dicts], "best_epoch", "best_val_iou", "best_checkpoint",
    "steps"}``.
    """
    if epochs < 1 or batch_size < 1 or lr <= 0:
        raise ValueError(f"need epochs >= 1, batch_size >= 1, lr > 0; got {epochs}, {batch_size}, {lr}")
    if len(train_ds) == 0:
        raise ValueError("train_ds is empty")
    if resume and checkpoint_dir is None:
        raise ValueError("resume=True needs a checkpoint_dir")
    ckpt_dir = Path(checkpoint_dir) if checkpoint_dir is not None else None
    optimizer = torch.optim.Adam(model.parameters(), lr=lr, weight_decay=weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: 1.0 if warmup_steps <= 0 else min(1.0, 1e-3 + (1 - 1e-3) * s / warmup_steps)
    )
    run = _Run(model, optimizer, scheduler, {"epochs": [], "best_epoch": None, "best_val_iou": None,
                                             "best_checkpoint": None})
    torch.manual_seed(seed)
    last_path = ckpt_dir / "last.pt" if ckpt_dir is not None else None
    start_epoch = 0
    if resume and last_path.is_file():
        start_epoch = run.resume(last_path, progress)
    val_seg = MaskRCNNSegmenter(model, **dict(segmenter_kwargs or {})) if val_ds is not None else None
    device = next(model.parameters()).device
    batching = _Batching(train_ds, batch_size, seed, hflip, min_instance_area_px, device)
    for epoch in range(start_epoch, epochs):
        if max_steps is not None and run.step >= max_steps:
            break
        record = run.train_epoch(batching, epoch, epochs, grad_clip_norm, logger, log_every, max_steps, progress)
        improved = run.end_epoch(record, val_seg, val_ds, val_batch_size, logger)
        if progress:
            shown = {k: round(v, 4) for k, v in record.items()
                     if k in ("train_loss", "val_iou", "val_f1", "train_time_s")}
            print(f"epoch {epoch + 1}/{epochs} step {run.step}: {shown}")
        if ckpt_dir is not None:
            run.save(ckpt_dir, last_path, record, improved, save_half, epoch, lr, batch_size, seed)
    run.history.setdefault("steps", run.step)
    return run.history


class _Batching:
    """The training set's batches of one epoch: a seeded shuffle and seeded left-right flips per epoch."""

    def __init__(self, ds: Dataset, batch_size: int, seed: int, hflip: bool, min_area_px: int, device):
        self.ds, self.batch_size, self.seed, self.hflip = ds, batch_size, seed, hflip
        self.min_area_px, self.device = min_area_px, device
        self.steps_per_epoch = math.ceil(len(ds) / batch_size)

    def epoch(self, epoch: int, limit: int | None = None):
        """``(images, targets)`` of the batches of ``epoch`` in order, the first ``limit`` of them (None: all)."""
        n = len(self.ds)
        g = _epoch_generator(self.seed, epoch)
        order = torch.randperm(n, generator=g).tolist()
        flips = (torch.rand(n, generator=g) < 0.5) & self.hflip
        for b in range(self.steps_per_epoch if limit is None else min(limit, self.steps_per_epoch)):
            sl = slice(b * self.batch_size, (b + 1) * self.batch_size)
            yield _make_batch(self.ds, order[sl], flips[sl], self.device, self.min_area_px)


class _Run:
    """The state of one segmenter training: model, optimiser, schedule, history and the optimiser step."""

    def __init__(self, model, optimizer, scheduler, history: dict):
        self.model, self.optimizer, self.scheduler, self.history = model, optimizer, scheduler, history
        self.step = 0

    def resume(self, last_path: Path, progress: bool) -> int:
        """Load ``last.pt`` (its architecture must be the model's); returns the epoch to start at."""
        cfg = model_config(self.model)
        state = read_checkpoint(last_path, expected_format=TRAIN_STATE_FORMAT)
        if state["model_kwargs"] != cfg.to_dict():
            raise CheckpointError(
                f"checkpoint {str(last_path)!r} was trained with config {state['config_name']!r} "
                f"{state['model_kwargs']}, which differs from the model's {cfg.to_dict()}"
            )
        self.model.load_state_dict(state["state_dict"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
        self.history, self.step, start_epoch = state["history"], state["step"], state["epoch"] + 1
        if progress:
            print(f"resuming from {last_path}: epoch {start_epoch}, step {self.step}")
        return start_epoch

    def _update(self, images, targets, epoch: int, grad_clip_norm: float | None) -> dict[str, float]:
        losses = self.model(images, targets)
        loss = sum(losses.values())
        if not torch.isfinite(loss):
            parts = {k: round(v.item(), 4) for k, v in losses.items()}
            raise FloatingPointError(
                f"loss is {loss.item()} at epoch {epoch} step {self.step} ({parts}); lower lr or raise warmup_steps"
            )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if grad_clip_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), grad_clip_norm)
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        return {"loss": loss.item(), **{k: v.item() for k, v in losses.items()}}

    def train_epoch(self, batching: _Batching, epoch: int, epochs: int, grad_clip_norm, logger, log_every: int,
                    max_steps: int | None, progress: bool) -> dict[str, Any]:
        """One epoch of updates (cut at ``max_steps``); returns the epoch's record of mean losses."""
        self.model.train()
        sums: dict[str, float] = {}
        t0, done = time.perf_counter(), 0
        bar = tqdm(total=batching.steps_per_epoch, desc=f"epoch {epoch + 1}/{epochs}", disable=not progress,
                   leave=False)
        for images, targets in batching.epoch(epoch, None if max_steps is None else max_steps - self.step):
            values = self._update(images, targets, epoch, grad_clip_norm)
            done += 1
            for k, v in values.items():
                sums[k] = sums.get(k, 0.0) + v
            bar.update(1)
            bar.set_postfix(loss=f"{values['loss']:.3f}")
            if logger is not None and self.step % log_every == 0:
                for k, v in values.items():
                    logger.log_scalar(f"train/{k}", v, step=self.step)
                logger.log_scalar("train/lr", self.scheduler.get_last_lr()[0], step=self.step)
        bar.close()
        return {"epoch": epoch, "step": self.step, "train_time_s": time.perf_counter() - t0,
                **{f"train_{k}": v / max(1, done) for k, v in sums.items()}}

    def end_epoch(self, record: dict, val_seg, val_ds, val_batch_size: int, logger) -> bool:
        """Validate (when there is a validation set), log, and add ``record`` to the history; returns whether
        the epoch is the best so far (without validation: always, best.pt follows the latest epoch)."""
        if val_seg is not None:
            val = evaluate_segmenter(val_seg, val_ds, batch_size=val_batch_size)
            record.update({f"val_{k}": v for k, v in val["overall"].items()})
            improved = self.history["best_val_iou"] is None or record["val_iou"] > self.history["best_val_iou"]
        else:
            improved = True
        self.model.train()
        if logger is not None:  # epoch means under epoch/, apart from the per-step train/ values
            for k, v in record.items():
                if k not in ("epoch", "step") and isinstance(v, (int, float)):
                    logger.log_scalar(f"val/{k[4:]}" if k.startswith("val_") else f"epoch/{k}", v, step=self.step)
        if improved:
            self.history["best_epoch"], self.history["best_val_iou"] = record["epoch"], record.get("val_iou")
        self.history["epochs"].append(record)
        self.history["steps"] = self.step
        return improved

    def save(self, ckpt_dir: Path, last_path: Path, record: dict, improved: bool, save_half: bool, epoch: int,
             lr: float, batch_size: int, seed: int) -> None:
        if improved:
            metrics = {k: v for k, v in record.items() if isinstance(v, (int, float))}
            self.history["best_checkpoint"] = str(
                save_maskrcnn_checkpoint(ckpt_dir / "best.pt", self.model, metrics=metrics, half=save_half))
        _save_train_state(last_path, self.model, self.optimizer, self.scheduler, epoch, self.step, self.history,
                          lr, batch_size, seed)


def _save_train_state(path, model, optimizer, scheduler, epoch, step, history, lr, batch_size, seed) -> None:
    cfg = model_config(model)
    state = {
        "format": TRAIN_STATE_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config_name": cfg.name,
        "model_kwargs": cfg.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "epoch": epoch,
        "step": step,
        "history": history,
        "train_args": {"lr": lr, "batch_size": batch_size, "seed": seed},
    }
    save_torch(state, path)


# ----------------------------------------------------------------------------------------------------------
# Evaluation


def _group_scores(counts: dict[str, torch.Tensor]) -> dict[str, float]:
    """The module docstring's metrics of one group of frames, from per-frame ``metrics.confusion`` counts."""
    pooled = metrics.from_confusion({k: v.sum() for k, v in counts.items()})
    per_frame = metrics.from_confusion(counts)
    return {
        **{k: v.item() for k, v in pooled.items()},
        "frame_iou": per_frame["iou"].mean().item(),
        "frame_dice": per_frame["dice"].mean().item(),
        "frames": int(counts["tp"].shape[0]),
    }


def predict_masks(segmenter: Segmenter, ds: Dataset, batch_size: int = 16):
    """Yield ``(indices, pixels, gt, pred, seconds)`` batches of a dataset through any segmenter."""
    if getattr(segmenter, "input_key", "pixels") not in ("pixels", "trail_mask_gt"):
        raise ValueError(
            f"segmenter.input_key must be 'pixels' or 'trail_mask_gt', got {segmenter.input_key!r}"
        )
    for start in range(0, len(ds), batch_size):
        idx = list(range(start, min(len(ds), start + batch_size)))
        items = [ds[i] for i in idx]
        pixels, gt = torch.stack([p for p, _ in items]), torch.stack([m for _, m in items])
        x = gt if getattr(segmenter, "input_key", "pixels") == "trail_mask_gt" else pixels
        t0 = time.perf_counter()
        pred, _ = segmenter(x)
        yield idx, pixels, gt, pred.cpu().bool(), time.perf_counter() - t0


def evaluate_segmenter(segmenter: Segmenter, ds: Dataset, batch_size: int = 16) -> dict[str, Any]:
    """Score ``segmenter`` on every frame of ``ds``: ``{"overall", "per_map": {map: ...}, "ms_per_frame"}``.

    Works with any :class:`~tr_forest.segmenters.base.Segmenter` (Mask R-CNN, HSV, ground truth). Per-map
    groups come from ``ds.map_names`` when the dataset has it.
    """
    if len(ds) == 0:
        raise ValueError("cannot evaluate on an empty dataset")
    batches, seconds = [], 0.0
    for _, _, gt, pred, dt in predict_masks(segmenter, ds, batch_size):
        if pred.shape != gt.shape:
            raise ValueError(
                f"segmenter returned masks of shape {tuple(pred.shape)} for ground truth {tuple(gt.shape)}"
            )
        batches.append(metrics.confusion(pred, gt))
        seconds += dt
    counts = {k: torch.cat([c[k] for c in batches]) for k in batches[0]}
    names = np.asarray(getattr(ds, "map_names", ["all"] * len(ds)))
    per_map = {}
    for m in sorted(set(names.tolist())):
        sel = torch.from_numpy(names == m)
        per_map[m] = _group_scores({k: v[sel] for k, v in counts.items()})
    return {"overall": _group_scores(counts), "per_map": per_map, "ms_per_frame": 1000.0 * seconds / len(ds)}


def example_figure(segmenter: Segmenter, ds: Dataset, n: int = 6, path: str | Path | None = None):
    """A figure like the paper's Fig. 4: image / ground truth / prediction for ``n`` evenly spaced frames.

    Returns the matplotlib figure; with ``path`` it is also saved (PNG).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picks = np.linspace(0, len(ds) - 1, num=min(n, len(ds))).round().astype(int).tolist()
    sub = torch.utils.data.Subset(ds, picks)
    fig, axes = plt.subplots(len(picks), 3, figsize=(7.5, 2.0 * len(picks)), squeeze=False)
    names = getattr(ds, "map_names", None)
    row = 0
    for _, pixels, gt, pred, _ in predict_masks(segmenter, sub, batch_size=len(picks)):
        ious = metrics.iou(pred, gt)
        for k in range(len(pixels)):
            iou = ious[k].item()
            label = f"{names[picks[row]]} #{picks[row]}" if names is not None else f"#{picks[row]}"
            for col, (img, title) in enumerate(
                [
                    (pixels[k].numpy(), label),
                    (gt[k].numpy(), "ground truth"),
                    (pred[k].numpy(), f"prediction IoU {iou:.2f}"),
                ]
            ):
                ax = axes[row, col]
                ax.imshow(
                    img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=1 if img.ndim == 2 else None
                )
                ax.set_title(title, fontsize=8)
                ax.axis("off")
            row += 1
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path, dpi=100)
    return fig


__all__ = ["evaluate_segmenter", "example_figure", "predict_masks", "train_segmenter"]
