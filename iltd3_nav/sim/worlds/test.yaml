# Test world (unseen in training): 12 m x 12 m. A wall splits it into south and north halves joined by a
# 0.8 m gap (0.2 m each side of the robot) and a 1.2 m doorway; two U-shaped pockets hide goals behind walls
# (their openings face the outer walls, so the robot must go round); eight moving discs (0.3-0.5 m/s) cross
# the main paths, patrol in front of both openings and one pocket entrance, or random-walk.
# The 50 runs below are fixed: every method is evaluated on exactly these (start, goal, t0) triples.
# They were sampled once (goal >= 5 m from start, 14 goals inside the pockets, t0 in [0, 60) s, loop discs
# >= 1 m from the start) and frozen.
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
  - [3.6, 4.5, 0.3]
  - [10.5, 4.4, 0.3]
  - [8.0, 7.5, 0.35]
  - [1.2, 7.5, 0.3]
  - [4.8, 7.4, 0.25]
moving:
  - {radius: 0.25, speed: 0.4, waypoints: [[0.6, 5.35], [11.4, 5.35]], phase: 0.0}
  - {radius: 0.25, speed: 0.35, waypoints: [[0.6, 6.8], [11.4, 6.8]], phase: 0.5}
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
  - {start: [7.94, 2.08, 2.37], goal: [10.62, 9.34], t0: 24.1}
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
  - {start: [9.73, 11.34, 2.67], goal: [0.84, 4.68], t0: 16.6}
  - {start: [4.34, 3.52, -2.01], goal: [11.43, 7.63], t0: 35.0}
  - {start: [5.10, 9.09, 2.43], goal: [0.59, 6.82], t0: 32.1}
  - {start: [8.90, 1.87, -0.53], goal: [5.54, 6.74], t0: 8.7}
  - {start: [2.18, 7.62, -0.63], goal: [11.45, 1.75], t0: 13.7}
  - {start: [4.41, 11.05, 2.57], goal: [0.91, 6.72], t0: 36.8}
  - {start: [11.36, 4.35, 0.05], goal: [6.14, 5.20], t0: 40.4}
  - {start: [0.85, 6.77, -0.94], goal: [10.16, 11.32], t0: 22.4}
  - {start: [0.80, 3.55, 1.41], goal: [11.34, 3.67], t0: 53.4}
  - {start: [1.75, 11.28, 0.90], goal: [3.04, 5.45], t0: 33.3}
  - {start: [11.17, 3.87, 0.67], goal: [1.04, 11.31], t0: 33.0}
  - {start: [10.73, 11.45, -2.89], goal: [8.90, 2.19], t0: 41.3}
  - {start: [11.17, 0.61, -0.52], goal: [5.48, 1.16], t0: 39.9}
  - {start: [0.62, 2.36, 1.72], goal: [9.28, 5.51], t0: 56.9}
  - {start: [0.69, 11.24, -1.96], goal: [6.00, 4.30], t0: 24.6}
  - {start: [3.31, 11.44, 0.15], goal: [6.37, 5.10], t0: 40.3}
  - {start: [0.72, 4.22, 2.94], goal: [9.78, 5.35], t0: 7.5}
  - {start: [1.36, 3.72, 1.40], goal: [6.96, 4.62], t0: 18.7}
  - {start: [0.82, 1.83, -2.61], goal: [7.14, 10.95], t0: 28.6}
  - {start: [1.53, 10.16, -1.96], goal: [4.62, 4.48], t0: 57.3}
  - {start: [4.35, 2.01, -1.72], goal: [1.74, 10.91], t0: 27.2}
  - {start: [3.08, 7.67, 1.51], goal: [9.12, 6.41], t0: 20.5}
  - {start: [1.12, 8.75, 0.55], goal: [4.20, 3.10], t0: 5.9}
  - {start: [10.54, 7.84, -0.29], goal: [4.14, 8.40], t0: 39.1}
  - {start: [5.63, 8.62, -2.17], goal: [0.77, 9.84], t0: 0.4}
  - {start: [0.86, 8.50, -0.26], goal: [8.79, 5.12], t0: 22.1}
  - {start: [3.95, 0.75, 2.66], goal: [4.71, 8.66], t0: 51.3}
  - {start: [7.57, 5.31, -0.52], goal: [2.20, 7.69], t0: 47.3}
  - {start: [10.42, 7.44, -1.24], goal: [2.87, 4.11], t0: 36.4}
  - {start: [10.82, 11.44, 2.80], goal: [4.32, 3.76], t0: 2.1}
  - {start: [5.13, 4.63, 0.91], goal: [2.29, 10.46], t0: 3.9}
