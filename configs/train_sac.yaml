# python recipes/train_sac.py [group.key=value ...]
# One group per factory (tr_forest.training.factories). A block marked "keyword arguments" (env, controller.pure_pursuit,
# blend, reward, ...) goes to the class named beside it as **kwargs, unchanged; what a part needs from the env
# (LiDAR angles, the map, the action bounds) the factory adds, and the block's comment says so. Every default
# of the recipe sits in this file. Paper numbers are marked.
#
# The defaults: Map A, ground-truth segmentation, residual actor centred on Pure Pursuit, confidence blend, 5k-frame
# critic warm-up, with the fork rule, Pure Pursuit's LiDAR obstacle avoidance and arc check, and the carry-over's
# trail memory on. A key that differs from its class default says why; tests/test_config_defaults.py keeps the
# others equal to the class defaults (RECIPE_OVERRIDES there lists the differences).
# A ~2-minute end-to-end run on a 2-core CPU (few frames, small networks and buffer, CSV logs): +preset=smoke
# (configs/preset/smoke.yaml).
# The paper's literal formulation (an MLP actor of the observation, static blend) is
#   network.controller_prior=false optim.actor_delay_frames=0 blend.mode=static blend.lambda_static=0.5
# and without this repository's additions to the perception and the controller (each one switch; on by default:
# the fork rule, Pure Pursuit's LiDAR obstacle avoidance, the carry-over's trail memory)
#   perception.fork=null controller.pure_pursuit.use_obstacle_avoidance=false controller.pure_pursuit.use_arc_check=false
#   perception.carry_over.smoothing_gain=0.4
#
# The paper's ablations (Table 2) are overrides of this one file, never copied scripts:
#   full model               (defaults)
#   without SAC              policy.name=rule_based
#   without Mask R-CNN       perception.segmenter=hsv (or maskrcnn: perception.segmenter=maskrcnn)
#   without Pure Pursuit     controller.name=naive_waypoint
#   SAC alone                network.controller_prior=false blend.mode=static blend.lambda_static=1.0
#   Pure Pursuit alone       blend.mode=static blend.lambda_static=0.0
defaults:
  - segmenter: realtime # configs/segmenter/<name>.yaml: the Mask R-CNN preset of perception.maskrcnn.model (its thresholds)
  - _self_

config_version: 5       # of this file's keys (tr_forest.training.config_versions): old runs' configs are migrated
seed: 0                 # torch / numpy seed; the eval env gets seed + 1
threads: 1              # torch intra-op threads (2 shared cores: more threads is ~80x slower when busy); everything runs on the CPU

env:                    # tr_forest.envs.ForestTrailEnv keyword arguments
  map: A                # A narrow winding | B rugged | C forks and dead ends
  map_seeds: null       # null: a fresh map per episode from the training pool; int or list: fixed worlds
  seed_mode: random     # random | cycle (for a list of map_seeds)
  max_episode_s: 60.0   # truncation; = 600 control steps at control_hz
  control_hz: 10.0      # control ticks per second (policy rate)
  camera_period: 1      # render every n-th control tick (2 = 5 Hz camera, the paper's policy rate)
  v_limits_mps: [-0.3, 1.2]  # linear speed command bounds (action_spec), m/s
  omega_limit_rps: 2.0  # angular speed command bound, rad/s
  lidar_beams_deg: [0, -4, -8]  # LiDAR beam elevations, deg (negative down): the 2D plane at 0.22 m misses rocks under it; [0] is the 2D scanner
  lidar_ground_clearance_m: 0.10  # returns under this height over the ground are ground (roots: <= 8 cm; smallest rock: 13 cm); null keeps all
  action_out_of_range: raise  # raise | clip: what the env does with an action outside action_spec
  start_noise: true     # start pose jitter: ±0.1 m lateral, ±0.15 rad heading
  shadow_probability: 0.0  # chance an episode renders with shadows (~ +50 % render time)

eval_env:               # overrides of env for evaluation: held-out worlds (seeds >= 100000), in order
  map_seeds: [100000, 100001, 100002, 100003, 100004]  # the evaluation worlds
  seed_mode: cycle      # cycle: the same worlds in the same order at every evaluation

perception:
  segmenter: gt         # gt (simulator oracle) | hsv (the paper's colour-threshold ablation) | maskrcnn | onnx
  # onnx: an exported Mask R-CNN run with onnxruntime (recipes/export_policy.py); add its block, e.g.
  #   +perception.onnx='{model: runs/export/<time>/segmenter_120x160.onnx}' (+ score_threshold, mask_threshold,
  #   morph_kernel_px, threads as perception.maskrcnn; the file's frame size must be the camera's)
  maskrcnn:             # tr_forest.segmenters.maskrcnn.MaskRCNNSegmenter keyword arguments
    model: artifacts/maskrcnn_realtime_v2/best.pt   # committed (v1, which earlier results ran with: artifacts/maskrcnn_realtime/best.pt); recipes/train_segmenter.py writes runs/segmenter/realtime/best.pt
    # the thresholds are set once, in configs/segmenter/<name>.yaml (segmenter=paper for a paper checkpoint)
    score_threshold: ${segmenter.inference.score_threshold}
    mask_threshold: ${segmenter.inference.mask_threshold}
    morph_kernel_px: ${segmenter.inference.morph_kernel_px}
  hsv: {}              # tr_forest.segmenters.HSVSegmenter keyword arguments (defaults tuned on training seeds)
  centerline:           # tr_forest.transforms.TrailCenterline keyword arguments
    num_points: 20      # K points of the centerline (and of each fork branch)
    max_range_m: 3.5    # how far ahead the centerline reaches, m: beyond ~3.5 m the flat-ground view of B's slopes bends the fit
    half_width_range_m: map  # the trail's known half-width range: [low, high] m, or map (the map family's), or null
    max_abs_curvature: 0.0  # 1/m bound of the curvature the near end is extended back to the robot with (0: straight on)
    near_curvature_window_m: 0.8  # m of the fit whose heading (and curvature) that extension follows
    # (why these four: the centerline lateral error they gave, README "Forks, dead ends and rugged trails")
    reuse_stale: true   # carry the last centerline over frames the camera did not refresh
  # tr_forest.transforms.CenterlineCarryOver keyword arguments: odometry carries the centerline over camera gaps
  # and short losses; null leaves it out (the "no memory" ablation). smoothing_gain 0.1 makes the near part a trail
  # memory (the foot as seen 1-1.5 m ahead, not each frame's extrapolation): a lower centerline lateral error on Map B
  carry_over: {smoothing_gain: 0.1}
  # tr_forest.transforms.ForkChoice keyword arguments, e.g. {switch_margin: 0.3}: branch toward the goal held
  # through forks, turn-back from dead ends; null leaves it out (the extractor's per-frame goal choice). A
  # training run's checkpoint keeps the blocks it was trained with (its config.yaml), whatever this default says
  fork: {}
  features: {}          # tr_forest.transforms.TrailFeatures keyword arguments

reward:                 # tr_forest.transforms.TrailReward keyword arguments (paper weights w1..w5)
  w_trail: 1.0          # w1: on-trail bonus
  w_progress: 0.5       # w2: speed along the trail (v cos heading error)
  w_goal: 5.0           # w3: goal reached
  w_collision: 1.0      # w4: a LiDAR ray below d_min_m (penalty)
  w_deviation: 0.75     # w5: (lateral offset / d_max_m)^2 (penalty)
  source: privileged    # privileged (simulator truth) | perception (from the segmented trail, as the paper)
  d_min_m: 0.45         # LiDAR collision threshold (rays start 0.34 m from the chassis centre)
  d_max_m: 1.0          # maximum allowed deviation
  goal_absorbing_gamma: ${optim.gamma}   # null = paper-literal; see TrailReward: without it SAC learns to dawdle

policy:
  # sac | rule_based (the "without SAC" ablation: nothing is trained) | oracle (privileged planner: the upper bound)
  # | gap_follower (LiDAR + goal direction only) | image_steering (camera classifier, Giusti et al. 2016); the last
  # three drive alone (no controller, no blend)
  name: sac
  oracle: {}            # tr_forest.modules.OraclePlanner keyword arguments (map_spec and omega_limit_rps come from the env)
  rule_based:           # tr_forest.modules.RuleBasedPolicy (lidar_angles_rad comes from the env)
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
  gap_follower:         # tr_forest.modules.GapFollower (lidar_angles_rad and the speed bounds come from the env)
    fov_rad: 1.75       # rad, half-angle of the scan searched for gaps (+-100 deg)
    clearance_m: 1.5    # m, rays beyond this are free; gaps are runs of free rays
    bubble_radius_m: 0.45  # m, safety bubble around the nearest return
    min_gap_width_m: 0.6   # m, narrowest gap (chord at clearance_m) the robot tries
    obstacle_weight_m: 1.0 # m, alpha of the blend of gap centre and goal bearing (Sezer & Gokasan 2012)
    heading_gain: 1.5   # 1/s, omega per rad of heading error
    cruise_speed_mps: 0.6  # m/s, v with nothing ahead
    front_sector_rad: 0.35 # rad, half-angle of the sector that sets the speed
    slow_distance_m: 1.5   # m, start slowing for a return ahead nearer than this
    stop_distance_m: 0.45  # m, v = 0 at this range ahead
    turn_in_place_rad: 1.2 # rad, heading at which v reaches 0
    blocked_turn_radps: 1.0  # rad/s, turn rate when no gap is found
  image_steering:       # tr_forest.modules.ImageSteeringPolicy (the action bounds come from the env)
    checkpoint: artifacts/image_steering/model.pt  # recipes/train_image_steering.py writes it (relative to the working directory)
    speed_mps: 0.5      # m/s, constant forward speed (Giusti et al. fly at constant speed)
    omega_gain_radps: 1.0  # rad/s, omega = gain * (p_left - p_right)

network:                # tr_forest.modules.make_sac_actor / make_qvalue
  hidden: [256, 256, 256]   # paper: 3 fully connected layers of 256 ReLU (actor and both critics)
  scale_lb: 0.1         # lower bound of the actor's TanhNormal scale (keeps exploration alive)
  # true: the actor runs the controller first and centres its TanhNormal on the controller's command
  # (residual policy, zero-initialised last layer: at step 0 the deterministic action is Pure Pursuit's), and
  # the critics also read pp_action. false: the paper's actor, an MLP of the observation alone.
  controller_prior: true

controller:
  name: pure_pursuit    # pure_pursuit | naive_waypoint (the "without Pure Pursuit" ablation)
  pure_pursuit:         # tr_forest.modules.PurePursuit (the paper's eqs. 8-13; RPP options by name; obstacle avoidance on)
    lookahead_m: 1.0    # L_d, the lookahead distance (paper)
    desired_speed_mps: 0.8  # cruise speed on a straight trail
    max_linear_speed_mps: 1.2  # v clip
    max_angular_speed_radps: 2.0  # omega clip
    use_velocity_scaled_lookahead: false  # RPP: L_d = clamp(|v| * lookahead_time_s, min, max)
    lookahead_time_s: 1.25  # s, for the velocity-scaled lookahead
    min_lookahead_m: 0.6  # floor of the scaled L_d
    max_lookahead_m: 1.5  # cap of the scaled L_d
    use_curvature_regulation: false  # RPP: slow down on tight curves
    curvature_min_radius_m: 1.0  # below this turning radius the speed is regulated
    regulated_min_speed_mps: 0.25  # speed floor of the regulation
    use_proximity_regulation: false   # needs lidar_angles_rad from the env
    proximity_slow_m: 1.0  # RPP proximity: start slowing at this LiDAR range ahead
    proximity_stop_m: 0.3  # stop at this range
    proximity_sector_rad: 0.35  # half-angle of the sector ahead that counts
    use_obstacle_avoidance: true  # LiDAR: shift the path sideways around a return on it (rocks, log ends); false: the paper's
    avoid_range_m: 3.0    # m of path (arc) checked for returns: the shift starts ~4 s before, time for Pure Pursuit to move over
    avoid_clearance_m: 0.45  # m, a return nearer the path blocks it (0.28 m half width + 17 cm of tracking error)
    avoid_max_shift_m: 0.7   # m, largest sideways shift tried (Map B trails are 1.4-2.2 m wide)
    avoid_shift_step_m: 0.1  # m, shifts tried: +-step, +-2 step, ...
    avoid_behind_m: 0.5   # m behind the robot's centre a return still counts: the shift holds until the chassis is past
    avoid_best_effort: true  # no clear shift: the widest squeeze, not straight on into a log
    avoid_speed_mps: 0.5  # v cap while the path is blocked: tracks the shifted path closely
    use_arc_check: true   # the command's own arc swept with the robot's footprint against the LiDAR returns
    invalid_behavior: creep_to_goal   # stop | creep | creep_to_goal | rotate_to_goal
    creep_speed_mps: 0.2  # v of the creep behaviours
    goal_heading_gain: 1.0  # omega = gain * goal bearing in the *_to_goal behaviours, 1/s
  naive_waypoint:       # tr_forest.modules.NaiveWaypointController
    speed_mps: 0.8
    heading_gain: 1.5
    waypoint_reach_m: 0.3
    max_linear_speed_mps: 1.2
    max_angular_speed_radps: 2.0
    invalid_behavior: creep_to_goal
    creep_speed_mps: 0.2
    goal_heading_gain: 1.0

blend:                  # tr_forest.modules.ActionBlend (a = lambda * a_SAC + (1 - lambda) * a_PP, eq. 13)
  mode: confidence      # static | confidence | curvature (confidence: lambda_min while the trail is seen clearly)
  lambda_static: 0.5    # the paper gives no value
  lambda_min: 0.2       # confidence / curvature modes: lambda when perception is sure / the trail straight
  lambda_max: 1.0       # ... and when it is not / the trail bends
  curvature_ref_inv_m: 1.0  # curvature mode: curvature (1/m) at which lambda reaches lambda_max
  sac_dim_weights: [1.0, 1.0]  # (v, omega) scale of lambda; [1, 1] = the paper's scalar blend
  # no clipping: a convex blend of in-bounds commands is in bounds; env.action_out_of_range handles the rest

optim:                  # tr_forest.modules.make_sac_loss / make_sac_optimizer and the update loop
  lr: 3.0e-4            # paper (Adam, actor, critics and alpha)
  gamma: 0.99           # paper
  batch_size: 128       # paper
  utd_ratio: 1.0        # gradient updates per collected frame
  actor_delay_frames: 5000  # critic warm-up: until this many frames, only the critics learn (actor, alpha frozen)
  tau: 0.005            # Polyak rate of the target critics
  alpha_init: 1.0       # entropy temperature, tuned automatically (paper)
  target_entropy: auto  # -action_dim
  loss_function: l2     # paper's squared soft Bellman residual
  # Speed of one update on 1 CPU thread (benchmarks/sac_speed.py, table in benchmarks/README.md); both change
  # the float rounding, so they are opt-in and a run with them is not bit-identical to one without:
  adam_impl: for_loop   # for_loop (torch's CPU default) | foreach | fused: fused is one kernel for all parameters
  amp_dtype: null       # null: float32 | bfloat16: the loss forward under torch.autocast (AMX / AVX-512-BF16
                        # matmuls; parameters, gradients and Adam stay float32). Only on CPUs with them: an
                        # AVX2-only CPU emulates bfloat16, 8x slower than float32 (a RuntimeWarning says so)

replay_buffer:          # tr_forest.modules.make_replay_buffer (batch_size: optim.batch_size)
  size: 1000000         # paper
  scratch_dir: null     # a path: memory-mapped storage on disk (sparse files); null: in RAM

demonstrations:         # tr_forest.training.demonstrations: Pure Pursuit's transitions beside the online data (RLPD)
  frames: 0             # env steps of Pure Pursuit alone collected before training; 0: off
  fraction: 0.5         # share of every SAC batch drawn from them (RLPD's symmetric sampling)

collector:
  total_frames: 50000   # env steps of the whole run, a multiple of frames_per_batch (a resumed run continues up to this)
  frames_per_batch: 1000  # env steps per collector batch (between update phases); fixed for the whole run
  # Random warm-up frames bypass the policy chain: the collector's RandomPolicy writes `action` only, so
  # `sac_action` is missing/zero and the buffer would teach SAC the wrong action. Keep 0: the blended policy
  # (SAC's own exploration plus Pure Pursuit) collects from the first frame.
  init_random_frames: 0
  # sync: collect a batch, then update on it (one core busy at a time). async: a MultiAsyncCollector worker process
  # collects the next batch while this process updates (both cores busy); the worker takes the learner's weights at
  # each batch boundary, so every batch is collected with the weights of one update phase earlier. Bit-repeatable
  # with num_workers 1; resume is exact in both modes (tr_forest.training.collection)
  mode: sync
  num_workers: 1        # env worker processes, one env each (sync: >1 is a MultiSyncCollector; async: its workers)
  device: cpu           # device the collector writes batches to
  # local: the collectors above, on this machine | ray: TorchRL's RayCollector over collector.ray.num_collectors
  # Ray workers, each building its own env and perception chain (pip install -e '.[distributed]'; README,
  # "Scaling out with Ray"); the learner stays here and extends its local replay buffer from their batches
  backend: local
  ray:                  # tr_forest.training.distributed.make_ray_collector (used with backend: ray only)
    # null: start a private local cluster for this run (127.0.0.1 only, no dashboard), shut down at the end;
    # a mapping: ray.init keyword arguments, e.g. {address: "ray://head:10001"} to join an existing cluster
    ray_init_config: null
    num_collectors: 2   # Ray workers (actors), one env each
    remote_cpus: 1.0    # CPUs each worker reserves in Ray's scheduler (a reservation, not a core pinning)
    remote_memory_gib: 2.0  # GiB of memory each worker reserves in Ray's scheduler
    local_num_cpus: null  # logical CPUs of the local cluster; null: num_collectors * remote_cpus (rounded up)
    # true: each batch is frames_per_batch split evenly over all workers (it must divide), workers wait for the
    # learner: reproducible, and a resumed run continues exactly. false: each batch is one worker's
    # frames_per_batch, the other workers keep collecting during the update (not bit-reproducible)
    sync: false

logger:
  backend: wandb        # wandb | csv | "" (none)
  mode: offline         # wandb mode; sync later with `wandb sync logs/wandb/offline-run-*`
  project: tr-forest    # wandb project
  group: sac            # wandb group; a resumed run logs to the same wandb run (its id: ${checkpoint.dir}/wandb_run_id)
  exp_name: sac_map${env.map}_${controller.name}_${policy.name}_${blend.mode}  # run name (wandb, CSV folder, checkpoint folder)
  log_dir: logs         # wandb / CSV files go here
  eval_every_frames: 10000  # evaluate (eval_env worlds, deterministic) every this many frames
  eval_episodes: 5      # episodes per evaluation
  # true: the first episode of every evaluation as an overlay video (camera + predicted mask, centerline, fork
  # branches, Pure Pursuit lookahead, lambda and (v, omega) of SAC / PP / blend, top-down inset with the path),
  # written to ${checkpoint.dir}/eval_<frames>.mp4 and logged as eval/video
  video: true

checkpoint:
  dir: runs/sac/${logger.exp_name}/${now:%Y-%m-%d_%H-%M-%S}   # a new directory per run
  # also where the training envs are reseeded and reset (so a resumed run continues exactly): shorter than an
  # episode (env.max_episode_s * env.control_hz steps per env) cuts every long episode, and a warning says so
  every_frames: 10000
  # true: continue from ${checkpoint.dir}/last.pt (pass checkpoint.dir=<that run's directory>) with that run's own
  # config.yaml; the command line may change only collector.total_frames, logger.*, checkpoint.every_frames,
  # checkpoint.actor_snapshots and threads (anything else that differs is refused). Ctrl-C during a run stops it
  # at the end of the batch with a checkpoint and prints this command
  resume: false
  overwrite: false      # true: delete a non-empty checkpoint.dir's files first; false: refuse it (never overwrite)
  # The replay buffer goes into last.pt so that resume continues exactly (RNG states, counters, optimisers and
  # models always do): its filled part only, 1.2 kB per stored transition with the default keys (measured: 0.73 MB
  # after 600 frames, ~1.2 GB once 1M are stored; saving the whole preallocated storage wrote 1.2 GB at any fill);
  # false keeps last.pt small, and a resumed run then starts with an empty buffer (it warns and records so in
  # history.json).
  save_replay_buffer: true
  actor_snapshots: false  # true: also save actor_<frames>.pt at every evaluation (for 30-episode re-evaluation)

compile:
  # true: torch.compile the whole update (loss, backward, Adam, target update) with TorchRL's
  # compile_with_warmup, as TorchRL's sota SAC; ~1 min to compile, then ~1.15x faster on 1 CPU thread
  # (benchmarks/sac_speed.py). Same maths; the fused kernels round differently from eager.
  compile: false
  mode: null            # torch.compile mode (null: its default; the cudagraph modes do nothing on a CPU)

curve:                  # tr_forest.training.curves.plot_training_curve keyword arguments: training_curve.png and t_c
  ma_window: 20         # episodes in the moving average of the episode reward
  k: 20                 # t_c: first episode whose last k + 1 moving averages have a mean step below epsilon
  epsilon: 0.05         # ... (reward per episode)
  sigma2: 4.0           # ... and a variance below sigma2 (reward^2); the paper's K, epsilon, sigma^2

hydra:
  help:                 # what --help prints above and below the resolved config
    header: |-
      recipes/train_sac.py: train SAC with Pure Pursuit blended after the actor, on a forest map.
      Override any key below as group.key=value. Every key is commented (meaning, unit, choices) in
      configs/train_sac.yaml; the keys of a sub-block are keyword arguments of the class named beside it.
    footer: |-
      Examples:
        python recipes/train_sac.py env.map=C perception.segmenter=hsv collector.total_frames=100000
        python recipes/train_sac.py checkpoint.resume=true checkpoint.dir=runs/sac/<exp_name>/<time>   # continue that run
        python recipes/train_sac.py +preset=smoke checkpoint.dir=runs/smoke   # ~2-minute end-to-end check
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/train_sac/${logger.exp_name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:     # the same for --multirun
    dir: runs/hydra/train_sac/multirun/${now:%Y-%m-%d_%H-%M-%S}
