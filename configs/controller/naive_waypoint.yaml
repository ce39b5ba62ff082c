# controller=naive_waypoint: the "without Pure Pursuit" ablation
defaults:
  - pure_pursuit
  - _self_

name: naive_waypoint
