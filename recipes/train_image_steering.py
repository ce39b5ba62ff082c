"""Train the image-classification steering baseline (Giusti et al. 2016) of Tables 3-4.

    python recipes/train_image_steering.py                                  # configs/train_image_steering.yaml
    python recipes/train_image_steering.py splits.train=[0,10] train.epochs=2 out_dir=runs/image_steering/small

Renders frames at poses along the true route of training worlds of maps A, B and C (a lateral and a heading
offset each, `tr_forest.modules.image_steering.render_world_frames`), labels them left / straight / right from the
route's bearing ahead, trains `ImageSteeringNet` from scratch and writes ``model.pt`` (loadable by
``policy.name=image_steering``), ``metrics.json`` (per-epoch history, validation accuracy, confusion matrix) and
``config.yaml`` to ``out_dir``.
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from tr_forest import validation as V
from tr_forest.io import check_run_dir, load_torch, prepare_run_dir, save_json, save_torch, save_yaml
from tr_forest.modules.image_steering import (
    CLASSES,
    ImageSteeringNet,
    confusion_matrix,
    render_dataset,
    save_model,
    train_classifier,
)
from tr_forest.validation import ConfigError, exit_on_config_error


def datasets(cfg: DictConfig, model: ImageSteeringNet) -> dict:
    """The train and val splits: rendered, or loaded from ``data_cache`` when it holds this very configuration."""
    plain = OmegaConf.to_container(cfg, resolve=True)
    recipe = {k: plain[k] for k in
              ("maps", "splits", "poses_per_world", "pose", "label", "shadow_probability", "camera", "seed")}
    recipe["input_hw"] = list(model.input_hw)
    cache = Path(hydra.utils.to_absolute_path(cfg.data_cache)) if cfg.data_cache else None
    if cache is not None and cache.is_file():
        data = load_torch(cache, what="data_cache")
        if data.get("recipe") != recipe:
            raise ConfigError(f"data_cache {cache} was rendered with another configuration; delete it or pick "
                              "another path")
        print(f"frames from {cache}")
        return data
    data = {"recipe": recipe}
    for split, (first, count) in cfg.splits.items():
        V.check_int(f"splits.{split} count", count, low=1)
        data[split] = render_dataset(model, list(cfg.maps), range(first, first + count), cfg.poses_per_world,
                                     cfg.pose.lateral_fraction, cfg.pose.yaw_offset_deg, cfg.label.lookahead_m,
                                     cfg.label.straight_deg, camera=OmegaConf.to_container(cfg.camera),
                                     shadow_probability=cfg.shadow_probability,
                                     seed=int(np.random.SeedSequence([cfg.seed, first]).generate_state(1)[0]),
                                     progress=True)
    if cache is not None:
        save_torch(data, cache)
    return data


@hydra.main(config_path="../configs", config_name="train_image_steering", version_base=None)
@exit_on_config_error  # a refused config value: one line on stderr, exit status 2
def main(cfg: DictConfig) -> None:
    V.check_int("threads", cfg.threads, low=1)
    V.check_int("seed", cfg.seed, low=0)
    if set(cfg.splits) != {"train", "val"}:
        raise ConfigError(f"splits must hold exactly train and val, got {sorted(cfg.splits)}")
    (t0, n0), (v0, m0) = cfg.splits.train, cfg.splits.val
    if max(t0, v0) < min(t0 + n0, v0 + m0):
        raise ConfigError(f"splits.train {list(cfg.splits.train)} and splits.val {list(cfg.splits.val)} share "
                          "worlds")
    out = check_run_dir(hydra.utils.to_absolute_path(cfg.out_dir), overwrite=cfg.overwrite, what="out_dir")
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    model = ImageSteeringNet(**cfg.model)
    start = time.time()
    data = datasets(cfg, model)
    render_s = time.time() - start
    train, val = data["train"], data["val"]
    for name, split in (("train", train), ("val", val)):
        print(f"{name}: {len(split['labels'])} frames, classes {dict(zip(CLASSES, np.bincount(split['labels'], minlength=3).tolist()))}")
    start = time.time()
    history = train_classifier(model, train["frames"], train["labels"], val=(val["frames"], val["labels"]),
                               seed=cfg.seed, **cfg.train)
    train_s = time.time() - start
    cm = confusion_matrix(model, val["frames"], val["labels"])
    per_map = {}
    for k, m in enumerate(cfg.maps):
        idx = (val["map_index"] == k).nonzero().flatten()
        cm_m = confusion_matrix(model, val["frames"][idx], val["labels"][idx])
        per_map[m] = float(np.trace(cm_m) / cm_m.sum())
    metrics = {"val_accuracy": float(np.trace(cm) / cm.sum()), "val_accuracy_per_map": per_map,
               "val_confusion_matrix": {"rows_true_columns_predicted": list(CLASSES), "counts": cm.tolist()},
               "val_class_counts": cm.sum(1).tolist(), "chance_accuracy": float(cm.sum(1).max() / cm.sum()),
               "frames": {"train": len(train["labels"]), "val": len(val["labels"])},
               "render_s": round(render_s, 1), "train_s": round(train_s, 1),
               "parameters": sum(p.numel() for p in model.parameters()), "history": history}
    prepare_run_dir(out, overwrite=cfg.overwrite, what="out_dir")
    save_model(model, out / "model.pt", label=OmegaConf.to_container(cfg.label), val_accuracy=metrics["val_accuracy"])
    save_json(metrics, out / "metrics.json")
    save_yaml(cfg, out / "config.yaml")
    print(f"val accuracy {metrics['val_accuracy']:.3f} (chance {metrics['chance_accuracy']:.3f}); confusion "
          f"(rows true {CLASSES}): {cm.tolist()}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
