# recipes/train_pixel_policy.py: the end-to-end pixel policy (the stand-in for the paper's reference [25]),
# trained by behaviour cloning plus DAgger from the privileged oracle (tr_forest.training.dagger) on the CPU.
seed: 0                 # every draw: episode seeds, the oracle's noise, the beta mixture, weight init, minibatches
threads: 1              # torch intra-op threads (2 shared cores)
out_dir: runs/pixel_policy/${now:%Y-%m-%d_%H-%M-%S}  # model.pt, metrics.json, config.yaml, rewritten after every iteration (artifacts/pixel_policy holds the committed run)
state_dir: ${out_dir}/state  # per-iteration checkpoint: data_<k>.pt (labelled steps, ~15 kB a step) and state.pt (weights, metrics)
overwrite: false        # true: delete a non-empty out_dir's and state_dir's files first; false: refuse them
resume: false           # true: continue the run of state_dir after its last finished iteration (same config; dagger.iterations may grow)
maps: [A, B, C]         # map families driven in every iteration
train_sac_overrides: [] # dotlist overrides of configs/train_sac.yaml: its env block is the env trained in (the evaluation's), its policy.oracle block the teacher
splits:                 # map seeds per map family: [first, count]
  train: [0, 100]       # pool of training worlds (< 10000); iteration 0 takes the first dagger.oracle_worlds, each later one the next dagger.learner_worlds
  val: [100000, 4]      # validation worlds in [100000, 200000): never a training world, never an evaluation's (400000+ for Table 1)
dagger:                 # tr_forest.training.dagger
  iterations: 3         # K: learner iterations after the oracle's iteration 0
  oracle_worlds: 8      # worlds per map the oracle drives in iteration 0
  learner_worlds: 5     # worlds per map the learner drives in each later iteration
  beta: 0.5             # iteration 1's probability that the oracle drives a step (then beta * beta_decay^(k-1))
  beta_decay: 0.5       # beta's factor per further iteration
  record_every: 1       # record (and label) every n-th control step
  noise_omega_radps: 0.3  # rad/s, std of the turn-rate noise on the oracle's own steps (its label stays clean)
  noise_hold_steps: 5   # control steps each noise draw is held (0.5 s at 10 Hz: a real deviation to come back from)
  select: best          # model.pt holds: best (highest validation success, then fewest collisions, most progress, later iteration) | last
model:                  # tr_forest.modules.pixel_policy.PixelPolicyNet (the action bounds come from the env)
  input_hw: [60, 80]    # px, frames area-resized to this before the first convolution
  channels: [8, 16, 32, 32]  # output channels of the four conv blocks (image_steering's trunk)
  pool_hw: [3, 4]       # adaptive average pool after the convolutions
  hidden: 128           # hidden layer of the head
  vector_hidden: 32     # embedding of goal direction, goal distance and velocity
  dropout: 0.0          # before the last layer, training only
  goal_scale_m: 10.0    # m, goal distance input = min(d, this) / this
train:                  # tr_forest.modules.pixel_policy.train_regressor, once per iteration on the aggregate
  first_steps: 3000     # Adam steps after iteration 0 (from scratch)
  steps: 1500           # Adam steps after each later iteration (warm start)
  batch_size: 64
  lr: 1.0e-3            # Adam, cosine-annealed to 0 within each iteration
  weight_decay: 1.0e-5
  shift_px: 4           # DrQ random shift: pad by this many edge pixels, crop back at a random offset
  brightness: 0.2       # brightness factor uniform in 1 +- this
  hflip: true           # mirror half of every batch (omega, the goal's lateral coordinate and the turn rate negated)
  loss_weights: [1.0, 1.0]  # weights of v and omega in the squared error of the normalised command

hydra:
  help:
    header: |-
      recipes/train_pixel_policy.py: behaviour cloning plus DAgger from the privileged oracle for the end-to-end
      pixel policy. Every key is commented in configs/train_pixel_policy.yaml.
    footer: |-
      Example: python recipes/train_pixel_policy.py dagger.iterations=1 dagger.oracle_worlds=2 dagger.learner_worlds=1 splits.val=[100000,1] train.first_steps=200 train.steps=100 out_dir=runs/pixel_policy/small
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/train_pixel_policy/${now:%Y-%m-%d_%H-%M-%S}
  sweep:     # the same for --multirun
    dir: runs/hydra/train_pixel_policy/multirun/${now:%Y-%m-%d_%H-%M-%S}
