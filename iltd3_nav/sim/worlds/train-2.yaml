# Training world 2: static and cluttered, with corridors. Two inner walls split the room into three bands
# joined by 1.0-1.2 m doorways; boxes and pillars narrow the bands further.
name: train-2
bounds: [0.0, 0.0, 10.0, 10.0]
time_limit: 80.0
goal_tolerance: 0.3
sampling: {min_goal_distance: 3.0, clearance: 0.45}
walls:            # thin segments [x1, y1, x2, y2]
  - [0.0, 3.4, 4.0, 3.4]
  - [5.2, 3.4, 8.8, 3.4]
  - [1.2, 6.6, 6.0, 6.6]
  - [7.2, 6.6, 10.0, 6.6]
  - [5.0, 6.6, 5.0, 8.4]
boxes:
  - [2.0, 1.6, 0.8, 0.8, 0]
  - [6.5, 1.5, 1.4, 0.6, 15]
  - [8.5, 5.0, 0.6, 1.6, 0]
  - [3.0, 5.0, 1.2, 0.6, -30]
  - [2.5, 8.5, 1.0, 0.8, 0]
  - [8.0, 8.6, 0.8, 0.8, 45]
circles:
  - [5.8, 5.0, 0.3]
  - [4.5, 1.0, 0.25]
  - [7.0, 8.0, 0.3]
