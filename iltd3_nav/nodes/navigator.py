"""``ros2 run iltd3_nav navigator``: the exported policy driving a robot from /scan and /odom to a goal.

A thin adapter: ``iltd3_nav.runtime.NavigationPolicy`` turns scans into velocities (it owns the history),
``iltd3_nav.safety.Supervisor`` decides what may go to the motors (and, in ``Supervisor.drive``, tells the policy
when the e-stop held its last command, so its rotate recovery counts the robot as standing). This file only
converts messages.

Topics (names are parameters, relative by default, so a namespace (``ros2 launch ... namespace:=robot1``)
moves them all under it: /robot1/scan ...; remaps work too):
  in   /scan        sensor_msgs/LaserScan        sensor-data QoS (best effort; reliable publishers connect too)
  in   /odom        nav_msgs/Odometry            best effort (matches reliable and best-effort publishers)
  in   /goal_pose   geometry_msgs/PoseStamped    a goal in the odometry frame; an empty frame_id cancels
  in   ~/cancel     std_msgs/Empty               cancel the goal (/navigator/cancel)
  out  /cmd_vel     geometry_msgs/Twist, or TwistStamped with ``cmd_vel_stamped``
  out  ~/status     std_msgs/String              JSON {"state", "distance", "detail", "goal", "goal_frame"},
                                                 latched (transient local)
  out  ~/sectors    sensor_msgs/LaserScan        what the policy saw: its sector minima, one beam per sector
                                                 (base frame); built only while someone subscribes (RViz)
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import get_args

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Empty, String

from iltd3_nav.nodes.common import (
    ConfiguredNode,
    Param,
    StartupError,
    check_cli,
    read_parameters,
    resolve_topic,
    run_node,
)
from iltd3_nav.perception import AboveMaxMeaning, ZeroMeaning, sector_centers, yaw_from_quaternion
from iltd3_nav.runtime import ModelError, NavigationPolicy
from iltd3_nav.safety import (
    Decision,
    SafetyConfig,
    State,
    Supervisor,
    clamp_limits,
)

NODE_NAME = "navigator"
SOURCE_MODEL = Path(__file__).resolve().parents[2] / "models" / "iltd3.pt"
WATCHDOG_PERIOD = 0.05  # s; the stale-input stop goes out at most this late after the timeout
STATUS_PERIOD = 0.5  # s; status heartbeat besides the immediate message on every state change
PROBE_STEPS = 3  # start-up calls: prove the model acts over a few control periods (history, rule) before a scan


PARAMETERS = (
    Param("model_path", "", "exported policy file; empty: the shipped share/iltd3_nav/models/iltd3.pt (else the "
                            "source tree's models/iltd3.pt)"),
    Param("scan_topic", "scan", "sensor_msgs/LaserScan input (sensor-data QoS); relative names resolve in the node's "
                              "namespace (/scan without one)"),
    Param("odom_topic", "odom", "nav_msgs/Odometry input"),
    Param("goal_topic", "goal_pose", "geometry_msgs/PoseStamped goals (RViz 2D Goal Pose); empty frame_id cancels"),
    Param("cmd_vel_topic", "cmd_vel", "velocity command output"),
    Param("cmd_vel_stamped", False, "publish TwistStamped (Jazzy diff_drive_controller, TurtleBot 3) instead of Twist"),
    Param("cmd_vel_frame_id", "base_link", "header.frame_id of stamped commands and of ~/sectors (the base frame)"),
    Param("odom_frame", "odom", "the frame goals must be in (mapless: the odometry frame; no tf2)"),
    Param("trust_goal_frame", False, "accept goals in any frame as odometry coordinates (only if the frames coincide)"),
    Param("goal_x", math.nan, "start-up goal x (m, odometry frame); NaN: wait for /goal_pose"),
    Param("goal_y", math.nan, "start-up goal y (m, odometry frame); NaN: wait for /goal_pose"),
    Param("goal_tolerance", SafetyConfig.goal_tolerance, "m; the goal counts as reached within this distance"),
    Param("max_linear_velocity", 0.0, "m/s cap on |v|, clamped to the model's limits; 0: the model's v_max"),
    Param("max_angular_velocity", 0.0, "rad/s cap on |w|, clamped to the model's limits; 0: the model's w_max"),
    Param("max_linear_acceleration", SafetyConfig.max_linear_accel,
          "m/s^2 limit on policy commands; 0: off (stops are never smoothed)"),
    Param("max_angular_acceleration", SafetyConfig.max_angular_accel, "rad/s^2 limit on policy commands; 0: off"),
    Param("lidar_yaw_offset", 0.0, "rad added to every beam bearing (lidar mounted rotated about z)"),
    Param("lidar_x_offset", 0.0, "m the lidar sits ahead of the base centre (negative: behind); the e-stop and "
          "the policy's sectors are taken from the base centre"),
    Param("zero_range_means", "invalid", "how the driver's 0.0 ranges read: invalid | no_return | too_close"),
    Param("above_max_range_means", "no_return", "ranges > range_max read as: no_return | invalid"),
    Param("stale_timeout", SafetyConfig.stale_timeout, "s; scan or odometry older than this stops the robot"),
    Param("stop_distance", SafetyConfig.stop_distance, "m of travel along the commanded arc; a valid return the "
          "robot would sweep within it stops v (turning in place stays allowed)"),
    Param("stop_half_width", SafetyConfig.stop_half_width, "m; half width of the band swept along that arc (the "
          "robot's half width, plus any margin you want kept; sim robot: 0.2)"),
    Param("control_mode", "scan", "scan: decide on every scan | period: on a timer at the model's control period"),
)
CHOICES = {
    "zero_range_means": get_args(ZeroMeaning),
    "above_max_range_means": get_args(AboveMaxMeaning),
    "control_mode": ("scan", "period"),
}


def default_model_path() -> Path:
    """The shipped model from the ament index (installed package), else the source tree's models/iltd3.pt."""
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        installed = Path(get_package_share_directory("iltd3_nav")) / "models" / "iltd3.pt"
    except PackageNotFoundError:
        return SOURCE_MODEL
    return installed if installed.exists() or not SOURCE_MODEL.exists() else SOURCE_MODEL


def load_policy(path: Path) -> NavigationPolicy:
    """Load and probe the model: a file that loads but cannot act on a plain scan is refused at start."""
    try:
        policy = NavigationPolicy.load(path)
        beams, period = 360, policy.period
        for step in range(PROBE_STEPS):  # one decision per control period, as on the robot
            v, w = policy.act(np.full(beams, 2.0), -math.pi, 2 * math.pi / beams, 0.1, 10.0,
                              pose=(0.0, 0.0, 0.0), goal=(1.0, 0.0), stamp=step * period)
        policy.reset()
    except ModelError as error:
        raise StartupError(f"cannot start: {one_line(str(error))}") from None
    except Exception as error:  # anything else the file makes the runtime do is a model problem too
        raise StartupError(f"cannot start: {path}: model is unusable: {one_line(f'{type(error).__name__}: {error}')}"
                           ) from None
    if not (math.isfinite(v) and math.isfinite(w)):
        raise StartupError(f"cannot start: {path}: model returns non-finite commands")
    return policy


def one_line(message: str) -> str:
    """A refusal is one log line; TorchScript errors span dozens: keep the first line and the final error."""
    lines = [line.strip() for line in message.splitlines() if line.strip()]
    if len(lines) <= 1:
        return message.strip()
    cause = next((line for line in reversed(lines) if "Error" in line), lines[-1])
    return f"{lines[0]} ... {cause}"


def stamp_seconds(msg: LaserScan) -> float:
    """The scan's header.stamp in seconds (0.0: unset)."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def history_time(stamp: float, received: float, tolerance: float) -> tuple[float, str | None]:
    """The time the policy's history samples a scan at, and why it is not the scan's stamp (None: it is).

    The scan's header.stamp (sensor time: replays are deterministic and DDS delay does not shift the
    sampling), unless it is unset (0) or more than ``tolerance`` (the stale timeout) away from the receive
    time on the node clock (a lidar on another clock, a frozen or wild stamp): then the receive time.
    """
    if stamp == 0.0:
        return received, "unset"
    if not abs(stamp - received) <= tolerance:
        return received, "far"
    return stamp, None


class NavigatorNode(ConfiguredNode):
    """Declares the parameters, loads the model, wires topics to the Supervisor. Raises StartupError."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__(NODE_NAME, **node_kwargs)

    def _setup(self) -> None:
        values = read_parameters(self, PARAMETERS, CHOICES)
        get = values.__getitem__
        for name in ("scan_topic", "odom_topic", "goal_topic", "cmd_vel_topic"):
            resolve_topic(self, name, get(name))  # a name rcl refuses: one line now, not a traceback below
        for name in ("lidar_yaw_offset", "lidar_x_offset"):  # refuse at start, not an error on every scan
            if not math.isfinite(get(name)):
                raise StartupError(f"cannot start: parameter {name}={get(name)!r} must be a finite number")
        self.scan_options = dict(yaw_offset=get("lidar_yaw_offset"), zero_means=get("zero_range_means"),
                                 above_max_means=get("above_max_range_means"))
        self.lidar_x_offset = get("lidar_x_offset")
        self.logged_once: set[str] = set()
        self.odom_frame, self.trust_goal_frame = get("odom_frame"), get("trust_goal_frame")
        self.stamped, self.cmd_frame = get("cmd_vel_stamped"), get("cmd_vel_frame_id")

        path = Path(get("model_path")).expanduser() if get("model_path") else default_model_path()
        self.policy = load_policy(path)
        try:
            limits = clamp_limits(self.policy.limits, get("max_linear_velocity"), get("max_angular_velocity"))
            config = SafetyConfig(
                limits=limits, stale_timeout=get("stale_timeout"), goal_tolerance=get("goal_tolerance"),
                stop_distance=get("stop_distance"), stop_half_width=get("stop_half_width"),
                max_linear_accel=get("max_linear_acceleration"), max_angular_accel=get("max_angular_acceleration"))
        except ValueError as error:
            raise StartupError(f"cannot start: {error}") from None
        for name, asked, used in (("max_linear_velocity", get("max_linear_velocity"), limits.v_max),
                                  ("max_angular_velocity", get("max_angular_velocity"), limits.w_max)):
            if asked > used:
                self.get_logger().warning(f"{name}={asked:g} is above the model's limit: using {used:g}")
        self.supervisor = Supervisor(config)

        self.cmd_pub = self.create_publisher(TwistStamped if self.stamped else Twist, get("cmd_vel_topic"), 10)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.status_pub = self.create_publisher(String, "~/status", latched)
        self.sectors_pub = self.create_publisher(LaserScan, "~/sectors", 10)
        scan_sub = self.create_subscription(LaserScan, get("scan_topic"), self.on_scan, qos_profile_sensor_data)
        odom_sub = self.create_subscription(Odometry, get("odom_topic"), self.on_odom, qos_profile_sensor_data)
        self.create_subscription(PoseStamped, get("goal_topic"), self.on_goal, 10)
        self.create_subscription(Empty, "~/cancel", self.on_cancel, 10)
        self.create_timer(WATCHDOG_PERIOD, self.on_watchdog)
        self.create_timer(STATUS_PERIOD, self.publish_status)
        self.latest_scan: tuple[LaserScan, float] | None = None  # with its receive time
        self.period_mode = get("control_mode") == "period"
        if self.period_mode:
            self.create_timer(self.policy.period, self.on_control_timer)

        goal = get("goal_x"), get("goal_y")
        unset = math.isnan(goal[0]), math.isnan(goal[1])  # NaN, the default, is "no start-up goal"; inf is no goal
        if unset[0] != unset[1] or any(math.isinf(value) for value in goal):
            raise StartupError(f"cannot start: goal_x={goal[0]!r}, goal_y={goal[1]!r}: set both (finite) or neither")
        if not unset[0]:
            self.start_goal(*goal, self.odom_frame)
        self.get_logger().info(
            f"model {path} ({self.policy.metadata.get('algorithm', '?')}); limits v in [{limits.v_min:g}, "
            f"{limits.v_max:g}] m/s, |w| <= {limits.w_max:g} rad/s; e-stop {config.stop_distance:g} m ahead, "
            f"half width {config.stop_half_width:g} m; {scan_sub.topic_name} + {odom_sub.topic_name} -> "
            f"{self.cmd_pub.topic_name} ({'TwistStamped' if self.stamped else 'Twist'}); deciding per "
            f"{get('control_mode')}")
        self.publish_status()

    # --- inputs -------------------------------------------------------------------------------------
    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def log_once(self, key: str, text: str) -> None:
        if key not in self.logged_once:
            self.logged_once.add(key)
            self.get_logger().warning(text)

    def input_time(self) -> float | None:
        """Receive time on the node clock; None while that clock reads 0 (use_sim_time before the first
        /clock): an input that cannot be timed cannot be judged fresh, so it is ignored."""
        now = self.now()
        if now > 0.0:
            return now
        self.log_once("clock", "the node clock reads 0 (use_sim_time:=true but no /clock yet?): "
                               "scans and odometry are ignored until it runs")
        return None

    def on_scan(self, msg: LaserScan) -> None:
        if (now := self.input_time()) is None:
            return
        self.supervisor.on_scan(now)
        if self.period_mode:
            self.latest_scan = (msg, now)
        else:
            self.control(msg, now, now)

    def on_control_timer(self) -> None:
        if self.latest_scan is not None:
            self.control(*self.latest_scan, self.now())

    def on_odom(self, msg: Odometry) -> None:
        if (now := self.input_time()) is None:
            return
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        self.supervisor.on_odometry(now, p.x, p.y, yaw_from_quaternion(q.x, q.y, q.z, q.w))

    def on_goal(self, msg: PoseStamped) -> None:
        frame, x, y = msg.header.frame_id, msg.pose.position.x, msg.pose.position.y
        if frame == "":
            self.on_cancel(Empty())
        elif frame != self.odom_frame and not self.trust_goal_frame:
            self.get_logger().error(
                f"goal refused: frame '{frame}' is not the odometry frame '{self.odom_frame}' (mapless, no tf2); "
                "send it in the odometry frame, or set trust_goal_frame:=true if the frames coincide")
        elif not (math.isfinite(x) and math.isfinite(y)):
            self.get_logger().error(f"goal refused: position ({x}, {y}) is not finite")
        else:
            self.start_goal(x, y, frame)

    def on_cancel(self, _msg: Empty) -> None:
        if self.supervisor.goal is not None:
            self.get_logger().info("goal cancelled")
        self.supervisor.cancel()
        self.on_watchdog()

    def start_goal(self, x: float, y: float, frame: str) -> None:
        """Take a goal; the status goes out at once, so a sender sees it taken even before the next decision
        (with use_sim_time and no /clock, there is none)."""
        if self.supervisor.set_goal(x, y, frame):
            self.policy.reset()  # a new goal is a new episode: no history from the last one
            self.get_logger().info(f"new goal ({x:.2f}, {y:.2f}) in '{frame}'")
        else:  # the goal being pursued (or just reached), again
            self.get_logger().debug(f"goal ({x:.2f}, {y:.2f}) in '{frame}' again: unchanged")
        self.publish_status()

    # --- decisions ----------------------------------------------------------------------------------
    def control(self, msg: LaserScan, received: float, now: float) -> None:
        """Decide at ``now`` on a scan that arrived at ``received`` (the same in scan mode)."""
        ranges = np.frombuffer(msg.ranges, dtype=np.float32) if len(msg.ranges) else np.zeros(0, np.float32)
        geometry = (msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max)
        seen = self.policy.last_observation
        decision = self.supervisor.drive(now, ranges, geometry, self.policy, self.policy_stamp(msg, received),
                                         lidar_x_offset=self.lidar_x_offset, **self.scan_options)
        self.send(decision)
        if self.policy.last_observation is not seen and self.sectors_pub.get_subscription_count():
            self.publish_sectors(msg)

    def publish_sectors(self, scan: LaserScan) -> None:
        """The policy's last observation as a LaserScan for RViz: each sector's minimum (m, from the base centre,
        capped at the model's max range) at the sector's centre bearing, stamped as the scan it came from.
        RViz hides the capped sectors (nothing within max range there)."""
        spec = self.policy.spec
        bearings = sector_centers(spec.sectors)
        sectors = LaserScan(angle_min=bearings[0], angle_max=bearings[-1], angle_increment=2.0 * math.pi / spec.sectors,
                            range_min=0.0, range_max=spec.max_range)
        sectors.ranges = (self.policy.last_observation[:spec.sectors] * spec.max_range).tolist()
        sectors.header.stamp, sectors.header.frame_id = scan.header.stamp, self.cmd_frame
        self.sectors_pub.publish(sectors)

    def policy_stamp(self, msg: LaserScan, received: float) -> float:
        """``history_time`` of this scan; the first fallback of each kind is logged (staleness is judged on
        receive times all the same)."""
        stamp = stamp_seconds(msg)
        tolerance = self.supervisor.config.stale_timeout
        used, reason = history_time(stamp, received, tolerance)
        if reason == "unset":
            self.log_once(reason, "scans carry no header.stamp: the policy history is sampled on receive time")
        elif reason == "far":
            self.log_once(reason, f"scan header.stamp is {stamp - received:+.3f} s off the node clock (more than "
                                  f"stale_timeout={tolerance:g} s): the policy history is sampled on receive "
                                  "time for such scans (logged once)")
        return used

    def on_watchdog(self) -> None:
        decision = self.supervisor.watchdog(self.now())
        if decision is not None:
            self.send(decision)

    def send(self, decision: Decision) -> None:
        """Commands go out on every decision while a goal is active, and once when it ends; an idle robot is
        left alone so teleoperation is not fought."""
        if decision.active or decision.changed:
            self.publish_command(decision.v, decision.w)
        if decision.changed:
            text = f"{decision.state}: {decision.detail}"
            # One call site per severity: rclpy refuses to log at two severities from one line.
            if decision.state == State.ERROR:
                self.get_logger().error(text)
            elif decision.state in (State.BLOCKED, State.STALE_INPUT):
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)
            self.publish_status()

    def publish_command(self, v: float, w: float) -> None:
        twist = Twist()
        twist.linear.x, twist.angular.z = v, w
        if self.stamped:
            msg = TwistStamped(twist=twist)
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = self.cmd_frame
            self.cmd_pub.publish(msg)
        else:
            self.cmd_pub.publish(twist)

    def publish_status(self) -> None:
        self.status_pub.publish(String(data=json.dumps(self.supervisor.status(), separators=(",", ":"))))

    def stop(self) -> None:
        """One last zero command on shutdown, so the robot does not coast on the last policy output."""
        self.publish_command(0.0, 0.0)
        self.cmd_pub.wait_for_all_acked(Duration(seconds=0.5))  # do not exit before the stop is delivered


SUMMARY = """Drives a differential-drive robot to a goal with the exported IL-TD3 policy (mapless, 2D lidar).
Goals: /goal_pose (PoseStamped in the odometry frame) or goal_x/goal_y; cancel: /navigator/cancel
(std_msgs/Empty) or a goal with an empty frame_id. Status: /navigator/status (JSON)."""


def stop_robot(node: NavigatorNode) -> None:
    if rclpy.ok():
        node.stop()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    if (status := check_cli(argv, NODE_NAME, SUMMARY, PARAMETERS)) is not None:
        return status
    return run_node(argv, NODE_NAME, NavigatorNode, stop=stop_robot)


if __name__ == "__main__":
    sys.exit(main())
