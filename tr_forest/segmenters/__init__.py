"""Trail segmenters: all follow :class:`Segmenter` (``input_key`` + ``__call__(x) -> (mask, confidence)``), so
`tr_forest.transforms.TrailSegmentation` takes any of them unchanged."""

from tr_forest.segmenters.base import Segmenter
from tr_forest.segmenters.ground_truth import GroundTruthSegmenter
from tr_forest.segmenters.hsv import HSVSegmenter

__all__ = ["GroundTruthSegmenter", "HSVSegmenter", "Segmenter"]
