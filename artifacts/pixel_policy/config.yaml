seed: 0
threads: 1
out_dir: artifacts/pixel_policy
state_dir: data/pixel_policy
overwrite: false
resume: false
maps:
- A
- B
- C
train_sac_overrides: []
splits:
  train:
  - 0
  - 100
  val:
  - 100000
  - 4
dagger:
  iterations: 3
  oracle_worlds: 8
  learner_worlds: 5
  beta: 0.5
  beta_decay: 0.5
  record_every: 1
  noise_omega_radps: 0.3
  noise_hold_steps: 5
  select: best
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
  vector_hidden: 32
  dropout: 0.0
  goal_scale_m: 10.0
train:
  first_steps: 3000
  steps: 1500
  batch_size: 64
  lr: 0.001
  weight_decay: 1.0e-05
  shift_px: 4
  brightness: 0.2
  hflip: true
  loss_weights:
  - 1.0
  - 1.0
