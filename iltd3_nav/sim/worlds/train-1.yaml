# Training world 1: static and sparse. A 10 m x 10 m room with a few boxes and pillars.
# Starts and goals are sampled at random free points (>= 3 m apart, >= 0.45 m from obstacles).
name: train-1
bounds: [0.0, 0.0, 10.0, 10.0]
time_limit: 60.0
goal_tolerance: 0.3
sampling: {min_goal_distance: 3.0, clearance: 0.45}
boxes:            # [cx, cy, width, height, yaw_deg]
  - [2.5, 7.0, 1.2, 0.8, 0]
  - [7.0, 2.5, 1.0, 1.0, 30]
  - [6.5, 7.5, 1.6, 0.5, -20]
circles:          # [cx, cy, r]
  - [3.0, 3.0, 0.35]
  - [5.0, 5.2, 0.45]
  - [8.2, 5.0, 0.3]
