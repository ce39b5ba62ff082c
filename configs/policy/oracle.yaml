# policy=oracle: the privileged planner: the upper bound (drives alone where the policy block says so)
defaults:
  - sac
  - _self_

name: oracle
