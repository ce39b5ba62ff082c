"""tr_forest.segmenters.metrics on masks with hand-counted TP / FP / FN / TN, batched, and the empty cases."""

from __future__ import annotations

import pytest
import torch

from tr_forest.segmenters import metrics

torch.set_num_threads(1)


def known_pair():
    """4 x 5 masks: target has 6 trail pixels, pred 5; 4 overlap. TP 4, FP 1, FN 2, TN 13."""
    target = torch.zeros(4, 5, dtype=torch.bool)
    target[1:3, 1:4] = True  # 6 px
    pred = torch.zeros(4, 5, dtype=torch.bool)
    pred[1:3, 2:4] = True  # 4 px, all inside the target
    pred[0, 0] = True  # 1 false positive
    return pred, target


def test_confusion_counts():
    c = metrics.confusion(*known_pair())
    assert {k: int(v) for k, v in c.items()} == {"tp": 4, "fp": 1, "fn": 2, "tn": 13}


def test_each_metric_on_known_masks():
    m = metrics.mask_metrics(*known_pair())
    assert m["iou"].item() == pytest.approx(4 / 7)
    assert m["pixel_accuracy"].item() == pytest.approx(17 / 20)
    assert m["precision"].item() == pytest.approx(4 / 5)
    assert m["recall"].item() == pytest.approx(4 / 6)
    assert m["f1"].item() == pytest.approx(2 * 0.8 * (2 / 3) / (0.8 + 2 / 3))
    assert m["dice"].item() == pytest.approx(8 / 11)
    pred, target = known_pair()
    for name in ("iou", "pixel_accuracy", "precision", "recall", "f1", "dice"):
        assert getattr(metrics, name)(pred, target).item() == pytest.approx(m[name].item())


def test_batched_with_leading_dims():
    pred, target = known_pair()
    p = torch.stack([torch.stack([pred, target]), torch.stack([~target, target])])  # [2, 2, 4, 5]
    t = target.expand(2, 2, 4, 5)
    out = metrics.iou(p, t)
    assert out.shape == (2, 2) and out.dtype == torch.float32
    torch.testing.assert_close(out, torch.tensor([[4 / 7, 1.0], [0.0, 1.0]]))


def test_empty_cases_are_defined():
    empty = torch.zeros(3, 3, dtype=torch.bool)
    some = empty.clone()
    some[1, 1] = True
    both = metrics.mask_metrics(empty, empty)
    assert all(v.item() == 1.0 for v in both.values())  # nothing there, nothing predicted: perfect agreement
    missed = metrics.mask_metrics(empty, some)  # trail missed entirely
    assert [missed[k].item() for k in ("iou", "precision", "recall", "f1", "dice")] == [0.0] * 5
    assert missed["pixel_accuracy"].item() == pytest.approx(8 / 9)
    hallucinated = metrics.mask_metrics(some, empty)  # trail predicted where there is none
    assert [hallucinated[k].item() for k in ("iou", "precision", "recall", "f1", "dice")] == [0.0] * 5


def test_micro_average_from_summed_counts():
    pred, target = known_pair()
    c = metrics.confusion(torch.stack([pred, target]), torch.stack([target, target]))
    micro = metrics.from_confusion({k: v.sum() for k, v in c.items()})
    assert micro["iou"].item() == pytest.approx((4 + 6) / (7 + 6))


def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match="same shape"):
        metrics.iou(torch.zeros(3, 4, dtype=torch.bool), torch.zeros(4, 3, dtype=torch.bool))
