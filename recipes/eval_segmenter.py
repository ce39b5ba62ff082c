"""Score a trained Mask R-CNN trail segmenter on a dataset split: metrics JSON, example figure (paper Fig. 4).

    python recipes/eval_segmenter.py                      # runs/segmenter/realtime/best.pt on test
    python recipes/eval_segmenter.py segmenter=paper data.split=val checkpoint=path/to/best.pt

Writes ``<out_dir>/metrics.json`` (IoU, pixel accuracy, precision, recall, F1, Dice; per map and overall; ms
per frame)
and ``<out_dir>/examples.png`` (image / ground truth / prediction).
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from tr_forest.io import save_json
from tr_forest.segmenters.dataset import TrailSegDataset
from tr_forest.segmenters.maskrcnn import MaskRCNNSegmenter, load_maskrcnn_checkpoint
from tr_forest.segmenters.train import evaluate_segmenter, example_figure
from tr_forest.validation import exit_on_config_error


@hydra.main(config_path="../configs", config_name="eval_segmenter", version_base="1.3")
@exit_on_config_error  # a refused config value: one line on stderr, exit status 2
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(cfg.threads)
    model, info = load_maskrcnn_checkpoint(cfg.checkpoint, expected_config=cfg.segmenter.config)
    segmenter = MaskRCNNSegmenter(model, device=cfg.device, **cfg.segmenter.inference)
    ds = TrailSegDataset(
        cfg.data.root, cfg.data.split, list(cfg.data.maps) if cfg.data.maps is not None else None
    )

    metrics = evaluate_segmenter(segmenter, ds, batch_size=cfg.batch_size)
    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {
        "checkpoint": str(cfg.checkpoint),
        "config": info["config_name"],
        "split": cfg.data.split,
        "device": str(cfg.device),
        "threads": cfg.threads,
        **metrics,
        "checkpoint_metrics": info.get("metrics", {}),
    }
    save_json(report, out_dir / "metrics.json")
    example_figure(segmenter, ds, n=cfg.num_examples, path=out_dir / "examples.png")
    o = metrics["overall"]
    print(
        f"{info['config_name']} on {cfg.data.split} ({o['frames']} frames): IoU {o['iou']:.3f} "
        f"acc {o['pixel_accuracy']:.3f} F1 {o['f1']:.3f} frame Dice {o['frame_dice']:.3f}, "
        f"{metrics['ms_per_frame']:.1f} ms/frame -> {out_dir}"
    )


if __name__ == "__main__":
    main()
