seed: 0
threads: 1
out_dir: artifacts/image_steering
overwrite: false
data_cache: data/image_steering_frames.pt
maps:
- A
- B
- C
splits:
  train:
  - 0
  - 60
  val:
  - 5000
  - 10
poses_per_world: 40
pose:
  lateral_fraction: 0.7
  yaw_offset_deg: 40.0
label:
  lookahead_m: 1.5
  straight_deg: 15.0
shadow_probability: 0.3
camera:
  width_px: 160
  height_px: 120
model:
  input_hw:
  - 60
  - 80
  channels:
  - 8
  - 16
  - 32
  - 32
  pool_hw:
  - 3
  - 4
  hidden: 128
  dropout: 0.3
train:
  epochs: 10
  batch_size: 64
  lr: 0.002
  weight_decay: 0.0001
  hflip: true
