# policy=rule_based: the "without SAC" ablation: nothing is trained (drives alone where the policy block says so)
defaults:
  - sac
  - _self_

name: rule_based
