# python recipes/eval_segmenter.py [segmenter=realtime|paper] [checkpoint=...] [data.split=test]
# The segmenter group gives the expected architecture and the inference thresholds; the weights come from checkpoint.
defaults:
  - segmenter: realtime
  - _self_

threads: 1              # torch intra-op threads
device: cpu             # cpu | cuda
checkpoint: runs/segmenter/${segmenter.config}/best.pt  # best.pt or last.pt from recipes/train_segmenter.py

data:
  root: data/trailseg   # dataset root (recipes/make_dataset.py)
  split: test           # train | val | test
  maps: null          # null = all maps (metrics are reported per map and overall)

batch_size: 16          # images per inference batch
num_examples: 6       # rows of the image / ground truth / prediction figure
out_dir: runs/segmenter/${segmenter.config}/eval_${data.split}   # metrics.json, examples.png

hydra:
  help:                 # what --help prints above and below the resolved config
    header: |-
      recipes/eval_segmenter.py: score a trained segmenter on a dataset split (IoU, accuracy, F1, Dice per map).
      Every key is commented in configs/eval_segmenter.yaml.
    footer: |-
      Example: python recipes/eval_segmenter.py data.split=test
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/eval_segmenter/${segmenter.config}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:     # the same for --multirun
    dir: runs/hydra/eval_segmenter/multirun/${now:%Y-%m-%d_%H-%M-%S}
