"""``iltd3 goal X Y``: send the running navigator a goal, as RViz's 2D Goal Pose does, and follow its status.

What ``ros2 topic pub --once /goal_pose ...`` and ``ros2 topic echo /navigator/status`` do, for machines without
the ``ros2`` command line (the PyPI ROS wheels have none), with the checks a person would make by eye: the goal
goes out once the navigator listens, and counts as taken only when the navigator's status names it (a goal in
another frame than its ``odom_frame`` is refused, and said so only in its log). ``--wait`` then prints each
state change until the goal is reached; ``--cancel`` cancels the goal.

Examples:

    iltd3 goal 2.0 1.0                 # taken: prints the navigator's state and distance
    iltd3 goal 2.0 1.0 --wait          # ... and follows it until reached (Ctrl-C stops following, not the robot)
    iltd3 goal --cancel
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from collections.abc import Callable

from iltd3_nav.cli import HelpFormatter
from iltd3_nav.processes import init_rclpy_for_a_command, spin_once
from iltd3_nav.safety import SAME_GOAL_DISTANCE

TAKEN_TIMEOUT = 3.0
"""s the navigator has to name the goal in its status (it decides within a scan or its 50 ms watchdog)."""


class GoalError(Exception):
    """The goal could not be sent, or the navigator did not take or reach it: the message says why."""


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="iltd3 goal", description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("x", type=float, nargs="?", help="goal x (m, in --frame)")
    parser.add_argument("y", type=float, nargs="?", help="goal y (m, in --frame)")
    parser.add_argument("--frame", default="odom", help="the goal's frame_id: the navigator's odom_frame")
    parser.add_argument("--cancel", action="store_true", help="cancel the navigator's goal instead")
    parser.add_argument("--wait", action="store_true", help="follow the status until the goal is reached")
    parser.add_argument("--timeout", type=float, default=10.0, help="s to wait for the navigator to listen")
    parser.add_argument("--wait-timeout", type=float, default=0.0,
                        help="--wait: s to wait for the goal to be reached (0: no limit; Ctrl-C stops following)")
    parser.add_argument("--goal-topic", default="/goal_pose", help="the navigator's goal_topic")
    parser.add_argument("--status-topic", default="/navigator/status", help="the navigator's status topic")
    parser.add_argument("--cancel-topic", default="/navigator/cancel", help="the navigator's cancel topic")
    args = parser.parse_args(argv)
    if args.cancel != (args.x is None):
        parser.error("give X and Y, or --cancel")
    if args.y is None and args.x is not None:
        parser.error("give both X and Y")
    if not args.cancel and not (math.isfinite(args.x) and math.isfinite(args.y)):
        parser.error("X and Y must be finite")
    return args


class GoalSender:
    """A node with the navigator's goal and cancel publishers and its (latched) status."""

    def __init__(self, args: argparse.Namespace) -> None:
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import DurabilityPolicy, QoSProfile
        from std_msgs.msg import Empty, String

        self.node = rclpy.create_node("iltd3_goal")
        self.PoseStamped, self.Empty = PoseStamped, Empty
        self.goal_pub = self.node.create_publisher(PoseStamped, args.goal_topic, 10)
        self.cancel_pub = self.node.create_publisher(Empty, args.cancel_topic, 10)
        self.status: dict = {}
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(String, args.status_topic, self._on_status, latched)

    def _on_status(self, msg: object) -> None:
        with contextlib.suppress(ValueError):  # not the navigator's JSON: no status
            self.status = json.loads(msg.data)

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``predicate()``; False after ``timeout`` s (0: never)."""
        deadline = time.monotonic() + timeout if timeout > 0 else math.inf
        while not predicate():
            if time.monotonic() > deadline:
                return False
            spin_once(self.node, timeout_sec=0.05)
        return True

    def connect(self, publisher: object, topic: str, timeout: float) -> None:
        """Wait for the navigator's status and for every subscriber of ``topic`` to be matched (the recorder's
        may match first; a volatile goal sent then would miss the navigator)."""
        topic_name = publisher.topic_name

        def ready() -> bool:
            matched = publisher.get_subscription_count()
            return bool(self.status) and matched > 0 and matched >= self.node.count_subscribers(topic_name)

        if not self.wait(ready, timeout):
            raise GoalError(f"no navigator listens on {topic} (with its status) after {timeout:g} s: is it running, "
                            "on this ROS_DOMAIN_ID?")

    def send(self, x: float, y: float, frame: str) -> None:
        """The goal as RViz's 2D Goal Pose sends it (orientation unused by the navigator)."""
        goal = self.PoseStamped()
        goal.header.frame_id = frame
        goal.header.stamp = self.node.get_clock().now().to_msg()
        goal.pose.position.x, goal.pose.position.y = x, y
        goal.pose.orientation.w = 1.0
        self.goal_pub.publish(goal)

    def names(self, x: float, y: float, frame: str) -> bool:
        """Whether the status shows this goal pursued or reached (the navigator's own same-goal rule)."""
        goal = self.status.get("goal")
        return (goal is not None and self.status.get("goal_frame") == frame
                and math.hypot(goal[0] - x, goal[1] - y) <= SAME_GOAL_DISTANCE)

    def close(self) -> None:
        self.node.destroy_node()


def describe(status: dict) -> str:
    """A status as one line: state, distance to go, detail."""
    distance = "" if status.get("distance") is None else f", {status['distance']:.2f} m to go"
    return f"{status.get('state')}{distance} ({status.get('detail')})"


def follow(sender: GoalSender, x: float, y: float, frame: str, timeout: float) -> None:
    """Print each state change until the goal is reached; a goal cancelled or replaced by another sender ends
    it too."""
    deadline = time.monotonic() + timeout if timeout > 0 else math.inf
    while sender.status["state"] != "reached":
        shown = (sender.status["state"], sender.status["detail"])
        if not sender.wait(lambda shown=shown: (sender.status["state"], sender.status["detail"]) != shown
                           or not sender.names(x, y, frame),
                           max(deadline - time.monotonic(), 1e-3) if timeout > 0 else 0):
            raise GoalError(f"goal not reached within {timeout:g} s (last: {describe(sender.status)})")
        if not sender.names(x, y, frame):
            raise GoalError(f"the navigator left the goal: {describe(sender.status)}, goal "
                            f"{sender.status.get('goal')}")
        print(describe(sender.status), flush=True)


def run(args: argparse.Namespace) -> None:
    import rclpy

    init_rclpy_for_a_command()
    sender = GoalSender(args)
    try:
        if args.cancel:
            sender.connect(sender.cancel_pub, args.cancel_topic, args.timeout)
            sender.cancel_pub.publish(sender.Empty())
            if not sender.wait(lambda: sender.status.get("goal") is None, TAKEN_TIMEOUT):
                raise GoalError(f"the navigator still has its goal: {describe(sender.status)}")
            print(f"cancelled: {describe(sender.status)}")
            return
        sender.connect(sender.goal_pub, args.goal_topic, args.timeout)
        sender.send(args.x, args.y, args.frame)

        def taken() -> bool:
            return sender.names(args.x, args.y, args.frame)

        if not sender.wait(taken, TAKEN_TIMEOUT / 2):
            sender.send(args.x, args.y, args.frame)  # once more, should the first have met a reader not yet matched
            if not sender.wait(taken, TAKEN_TIMEOUT / 2):
                raise GoalError(f"the navigator did not take the goal ({args.x:g}, {args.y:g}) in '{args.frame}' "
                                f"within {TAKEN_TIMEOUT:g} s; its log says why (a goal in another frame than its "
                                "odom_frame is refused, unless trust_goal_frame:=true)")
        print(f"goal ({args.x:g}, {args.y:g}) in '{args.frame}' taken: {describe(sender.status)}", flush=True)
        if args.wait:
            follow(sender, args.x, args.y, args.frame, args.wait_timeout)
    finally:
        sender.close()
        rclpy.try_shutdown()


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    try:
        run(args)
    except GoalError as error:
        print(f"iltd3 goal: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        kept = "" if args.cancel else " (the navigator keeps its goal; iltd3 goal --cancel cancels it)"
        print(f"iltd3 goal: interrupted{kept}", file=sys.stderr)
        return 130
    return 0
