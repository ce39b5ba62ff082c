# policy=gap_follower: LiDAR and the goal direction only (drives alone where the policy block says so)
defaults:
  - sac
  - _self_

name: gap_follower
