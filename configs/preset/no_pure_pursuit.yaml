# @package _global_
# The "without Pure Pursuit" ablation (the paper's Table 2): the full system's run (preset full_system: the same
# budget, validation and snapshots) with the naive waypoint controller in Pure Pursuit's place:
#   python recipes/train_sac.py +preset=no_pure_pursuit seed=0 checkpoint.dir=runs/no_pure_pursuit/seed0
defaults:
  - full_system
  - override /controller: naive_waypoint
  - _self_
blend:
  shield: false  # the shield runs Pure Pursuit's checks: without Pure Pursuit there are none to run
logger:
  exp_name: no_pure_pursuit
