# @package _global_
# The stand-in for the paper's reference [46] (memory-augmented deep RL): the full system's run (preset
# full_system: the same budget, validation and snapshots) with an LSTM of 64 cells over the observation before the
# residual actor (network.recurrent; tr_forest.modules.make_recurrent_memory):
#   python recipes/train_sac.py +preset=recurrent_sac seed=0 checkpoint.dir=runs/recurrent_sac/seed0
defaults:
  - full_system
  - _self_
network:
  recurrent:
    hidden_size: 64
logger:
  exp_name: recurrent_sac
