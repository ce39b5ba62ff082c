# python recipes/evaluate.py [evaluate.rows=[pure_pursuit,oracle]] [evaluate.maps=[A,B,C]] [evaluate.episodes=30]
# Every row of the paper's tables on the same held-out worlds. Everything of train_sac.yaml applies to every row
# (a command-line override such as perception.segmenter=gt or env.max_episode_s=20 reaches all of them); a row
# adds its own overrides (row_specs below), and a row with a checkpoint or config_from first takes the policy
# blocks (evaluate.trained_blocks) of that training run's config.yaml. Precedence, last wins: this file and
# train_sac.yaml, the training run's policy blocks, the row's overrides, the command line.
defaults:
  - train_sac
  - _self_

evaluate:
  # names of row_specs to run, in this order
  rows: [full_system, no_sac, no_maskrcnn, no_pure_pursuit, oracle, pure_pursuit, sac_alone, gap_follower, image_steering,
         pixel_policy]
  maps: [A, B, C]           # map families; each row drives every map
  episodes: 30              # episodes per row and map
  world_seed_first: 400000  # held-out worlds: episode i of every map and row drives world world_seed_first + i
                            # (training draws from [0, 10000); 100000+, 200000+ and 300000+ are other evaluations')
  workers: 2                # spawned processes running episodes (one torch thread each); results never depend on it
  deterministic: true       # the actor's tanh(loc), not a sample
  # BARN time score's reference speed, m/s: twice the robot's speed command limit (env.v_limits_mps[1] = 1.2),
  # so the score's cap of 0.5 (t <= 2 l / v_ref) means the whole route at the speed limit. With v_ref = 1.2 the
  # cap is an average of 0.6 m/s, which Pure Pursuit at its 0.8 m/s cruise already beats: every success would
  # score 0.5 and the score would only repeat the success rate.
  v_ref_mps: 2.4
  confidence: 0.95          # of the Wilson interval of every success rate
  out_dir: results/eval     # <row>_<map>.json per row and map, and summary.csv over every row file there
  overwrite: false          # an existing <row>_<map>.json of a selected row and map is refused; true replaces it
  resume: false             # true: an existing <row>_<map>.json with fewer episodes is extended to `episodes`, running
                            # only the missing ones (each episode depends only on map, index and seed, so the file
                            # is the one a single longer run writes); it must come from the same row config,
                            # checkpoint (compared by content), seed, worlds and determinism, else an error
  full_system_dir: artifacts/full_system  # the full system's run (actor.pt, config.yaml); rows derived from it follow
  trained_blocks: [policy, network, controller, blend, perception]  # blocks a row takes from its training run's config.yaml

# The rows. Per row: doc (what it is), checkpoint (actor weights, or null), config_from (a training run's
# config.yaml whose policy blocks the row starts from; null: the checkpoint's own, or none) and overrides
# (train_sac.yaml keys as dotted values, policy.name=rule_based rather than the group form policy=rule_based: a row
# is merged onto the composed config). A checkpoint or config_from that does not exist is an error naming the row.
# The segmenter is stated in each row: rows whose policy never reads the mask (oracle, gap follower, image
# steering, the LiDAR grid, the pixel policy) use the free ground truth so they do not pay for Mask R-CNN frames nobody looks at.
row_specs:
  full_system:
    doc: "The full system: Mask R-CNN -> centerline -> SAC blended with Pure Pursuit, trained on all three maps"
    checkpoint: ${evaluate.full_system_dir}/actor.pt
    config_from: null
    # the committed actor trained without the shield (its config.yaml is from before blend.shield); it drives with it
    overrides: [perception.segmenter=maskrcnn, blend.shield=true]
  no_sac:
    doc: >-
      Without SAC: the rule-based policy in the actor's place, with the full system's controller and blend
      (nothing trained)
    checkpoint: null
    config_from: ${evaluate.full_system_dir}/config.yaml
    overrides: [policy.name=rule_based, perception.segmenter=maskrcnn, blend.shield=true]
  no_maskrcnn:
    doc: "Without Mask R-CNN: SAC retrained with HSV colour-threshold segmentation, evaluated with it"
    checkpoint: artifacts/no_maskrcnn/actor.pt
    config_from: null
    overrides: [perception.segmenter=hsv]
  no_pure_pursuit:
    doc: "Without Pure Pursuit: SAC retrained with the naive waypoint controller in the chain"
    checkpoint: artifacts/no_pure_pursuit/actor.pt
    config_from: null
    overrides: [perception.segmenter=maskrcnn, controller.name=naive_waypoint, blend.shield=false]
  oracle:
    doc: "Oracle: the privileged planner around the true obstacles (upper bound; reads no camera)"
    checkpoint: null
    config_from: null
    overrides: [policy.name=oracle, perception.segmenter=gt]
  pure_pursuit:
    doc: "Pure Pursuit alone (lambda = 0): the full system's controller on the Mask R-CNN centerline, no SAC"
    checkpoint: null
    config_from: ${evaluate.full_system_dir}/config.yaml
    overrides: [blend.mode=static, blend.lambda_static=0.0, perception.segmenter=maskrcnn]
  pp_defaults:
    doc: >-
      Pure Pursuit alone with the recipes' defaults (the 3-beam LiDAR, obstacle avoidance, the fork rule, the
      trail memory) on the committed Mask R-CNN: no SAC, nothing learned but the segmenter. The stand-in for the
      paper's [53] (vision + LiDAR fusion): the camera gives the path, the LiDAR shifts it around obstacles
    checkpoint: null
    config_from: null
    overrides: [blend.mode=static, blend.lambda_static=0.0, perception.segmenter=maskrcnn]
  pp_defaults_gt:
    doc: "The pp_defaults row on ground-truth segmentation: what perfect trail masks give the same controller"
    checkpoint: null
    config_from: null
    overrides: [blend.mode=static, blend.lambda_static=0.0, perception.segmenter=gt]
  pp_hsv:
    doc: >-
      The stand-in for the paper's [24] (lightweight handcrafted features): the HSV colour-threshold segmenter
      with the pp_defaults controller (centerline, fork rule, LiDAR avoidance, Pure Pursuit); nothing learned
    checkpoint: null
    config_from: null
    overrides: [blend.mode=static, blend.lambda_static=0.0, perception.segmenter=hsv]
  paper_literal:
    doc: >-
      The paper's own formulation trained like the full system (configs/preset/paper_literal.yaml): an MLP actor
      of the observation, a static blend at lambda 0.5, no critic warm-up, no demonstrations, the one-off goal
      bonus; the same perception, controller, network, rates and budget. Against full_system it shows what the
      residual actor, the confidence blend, the warm-up and the demonstrations buy
    checkpoint: artifacts/paper_literal/actor.pt
    config_from: null
    overrides: [perception.segmenter=maskrcnn]
  recurrent_sac:
    doc: >-
      The stand-in for the paper's reference [46] (semantic, memory-augmented deep RL): an LSTM (TorchRL's
      LSTMModule, network.recurrent.hidden_size) over our 33 segmentation features (TrailFeatures of the Mask
      R-CNN centerline) before the residual SAC actor, trained by our SAC recipe (recipes/train_sac.py, same
      settings as the full system); the memory of [46]'s idea, not [46]'s own architecture or training
    checkpoint: artifacts/recurrent_sac/actor.pt
    config_from: null
    overrides: [perception.segmenter=maskrcnn]
  sac_alone:
    doc: >-
      SAC alone (lambda = 1): the full system's own trained policy, reused (not retrained), with a static
      blend at lambda 1; with the residual actor that is SAC's command centred on Pure Pursuit's
    checkpoint: ${evaluate.full_system_dir}/actor.pt
    config_from: null
    overrides: [blend.mode=static, blend.lambda_static=1.0, perception.segmenter=maskrcnn]
  gap_follower:
    doc: "LiDAR-only reactive gap follower (no camera)"
    checkpoint: null
    config_from: null
    overrides: [policy.name=gap_follower, perception.segmenter=gt]
  lidar_grid:
    doc: >-
      LiDAR-only traversability planning, the stand-in for [54] (ForestTrav): a rolling log-odds occupancy grid
      from our robot's 72-ray multi-beam LiDAR and wheel odometry, A* toward the goal on it (inflated by the
      robot, proximity and unknown-cell costs), regulated pure pursuit of the path. No camera; unlike [54] no
      3D LiDAR map and no learned traversability (every return is an obstacle)
    checkpoint: null
    config_from: null
    overrides: [policy.name=lidar_grid, perception.segmenter=gt]
  image_steering:
    doc: >-
      Image-classification steering in the style of Giusti et al. 2016: a small CNN on the camera frame
      classifies left / straight / right
    checkpoint: null
    config_from: null
    overrides: [policy.name=image_steering, perception.segmenter=gt]
  pixel_policy:
    doc: >-
      End-to-end learned vision navigation, the stand-in for the paper's reference [25]: a small CNN maps the
      camera frame, the goal and the measured velocity straight to (v, omega), with no segmentation, centerline or
      Pure Pursuit. Unlike [25] (RL from pixels) it is trained by behaviour cloning plus DAgger from the
      privileged oracle, with a ~0.1 M-parameter CNN and about an hour of one CPU core
      (recipes/train_pixel_policy.py)
    checkpoint: artifacts/pixel_policy/model.pt
    config_from: null   # the config.yaml beside the checkpoint is the DAgger run's: it sets none of the policy blocks
    # the policy is built from the row's own checkpoint (the build loads its weights again, as for every row)
    overrides: [policy.name=pixel_policy, perception.segmenter=gt,
                "policy.pixel_policy.checkpoint=${row_specs.pixel_policy.checkpoint}"]

logger:
  backend: ""               # evaluations write JSON and CSV only

hydra:
  help:                 # what --help prints above and below the resolved config
    header: |-
      recipes/evaluate.py: run the rows of the paper's tables on the same held-out worlds of every map, in
      parallel; writes <row>_<map>.json and summary.csv. Every key is commented in configs/evaluate.yaml
      (evaluate and row_specs blocks) and configs/train_sac.yaml (the rest).
    footer: |-
      Examples:
        python recipes/evaluate.py evaluate.rows=[pure_pursuit,oracle] evaluate.maps=[A,B,C] evaluate.episodes=30
        python recipes/evaluate.py evaluate.rows=[full_system] evaluate.full_system_dir=runs/sac/<exp>/<time>
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:     # the same for --multirun
    dir: runs/hydra/evaluate/multirun/${now:%Y-%m-%d_%H-%M-%S}
