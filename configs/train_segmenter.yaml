# python recipes/train_segmenter.py [segmenter=realtime|paper] [data.root=...] [resume=true] [key=value ...]
defaults:
  - segmenter: realtime
  - _self_

seed: 0
threads: 1            # torch intra-op threads (the dev machines share 2 cores)
device: cpu

data:
  root: data/trailseg   # written by recipes/make_dataset.py (tr_forest.segmenters.dataset format)
  train_split: train
  val_split: val        # scored after every epoch; null = no validation
  maps: null            # e.g. [A, B]; null = all maps

checkpoint_dir: runs/segmenter/${segmenter.config}   # last.pt (resume) and best.pt (deploy)
resume: false
init_weights: null    # a best.pt of recipes/train_segmenter.py to fine-tune from (same segmenter.config); null = from scratch
max_steps: null       # stop after this many optimiser steps (smoke runs)

logger:
  backend: wandb      # wandb | csv | "" (none)
  mode: offline       # wandb mode; sync later with `wandb sync logs/wandb/offline-run-*`
  project: tr-forest
  group: segmenter
  exp_name: segmenter_${segmenter.config}
  log_dir: logs
  log_every: 10       # steps between train/* scalars

hydra:
  run:
    dir: outputs/train_segmenter/${segmenter.config}/${now:%Y-%m-%d_%H-%M-%S}
