"""Mask R-CNN trail segmenter (torchvision), trained from scratch on simulator frames.

One module per concern:

| module | what it holds |
|---|---|
| ``config`` | :class:`MaskRCNNConfig`, the ``paper`` and ``realtime`` presets (:data:`MASKRCNN_CONFIGS`, table in its docstring) |
| ``model`` | :func:`build_maskrcnn`; binary trail mask → instance targets; uint8 frames → model input |
| ``checkpoint`` | the checkpoint format: :func:`save_maskrcnn_checkpoint`, :func:`load_maskrcnn_checkpoint` |
| ``segmenter`` | :class:`MaskRCNNSegmenter`, the :class:`~tr_forest.segmenters.base.Segmenter` over a model |

Training and evaluation loops: ``tr_forest.segmenters.train``. Every name is importable from here.
"""

from tr_forest.segmenters.maskrcnn.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    CheckpointError,
    CheckpointNotFoundError,
    load_maskrcnn_checkpoint,
    model_from_state,
    read_checkpoint,
    save_maskrcnn_checkpoint,
)
from tr_forest.segmenters.maskrcnn.config import MASKRCNN_CONFIGS, MaskRCNNConfig, resolve_config
from tr_forest.segmenters.maskrcnn.model import (
    build_maskrcnn,
    count_parameters,
    mask_to_instance_targets,
    model_config,
    pixels_to_model_input,
)
from tr_forest.segmenters.maskrcnn.segmenter import MaskRCNNSegmenter

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "MASKRCNN_CONFIGS",
    "CheckpointError",
    "CheckpointNotFoundError",
    "MaskRCNNConfig",
    "MaskRCNNSegmenter",
    "build_maskrcnn",
    "count_parameters",
    "load_maskrcnn_checkpoint",
    "mask_to_instance_targets",
    "model_config",
    "model_from_state",
    "pixels_to_model_input",
    "read_checkpoint",
    "resolve_config",
    "save_maskrcnn_checkpoint",
]
