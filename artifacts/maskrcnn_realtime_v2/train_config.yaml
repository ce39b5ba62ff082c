segmenter:
  config: realtime
  overrides: {}
  inference:
    score_threshold: 0.5
    mask_threshold: 0.5
    morph_kernel_px: 3
  train:
    epochs: 3
    lr: 0.0005
    batch_size: 8
    warmup_steps: 20
    grad_clip_norm: 10.0
    weight_decay: 0.0
    hflip: true
    min_instance_area_px: 16
    save_half: true
seed: 0
threads: 1
device: cpu
data:
  root: data/trailseg_v2
  train_split: train
  val_split: val
  maps: null
checkpoint_dir: runs/segmenter/realtime_v2
resume: false
init_weights: artifacts/maskrcnn_realtime/best.pt
max_steps: null
logger:
  backend: csv
  mode: offline
  project: tr-forest
  group: segmenter
  exp_name: segmenter_${segmenter.config}
  log_dir: logs
  log_every: 10
