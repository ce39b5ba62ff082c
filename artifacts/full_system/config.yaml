segmenter:
  config: realtime
  overrides: {}
  inference:
    score_threshold: 0.5
    mask_threshold: 0.5
    morph_kernel_px: 3
  train:
    epochs: 40
    lr: 0.001
    batch_size: 8
    warmup_steps: 100
    grad_clip_norm: 10.0
    weight_decay: 0.0
    hflip: true
    min_instance_area_px: 16
    save_half: true
policy:
  name: sac
  decision_period: 2
  decision_hold: residual
  camera_at_decisions: true
  oracle: {}
  rule_based:
    cruise_speed_mps: 0.6
    slow_speed_mps: 0.3
    heading_gain: 1.5
    offset_gain: 2.0
    front_sector_rad: 0.35
    side_sector_rad: 1.57
    front_slow_m: 1.2
    front_stop_m: 0.5
    side_clearance_m: 0.35
    avoid_turn_radps: 1.0
    max_linear_speed_mps: 1.2
    max_angular_speed_radps: 2.0
  gap_follower:
    fov_rad: 1.75
    clearance_m: 1.5
    bubble_radius_m: 0.45
    min_gap_width_m: 0.6
    obstacle_weight_m: 1.0
    heading_gain: 1.5
    cruise_speed_mps: 0.6
    front_sector_rad: 0.35
    slow_distance_m: 1.5
    stop_distance_m: 0.45
    turn_in_place_rad: 1.2
    blocked_turn_radps: 1.0
  image_steering:
    checkpoint: artifacts/image_steering/model.pt
    speed_mps: 0.5
    omega_gain_radps: 1.0
controller:
  name: pure_pursuit
  pure_pursuit:
    lookahead_m: 1.0
    desired_speed_mps: 0.8
    max_linear_speed_mps: 1.2
    max_angular_speed_radps: 2.0
    use_velocity_scaled_lookahead: false
    lookahead_time_s: 1.25
    min_lookahead_m: 0.6
    max_lookahead_m: 1.5
    use_curvature_regulation: false
    curvature_min_radius_m: 1.0
    regulated_min_speed_mps: 0.25
    use_proximity_regulation: false
    proximity_slow_m: 1.0
    proximity_stop_m: 0.3
    proximity_sector_rad: 0.35
    use_obstacle_avoidance: true
    avoid_range_m: 3.0
    avoid_clearance_m: 0.45
    avoid_max_shift_m: 0.7
    avoid_shift_step_m: 0.1
    avoid_behind_m: 0.5
    avoid_best_effort: true
    avoid_speed_mps: 0.5
    use_arc_check: true
    arc_best_effort: true
    arc_margin_m: 0.1
    invalid_behavior: creep_to_goal
    creep_speed_mps: 0.2
    goal_heading_gain: 1.0
    recovery_speed_mps: -0.25
  naive_waypoint:
    speed_mps: 0.8
    heading_gain: 1.5
    waypoint_reach_m: 0.3
    max_linear_speed_mps: 1.2
    max_angular_speed_radps: 2.0
    invalid_behavior: creep_to_goal
    creep_speed_mps: 0.2
    goal_heading_gain: 1.0
collector:
  total_frames: 150000
  frames_per_batch: 1000
  init_random_frames: 0
  mode: async
  num_workers: 1
  device: cpu
  backend: local
  ray:
    ray_init_config: null
    num_collectors: 2
    remote_cpus: 1.0
    remote_memory_gib: 2.0
    local_num_cpus: null
    sync: false
config_version: 8
seed: 0
threads: 1
env:
  map: ABC
  map_seeds: null
  seed_mode: random
  max_episode_s: 60.0
  control_hz: 10.0
  camera_period: 1
  v_limits_mps:
  - -0.3
  - 1.2
  omega_limit_rps: 2.0
  lidar_beams_deg:
  - 0
  - -4
  - -8
  - -15
  lidar_ground_clearance_m: 0.1
  action_out_of_range: raise
  start_noise: true
  shadow_probability: 0.0
eval_env:
  map_seeds:
  - 100000
  - 100001
  seed_mode: cycle
perception:
  segmenter: maskrcnn
  maskrcnn:
    model: artifacts/maskrcnn_realtime_v2/best.pt
    score_threshold: 0.5
    mask_threshold: 0.5
    morph_kernel_px: 3
  hsv: {}
  centerline:
    num_points: 20
    max_range_m: 3.5
    half_width_range_m: map
    max_abs_curvature: 0.0
    near_curvature_window_m: 0.8
    reuse_stale: true
  carry_over:
    smoothing_gain: 0.1
  fork: {}
  recovery: {}
  features: {}
reward:
  w_trail: 1.0
  w_progress: 0.5
  w_goal: 5.0
  w_collision: 1.0
  w_deviation: 0.75
  source: privileged
  d_min_m: 0.45
  d_max_m: 1.0
  goal_absorbing_gamma: 0.99
network:
  hidden:
  - 256
  - 256
  - 256
  scale_lb: 0.1
  controller_prior: true
blend:
  mode: confidence
  lambda_static: 0.5
  lambda_min: 0.2
  lambda_max: 1.0
  curvature_ref_inv_m: 1.0
  sac_dim_weights:
  - 1.0
  - 1.0
optim:
  lr: 0.0003
  gamma: 0.99
  batch_size: 128
  utd_ratio: 1.0
  actor_delay_frames: 5000
  tau: 0.005
  alpha_init: 1.0
  target_entropy: auto
  loss_function: l2
  adam_impl: for_loop
  amp_dtype: null
replay_buffer:
  size: 1000000
  scratch_dir: null
demonstrations:
  frames: 5000
  fraction: 0.5
logger:
  backend: wandb
  mode: offline
  project: tr-forest
  group: sac
  exp_name: full_system_v3
  log_dir: logs
  eval_every_frames: 10000
  eval_episodes: 6
  video: true
checkpoint:
  dir: runs/full_system_v3/seed0
  every_frames: 5000
  resume: false
  overwrite: false
  save_replay_buffer: true
  actor_snapshots: true
compile:
  compile: false
  mode: null
curve:
  ma_window: 20
  k: 20
  epsilon: 0.05
  sigma2: 4.0
