# policy=image_steering: the camera classifier of Giusti et al. 2016 (drives alone where the policy block says so)
defaults:
  - sac
  - _self_

name: image_steering
