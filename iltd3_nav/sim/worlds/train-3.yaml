# Training world 3: static obstacles plus moving discs (0.3-0.5 m/s): three patrol closed waypoint loops,
# two random-walk inside boxes. Moving discs never pass through static obstacles or each other.
name: train-3
bounds: [0.0, 0.0, 10.0, 10.0]
time_limit: 80.0
goal_tolerance: 0.3
sampling: {min_goal_distance: 3.0, clearance: 0.45}
boxes:
  - [2.0, 2.0, 1.0, 1.0, 0]
  - [8.0, 8.0, 1.0, 1.0, 0]
  - [5.0, 5.0, 1.4, 0.6, 45]
circles:
  - [2.0, 8.0, 0.4]
  - [8.0, 2.0, 0.4]
moving:
  - {radius: 0.25, speed: 0.4, waypoints: [[1.0, 2.9], [9.0, 2.9]], phase: 0.0}
  - {radius: 0.25, speed: 0.3, waypoints: [[5.0, 1.0], [5.0, 3.6], [6.6, 5.0], [5.0, 9.0]], phase: 0.3}
  - {radius: 0.3, speed: 0.5, waypoints: [[3.5, 3.5], [6.5, 3.5], [6.5, 6.5], [3.5, 6.5]], phase: 0.6}
  - {radius: 0.25, speed: 0.35, area: [0.5, 6.0, 4.5, 9.5]}
  - {radius: 0.2, speed: 0.3, area: [5.5, 0.5, 9.5, 4.0]}
