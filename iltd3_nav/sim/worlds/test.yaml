# Test world (unseen in training): 12 m x 12 m. A wall splits it into south and north halves joined by a
# 0.8 m gap (0.2 m each side of the robot) and a 1.2 m doorway; two U-shaped pockets hide goals behind walls
# (their openings face the outer walls, so the robot must go round); eight moving discs (0.3-0.5 m/s) cross
# the main paths, patrol in front of both openings and one pocket entrance, or random-walk.
# The 50 runs below are fixed: every method is evaluated on exactly these (start, goal, t0) triples.
# They were sampled once (goal >= 5 m from start, 14 goals inside the pockets, t0 in [0, 60) s, loop discs >= 1 m from the start) and frozen.
name: test
bounds: [0.0, 0.0, 12.0, 12.0]
time_limit: 90.0
goal_tolerance: 0.3
walls:
  - [0.0, 6.0, 4.6, 6.0]      # dividing wall, west part
  - [5.4, 6.0, 8.4, 6.0]      # dividing wall, middle part (0.8 m gap to its west, 1.2 m doorway to its east)
  - [9.6, 6.0, 12.0, 6.0]     # dividing wall, east part
  - [6.5, 12.0, 6.5, 8.5]     # north spur
  - [7.0, 0.0, 7.0, 3.5]      # south spur
  - [1.2, 1.2, 3.2, 1.2]      # south-west pocket (open to the west)
  - [3.2, 1.2, 3.2, 3.2]
  - [1.2, 3.2, 3.2, 3.2]
  - [8.8, 8.8, 10.8, 8.8]     # north-east pocket (open to the east)
  - [8.8, 8.8, 8.8, 10.8]
  - [8.8, 10.8, 10.8, 10.8]
boxes:
  - [5.5, 3.0, 1.0, 1.0, 20]
  - [9.5, 3.0, 1.2, 0.6, -30]
  - [2.5, 9.0, 1.0, 1.4, 0]
  - [5.2, 10.2, 0.8, 0.8, 0]
circles:
  - [3.6, 4.3, 0.3]
  - [10.5, 4.4, 0.3]
  - [8.0, 7.75, 0.35]
  - [1.2, 7.7, 0.3]
  - [4.8, 7.6, 0.25]
moving:
  - {radius: 0.25, speed: 0.4, waypoints: [[0.6, 5.05], [11.4, 5.05]], phase: 0.0}
  - {radius: 0.25, speed: 0.35, waypoints: [[0.6, 7.0], [11.4, 7.0]], phase: 0.5}
  - {radius: 0.2, speed: 0.3, waypoints: [[9.0, 4.0], [9.0, 8.2]], phase: 0.25}
  - {radius: 0.25, speed: 0.5, waypoints: [[7.6, 1.0], [11.3, 1.0]], phase: 0.0}
  - {radius: 0.25, speed: 0.3, waypoints: [[0.6, 0.6], [4.2, 0.6], [4.2, 3.8], [0.6, 3.8]], phase: 0.0}
  - {radius: 0.25, speed: 0.3, area: [0.3, 8.0, 3.8, 11.7]}
  - {radius: 0.25, speed: 0.4, waypoints: [[7.2, 9.0], [7.2, 11.4], [8.2, 11.4], [8.2, 9.0]], phase: 0.5}
  - {radius: 0.25, speed: 0.4, area: [4.0, 0.3, 6.8, 4.6]}
runs:
  - {start: [6.06, 4.19, 3.12], goal: [1.26, 1.86], t0: 23.6}
  - {start: [0.97, 10.00, 3.00], goal: [9.34, 9.64], t0: 23.1}
  - {start: [11.17, 3.93, 1.08], goal: [2.39, 1.76], t0: 45.6}
  - {start: [10.66, 2.20, -0.61], goal: [10.52, 10.03], t0: 12.1}
  - {start: [3.40, 10.65, 2.89], goal: [2.47, 2.35], t0: 23.8}
  - {start: [3.52, 8.03, 0.93], goal: [9.41, 9.50], t0: 19.8}
  - {start: [3.67, 10.79, 0.78], goal: [1.58, 1.70], t0: 51.3}
  - {start: [3.44, 5.15, 2.37], goal: [10.62, 9.34], t0: 24.1}
  - {start: [5.91, 9.32, 1.72], goal: [1.92, 2.64], t0: 51.7}
  - {start: [10.95, 2.57, 1.23], goal: [9.99, 9.55], t0: 15.8}
  - {start: [11.47, 10.70, -1.31], goal: [1.64, 1.75], t0: 34.4}
  - {start: [1.83, 3.93, 0.25], goal: [9.78, 10.24], t0: 47.7}
  - {start: [9.09, 4.12, 0.93], goal: [1.28, 2.29], t0: 37.3}
  - {start: [9.72, 1.43, -1.09], goal: [10.04, 10.28], t0: 59.5}
  - {start: [8.85, 2.17, -2.60], goal: [3.50, 0.59], t0: 58.9}
  - {start: [6.24, 1.66, -0.77], goal: [4.55, 8.66], t0: 19.4}
  - {start: [1.07, 6.64, -0.41], goal: [7.86, 4.27], t0: 43.1}
  - {start: [11.37, 9.67, 2.26], goal: [9.03, 1.85], t0: 27.7}
  - {start: [6.42, 1.34, -2.49], goal: [7.57, 8.89], t0: 52.6}
  - {start: [11.31, 1.68, 0.36], goal: [4.78, 6.81], t0: 42.5}
  - {start: [8.89, 8.18, -1.02], goal: [2.54, 7.21], t0: 29.0}
  - {start: [6.48, 3.77, 2.35], goal: [0.71, 10.34], t0: 25.4}
  - {start: [9.64, 0.90, 2.55], goal: [5.69, 6.81], t0: 22.6}
  - {start: [5.10, 9.09, 0.46], goal: [7.75, 4.21], t0: 54.3}
  - {start: [5.18, 0.90, -1.50], goal: [1.06, 3.79], t0: 7.6}
  - {start: [6.50, 4.10, -0.22], goal: [5.98, 9.17], t0: 44.6}
  - {start: [6.97, 6.84, -2.42], goal: [0.93, 5.29], t0: 27.7}
  - {start: [3.62, 0.71, 1.47], goal: [3.76, 8.78], t0: 17.1}
  - {start: [6.30, 7.86, 0.51], goal: [11.18, 9.99], t0: 41.9}
  - {start: [2.99, 11.18, 2.91], goal: [7.65, 6.66], t0: 11.6}
  - {start: [8.16, 11.01, 0.59], goal: [9.04, 0.90], t0: 43.9}
  - {start: [1.48, 8.92, 0.62], goal: [4.78, 4.27], t0: 33.0}
  - {start: [3.93, 8.47, 2.78], goal: [8.81, 7.14], t0: 41.7}
  - {start: [5.36, 0.59, -1.73], goal: [11.28, 7.55], t0: 23.0}
  - {start: [11.06, 2.66, -2.66], goal: [1.08, 9.48], t0: 11.6}
  - {start: [10.60, 1.52, -2.76], goal: [10.38, 7.03], t0: 43.7}
  - {start: [5.03, 8.82, -0.99], goal: [0.93, 4.78], t0: 11.5}
  - {start: [10.81, 7.89, 0.77], goal: [4.05, 10.60], t0: 41.9}
  - {start: [3.81, 9.27, -1.96], goal: [4.31, 2.53], t0: 25.2}
  - {start: [1.56, 11.32, -2.87], goal: [8.13, 2.52], t0: 16.2}
  - {start: [1.37, 8.51, -1.37], goal: [7.64, 3.24], t0: 10.0}
  - {start: [10.85, 9.45, 0.08], goal: [2.15, 6.52], t0: 56.4}
  - {start: [3.54, 9.48, -3.08], goal: [7.62, 3.18], t0: 26.7}
  - {start: [6.30, 6.83, -0.60], goal: [6.20, 1.78], t0: 33.7}
  - {start: [10.85, 7.19, -0.63], goal: [1.40, 9.21], t0: 38.7}
  - {start: [0.83, 8.62, 2.57], goal: [7.02, 7.35], t0: 33.9}
  - {start: [3.33, 5.34, -0.33], goal: [7.46, 10.06], t0: 54.9}
  - {start: [3.77, 9.01, 1.56], goal: [8.41, 11.19], t0: 34.7}
  - {start: [7.61, 2.01, 0.95], goal: [11.29, 9.92], t0: 56.3}
  - {start: [10.64, 6.91, -2.07], goal: [0.68, 3.24], t0: 54.3}
