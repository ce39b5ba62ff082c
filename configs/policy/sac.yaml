# The policy group (python recipes/train_sac.py policy=<name>): sac, and the policies that replace it. Each option
# is this file with another `name`, so every policy's keyword arguments stay visible and overridable.
# sac | rule_based (the "without SAC" ablation: nothing is trained) | oracle (privileged planner: the upper bound)
# | gap_follower (LiDAR + goal direction only) | image_steering (camera classifier, Giusti et al. 2016)
# | pixel_policy (end-to-end CNN from pixels, goal and velocity to (v, omega), DAgger from the oracle: the paper's
# reference [25]); the last four drive alone (no controller, no blend)
name: sac
# Rates (tr_forest.modules.ControlLoop, built by tr_forest.training.factories.env_blocks). SAC decides every
# decision_period control ticks (2 = 5 Hz at env.control_hz 10, the paper's SAC rate; 1 = every tick); on the ticks
# in between Pure Pursuit runs on the fresh observation and SAC's decision is held as an offset to its command. One
# collector frame is one decision. A policy with no SAC in the action (rule_based, oracle, gap_follower,
# image_steering, pixel_policy, a static blend at lambda 0) always runs at 1. A checkpoint evaluates at its run's rate (these keys
# come from its config.yaml); runs from before config_version 8 trained at 1
decision_period: 2
# what the ticks after the first keep of a decision: residual (Pure Pursuit's fresh command + SAC's offset from
# Pure Pursuit at the decision) | action (the decision's action itself, TorchRL's frame skip: e.g. for SAC
# strictly alone, where the residual would still pass on Pure Pursuit's change over the decision)
decision_hold: residual
# true: env.camera_period becomes decision_period (the camera renders and the segmenter runs only on the ticks whose
# observation a decision reads; in between the carry-over moves the last centerline by odometry, LiDAR is fresh)
camera_at_decisions: true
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
pixel_policy:         # tr_forest.modules.PixelPolicy (the action bounds come from the env)
  checkpoint: artifacts/pixel_policy/model.pt  # recipes/train_pixel_policy.py writes it (relative to the working directory)
