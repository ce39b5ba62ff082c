# python recipes/rollout.py rollout.checkpoint=runs/sac/<exp>/<time>/actor.pt [env.map=B ...]
# Everything of train_sac.yaml applies (env, perception, controller, blend, policy); this file adds what to run.
#   Pure Pursuit alone: python recipes/rollout.py blend.mode=static blend.lambda_static=0.0 (no checkpoint needed)
defaults:
  - train_sac
  - _self_

rollout:
  checkpoint: null          # actor.pt or last.pt from recipes/train_sac.py; null only when SAC has no say (lambda 0, rule_based)
  episodes: 30          # episodes (one world each)
  map_seeds_first: 100000   # held-out worlds: seeds first .. first + episodes - 1, in order
  deterministic: true       # tanh(loc) of the actor (evaluation), not a sample
  out_dir: runs/rollout/${logger.exp_name}/${now:%Y-%m-%d_%H-%M-%S}   # a new directory per rollout: metrics.json, trajectory_*.png, episode_*.mp4
  overwrite: false          # a non-empty out_dir is refused; true deletes its files first
  video_episodes: 1         # record the camera of the first n episodes to mp4 (0: none)
  trajectory_plots: 3       # top-down plots of the first n episodes
  failure_figures: true     # contact_<i>_seed<world>.png for each failed episode: its first contact, top-down and camera

logger:
  backend: ""               # rollouts print and write JSON; set wandb to log there too

hydra:
  help:                 # what --help prints above and below the resolved config
    header: |-
      recipes/rollout.py: run a policy on held-out worlds and print the paper's metrics; writes metrics.json,
      trajectory plots and overlay videos. Every key is commented in configs/rollout.yaml (rollout block) and
      configs/train_sac.yaml (the rest).
    footer: |-
      Examples:
        python recipes/rollout.py rollout.checkpoint=runs/sac/<exp>/<time>/actor.pt
        python recipes/rollout.py blend.mode=static blend.lambda_static=0.0   # Pure Pursuit alone
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/rollout/${now:%Y-%m-%d_%H-%M-%S}
  sweep:     # the same for --multirun
    dir: runs/hydra/rollout/multirun/${now:%Y-%m-%d_%H-%M-%S}
