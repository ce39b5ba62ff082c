# The controller group (python recipes/train_sac.py controller=<name>): pure_pursuit or naive_waypoint (the
# "without Pure Pursuit" ablation). Each option is this file with another `name`.
name: pure_pursuit    # pure_pursuit | naive_waypoint (the "without Pure Pursuit" ablation)
pure_pursuit:         # tr_forest.modules.PurePursuit (the paper's eqs. 8-13; RPP options by name; obstacle avoidance on)
  lookahead_m: 1.0    # L_d, the lookahead distance (the paper gives none; why 1 m: PurePursuitParams)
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
  arc_best_effort: true  # no arc clear: the one whose footprint stays farthest from the returns, not the commanded one
  arc_margin_m: 0.10    # m added to the footprint on every side: at 0.05 the robot scraped along rocks it saw (Map B replays)
  invalid_behavior: creep_to_goal   # stop | creep | creep_to_goal | rotate_to_goal
  creep_speed_mps: 0.2  # v of the creep behaviours
  goal_heading_gain: 1.0  # omega = gain * goal bearing in the *_to_goal behaviours, 1/s
  recovery_speed_mps: -0.25  # v of a back-off (perception.recovery's stuck_recovery), m/s; the env allows -0.3
naive_waypoint:       # tr_forest.modules.NaiveWaypointController
  speed_mps: 0.8
  heading_gain: 1.5
  waypoint_reach_m: 0.3
  max_linear_speed_mps: 1.2
  max_angular_speed_radps: 2.0
  invalid_behavior: creep_to_goal
  creep_speed_mps: 0.2
  goal_heading_gain: 1.0
