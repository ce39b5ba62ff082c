# @package _global_
# The full system's training run (artifacts/full_system/README.md says which run the committed actor comes from):
#   python recipes/train_sac.py +preset=full_system seed=0 checkpoint.dir=runs/full_system/seed0
# All three maps, the committed Mask R-CNN in the loop, SAC at 5 Hz over the 10 Hz Pure Pursuit loop (the defaults),
# 150,000 SAC decisions (the paper trains about 1.5e5 steps; its reward plateaus near 1.2e5), Pure Pursuit
# demonstrations beside the online data (RLPD), a checkpoint every 5,000 decisions (about 10 min here: a killed
# run loses little) and an actor snapshot at every validation for recipes/select_snapshot.py. Validation runs on
# worlds 100000+ (never the evaluation worlds 400000+); recipes/select_snapshot.py scores the snapshots on
# more of them afterwards. Measured speed on the 2-core box: 6.5-9.5 decisions/s
# alone, so about 5 h. The ablation presets (no_maskrcnn, no_pure_pursuit, paper_literal, recurrent_sac) start
# from this one, so every row gets the same budget and selection.
env:
  map: ABC
perception:
  segmenter: maskrcnn
collector:
  mode: async
  total_frames: 150000
checkpoint:
  every_frames: 5000
  actor_snapshots: true
logger:
  exp_name: full_system
  eval_every_frames: 10000
  eval_episodes: 6          # two per map: Maps A, B and C on each of validation worlds 100000 and 100001
eval_env:
  map_seeds: [100000, 100001]
demonstrations:
  frames: 5000
optim:
  # TD3+BC's term toward Pure Pursuit on the actor (modules.sac_update; 0.1 = TD3+BC's alpha 10, a quarter of its
  # offline weight). Why: the 5 Hz run without it (the one of artifacts/full_system) drifted far
  # from Pure Pursuit where its command barely mattered: at lambda 0.2 its deterministic omega sat at the -2 rad/s
  # bound against Pure Pursuit's +0.5 for 20 s of a C episode, and at lambda 1 it alternated between the bounds
  # every decision (recipes/residual_figures.py on its failed held-out episodes). The critic gives no gradient
  # there to hold the mean; this term does, and leaves it free where the critic pays for a correction
  bc_weight: 0.1
