"""Tune the HSV segmenter's thresholds on the dataset's training split, score them on the test split.

    python recipes/tune_hsv.py data/trailseg [--frames 600] [--out runs/hsv_tuning.json]

Only training-split frames (training map seeds) are used to tune; the test split is scored per map with the
paper's mask metrics. The tuned range is what ``tr_forest.segmenters.hsv.DEFAULT_RANGES`` holds.
"""

import argparse
import json

import numpy as np
import torch

from tr_forest.io import save_json
from tr_forest.segmenters.dataset import TrailSegDataset
from tr_forest.segmenters.hsv import DEFAULT_RANGES, HSVSegmenter, tune_hsv_range
from tr_forest.segmenters.train import evaluate_segmenter


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", help="dataset root written by recipes/make_dataset.py (e.g. data/trailseg)")
    ap.add_argument("--frames", type=int, default=600, help="training frames used for the search (evenly spaced)")
    ap.add_argument("--out", default="runs/hsv_tuning.json", help="JSON with the tuned range and scores (default: %(default)s)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    train = TrailSegDataset(args.root, "train")
    idx = np.linspace(0, len(train) - 1, min(args.frames, len(train))).astype(int)
    images, masks = zip(*(train[i] for i in idx))
    images = np.stack([im.numpy() for im in images])
    masks = np.stack([m.numpy() for m in masks])
    best, train_iou = tune_hsv_range(images, masks, start=DEFAULT_RANGES[0])
    test = evaluate_segmenter(HSVSegmenter([best]), TrailSegDataset(args.root, "test"))
    result = {"range": best, "train_mean_iou": train_iou, "tuning_frames": len(idx), "test": test}
    save_json(result, args.out)
    print(json.dumps({"range": best, "train_mean_iou": round(train_iou, 4),
                      "test_iou": {m: round(v["iou"], 4) for m, v in test["per_map"].items()},
                      "test_iou_overall": round(test["overall"]["iou"], 4)}))


if __name__ == "__main__":
    main()
