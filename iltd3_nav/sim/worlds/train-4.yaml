# Training world 4 (optional, not in the paper's three-world schedule: `iltd3 train --worlds train-1 train-2
# train-3 train-4`): the kinds of structure that make the test world hard, in another layout. A wall splits the
# room, joined by a 0.8 m gap and a 1.2 m doorway; two U-shaped pockets open towards the outer walls, so a goal
# inside one is reached by going round; discs patrol in front of the gap, the doorway and both openings.
name: train-4
bounds: [0.0, 0.0, 10.0, 10.0]
time_limit: 90.0
goal_tolerance: 0.3
sampling: {min_goal_distance: 3.0, clearance: 0.45}
walls:            # thin segments [x1, y1, x2, y2]
  - [0.0, 5.0, 3.0, 5.0]      # dividing wall, west part (0.8 m gap to its east)
  - [3.8, 5.0, 6.6, 5.0]      # dividing wall, middle part (1.2 m doorway to its east)
  - [7.8, 5.0, 10.0, 5.0]     # dividing wall, east part
  - [6.0, 1.0, 8.4, 1.0]      # south-east pocket (open to the east)
  - [6.0, 1.0, 6.0, 3.4]
  - [6.0, 3.4, 8.4, 3.4]
  - [1.6, 6.6, 4.0, 6.6]      # north-west pocket (open to the west)
  - [4.0, 6.6, 4.0, 9.0]
  - [1.6, 9.0, 4.0, 9.0]
boxes:            # [cx, cy, width, height, yaw_deg]
  - [2.0, 2.5, 1.0, 0.8, 15]
  - [4.0, 2.0, 0.6, 1.2, 0]
circles:          # [cx, cy, r]
  - [8.0, 7.5, 0.35]
  - [5.5, 8.0, 0.3]
moving:
  - {radius: 0.25, speed: 0.4, waypoints: [[1.6, 5.9], [9.4, 5.9]], phase: 0.0}
  - {radius: 0.25, speed: 0.35, waypoints: [[0.6, 4.2], [5.6, 4.2]], phase: 0.4}
  - {radius: 0.25, speed: 0.35, waypoints: [[9.2, 0.6], [9.2, 4.4]], phase: 0.2}
  - {radius: 0.2, speed: 0.3, waypoints: [[0.8, 5.6], [0.8, 9.4]], phase: 0.7}
  - {radius: 0.25, speed: 0.3, area: [4.5, 6.5, 9.5, 9.5]}
