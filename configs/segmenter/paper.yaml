# Mask R-CNN trail segmenter as in the paper: ResNet-50-FPN (torchvision), 256 RPN proposals, from scratch.
# Architecture: tr_forest.segmenters.maskrcnn.MASKRCNN_CONFIGS["paper"] (the table in that module's docstring).
# About 44 M parameters and ~1.5 s per frame on one CPU core: train it where a GPU is (device=cuda).
config: paper
overrides: {}

# The one place the inference thresholds are set: recipes/eval_segmenter.py, the validation of
# recipes/train_segmenter.py and perception.maskrcnn of configs/train_sac.yaml all read this block.
inference:               # tr_forest.segmenters.maskrcnn.MaskRCNNSegmenter keyword arguments
  score_threshold: 0.5   # instances scoring below are ignored
  mask_threshold: 0.5    # mask probability at which a pixel is trail
  morph_kernel_px: 3     # open + close kernel side, px; 0 = no morphology

# Training (tr_forest.segmenters.train.train_segmenter keyword arguments)
train:
  epochs: 40              # paper
  lr: 1.0e-3              # paper: Adam, 1e-3
  batch_size: 4
  warmup_steps: 200       # linear lr warm-up from lr/1000 (from-scratch stability)
  grad_clip_norm: 10.0    # global gradient-norm clip; null = off
  weight_decay: 0.0
  hflip: true             # left-right flip augmentation
  min_instance_area_px: 16  # smaller trail fragments are not instance targets
  save_half: true         # best.pt in fp16 (~88 MB)
