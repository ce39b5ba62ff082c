"""Mask R-CNN trail segmenter: dataset format, targets, training, Segmenter contract, checkpoints, metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from tr_forest.segmenters import metrics
from tr_forest.segmenters.base import Segmenter
from tr_forest.segmenters.dataset import (
    DatasetWriter,
    TrailSegDataset,
    merge_datasets,
    synthetic_trail_frame,
    write_synthetic_dataset,
)
from tr_forest.segmenters.maskrcnn import (
    CheckpointError,
    CheckpointNotFoundError,
    MaskRCNNSegmenter,
    build_maskrcnn,
    count_parameters,
    load_maskrcnn_checkpoint,
    mask_to_instance_targets,
    pixels_to_model_input,
    save_maskrcnn_checkpoint,
)
from tr_forest.segmenters.train import _group_scores, evaluate_segmenter, train_segmenter

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    """120 x 160 synthetic frames: train = seeds 0 (map A) and 1 (B), val = seed 5 (C), 4 frames each."""
    root = tmp_path_factory.mktemp("trailseg")
    write_synthetic_dataset(root, {"train": [0, 1], "val": [5]}, frames_per_seed=4)
    return root


@pytest.fixture(scope="module")
def realtime_model():
    torch.manual_seed(0)
    return build_maskrcnn("realtime").eval()


def test_dataset_round_trip_and_seed_splits(tmp_path):
    frames = []
    with DatasetWriter(
        tmp_path, shard_size=3, attrs={"source": "test"}
    ) as w:  # 3 forces several shards per split
        for seed, split in ((10, "train"), (11, "train"), (20, "val")):
            for k in range(4):
                image, mask = synthetic_trail_frame(np.random.default_rng([seed, k]))
                w.add(
                    torch.from_numpy(image),
                    torch.from_numpy(mask),
                    "B" if seed == 11 else "A",
                    seed,
                    split,
                    {"k": k},
                )
                frames.append((image, mask, seed, split))
        with pytest.raises(ValueError, match="splits are by map seed"):
            w.add(image, mask, "A", 10, "val")
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["splits"] == {"train": 8, "val": 4} and manifest["seeds"] == {
        "train": [10, 11],
        "val": [20],
    }
    assert len(manifest["shards"]) == 3 + 2 and manifest["attrs"] == {"source": "test"}

    train = TrailSegDataset(tmp_path, "train")
    expected = [f for f in frames if f[3] == "train"]
    assert len(train) == 8
    for i, (image, mask, seed, _) in enumerate(expected):
        pixels, gt = train[i]
        assert pixels.dtype == torch.uint8 and gt.dtype == torch.bool and gt.shape == (120, 160)
        assert np.array_equal(pixels.numpy(), image) and np.array_equal(gt.numpy(), mask)
        assert train.frame_info(i)["seed"] == seed and train.frame_info(i)["info"] == {"k": i % 4}
    assert {f["seed"] for f in TrailSegDataset(tmp_path, "val").frames} == {20}
    assert len(TrailSegDataset(tmp_path, None)) == 12
    assert TrailSegDataset(tmp_path, "train", maps=["B"]).map_names == ["B"] * 4
    with pytest.raises(ValueError, match="split"):
        TrailSegDataset(tmp_path, "test")
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        TrailSegDataset(tmp_path / "nowhere")


def test_merged_datasets_keep_every_frame_and_the_seed_split(tmp_path):
    write_synthetic_dataset(tmp_path / "train", {"train": [0, 1]}, frames_per_seed=3)
    write_synthetic_dataset(tmp_path / "eval", {"val": [5], "test": [7]}, frames_per_seed=2)
    merge_datasets(tmp_path / "all", [tmp_path / "train", tmp_path / "eval"])
    merged = TrailSegDataset(tmp_path / "all", split=None)
    assert sorted(merged.manifest["splits"].items()) == [("test", 2), ("train", 6), ("val", 2)]
    assert [m["root"] for m in merged.manifest["attrs"]["merged_from"]] == [str(tmp_path / "train"),
                                                                          str(tmp_path / "eval")]
    for split, n in (("train", 6), ("val", 2), ("test", 2)):
        a = TrailSegDataset(tmp_path / ("train" if split == "train" else "eval"), split)
        b = TrailSegDataset(tmp_path / "all", split)
        assert len(b) == n and [b.frame_info(i)["seed"] for i in range(n)] == [a.frame_info(i)["seed"] for i in range(n)]
        for i in range(n):
            assert all(torch.equal(x, y) for x, y in zip(a[i], b[i]))
    # a world may not be in two splits across the inputs either
    write_synthetic_dataset(tmp_path / "clash", {"test": [1]}, frames_per_seed=1)
    with pytest.raises(ValueError, match="already in split 'train'"):
        merge_datasets(tmp_path / "bad", [tmp_path / "train", tmp_path / "clash"])
    with pytest.raises(ValueError, match="out_root"):
        merge_datasets(tmp_path / "train", [tmp_path / "train"])


def test_instance_targets_from_binary_mask(realtime_model):
    mask = torch.zeros(120, 160, dtype=torch.bool)
    mask[60:120, 10:50] = True  # two trail pieces split by an occluder, and a speck below min_area_px
    mask[50:120, 70:71] = True
    mask[5:7, 150:152] = True
    t = mask_to_instance_targets(mask, min_area_px=16)
    assert t["boxes"].tolist() == [[70.0, 50.0, 71.0, 120.0], [10.0, 60.0, 50.0, 120.0]]
    assert (
        t["labels"].tolist() == [1, 1]
        and t["masks"].shape == (2, 120, 160)
        and t["masks"].dtype == torch.uint8
    )
    assert t["masks"].sum().item() == 40 * 60 + 70

    empty = mask_to_instance_targets(torch.zeros(120, 160, dtype=torch.bool))
    assert empty["boxes"].shape == (0, 4) and empty["masks"].shape == (0, 120, 160)
    realtime_model.train()  # torchvision trains on a frame without trail: background-only losses
    losses = realtime_model(pixels_to_model_input(torch.zeros(1, 120, 160, 3, dtype=torch.uint8)), [empty])
    realtime_model.eval()
    assert all(torch.isfinite(v) for v in losses.values())
    assert losses["loss_box_reg"].item() == 0.0 and losses["loss_mask"].item() == 0.0


def test_realtime_model_size():
    model = build_maskrcnn("realtime")
    assert 1.5e6 < count_parameters(model) < 2.6e6  # 2.15 M: <= ~10 MB in fp32, half that in fp16
    with pytest.raises(ValueError, match="anchor_sizes"):
        build_maskrcnn("realtime", anchor_sizes=(32, 64))
    with pytest.raises(ValueError, match="config must be one of"):
        build_maskrcnn("tiny")


def test_training_lowers_loss_and_resumes_exactly(tiny_set, tmp_path):
    train = TrailSegDataset(tiny_set, "train")
    kwargs = {"batch_size": 4, "seed": 3, "warmup_steps": 2, "progress": False}
    torch.manual_seed(0)
    model = build_maskrcnn("realtime")
    hist = train_segmenter(model, train, None, epochs=6, **kwargs)
    first, last = hist["epochs"][0]["train_loss"], hist["epochs"][-1]["train_loss"]
    assert hist["steps"] == 12
    assert last < 0.5 * first, (first, last)  # measured: 4.50 -> 1.36

    # 2 epochs straight vs 1 epoch, then resume for the second: the same weights.
    torch.manual_seed(1)
    straight = build_maskrcnn("realtime")
    init = {k: v.clone() for k, v in straight.state_dict().items()}
    train_segmenter(straight, train, None, epochs=2, checkpoint_dir=tmp_path / "a", **kwargs)
    resumed = build_maskrcnn("realtime")
    resumed.load_state_dict(init)
    train_segmenter(resumed, train, None, epochs=1, checkpoint_dir=tmp_path / "b", **kwargs)
    again = build_maskrcnn("realtime")
    hist_b = train_segmenter(
        again, train, None, epochs=2, checkpoint_dir=tmp_path / "b", resume=True, **kwargs
    )
    assert hist_b["steps"] == 4 and len(hist_b["epochs"]) == 2
    for k, v in straight.state_dict().items():
        assert torch.equal(v, again.state_dict()[k]), k
    with pytest.raises(CheckpointError, match="differs from the model"):
        train_segmenter(
            build_maskrcnn("realtime", fpn_channels=32),
            train,
            None,
            epochs=3,
            checkpoint_dir=tmp_path / "b",
            resume=True,
            **kwargs,
        )


def test_segmenter_mask_contract(realtime_model):
    seg = MaskRCNNSegmenter(realtime_model, score_threshold=0.0)
    assert isinstance(seg, Segmenter) and seg.input_key == "pixels"
    frame = torch.from_numpy(synthetic_trail_frame(np.random.default_rng(5))[0])

    mask, conf = seg(frame)
    assert mask.shape == (120, 160) and mask.dtype == torch.bool
    assert conf.shape == (1,) and conf.dtype == torch.float32 and 0.0 < conf.item() <= 1.0

    batch = torch.stack([frame, frame.flip(1), frame, frame.flip(0), frame, frame]).reshape(2, 3, 120, 160, 3)
    masks, confs = seg(batch)
    assert masks.shape == (2, 3, 120, 160) and masks.dtype == torch.bool and confs.shape == (2, 3, 1)
    assert torch.equal(masks[0, 0], masks[1, 1])  # batched frames do not disturb each other
    assert seg(torch.zeros(0, 120, 160, 3, dtype=torch.uint8))[0].shape == (0, 120, 160)
    assert seg(torch.zeros(240, 320, 3, dtype=torch.uint8))[0].shape == (240, 320)  # resized inside, back out

    nothing, zero = MaskRCNNSegmenter(realtime_model, score_threshold=1.0)(frame)
    assert not nothing.any() and zero.item() == 0.0
    assert not realtime_model.training  # the segmenter left the model's mode alone
    with pytest.raises(ValueError, match="pixels must be uint8"):
        seg(frame.float())
    with pytest.raises(ValueError, match="score_threshold"):
        MaskRCNNSegmenter(realtime_model, score_threshold=2.0)


def test_checkpoint_round_trip_and_clear_errors(realtime_model, tmp_path):
    path = save_maskrcnn_checkpoint(tmp_path / "rt.pt", realtime_model, metrics={"val_iou": 0.5}, half=True)
    assert path.stat().st_size < 5e6  # fp16: ~4.4 MB
    model, info = load_maskrcnn_checkpoint(path, expected_config="realtime")
    assert info["config_name"] == "realtime" and info["metrics"] == {"val_iou": 0.5} and not model.training
    w0, w1 = realtime_model.state_dict(), model.state_dict()
    assert all(torch.allclose(w0[k].float(), w1[k].float(), rtol=1e-3, atol=1e-4) for k in w0)
    assert MaskRCNNSegmenter.from_checkpoint(path).model.maskrcnn_config.name == "realtime"

    with pytest.raises(CheckpointNotFoundError, match="missing.pt"):
        MaskRCNNSegmenter.from_checkpoint(tmp_path / "missing.pt")
    assert issubclass(CheckpointNotFoundError, FileNotFoundError) and issubclass(CheckpointError, ValueError)
    (tmp_path / "corrupt.pt").write_bytes(path.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="corrupt.pt.*corrupt"):
        MaskRCNNSegmenter.from_checkpoint(tmp_path / "corrupt.pt")
    with pytest.raises(CheckpointError, match="holds a 'realtime' model, expected 'paper'"):
        MaskRCNNSegmenter.from_checkpoint(path, expected_config="paper")
    torch.save(realtime_model.state_dict(), tmp_path / "raw.pt")
    with pytest.raises(CheckpointError, match="raw.pt.*not a 'tr_forest.maskrcnn' checkpoint"):
        load_maskrcnn_checkpoint(tmp_path / "raw.pt")
    blob = torch.load(path, weights_only=True)
    blob["model_kwargs"]["fpn_channels"] = 96  # weights of one architecture under another's config
    torch.save(blob, tmp_path / "wrong_arch.pt")
    with pytest.raises(CheckpointError, match="wrong_arch.pt.*do not fit"):
        load_maskrcnn_checkpoint(tmp_path / "wrong_arch.pt")


class _Oracle:
    input_key = "trail_mask_gt"

    def __call__(self, mask):
        return mask, torch.ones(*mask.shape[:-2], 1)


def test_metrics(tiny_set):
    pred = torch.zeros(2, 4, 4, dtype=torch.bool)
    gt = torch.zeros(2, 4, 4, dtype=torch.bool)
    pred[0, :2] = True  # frame 0: 8 predicted, 4 of them right; 4 missed
    gt[0, 1:3] = True
    s = _group_scores(metrics.confusion(pred, gt))  # frame 1: empty and empty (counts as perfect per frame)
    assert s["iou"] == pytest.approx(4 / 12) and s["pixel_accuracy"] == pytest.approx(24 / 32)
    assert (
        s["precision"] == pytest.approx(0.5)
        and s["recall"] == pytest.approx(0.5)
        and s["f1"] == pytest.approx(0.5)
    )
    assert s["frame_dice"] == pytest.approx((0.5 + 1.0) / 2) and s["frame_iou"] == pytest.approx(
        (1 / 3 + 1) / 2
    )

    result = evaluate_segmenter(_Oracle(), TrailSegDataset(tiny_set, None), batch_size=5)
    assert result["overall"]["iou"] == 1.0 and result["overall"]["frames"] == 12
    assert set(result["per_map"]) == {"A", "B", "C"} and result["per_map"]["B"]["frames"] == 4
