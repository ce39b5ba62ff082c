# recipes/make_dataset.py: labelled frames (image + exact trail mask) rendered by the simulator.
# Splits are by map seed (no world, so no trail section, is shared between splits).
out_dir: data/trailseg
overwrite: false
maps: [A, B, C]
splits:            # map seeds per split, per map: [first, count]
  train: [0, 40]
  val: [5000, 6]
  test: [100000, 10]
steps_per_world: 90        # control ticks driven in each world
frame_every: 3             # keep every n-th camera frame (consecutive frames are near-duplicates)
drive:
  speed_mps: [0.4, 1.0]    # route-follower speed, drawn per world
  lookahead_m: [0.8, 2.0]  # route-follower lookahead, drawn per world
  omega_noise_rps: 0.5     # std of the Ornstein-Uhlenbeck steering perturbation (wander off the centre line)
  noise_tau_s: 1.0         # correlation time of that perturbation
shadow_probability: 0.3
camera:
  width_px: 160
  height_px: 120
seed: 0
