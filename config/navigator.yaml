# Parameters of the iltd3_nav navigator (ros2 run iltd3_nav navigator --ros-args --params-file THIS_FILE).
# Every parameter the node declares is here with its default (goal_x/goal_y, NaN = unset, as comments);
# `ros2 run iltd3_nav navigator --help` lists them too.
# Copy this file for your robot and edit the copy; see the README section "Deploying on a real robot".
/**/navigator:  # the node in any namespace (ros2 launch ... namespace:=robot1)
  ros__parameters:
    # Exported policy (`iltd3 export`). Empty: the shipped model, share/iltd3_nav/models/iltd3.pt (else the
    # source tree's models/iltd3.pt).
    # A missing, corrupt or incompatible file stops the node at start with one error line.
    model_path: ""

    # Topics. Relative names resolve in the node's namespace: /scan ... without one, /robot1/scan ... with
    # `ros2 launch iltd3_nav navigator.launch.py namespace:=robot1`. Remapping (--ros-args -r scan:=my_scan) works too.
    scan_topic: scan             # sensor_msgs/LaserScan, subscribed with sensor-data QoS (best effort)
    odom_topic: odom             # nav_msgs/Odometry, best effort (accepts reliable publishers too)
    goal_topic: goal_pose        # geometry_msgs/PoseStamped (RViz "2D Goal Pose"); empty frame_id cancels
    cmd_vel_topic: cmd_vel       # geometry_msgs/Twist, or TwistStamped when cmd_vel_stamped is true
    # Status: /navigator/status (std_msgs/String, JSON {"state", "distance", "detail"}, latched).
    # Cancel: std_msgs/Empty on /navigator/cancel.

    # true: TwistStamped (Jazzy's diff_drive_controller, TurtleBot 3 on Jazzy).
    # false: Twist (Nav2 Jazzy default, teleop_twist_keyboard). Check with `ros2 topic info -v /cmd_vel`.
    cmd_vel_stamped: false
    cmd_vel_frame_id: base_link  # header.frame_id of stamped commands and of ~/sectors (the base frame)

    # Goals are positions in the odometry frame (mapless; no tf2). A goal in another frame is refused
    # with a log line unless trust_goal_frame is true (only when that frame coincides with odom, e.g. a sim).
    odom_frame: odom
    trust_goal_frame: false
    # Start-up goal (m, odometry frame); both must be set. Left out here: the default NaN means
    # "wait for /goal_pose". Example:  goal_x: 2.0   goal_y: 1.0
    # goal_x: .nan
    # goal_y: .nan
    goal_tolerance: 0.3          # m; reached within this distance (the simulator's threshold)

    # Velocity caps (|v| m/s, |w| rad/s), clamped to the limits the model was trained with; 0: the model's.
    max_linear_velocity: 0.0
    max_angular_velocity: 0.0
    # Acceleration limits on the policy's commands (m/s^2, rad/s^2); 0: off. Stops are never smoothed.
    max_linear_acceleration: 0.0
    max_angular_acceleration: 0.0

    # Lidar: yaw of the lidar's x axis in the robot frame (rad; pi for a lidar mounted backwards),
    # its position ahead of the base centre, the point the robot turns about (m; negative: behind it; the
    # emergency stop and the policy's sectors are taken from the base centre), and how the driver encodes
    # missing returns. 0.0: invalid | no_return | too_close. Ranges above range_max: no_return | invalid.
    # (+inf is always "no return", NaN always invalid.)
    lidar_yaw_offset: 0.0
    lidar_x_offset: 0.0
    zero_range_means: invalid
    above_max_range_means: no_return

    # Safety. Scan or odometry older than stale_timeout (s) stops the robot until fresh input returns.
    stale_timeout: 0.5
    # Emergency stop: a valid return the robot would sweep within stop_distance (m of travel of the base
    # centre along the commanded arc (v, w), forwards or backwards), in a band of half width stop_half_width
    # (m) around that arc, stops linear motion that way; turning in place stays allowed.
    # The defaults fit the built-in simulator's robot (radius 0.2 m).
    stop_distance: 0.3
    stop_half_width: 0.2

    # scan: decide on every scan (the runtime samples the history at the model's control period).
    # period: decide on a timer at the model's control period (0.1 s) from the latest scan.
    control_mode: scan
