"""The Mask R-CNN checkpoint format: config name and fields, state dict (fp32 or fp16), metrics; written
atomically (``tr_forest.io``), read with ``weights_only=True``, every error naming the file."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
import torchvision
from torch import nn
from torchvision.models.detection import MaskRCNN

from tr_forest.io import save_torch
from tr_forest.segmenters.maskrcnn.config import resolve_config
from tr_forest.segmenters.maskrcnn.model import build_maskrcnn, model_config

CHECKPOINT_FORMAT = "tr_forest.maskrcnn"
CHECKPOINT_VERSION = 1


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
