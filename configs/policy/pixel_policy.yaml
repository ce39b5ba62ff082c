# policy=pixel_policy: the end-to-end pixel policy, DAgger from the oracle (the paper's reference [25]; drives alone)
defaults:
  - sac
  - _self_

name: pixel_policy
