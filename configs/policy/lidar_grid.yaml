# policy=lidar_grid: LiDAR occupancy grid + A* + regulated pure pursuit from LiDAR, odometry and the goal (the
# stand-in for the paper's reference [54], ForestTrav; drives alone, reads no camera)
defaults:
  - sac
  - _self_

name: lidar_grid
