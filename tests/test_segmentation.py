"""Segmenters (ground truth, HSV) and the TrailSegmentation transform: protocol, batching, stale frames, specs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite

from tr_forest.segmenters import GroundTruthSegmenter, HSVSegmenter, Segmenter
from tr_forest.segmenters.metrics import iou
from tr_forest.testing import render_trail_mask
from tr_forest.trail.camera import CameraModel
from tr_forest.transforms import TrailSegmentation

torch.set_num_threads(1)
CAM = CameraModel()


def forest_image(seed: int = 0):
    """A brown trail (RGB ~ (140, 110, 80)) on green undergrowth with pixel noise; returns (rgb, true mask)."""
    rng = np.random.default_rng(seed)
    s = np.arange(-2.0, 12.0, 0.01)
    mask = render_trail_mask(CAM, [np.column_stack([s, 0.2 * np.ones_like(s)])], 0.4)
    img = np.empty((*mask.shape, 3), np.float64)
    img[:] = (60, 110, 40)
    img[mask] = (140, 110, 80)
    img += rng.normal(0.0, 8.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), mask


def test_segmenters_follow_the_protocol():
    for seg in (GroundTruthSegmenter(), HSVSegmenter()):
        assert isinstance(seg, Segmenter)
    assert GroundTruthSegmenter.input_key == "trail_mask_gt" and HSVSegmenter.input_key == "pixels"


def test_ground_truth_segmenter_passes_the_mask_through():
    gt = torch.zeros(2, 3, 8, 10, dtype=torch.bool)
    gt[0, 1, 2:5, 3:6] = True
    mask, conf = GroundTruthSegmenter()(gt)
    assert mask.dtype == torch.bool and torch.equal(mask, gt)
    assert conf.shape == (2, 3, 1) and conf[0, 1].item() == 1.0 and conf.sum().item() == 1.0


def test_hsv_segmenter_finds_a_brown_trail():
    rgb, truth = forest_image()
    mask, conf = HSVSegmenter()(torch.from_numpy(rgb))
    assert mask.shape == truth.shape and mask.dtype == torch.bool
    assert iou(mask, torch.from_numpy(truth)).item() > 0.9
    assert 0.5 < conf.item() <= 1.0


def test_hsv_segmenter_batched_and_empty():
    rgb, _ = forest_image()
    green = np.full_like(rgb, (60, 110, 40))
    x = torch.from_numpy(np.stack([np.stack([rgb, green])] * 2))  # [2, 2, H, W, 3]
    mask, conf = HSVSegmenter()(x)
    assert mask.shape == (2, 2, *rgb.shape[:2]) and conf.shape == (2, 2, 1)
    assert not mask[:, 1].any() and (conf[:, 1] == 0).all() and (conf[:, 0] > 0.5).all()


def test_hsv_anchor_drops_floating_lookalikes():
    rgb, _ = forest_image()
    rgb[5:15, 20:40] = (140, 110, 80)  # a brown patch high in the image, not connected to the trail
    seg = HSVSegmenter()
    mask, _ = seg(torch.from_numpy(rgb))
    assert not mask[5:15, 20:40].any()
    mask_all, _ = HSVSegmenter(anchor_rows_frac=None)(torch.from_numpy(rgb))
    assert mask_all[7:13, 23:37].all()  # kept without the anchor (corners are rounded by the morphology)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"ranges": [((0, 0, 0), (200, 255, 255))]}, "h_hi"),
        ({"ranges": [((10, 50, 50), (5, 255, 255))]}, "h_lo"),
        ({"ranges": []}, "ranges"),
        ({"ranges": "brown"}, "ranges"),
        ({"open_px": -1}, "open_px"),
        ({"anchor_rows_frac": 0.0}, "anchor_rows_frac"),
        ({"min_area_frac": 1.5}, "min_area_frac"),
    ],
)
def test_hsv_bad_config_names_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        HSVSegmenter(**kwargs)


class CountingSegmenter:
    """A third-party segmenter: only the protocol, nothing from tr_forest."""

    input_key = "pixels"

    def __init__(self):
        self.images_seen = 0

    def __call__(self, x):
        self.images_seen += x.reshape(-1, *x.shape[-3:]).shape[0]
        mask = x[..., 0] > 100
        return mask, mask.flatten(-2).float().mean(-1, keepdim=True)


def _td(pixels, fresh):
    b = pixels.shape[:-3]
    return TensorDict(
        {"pixels": pixels, "camera_fresh": torch.as_tensor(fresh, dtype=torch.bool).reshape(*b, 1)}, batch_size=b
    )


def test_transform_takes_any_segmenter_and_reuses_stale_frames():
    seg = CountingSegmenter()
    t = TrailSegmentation(seg)
    px = torch.randint(0, 255, (2, 3, 12, 16, 3), dtype=torch.uint8)
    out = t._reset(TensorDict({}, batch_size=[2, 3]), _td(px, np.ones((2, 3))))
    assert seg.images_seen == 6
    assert out["trail_mask"].shape == (2, 3, 12, 16) and out["trail_confidence"].shape == (2, 3, 1)
    first = out["trail_mask"].clone()
    fresh = np.array([[True, False, False], [False, False, True]])
    out = t._call(_td(torch.zeros_like(px), fresh))
    assert seg.images_seen == 8  # only the two fresh images went through the segmenter
    assert not out["trail_mask"][0, 0].any() and not out["trail_mask"][1, 2].any()
    assert torch.equal(out["trail_mask"][0, 1], first[0, 1])  # stale: previous mask kept
    # partial reset: only env (1, 0) is segmented again
    reset = TensorDict({"_reset": torch.tensor([[[False], [False], [False]], [[True], [False], [False]]])}, [2, 3])
    t._reset(reset, _td(px, np.ones((2, 3))))
    assert seg.images_seen == 9


def test_transform_without_reuse_segments_every_step():
    seg = CountingSegmenter()
    t = TrailSegmentation(seg, reuse_stale=False)
    px = torch.zeros(4, 12, 16, 3, dtype=torch.uint8)
    t._reset(TensorDict({}, [4]), _td(px, np.ones(4)))
    t._call(_td(px, np.zeros(4)))
    assert seg.images_seen == 8


def test_transform_rejects_non_segmenters():
    with pytest.raises(ValueError, match="segmenter"):
        TrailSegmentation(lambda x: (x, x))


def test_transform_specs_keep_the_batch_prefix():
    spec = Composite(
        pixels=Bounded(0, 255, shape=(4, 120, 160, 3), dtype=torch.uint8),
        trail_mask_gt=Categorical(2, shape=(4, 120, 160), dtype=torch.bool),
        shape=(4,),
    )
    for seg in (HSVSegmenter(), GroundTruthSegmenter()):
        out = TrailSegmentation(seg).transform_observation_spec(spec.clone())
        assert out["trail_mask"].shape == (4, 120, 160) and out["trail_mask"].dtype == torch.bool
        assert out["trail_confidence"].shape == (4, 1)
        assert out["trail_mask"].is_in(torch.zeros(4, 120, 160, dtype=torch.bool))


def test_forward_segments_stored_frames_statelessly():
    rgb, truth = forest_image()
    td = TensorDict({"pixels": torch.from_numpy(np.stack([rgb, rgb]))}, batch_size=[2])
    out = TrailSegmentation(HSVSegmenter())(td)
    assert out["trail_mask"].shape == (2, *truth.shape)
