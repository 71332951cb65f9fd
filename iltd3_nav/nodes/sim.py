"""``ros2 run iltd3_nav sim``: the built-in simulator as a robot on ROS 2 (one robot, one ``VecNavEnv``).

The navigator, the recorder and the demo drive it exactly as they would drive a real robot: it publishes what a
lidar driver and a base controller publish, and obeys /cmd_vel like a diff-drive controller (with a command
timeout). It is also the clock: each control step advances simulated time by ``1 / scan_rate`` s and publishes
/clock, so nodes with ``use_sim_time:=true`` follow it at any ``speed_up``.

Topics (remap with ``--ros-args -r /scan:=/my_scan``; a namespace, ``-r __ns:=/robot1``, moves all but /clock
under it, /robot1/scan ... /robot1/sim/reset, as it moves a navigator's; /clock is one per ROS graph):
  out  /scan         sensor_msgs/LaserScan        sensor-data QoS (best effort), frame ``laser_frame``
  out  /odom         nav_msgs/Odometry            reliable; pose in ``odom_frame``, twist in ``base_frame``
  out  /clock        rosgraph_msgs/Clock          simulated time
  out  /goal_pose    geometry_msgs/PoseStamped    the episode's goal in ``odom_frame`` (``publish_goal``): at
                                                  each episode start and to each subscriber that joins later
  out  /sim/episode  std_msgs/String              JSON at each episode start: episode, run, start, goal; latched
  out  /sim/outcome  std_msgs/String              JSON at each episode end: outcome (reached | collision |
                                                  timeout), time_s, path_length_m, min_clearance_m (gap
                                                  between robot disc and nearest obstacle), return, ...
  out  /sim/obstacles visualization_msgs/MarkerArray  moving obstacles as cylinders (RViz; the demo's plot)
  in   /cmd_vel      geometry_msgs/Twist, or TwistStamped with ``cmd_vel_stamped``
  in   /sim/reset    std_msgs/String              JSON: {"run": k} | {"start": [x, y, yaw], "goal": [x, y]}
                                                  (+ "t0": obstacle time offset, s) | {} (the next fixed run,
                                                  or a random one in worlds without)

Frames: the odometry frame is the world frame (odometry starts at the true start pose and drifts only with
``odom_drift``), so goals from the world files are valid odometry-frame goals for a mapless navigator.
"""

from __future__ import annotations

import json
import math
import sys
import time
from array import array

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Quaternion, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from iltd3_nav.nodes.common import (
    ConfiguredNode,
    Param,
    StartupError,
    check_cli,
    read_parameters,
    run_node,
    time_msg,
)
from iltd3_nav.sim.env import DROPOUT_CODES, Randomization, VecNavEnv
from iltd3_nav.sim.robot import RobotConfig
from iltd3_nav.sim.world import Run, WorldError, load_world

NODE_NAME = "sim"
ON_DONE = ("hold", "next")
GOAL_RESEND_DELAY = 1.0  # s of wall time; see on_goal_matched


PARAMETERS = (
    Param("world", "test", "world name (train-1 ... train-4, test) or path of a world YAML file"),
    Param("run", 0, "first episode: index into the world's fixed runs; -1 (or a world without runs): random"),
    Param("start", None, "first episode's start [x, y, yaw] (m, rad); with 'goal' it overrides 'run'"),
    Param("goal", None, "first episode's goal [x, y] (m); with 'start' it overrides 'run'"),
    Param("on_done", "hold", "after an episode ends: hold (robot stops, wait for /sim/reset) | next (next run)"),
    Param("time_limit", 0.0, "s of simulated time before an episode times out; 0: the world's time_limit"),
    Param("beams", 1800, "lidar beams over 360 deg (the paper's lidar: 1800)"),
    Param("scan_rate", 10.0, "Hz of simulated time: control steps, scans and odometry per simulated second"),
    Param("speed_up", 1.0, "simulated seconds per wall-clock second (1: real time)"),
    Param("seed", 0, "random seed (random starts/goals, random-walking obstacles, lidar noise)"),
    Param("lidar_noise", 0.0, "std (m) of Gaussian range noise"),
    Param("lidar_dropout", 0.0, "fraction of beams dropped per scan (0..1)"),
    Param("dropout_value", "inf", "how dropped beams read, like real drivers: inf | zero | nan"),
    Param("odom_drift", 0.0, "std of a per-episode multiplicative error on odometry's v and w"),
    Param("cmd_vel_stamped", False, "subscribe geometry_msgs/TwistStamped instead of Twist"),
    Param("cmd_vel_timeout", 0.5, "s of simulated time without /cmd_vel after which the robot stops; 0: never"),
    Param("publish_goal", True, "publish each episode's goal on /goal_pose for a navigator (at the episode's start "
          "and to subscribers that join later)"),
    Param("odom_frame", "odom", "frame of odometry poses and published goals"),
    Param("base_frame", "base_link", "child frame of odometry"),
    Param("laser_frame", "laser", "frame of the scans (the lidar sits at the robot's centre)"),
)
CHOICES = {"on_done": ON_DONE, "dropout_value": tuple(DROPOUT_CODES)}


def quaternion(yaw: float) -> Quaternion:
    return Quaternion(z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def parse_request(request: object) -> Run | int | None:
    """What a reset asks for: an explicit Run (``{"start": [x, y, yaw], "goal": [x, y]}``, optional ``"t0"``: the
    moving obstacles' time offset in s), a fixed-run index (``{"run": k}``, k < 0: random) or None (``{}``: the
    world's next episode). Raises ValueError for the log."""
    if not isinstance(request, dict):
        raise ValueError(f"expected a JSON object, got {request!r}")
    unknown = set(request) - {"run", "start", "goal", "t0"}
    if unknown:
        raise ValueError(f"unknown keys {sorted(unknown)}: use run, or start and goal (and t0)")
    if "start" in request or "goal" in request:
        start, goal = request.get("start"), request.get("goal")
        try:
            start_xyz, goal_xy = tuple(float(v) for v in start), tuple(float(v) for v in goal)
        except (TypeError, ValueError):
            raise ValueError(f"start must be [x, y, yaw] and goal [x, y], got {start!r}, {goal!r}") from None
        if len(start_xyz) != 3 or len(goal_xy) != 2 or not all(map(math.isfinite, start_xyz + goal_xy)):
            raise ValueError(f"start must be 3 and goal 2 finite numbers, got {start!r}, {goal!r}")
        t0 = request.get("t0", 0.0)
        if isinstance(t0, bool) or not isinstance(t0, int | float) or not math.isfinite(t0) or t0 < 0:
            raise ValueError(f"t0 must be a finite number of seconds >= 0, got {t0!r}")
        return Run(start_xyz, goal_xy, float(t0))
    if "run" in request:
        index = request["run"]
        if isinstance(index, bool) or not isinstance(index, int):
            raise ValueError(f"run must be an integer, got {index!r}")
        return index
    return None


class SimNode(ConfiguredNode):
    """Steps one simulated robot on a wall-clock timer and speaks its sensors and outcomes over ROS."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__(NODE_NAME, **node_kwargs)

    # --- set-up -------------------------------------------------------------------------------------
    def _setup(self) -> None:
        get = read_parameters(self, PARAMETERS, CHOICES, prepare=self._prepare).__getitem__
        for name in ("scan_rate", "speed_up"):
            if not (math.isfinite(get(name)) and get(name) > 0.0):
                raise StartupError(f"cannot start: parameter {name} must be > 0, got {get(name)}")
        if not get("time_limit") >= 0.0:
            raise StartupError(f"cannot start: time_limit must be >= 0, got {get('time_limit')}")
        if not 0.0 <= get("lidar_dropout") <= 1.0:
            raise StartupError(f"cannot start: lidar_dropout must be in [0, 1], got {get('lidar_dropout')}")
        try:
            self.world = load_world(get("world"))
            self.env = VecNavEnv(
                self.world, 1, beams=get("beams"), seed=get("seed"), autoreset=False,
                time_limit=get("time_limit") or None, robot=RobotConfig(dt=1.0 / get("scan_rate")),
                randomization=Randomization(noise_std=get("lidar_noise"), dropout=get("lidar_dropout"),
                                            dropout_values=(get("dropout_value"),), odom_drift=get("odom_drift")))
            self.rng = np.random.default_rng(get("seed"))
            self.run_index: int | None = None
            first = self.resolve(parse_request(self._first_request(get("run"), get("start"), get("goal"))))
        except (WorldError, ValueError) as error:
            raise StartupError(f"cannot start: {error}") from None
        self.on_done, self.publish_goal = get("on_done"), get("publish_goal")
        self.frames = (get("odom_frame"), get("base_frame"), get("laser_frame"))
        self.cmd_timeout = get("cmd_vel_timeout")
        self.sim_ns = 0  # simulated time in integer nanoseconds: stamps never drift by float accumulation
        self.step_ns = round(self.env.dt * 1e9)
        self.episode = -1
        self.command = (0.0, 0.0)
        self.command_time = -math.inf
        self.goal_sends: list[float] = []  # steady-clock times at which the goal is (re)sent; see tick

        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.scan_pub = self.create_publisher(LaserScan, "scan", qos_profile_sensor_data)
        self.odom_pub = self.create_publisher(Odometry, "odom", 10)
        self.clock_pub = self.create_publisher(ClockMsg, "/clock", 10)
        # A navigator that subscribes mid-episode (volatile, like most) gets the goal once it matches.
        self.goal_pub = self.create_publisher(PoseStamped, "goal_pose", latched,
                                              event_callbacks=PublisherEventCallbacks(matched=self.on_goal_matched))
        self.episode_pub = self.create_publisher(String, "~/episode", latched)
        self.outcome_pub = self.create_publisher(String, "~/outcome", QoSProfile(depth=10))
        self.obstacles_pub = self.create_publisher(MarkerArray, "~/obstacles", 10)
        stamped = get("cmd_vel_stamped")
        cmd_sub = self.create_subscription(TwistStamped if stamped else Twist, "cmd_vel",
                                           self.on_stamped_cmd if stamped else self.on_cmd, 10)
        reset_sub = self.create_subscription(String, "~/reset", self.on_reset, 10)
        self.scan_msg = self._scan_template()
        self.obstacle_msg = self._obstacle_template()
        self.start_episode(*first)
        # Wall-clock (steady) timer: this node is the clock, it must never wait on /clock itself.
        period = self.env.dt / get("speed_up")
        self.create_timer(period, self.tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"world {self.world.name!r} ({self.world.source}), {get('beams')} beams at {get('scan_rate'):g} Hz "
            f"simulated, speed-up {get('speed_up'):g}; {self.scan_pub.topic_name} + {self.odom_pub.topic_name} out, "
            f"commands on {cmd_sub.topic_name} ({'TwistStamped' if stamped else 'Twist'}), "
            f"episodes on {reset_sub.topic_name}")

    @staticmethod
    def _prepare(p: Param, value: object) -> object:
        """Node-specific reading before the common type check: dropout codes, and start/goal lists."""
        if p.name == "dropout_value" and isinstance(value, float):  # ROS reads -p dropout_value:=nan as a float
            value = next((code for code, number in DROPOUT_CODES.items()
                          if number == value or (math.isnan(number) and math.isnan(value))), str(value))
        if p.default is None:  # start / goal: a list of numbers or unset
            if value is None or (isinstance(value, list | tuple) and all(
                    isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
                return None if value is None else [float(v) for v in value]
            raise StartupError(f"cannot start: parameter {p.name}={value!r} must be a list of numbers")
        return value

    @staticmethod
    def _first_request(run: int, start: list[float] | None, goal: list[float] | None) -> dict:
        if (start is None) != (goal is None):
            raise StartupError("cannot start: set both 'start' [x, y, yaw] and 'goal' [x, y], or neither")
        return {"run": run} if start is None else {"start": start, "goal": goal}

    def _scan_template(self) -> LaserScan:
        beams = int(self.env.beams[0])
        msg = LaserScan()
        msg.header.frame_id = self.frames[2]
        msg.angle_min = float(self.env.angle_min)
        msg.angle_increment = float(self.env.angle_increment)
        msg.angle_max = float(self.env.angle_min + (beams - 1) * self.env.angle_increment)
        msg.scan_time = float(self.env.dt)
        msg.range_min, msg.range_max = float(self.env.range_min), float(self.env.range_max)
        return msg

    @property
    def sim_time(self) -> float:
        """Simulated seconds; equal to the seconds of the stamps published at this instant."""
        return self.sim_ns * 1e-9

    # --- episodes -----------------------------------------------------------------------------------
    def resolve(self, request: Run | int | None) -> tuple[Run, int | None]:
        """The episode a request means, and its fixed-run index (None for explicit or random episodes)."""
        runs = self.world.runs
        if request is None and runs:
            request = 0 if self.run_index is None else (self.run_index + 1) % len(runs)
        if isinstance(request, Run):
            return request, None
        if request is None or request < 0 or not runs:
            return self.world.sample_episode(self.rng), None
        if request >= len(runs):
            raise ValueError(f"world {self.world.name!r} has {len(runs)} runs (0..{len(runs) - 1}), no run {request}")
        return runs[request], request

    def start_episode(self, run: Run, index: int | None) -> None:
        """Teleport robot and obstacles to a new episode's start and announce it (goal, /sim/episode)."""
        self.env.reset_envs([0], [run])
        self.episode += 1
        self.run_index = index
        self.current = run
        self.done = False
        # a teleported robot starts at rest, waiting for a fresh command (cmd_vel_timeout 0 holds commands forever)
        self.command, self.command_time = (0.0, 0.0), -math.inf
        self.min_clearance = float(self.env.clearance()[0])
        # The goal goes out at the next tick, after the odometry of the new start: a navigator that got the
        # goal first could judge it against the previous episode's last pose (e.g. "reached" at once).
        self.goal_sends = [-math.inf]
        self.publish_json(self.episode_pub, {"episode": self.episode, "run": index, "start": list(run.start),
                                             "goal": list(run.goal), "stamp": self.sim_time})
        where = "" if index is None else f" (run {index})"
        self.get_logger().info(f"episode {self.episode}{where}: start {run.start}, goal {run.goal}")

    def send_goal(self) -> None:
        if not self.publish_goal:
            return
        goal = PoseStamped()
        goal.header.stamp, goal.header.frame_id = time_msg(self.sim_ns), self.frames[0]
        goal.pose.position.x, goal.pose.position.y = (float(v) for v in self.current.goal)
        goal.pose.orientation.w = 1.0
        self.goal_pub.publish(goal)

    def on_goal_matched(self, status) -> None:
        """A subscriber joined mid-episode: send it the goal now, and once more a moment later, because the
        writer can match before the (volatile) reader has matched it and would then drop the first copy."""
        if status.current_count_change > 0 and not self.done:
            self.send_goal()
            self.goal_sends.append(time.monotonic() + GOAL_RESEND_DELAY)

    def finish_episode(self) -> None:
        """Report the outcome once; then hold (robot stopped, world alive) or go on to the next episode."""
        env = self.env
        report = {"episode": self.episode, "run": self.run_index, "outcome": str(env.outcome[0]),
                  "time_s": float(env.elapsed[0]), "path_length_m": float(env.path_length[0]),
                  "min_clearance_m": self.min_clearance, "return": float(env.episode_return[0]),
                  "start": list(self.current.start),
                  "goal": list(self.current.goal), "final_pose": [float(v) for v in env.pose[0]],
                  "stamp": self.sim_time}
        self.publish_json(self.outcome_pub, report)
        self.get_logger().info(f"episode {self.episode}: {report['outcome']} after {report['time_s']:.1f} s, "
                               f"path {report['path_length_m']:.2f} m, min clearance {self.min_clearance:.2f} m")
        self.done = True
        if self.on_done == "next":
            self.start_episode(*self.resolve(None))

    def on_reset(self, msg: String) -> None:
        try:
            request = parse_request(json.loads(msg.data) if msg.data.strip() else {})
            episode = self.resolve(request)
        except ValueError as error:  # json.JSONDecodeError is a ValueError
            self.get_logger().error(f"/sim/reset ignored: {error}")
            return
        self.start_episode(*episode)

    # --- commands -----------------------------------------------------------------------------------
    def on_cmd(self, msg: Twist) -> None:
        v, w = msg.linear.x, msg.angular.z
        # A non-finite command is what a broken controller sends; a real base would fault: we stop.
        self.command = (v, w) if math.isfinite(v) and math.isfinite(w) else (0.0, 0.0)
        self.command_time = self.sim_time

    def on_stamped_cmd(self, msg: TwistStamped) -> None:
        self.on_cmd(msg.twist)

    def command_in_effect(self) -> tuple[float, float]:
        """The last command, or zero once it is older than ``cmd_vel_timeout`` (a base controller's watchdog)."""
        if self.cmd_timeout > 0.0 and self.sim_time - self.command_time > self.cmd_timeout + 1e-9:
            return 0.0, 0.0
        return self.command

    # --- stepping -----------------------------------------------------------------------------------
    def tick(self) -> None:
        """One control step: apply the command, advance the world, publish clock, odometry, scan, obstacles,
        then the goal if one is due."""
        v, w = self.command_in_effect()
        self.env.step_velocities(v, w)  # a finished episode holds the robot still; obstacles keep moving
        self.sim_ns += self.step_ns
        if not self.done:
            self.min_clearance = min(self.min_clearance, float(self.env.step_clearance()[0]))
        now = time_msg(self.sim_ns)
        self.clock_pub.publish(ClockMsg(clock=now))
        self.publish_odometry(now)
        self.scan_msg.header.stamp = now
        self.scan_msg.ranges = array("f", self.env.scan(0).tobytes())
        self.scan_pub.publish(self.scan_msg)
        self.publish_obstacles(now)
        if not self.done and self.env.outcome[0]:
            self.finish_episode()
        now_s = time.monotonic()
        if any(t <= now_s for t in self.goal_sends):
            self.goal_sends = [t for t in self.goal_sends if t > now_s]
            if not self.done:
                self.send_goal()

    def publish_odometry(self, now: Time) -> None:
        x, y, yaw = (float(v) for v in self.env.odom_pose[0])
        msg = Odometry()
        msg.header.stamp = now
        msg.header.frame_id, msg.child_frame_id = self.frames[0], self.frames[1]
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
        msg.pose.pose.orientation = quaternion(yaw)
        msg.twist.twist.linear.x, msg.twist.twist.angular.z = (float(v) for v in self.env.odom_twist[0])
        self.odom_pub.publish(msg)

    def _obstacle_template(self) -> MarkerArray:
        """One cylinder per moving obstacle, built once: each step only moves them (Marker() is slow to build)."""
        markers = MarkerArray()
        for k, radius in enumerate(self.env.obstacle_radii):
            m = Marker(type=Marker.CYLINDER, action=Marker.ADD, ns="moving", id=k)
            m.header.frame_id = self.frames[0]
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = 2.0 * float(radius)
            m.scale.z = 0.3
            m.color.r, m.color.g, m.color.b, m.color.a = 0.55, 0.2, 0.75, 1.0
            markers.markers.append(m)
        return markers

    def publish_obstacles(self, now: Time) -> None:
        for m, (x, y) in zip(self.obstacle_msg.markers, self.env.obstacle_positions[0].tolist(), strict=True):
            m.header.stamp = now
            m.pose.position.x, m.pose.position.y = x, y
        self.obstacles_pub.publish(self.obstacle_msg)

    @staticmethod
    def publish_json(publisher, data: dict) -> None:
        publisher.publish(String(data=json.dumps(data, separators=(",", ":"))))


SUMMARY = """The built-in 2D simulator as a ROS 2 robot: /scan, /odom, /clock out, /cmd_vel in; episodes from a
world's fixed runs or given start/goal; outcomes on /sim/outcome; /sim/reset starts another episode. A namespace
(--ros-args -r __ns:=/robot1) moves every topic but /clock under it."""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    if (status := check_cli(argv, NODE_NAME, SUMMARY, PARAMETERS, follows_clock=False)) is not None:
        return status
    return run_node(argv, NODE_NAME, SimNode)


if __name__ == "__main__":
    sys.exit(main())
