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
#   without SAC              policy=rule_based (config group configs/policy/; policy.name=rule_based works too)
#   without Mask R-CNN       perception.segmenter=hsv (or maskrcnn: perception.segmenter=maskrcnn)
#   without Pure Pursuit     controller=naive_waypoint
#   SAC alone                network.controller_prior=false blend.mode=static blend.lambda_static=1.0
#                            policy.decision_hold=action (SAC's action held between its 5 Hz decisions)
#   Pure Pursuit alone       blend.mode=static blend.lambda_static=0.0
defaults:
  - segmenter: realtime # configs/segmenter/<name>.yaml: the Mask R-CNN preset of perception.maskrcnn.model (its thresholds)
  - policy: sac         # configs/policy/<name>.yaml: sac | rule_based | oracle | gap_follower | lidar_grid | image_steering | pixel_policy
  - controller: pure_pursuit  # configs/controller/<name>.yaml: pure_pursuit | naive_waypoint
  - collector: sync     # configs/collector/<name>.yaml: sync | async
  - _self_

config_version: 9       # of this file's keys (tr_forest.training.config_versions): old runs' configs are migrated
seed: 0                 # torch / numpy seed; the eval env gets seed + 1
threads: 1              # torch intra-op threads (2 shared cores: more threads is ~80x slower when busy); everything runs on the CPU

env:                    # tr_forest.envs.ForestTrailEnv keyword arguments
  map: A                # A narrow winding | B rugged | C forks and dead ends
  map_seeds: null       # null: a fresh map per episode from the training pool; int or list: fixed worlds
  map_weights: null     # with several maps (map: ABC): each one's relative chance per episode, e.g. [1, 2, 1] (B half the
                        # time, a curriculum toward the hardest map); null: uniform; ignored by seed_mode cycle
  seed_mode: random     # random | cycle (for a list of map_seeds)
  max_episode_s: 60.0   # truncation; = 600 control steps at control_hz
  control_hz: 10.0      # control ticks per second (Pure Pursuit's rate; SAC decides every policy.decision_period ticks)
  camera_period: 1      # render every n-th control tick; with SAC, policy.camera_at_decisions sets it to policy.decision_period
  v_limits_mps: [-0.3, 1.2]  # linear speed command bounds (action_spec), m/s
  omega_limit_rps: 2.0  # angular speed command bound, rad/s
  lidar_beams_deg: [0, -4, -8, -15]  # LiDAR beam elevations, deg (negative down): the 2D plane at 0.22 m misses rocks under it; -15 deg reads a rock beside the robot at its widest (tests/test_lidar_beams.py); [0] is the 2D scanner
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
  # tr_forest.transforms.StuckRecovery keyword arguments: the LiDAR scan against the wheel odometry; wheels that
  # slip on the spot (a robot hung on a Map B root) start a back-off that Pure Pursuit drives
  # (controller.pure_pursuit.recovery_speed_mps); null leaves it out
  recovery: {}
  features: {}          # tr_forest.transforms.TrailFeatures keyword arguments

reward:                 # tr_forest.transforms.TrailReward keyword arguments: the paper names w1..w5 but gives no values; these are ours
  w_trail: 1.0          # w1: on-trail bonus
  w_progress: 0.5       # w2: speed along the trail (v cos heading error)
  w_goal: 5.0           # w3: goal reached
  w_collision: 1.0      # w4: a LiDAR ray below d_min_m (penalty)
  w_deviation: 0.75     # w5: (lateral offset / d_max_m)^2 (penalty)
  source: privileged    # privileged (simulator truth) | perception (from the segmented trail, as the paper)
  d_min_m: 0.45         # LiDAR collision threshold (rays start 0.34 m from the chassis centre)
  d_max_m: 1.0          # maximum allowed deviation
  goal_absorbing_gamma: ${optim.gamma}   # null = paper-literal; see TrailReward: without it SAC learns to dawdle

network:                # tr_forest.modules.make_sac_actor / make_qvalue
  hidden: [256, 256, 256]   # paper: 3 fully connected layers of 256 ReLU (actor and both critics)
  scale_lb: 0.1         # lower bound of the actor's TanhNormal scale (keeps exploration alive)
  # true: the actor runs the controller first and centres its TanhNormal on the controller's command
  # (residual policy, zero-initialised last layer: at step 0 the deterministic action is Pure Pursuit's), and
  # the critics also read pp_action. false: the paper's actor, an MLP of the observation alone.
  controller_prior: true
  # the recurrent actor (the stand-in for the paper's reference [46], memory-augmented deep RL): an LSTM of
  # hidden_size cells over the observation (TorchRL's LSTMModule) before the actor's MLP, its state carried across
  # steps by the env (TensorDictPrimer) and zeroed at each episode's start; trained one step from the state stored
  # with each transition (modules.make_recurrent_memory says why). 0 or null: no memory (the paper's actor). The
  # critics read the observation as always. recipes/export_policy.py refuses a recurrent actor
  recurrent:
    hidden_size: 0      # LSTM cells; e.g. 64
  # true: a LayerNorm after each hidden Linear of both critics (Linear -> LayerNorm -> ReLU), RLPD's critics (Ball et
  # al. 2023) that stay stable at a high optim.utd_ratio; the actor is unchanged. false (default): the paper's plain
  # critics, and every run so far (a run with it is a different network, not bit-identical)
  critic_layer_norm: false

blend:                  # tr_forest.modules.ActionBlend (a = lambda * a_SAC + (1 - lambda) * a_PP, eq. 13)
  mode: confidence      # static | confidence | curvature (confidence: lambda_min while the trail is seen clearly)
  lambda_static: 0.5    # the paper gives no value
  lambda_min: 0.2       # confidence / curvature modes: lambda when perception is sure / the trail straight
  lambda_max: 1.0       # ... and when it is not / the trail bends
  curvature_ref_inv_m: 1.0  # curvature mode: curvature (1/m) at which lambda reaches lambda_max
  sac_dim_weights: [1.0, 1.0]  # (v, omega) scale of lambda; [1, 1] = the paper's scalar blend
  # true: the blended command passes Pure Pursuit's own arc check and stuck back-off (tr_forest.modules.ActionShield)
  # before it drives; without it SAC's share of the blend bypasses them (the full system at 70k decisions, held-out
  # Map A: 26/30 and 0.27 collisions/ep without, 29/30 and 0 with). false: the paper's plain blend. Runs from before
  # config_version 9 drove without it; a controller without checks (naive_waypoint) leaves the blend as it is
  shield: true
  # no clipping: a convex blend of in-bounds commands is in bounds; env.action_out_of_range handles the rest

optim:                  # tr_forest.modules.make_sac_loss / make_sac_optimizer and the update loop
  lr: 3.0e-4            # paper (Adam, actor, critics and alpha)
  gamma: 0.99           # paper
  batch_size: 128       # paper
  utd_ratio: 1.0        # gradient updates per collected frame
  # decisions per stored transition (tr_forest.training.n_step): n > 1 stores the discounted sum of n rewards and
  # bootstraps from the state n decisions later with gamma^n (fewer where the episode ends), online data and
  # demonstrations alike; faster credit assignment, but biased when the actions in the window are off-policy.
  # 1 (default): one-step TD, the paper's SAC and every run so far
  n_step: 1
  actor_delay_frames: 5000  # critic warm-up: until this many frames, only the critics learn (actor, alpha frozen)
  bc_weight: 0.0        # TD3+BC's term toward Pure Pursuit: bc_weight * |loss_actor| * |tanh(loc) - u_pp|^2 on the
                        # actor (modules.sac_update); 0 = plain SAC (the paper); 0.4 = TD3+BC's alpha 2.5; needs
                        # network.controller_prior=true
  tau: 0.005            # Polyak rate of the target critics
  alpha_init: 1.0       # initial entropy temperature (ours; the paper tunes it automatically and gives no start)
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
  # episode (env.max_episode_s * env.control_hz / policy.decision_period frames per env) cuts every long
  # episode, and a warning says so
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
  paper_convergence_frames: 120000  # steps; the paper's reward plateau ("after approximately 120,000 steps"), a dotted line; null: none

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
