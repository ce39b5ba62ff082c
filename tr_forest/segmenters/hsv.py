"""Colour-threshold trail segmentation: the paper's "traditional computer vision" ablation (HSV + morphology)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch

from tr_forest import validation as V

__all__ = ["DEFAULT_RANGES", "HSVSegmenter", "tune_hsv_range"]

HSVRange = tuple[tuple[int, int, int], tuple[int, int, int]]

# Tuned by `python recipes/tune_hsv.py data/trailseg --frames 300` (`tune_hsv_range` on 300 frames of the
# training split, map seeds 0-15 of A, B and C, rendered by `recipes/make_dataset.py splits.train=[0,16]
# splits.val=[5000,4]` with the lighting layer); H in OpenCV units (0-179). Its IoU on the held-out test split is
# in artifacts/hsv/tuning.json and the README: with the lighting layer, colour alone no longer finds the trail.
DEFAULT_RANGES: tuple[HSVRange, ...] = (((0, 59, 25), (27, 158, 255)),)


class HSVSegmenter:
    """Trail pixels = pixels whose HSV colour falls in one of ``ranges``, cleaned up with OpenCV morphology.

    Steps: optional Gaussian blur (texture noise) → ``cv2.cvtColor(RGB2HSV)`` → union of ``cv2.inRange`` over the
    ranges → opening then closing → connected components: drop the small ones and, with ``anchor_rows_frac``, those
    that do not reach the bottom of the image (the robot stands on the trail, so the trail it follows enters the
    image from the bottom; colour look-alikes floating in the scene do not).

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``ranges`` | brown dirt, see ``DEFAULT_RANGES`` | OpenCV HSV | sequence of ``((h_lo, s_lo, v_lo), (h_hi, s_hi, v_hi))`` in OpenCV HSV units (H 0-179, S and V 0-255), bounds inclusive. Several ranges are OR-ed (e.g. dirt and gravel). |
    | ``blur_px`` | 3 | px | Gaussian blur kernel before thresholding; 0 or 1 disables. |
    | ``open_px`` / ``close_px`` | 3 / 7 | px | elliptical kernel diameters of the opening (removes specks) and closing (fills holes, bridges thin occluders); 0 or 1 disables. |
    | ``min_area_frac`` | 0.002 | of the image | smaller components are dropped. |
    | ``anchor_rows_frac`` | 0.35 | of the image height | keep only components with pixels in this bottom band; None keeps all. |
    | ``full_confidence_area_frac`` | 0.05 | of the image | kept area at which the area factor of the confidence saturates. |

    Confidence, in [0, 1]: ``min(1, kept / (full_confidence_area_frac * H * W)) * kept / in_range`` — enough trail,
    and most of the colour response in the kept trail rather than scattered over the scene. 0 when nothing is kept.
    """

    input_key = "pixels"

    def __init__(
        self,
        ranges: Sequence[HSVRange] = DEFAULT_RANGES,
        *,
        blur_px: int = 3,
        open_px: int = 3,
        close_px: int = 7,
        min_area_frac: float = 0.002,
        anchor_rows_frac: float | None = 0.35,
        full_confidence_area_frac: float = 0.05,
    ):
        self.ranges = _check_ranges(ranges)
        for name, value in (("blur_px", blur_px), ("open_px", open_px), ("close_px", close_px)):
            V.check_int(name, value, low=0)
        V.check_float("min_area_frac", min_area_frac, 0, 1, high_open=True)
        if anchor_rows_frac is not None:
            V.check_float("anchor_rows_frac", anchor_rows_frac, 0, 1, low_open=True)
        V.check_float("full_confidence_area_frac", full_confidence_area_frac, 0, 1, low_open=True)
        # Gaussian kernels must be odd
        self.blur_px = int(blur_px) | 1 if blur_px > 1 else 0
        self.open_kernel = _ellipse(int(open_px))
        self.close_kernel = _ellipse(int(close_px))
        self.min_area_frac = float(min_area_frac)
        self.anchor_rows_frac = None if anchor_rows_frac is None else float(anchor_rows_frac)
        self.full_confidence_area_frac = float(full_confidence_area_frac)
        self._lo = [np.array(lo, np.uint8) for lo, _ in self.ranges]
        self._hi = [np.array(hi, np.uint8) for _, hi in self.ranges]

    def segment(self, rgb: np.ndarray) -> tuple[np.ndarray, float]:
        """One uint8 RGB image (H, W, 3) → (bool mask (H, W), confidence)."""
        if rgb.ndim != 3 or rgb.shape[-1] != 3:
            raise ValueError(f"pixels must be [..., H, W, 3], got an image of shape {rgb.shape}")
        img = np.ascontiguousarray(rgb, dtype=np.uint8)
        if self.blur_px:
            img = cv2.GaussianBlur(img, (self.blur_px, self.blur_px), 0)
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
        raw = np.zeros(hsv.shape[:2], np.uint8)
        for lo, hi in zip(self._lo, self._hi):
            raw |= cv2.inRange(hsv, lo, hi)
        raw = (raw > 0).astype(np.uint8)
        in_range = int(raw.sum())
        if in_range == 0:
            return np.zeros(raw.shape, bool), 0.0
        mask = raw
        if self.open_kernel is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self.open_kernel)
        if self.close_kernel is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self.close_kernel)
        _, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        h, w = mask.shape
        keep = stats[:, cv2.CC_STAT_AREA] >= max(self.min_area_frac * h * w, 1.0)
        keep[0] = False  # background
        if self.anchor_rows_frac is not None:
            band_top = int(np.floor(h * (1.0 - self.anchor_rows_frac)))
            bottom = stats[:, cv2.CC_STAT_TOP] + stats[:, cv2.CC_STAT_HEIGHT]  # one past the lowest row
            keep &= bottom > band_top
        out = keep[labels]
        kept = int(out.sum())
        if kept == 0:
            return out, 0.0
        area_factor = min(1.0, kept / (self.full_confidence_area_frac * h * w))
        return out, float(area_factor * min(1.0, kept / in_range))

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if x.ndim < 3 or x.shape[-1] != 3:
            raise ValueError(f"pixels must be uint8 [..., H, W, 3], got shape {tuple(x.shape)}")
        lead, (h, w) = x.shape[:-3], x.shape[-3:-1]
        images = x.reshape(-1, h, w, 3).cpu().numpy()
        if images.dtype != np.uint8:
            raise ValueError(f"pixels must be uint8, got {x.dtype}")
        masks = np.zeros((images.shape[0], h, w), bool)
        conf = np.zeros((images.shape[0], 1), np.float32)
        for k, img in enumerate(images):
            masks[k], conf[k, 0] = self.segment(img)
        return (
            torch.from_numpy(masks).to(x.device).reshape(*lead, h, w),
            torch.from_numpy(conf).to(x.device).reshape(*lead, 1),
        )

    def __repr__(self) -> str:
        return f"HSVSegmenter(ranges={self.ranges})"


def _ellipse(diameter: int) -> np.ndarray | None:
    return None if diameter <= 1 else cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (diameter, diameter))


def _check_ranges(ranges) -> tuple[HSVRange, ...]:
    try:
        out = tuple((tuple(int(v) for v in lo), tuple(int(v) for v in hi)) for lo, hi in ranges)
    except (TypeError, ValueError) as err:
        raise ValueError(f"ranges must be a sequence of ((h, s, v), (h, s, v)) pairs, got {ranges!r}") from err
    if not out:
        raise ValueError("ranges must hold at least one ((h, s, v), (h, s, v)) pair")
    for lo, hi in out:
        if len(lo) != 3 or len(hi) != 3:
            raise ValueError(f"ranges: each bound must have 3 values (h, s, v), got {lo}, {hi}")
        for name, l, u, top in zip("hsv", lo, hi, (179, 255, 255)):
            if not 0 <= l <= u <= top:
                raise ValueError(f"ranges: need 0 <= {name}_lo <= {name}_hi <= {top}, got {l}..{u} in {lo}, {hi}")
    return out


def tune_hsv_range(
    images: np.ndarray,
    masks: np.ndarray,
    start: HSVRange = DEFAULT_RANGES[0],
    steps: Sequence[int] = (8, 4, 2, 1),
    **segmenter_kwargs,
) -> tuple[HSVRange, float]:
    """Coordinate search of one HSV range maximising the mean IoU of :class:`HSVSegmenter` against true masks.

    ``images`` uint8 (n, H, W, 3), ``masks`` bool (n, H, W): frames of the *training* seeds only. Each of the six
    bounds is moved by ``±step`` while the mean IoU improves, for each step size in turn (coarse to fine); the other
    segmenter options (``segmenter_kwargs``) stay fixed. Returns the best range and its mean IoU.
    """
    from tr_forest.segmenters.metrics import (
        iou,  # the metrics module imports nothing from here; keep segmenters light
    )

    images, truth = np.asarray(images), torch.as_tensor(np.asarray(masks, dtype=bool))
    if images.ndim != 4 or images.shape[:3] != truth.shape:
        raise ValueError(f"images must be (n, H, W, 3) and masks (n, H, W), got {images.shape} and {tuple(truth.shape)}")
    pixels = torch.from_numpy(images)

    def score(bounds) -> float:
        rng = ((bounds[0], bounds[1], bounds[2]), (bounds[3], bounds[4], bounds[5]))
        try:
            segmenter = HSVSegmenter([rng], **segmenter_kwargs)
        except ValueError:  # a move past a limit (lo > hi, beyond 0..179/255)
            return -1.0
        return float(iou(segmenter(pixels)[0], truth).mean())

    best = [*start[0], *start[1]]
    best_score = score(best)
    for step in steps:
        improved = True
        while improved:
            improved = False
            for k in range(6):
                for delta in (-step, step):
                    trial = list(best)
                    trial[k] += delta
                    s = score(trial)
                    if s > best_score + 1e-6:
                        best, best_score, improved = trial, s, True
    return ((best[0], best[1], best[2]), (best[3], best[4], best[5])), best_score
