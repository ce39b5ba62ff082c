# python recipes/eval_segmenter.py [segmenter=realtime|paper] [checkpoint=...] [data.split=test]
# The segmenter group gives the expected architecture and the inference thresholds; the weights come from checkpoint.
defaults:
  - segmenter: realtime
  - _self_

threads: 1
device: cpu
checkpoint: runs/segmenter/${segmenter.config}/best.pt

data:
  root: data/trailseg
  split: test
  maps: null          # null = all maps (metrics are reported per map and overall)

batch_size: 16
num_examples: 6       # rows of the image / ground truth / prediction figure
out_dir: runs/segmenter/${segmenter.config}/eval_${data.split}   # metrics.json, examples.png

hydra:
  run:
    dir: outputs/eval_segmenter/${segmenter.config}/${now:%Y-%m-%d_%H-%M-%S}
