# Mask R-CNN trail segmenter, compact real-time variant: MobileNetV3-Small + 64-channel FPN at 160x120 px.
# Architecture: tr_forest.segmenters.maskrcnn.MASKRCNN_CONFIGS["realtime"] (the table in that module's docstring).
# `overrides` replaces single MaskRCNNConfig fields, e.g. 'segmenter.overrides={min_size:160,max_size:213}'.
config: realtime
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
  batch_size: 8
  warmup_steps: 100       # linear lr warm-up from lr/1000 (from-scratch stability)
  grad_clip_norm: 10.0    # global gradient-norm clip; null = off
  weight_decay: 0.0
  hflip: true             # left-right flip augmentation
  min_instance_area_px: 16  # smaller trail fragments are not instance targets
  save_half: true         # best.pt in fp16 (~4.4 MB)
