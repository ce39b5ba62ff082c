# @package _global_
# The paper's own formulation, trained like the full system (preset full_system: the same budget, perception,
# controller, validation and snapshots) without the learning additions of this repository, so that the
# difference between the two rows is what those additions buy:
#   python recipes/train_sac.py +preset=paper_literal seed=0 checkpoint.dir=runs/paper_literal/seed0
# | key | full system | here (the paper) |
# | network.controller_prior | true: residual actor centred on Pure Pursuit, critics read pp_action | false: an MLP of the observation (eq. 3) |
# | blend.mode | confidence: lambda from the perception's confidence | static, lambda_static 0.5 (the paper gives no value) |
# | optim.actor_delay_frames | 5000: critic warm-up | 0 |
# | demonstrations.frames | 5000 Pure Pursuit decisions beside the online data (RLPD) | 0 |
# | reward.goal_absorbing_gamma | the goal bonus as an absorbing state's return | null: the paper's one-off bonus |
# Kept as in the full system: the paper's network (3 x 256), rates (SAC at 5 Hz), batch, buffer and learning rate,
# and the perception and controller (fork rule, LiDAR avoidance, carry-over), which are not the learner's.
defaults:
  - full_system
  - _self_
network:
  controller_prior: false
blend:
  mode: static
  lambda_static: 0.5
  shield: false  # the paper's plain blend: nothing checks the blended command
optim:
  actor_delay_frames: 0
  bc_weight: 0.0  # the plain actor is centred on nothing (and the paper has no such term)
demonstrations:
  frames: 0
reward:
  goal_absorbing_gamma: null
logger:
  exp_name: paper_literal
