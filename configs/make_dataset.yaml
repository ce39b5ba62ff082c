# recipes/make_dataset.py: labelled frames (image + exact trail mask) rendered by the simulator.
# Splits are by map seed (no world, so no trail section, is shared between splits).
out_dir: data/trailseg  # dataset root (tr_forest.segmenters.dataset format)
overwrite: false        # true: replace an existing dataset in out_dir
maps: [A, B, C]         # map families rendered
splits:            # map seeds per split, per map: [first, count]
  train: [0, 40]        # training worlds
  val: [5000, 6]        # validation worlds
  test: [100000, 10]    # held-out test worlds (the evaluation seed range)
steps_per_world: 90        # control ticks driven in each world
frame_every: 3             # keep every n-th camera frame (consecutive frames are near-duplicates)
drive:                  # the privileged route follower that drives the robot while frames are recorded
  speed_mps: [0.4, 1.0]    # route-follower speed, drawn per world
  lookahead_m: [0.8, 2.0]  # route-follower lookahead, drawn per world
  omega_noise_rps: 0.5     # std of the Ornstein-Uhlenbeck steering perturbation (wander off the centre line)
  noise_tau_s: 1.0         # correlation time of that perturbation
shadow_probability: 0.3  # chance a world renders with shadows
camera:
  width_px: 160         # image width, px (must match the segmenter's input)
  height_px: 120        # image height, px
seed: 0                 # drive noise and lighting seed

hydra:
  help:                 # what --help prints above and below the resolved config
    header: |-
      recipes/make_dataset.py: render labelled frames (image + exact trail mask) from the simulator.
      Every key is commented in configs/make_dataset.yaml.
    footer: |-
      Example: python recipes/make_dataset.py splits.train=[0,10]
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/make_dataset/${now:%Y-%m-%d_%H-%M-%S}
  sweep:     # the same for --multirun
    dir: runs/hydra/make_dataset/multirun/${now:%Y-%m-%d_%H-%M-%S}
