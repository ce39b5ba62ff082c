"""Train the Mask R-CNN trail segmenter from scratch on a dataset written by ``recipes/make_dataset.py``.

    python recipes/train_segmenter.py                     # realtime, data/trailseg
    python recipes/train_segmenter.py segmenter=paper device=cuda
    python recipes/train_segmenter.py resume=true         # continue runs/segmenter/<config>/last.pt

Writes ``<checkpoint_dir>/last.pt`` (training state), ``best.pt`` (best validation IoU, deployable with
``MaskRCNNSegmenter.from_checkpoint``) and ``history.json``; scalars go to wandb (offline) or CSV.
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import generate_exp_name, get_logger

from tr_forest.io import save_json
from tr_forest.segmenters.dataset import TrailSegDataset
from tr_forest.segmenters.maskrcnn import build_maskrcnn, count_parameters, load_maskrcnn_checkpoint
from tr_forest.segmenters.train import train_segmenter
from tr_forest.validation import exit_on_config_error


@hydra.main(config_path="../configs", config_name="train_segmenter", version_base="1.3")
@exit_on_config_error  # a refused config value: one line on stderr, exit status 2
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)  # the random initial weights

    maps = list(cfg.data.maps) if cfg.data.maps is not None else None
    train_ds = TrailSegDataset(cfg.data.root, cfg.data.train_split, maps)
    val_ds = TrailSegDataset(cfg.data.root, cfg.data.val_split, maps) if cfg.data.val_split else None
    model = build_maskrcnn(cfg.segmenter.config, **cfg.segmenter.overrides).to(cfg.device)
    if cfg.init_weights:
        # Fine-tune: start from a checkpoint of this project's own training (never hub weights).
        init, _ = load_maskrcnn_checkpoint(cfg.init_weights, expected_config=cfg.segmenter.config)
        model.load_state_dict({k: v.float() for k, v in init.state_dict().items()})
        print(f"initial weights from {cfg.init_weights}")
    print(
        f"{cfg.segmenter.config}: {count_parameters(model) / 1e6:.2f} M parameters; "
        f"{len(train_ds)} train / {len(val_ds) if val_ds else 0} val frames"
    )

    logger = None
    if cfg.logger.backend:
        logger = get_logger(
            cfg.logger.backend,
            logger_name=cfg.logger.log_dir,
            experiment_name=generate_exp_name("MaskRCNN", cfg.logger.exp_name),
            wandb_kwargs={
                "mode": cfg.logger.mode,
                "project": cfg.logger.project,
                "group": cfg.logger.group,
                "config": OmegaConf.to_container(cfg, resolve=True),
            },
        )

    history = train_segmenter(
        model,
        train_ds,
        val_ds,
        seed=cfg.seed,
        segmenter_kwargs=OmegaConf.to_container(cfg.segmenter.inference),
        logger=logger,
        log_every=cfg.logger.log_every,
        checkpoint_dir=cfg.checkpoint_dir,
        resume=cfg.resume,
        max_steps=cfg.max_steps,
        **cfg.segmenter.train,
    )
    out = Path(cfg.checkpoint_dir) / "history.json"
    save_json(history, out)
    print(
        f"best epoch {history['best_epoch']} val IoU {history['best_val_iou']}: {history['best_checkpoint']}"
    )
    if logger is not None and cfg.logger.backend == "wandb":
        logger.experiment.finish()


if __name__ == "__main__":
    main()
