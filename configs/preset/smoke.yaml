# @package _global_
# A ~2-minute end-to-end run of recipes/train_sac.py on a 2-core CPU box (tests/test_train_recipe.py uses it):
#   python recipes/train_sac.py +preset=smoke checkpoint.dir=runs/smoke
# 300 frames in 100-frame batches, a checkpoint at every batch, 5 s episodes (so several end and the history and
# curve have points), small networks, buffer and batches, one 5 s evaluation episode at the end, no video, CSV
# logs. Every key can still be overridden after it on the command line.
env:
  map_seeds: [1, 2]
  max_episode_s: 5.0
eval_env:
  map_seeds: [100000]
  max_episode_s: 5.0
network:
  hidden: [32, 32]
optim:
  batch_size: 32
  actor_delay_frames: 100
replay_buffer:
  size: 10000
collector:
  total_frames: 300
  frames_per_batch: 100
logger:
  backend: csv
  eval_every_frames: 300
  eval_episodes: 1
  video: false
checkpoint:
  every_frames: 100
