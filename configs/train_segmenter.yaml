# python recipes/train_segmenter.py [segmenter=realtime|paper] [data.root=...] [resume=true] [key=value ...]
defaults:
  - segmenter: realtime
  - _self_

seed: 0                 # torch seed (init, shuffling, augmentation)
threads: 1            # torch intra-op threads (the dev machines share 2 cores)
device: cpu             # cpu | cuda

data:
  root: data/trailseg   # written by recipes/make_dataset.py (tr_forest.segmenters.dataset format)
  train_split: train    # split trained on
  val_split: val        # scored after every epoch; null = no validation
  maps: null            # e.g. [A, B]; null = all maps

checkpoint_dir: runs/segmenter/${segmenter.config}   # last.pt (resume) and best.pt (deploy)
resume: false           # true: continue from checkpoint_dir/last.pt
init_weights: null      # a best.pt of recipes/train_segmenter.py to fine-tune from (same segmenter.config); null = from scratch
max_steps: null       # stop after this many optimiser steps (smoke runs)

logger:
  backend: wandb      # wandb | csv | "" (none)
  mode: offline       # wandb mode; sync later with `wandb sync logs/wandb/offline-run-*`
  project: tr-forest    # wandb project
  group: segmenter      # wandb group
  exp_name: segmenter_${segmenter.config}  # run name
  log_dir: logs         # wandb / CSV files go here
  log_every: 10       # steps between train/* scalars

hydra:
  help:                 # what --help prints above and below the resolved config
    header: |-
      recipes/train_segmenter.py: train the Mask R-CNN trail segmenter on a make_dataset.py dataset.
      Every key is commented in configs/train_segmenter.yaml and configs/segmenter/<name>.yaml.
    footer: |-
      Example: python recipes/train_segmenter.py segmenter=realtime resume=true
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/train_segmenter/${segmenter.config}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:     # the same for --multirun
    dir: runs/hydra/train_segmenter/multirun/${now:%Y-%m-%d_%H-%M-%S}
