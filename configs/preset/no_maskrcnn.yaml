# @package _global_
# The "without Mask R-CNN" ablation (the paper's Table 2): the full system's run (preset full_system: the same
# budget, validation and snapshots) with the HSV colour-threshold segmenter in the loop, trained and evaluated
# with it:
#   python recipes/train_sac.py +preset=no_maskrcnn seed=0 checkpoint.dir=runs/no_maskrcnn/seed0
defaults:
  - full_system
  - _self_
perception:
  segmenter: hsv
logger:
  exp_name: no_maskrcnn
