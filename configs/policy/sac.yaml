# The policy group (python recipes/train_sac.py policy=<name>): sac, and the policies that replace it. Each option
# is this file with another `name`, so every policy's keyword arguments stay visible and overridable.
# sac | rule_based (the "without SAC" ablation: nothing is trained) | oracle (privileged planner: the upper bound)
# | gap_follower (LiDAR + goal direction only) | lidar_grid (LiDAR occupancy grid + A* + regulated pure pursuit,
# the stand-in for reference [54]) | image_steering (camera classifier, Giusti et al. 2016) | pixel_policy (end-to-end
# CNN from pixels, goal and velocity to (v, omega), DAgger from the oracle: the paper's reference [25]); the last
# five drive alone (no controller, no blend)
name: sac
# Rates (tr_forest.modules.ControlLoop, built by tr_forest.training.factories.env_blocks). SAC decides every
# decision_period control ticks (2 = 5 Hz at env.control_hz 10, the paper's SAC rate; 1 = every tick); on the ticks
# in between Pure Pursuit runs on the fresh observation and SAC's decision is held as an offset to its command. One
# collector frame is one decision. A policy with no SAC in the action (rule_based, oracle, gap_follower, lidar_grid,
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
lidar_grid:           # tr_forest.modules.LidarGridPlanner (lidar_angles_rad, lidar_max_range_m and the speed bounds come from the env)
  cell_size_m: 0.1    # m, grid cell side
  grid_size_m: 16.0   # m, side of the square grid around the robot (odometry frame, re-centred as it drives)
  recenter_distance_m: 2.0  # m, the grid shifts back onto the robot when it is this far from the centre
  log_odds_free: -0.4 # added to each cell a beam passes through (once per scan)
  log_odds_occupied: 0.85  # added to the cell of a return
  log_odds_min: -2.0  # clamp of the log-odds, low
  log_odds_max: 3.5   # clamp of the log-odds, high
  occupied_threshold: 0.6  # log-odds above which a cell is occupied
  free_threshold: -0.3     # log-odds below which a cell is known free (unknown in between)
  decay_per_step: 0.995    # log-odds multiplied by this every tick: stale cells fade to unknown
  hit_free_margin_m: 0.15  # m, a beam frees cells up to this short of its return
  max_free_range_m: 8.0    # m, a beam without return frees cells to this range
  robot_half_width_m: 0.28 # m, half the robot's width over the wheels
  inflation_margin_m: 0.08 # m, lethal inflation = half width + this
  proximity_cost: 4.0      # extra cost per metre at the inflation edge, falling off exponentially
  proximity_decay_m: 0.25  # m, e-folding distance of the proximity cost
  proximity_range_m: 1.0   # m, no proximity cost beyond the inflation + this
  unknown_cost: 2.0        # extra cost per metre through unknown cells
  edge_margin_m: 0.3       # m, a goal beyond the grid is projected this far inside its edge
  goal_search_m: 1.5       # m, a lethal goal cell moves to the nearest passable cell within this
  min_progress_m: 0.5      # m, an unreachable goal: path to the reached cell nearest it if this much nearer
  replan_period: 5         # ticks between A* runs (also at once when the path is blocked or left)
  path_check_m: 3.0        # m, path ahead checked every tick for lethal cells
  max_path_deviation_m: 0.5  # m, farther off the path replans
  lookahead_time_s: 1.2    # s, L_d = |v| * this, clamped to [min, max]
  min_lookahead_m: 0.6     # m
  max_lookahead_m: 1.2     # m
  desired_speed_mps: 0.7   # m/s, cruise speed before regulation
  curvature_min_radius_m: 1.0  # m, tighter arcs slow down (Nav2 RPP's regulated_linear_scaling_min_radius)
  regulated_min_speed_mps: 0.2 # m/s, floor of the regulated speed
  proximity_slow_m: 1.0    # m, a return ahead nearer than this slows ...
  proximity_stop_m: 0.35   # m, ... to 0 here
  proximity_sector_rad: 0.35   # rad, half-angle of the sector ahead that regulates the speed
  rotate_to_heading_rad: 0.8   # rad, carrot bearing above which it rotates in place
  rotate_gain: 1.5         # 1/s, omega per rad of bearing while rotating
  rotate_speed_radps: 1.2  # rad/s, cap of the rotation in place
  collision_check_s: 1.0   # s, the commanded arc is swept this long against the grid ...
  collision_check_min_m: 0.4   # m, ... and at least this far
  collision_margin_m: 0.02 # m, swept centre nearer than half width + this to an occupied cell: stop, replan
  no_path_turn_radps: 1.0  # rad/s, turn toward the goal when no path exists
  goal_reached_m: 1.0      # m, the odometry goal this near while the episode goes on (drift) ...
  goal_overshoot_m: 3.0    # m, ... moves the target this far on along the approach (0: stays)
image_steering:       # tr_forest.modules.ImageSteeringPolicy (the action bounds come from the env)
  checkpoint: artifacts/image_steering/model.pt  # recipes/train_image_steering.py writes it (relative to the working directory)
  speed_mps: 0.5      # m/s, constant forward speed (Giusti et al. fly at constant speed)
  omega_gain_radps: 1.0  # rad/s, omega = gain * (p_left - p_right)
pixel_policy:         # tr_forest.modules.PixelPolicy (the action bounds come from the env)
  checkpoint: artifacts/pixel_policy/model.pt  # recipes/train_pixel_policy.py writes it (relative to the working directory)
