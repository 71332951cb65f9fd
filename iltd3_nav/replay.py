"""``iltd3 replay BAG --out OUT``: play a bag's /scan and /odom into the running navigator and record its answers.

Start the navigator first, on the bag's time: ``ros2 run iltd3_nav navigator --ros-args -p use_sim_time:=true``.
The replay publishes /clock (the bag's time; a bag that starts in its first 31 s, as a simulator's does, is
moved 31 s on so that the pre-roll's clock stays positive), the goal, then each odometry and scan message as
recorded (the same serialized bytes but the header stamp, moved with the clock; ROS 1 bags are converted to
CDR). In lockstep (the default) it waits after each
scan until the navigator has answered it on /cmd_vel (or ``--response-timeout`` passes, or the navigator is
no longer pursuing a goal), so the answers depend on the input and the model only, not on CPU load: two replays
of one bag give the same commands. ``--rate`` paces the playback against the wall clock (1: as recorded,
2: twice as fast, 0: as fast as lockstep allows).

The output bag holds the input as played (/scan, /odom, /goal_pose) beside the navigator's /cmd_vel and
/navigator/status, all on the bag's clock: a command is logged at the time of the scan it answers.

Goal: the bag's /goal_pose messages (played at their times) if it has any, else a hindsight goal - the
odometry position farthest from the start - so a teleop drive is replayed as "go where the person went";
or ``--goal X Y``. Before playing, the replay ticks /clock up to the bag's start until the navigator's
status heartbeat shows it follows that clock (so no message meets a navigator not yet listening).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import shutil
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from iltd3_nav.bagio import BagError, BagWriter, TopicInfo, jazzy_store, qos_profile
from iltd3_nav.cli import HelpFormatter
from iltd3_nav.processes import init_rclpy_for_a_command, spin_once
from iltd3_nav.safety import SAME_GOAL_DISTANCE

ACTIVE_STATES = {"navigating", "blocked", "stale-input", "error"}
"""Navigator states in which every scan gets an answer on /cmd_vel (zeros while faulted): ``Decision.active``'s,
written out so that replaying needs no simulator import (a test keeps them equal)."""


class ReplayError(RuntimeError):
    """A bag that cannot be replayed or a navigator that is not there; the message says which and why."""


@dataclass
class Inputs:
    """The messages to play, in time order: (t_ns, role, CDR bytes), plus the goals (t_ns, x, y, frame)."""

    messages: list[tuple[int, str, bytes]] = field(default_factory=list)
    goals: list[tuple[int, float, float, str]] = field(default_factory=list)
    odom_frame: str = "odom"


def read_inputs(bag: Path, scan_topic: str, odom_topic: str, goal_topic: str) -> Inputs:
    """Scans, odometry and goals of a bag (any format rosbags reads) as CDR bytes."""
    from rosbags.highlevel import AnyReader

    wanted = {scan_topic: ("scan", "sensor_msgs/msg/LaserScan"), odom_topic: ("odom", "nav_msgs/msg/Odometry"),
              goal_topic: ("goal", "geometry_msgs/msg/PoseStamped")}
    store = jazzy_store()
    inputs = Inputs()
    if not Path(bag).exists():
        raise ReplayError(f"{bag}: no such bag")
    try:
        with AnyReader([bag], default_typestore=store) as reader:
            connections = [c for c in reader.connections if wanted.get(c.topic, ("", ""))[1] == c.msgtype]
            for conn, stamp, raw in reader.messages(connections=connections):
                role, type_name = wanted[conn.topic]
                data = bytes(raw) if reader.is2 else bytes(store.ros1_to_cdr(raw, type_name))
                if role == "goal":
                    msg = store.deserialize_cdr(data, type_name)
                    inputs.goals.append((stamp, msg.pose.position.x, msg.pose.position.y, msg.header.frame_id))
                else:
                    inputs.messages.append((stamp, role, data))
                if role == "odom" and inputs.odom_frame == "odom":
                    inputs.odom_frame = store.deserialize_cdr(data, type_name).header.frame_id or "odom"
    except Exception as err:  # rosbags raises many types for unreadable bags
        raise ReplayError(f"{bag}: cannot read bag: {err}") from err
    roles = {role for _, role, _ in inputs.messages}
    if roles != {"scan", "odom"}:
        raise ReplayError(f"{bag}: needs LaserScan on {scan_topic} and Odometry on {odom_topic}; "
                          f"found only {sorted(roles) or 'neither'}")
    return inputs


def hindsight_goal(inputs: Inputs) -> tuple[float, float]:
    """Where the recorded drive went: the odometry position farthest from its start (for a drive that goes
    out and comes back, the far end rather than the end, which is where the navigator would start)."""
    store = jazzy_store()
    positions = [store.deserialize_cdr(data, "nav_msgs/msg/Odometry").pose.pose.position
                 for _, role, data in inputs.messages if role == "odom"]
    xy = [(p.x, p.y) for p in positions]
    return max(xy, key=lambda p: math.hypot(p[0] - xy[0][0], p[1] - xy[0][1]))


def make_replayer(args: argparse.Namespace, writer: BagWriter):
    """The replay node (built here so importing this module needs no rclpy)."""
    from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import LaserScan
    from std_msgs.msg import String

    from iltd3_nav.nodes.common import time_msg

    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    sensor = qos_profile_sensor_data

    class Replayer(Node):
        def __init__(self) -> None:
            super().__init__("replay")
            self.clock_pub = self.create_publisher(Clock, "/clock", 10)
            self.pubs = {"scan": self.create_publisher(LaserScan, args.scan_topic, sensor),
                         "odom": self.create_publisher(Odometry, args.odom_topic, reliable),
                         "goal": self.create_publisher(PoseStamped, args.goal_topic, reliable)}
            self.ids = {role: writer.add_topic(TopicInfo(name, type_name, (qos,))) for role, name, type_name, qos in (
                ("scan", args.scan_topic, "sensor_msgs/msg/LaserScan", qos_profile(reliability="best_effort", depth=5)),
                ("odom", args.odom_topic, "nav_msgs/msg/Odometry", qos_profile(depth=100)),
                ("goal", args.goal_topic, "geometry_msgs/msg/PoseStamped", qos_profile(depth=100)),
                ("status", args.status_topic, "std_msgs/msg/String",
                 qos_profile(durability="transient_local", depth=1)))}
            self.now_ns = 0
            self.clock_offset_ns = 0  # added to the bag's times on /clock and to the played stamps (> 0 pre-roll)
            self.answers = 0
            self.statuses = 0
            self.state = "idle"
            self.cmd_sub = None
            self.create_subscription(String, args.status_topic, self.on_status, latched, raw=True)

        def navigator_ready(self) -> bool:
            """The navigator listens to scans, odometry and goals, and publishes commands and status."""
            listening = all(p.get_subscription_count() > 0 for p in self.pubs.values())
            return listening and self.count_publishers(args.status_topic) > 0 and self._subscribe_commands()

        def _subscribe_commands(self) -> bool:
            if self.cmd_sub is None:
                types = dict(self.get_topic_names_and_types()).get(args.cmd_topic, [])
                if not types:
                    return False
                stamped = "geometry_msgs/msg/TwistStamped" in types
                type_name = "geometry_msgs/msg/TwistStamped" if stamped else "geometry_msgs/msg/Twist"
                self.ids["cmd"] = writer.add_topic(TopicInfo(args.cmd_topic, type_name, (qos_profile(),)))
                self.cmd_sub = self.create_subscription(TwistStamped if stamped else Twist, args.cmd_topic,
                                                        self.on_cmd, reliable, raw=True)
            return self.cmd_sub.get_publisher_count() > 0

        def on_cmd(self, data: bytes) -> None:
            writer.write(self.ids["cmd"], self.now_ns, data)
            self.answers += 1

        def on_status(self, data: bytes) -> None:
            writer.write(self.ids["status"], self.now_ns, data)
            self.statuses += 1
            from rclpy.serialization import deserialize_message

            with contextlib.suppress(ValueError):  # a status that is not JSON leaves the state as it was
                self.state = json.loads(deserialize_message(data, String).data).get("state", self.state)

        def tick(self, t_ns: int) -> None:
            if t_ns > self.now_ns:
                self.now_ns = t_ns
                self.clock_pub.publish(Clock(clock=time_msg(t_ns + self.clock_offset_ns)))

        def publish(self, role: str, data: bytes, early_ns: int = 0) -> None:
            """Send a recorded message on the navigator's clock: its header stamp moved like /clock (and
            ``early_ns`` earlier: the pre-roll's copies, stamped at the tick they go out with)."""
            self.pubs[role].publish(shifted_stamp(data, self.clock_offset_ns - early_ns))

        def play(self, role: str, t_ns: int, data: bytes) -> None:
            self.tick(t_ns)
            self.publish(role, data)
            writer.write(self.ids[role], t_ns, data)  # the output stays on the bag's clock

        def goal_message(self, t_ns: int, x: float, y: float, frame: str) -> bytes:
            from rclpy.serialization import serialize_message

            msg = PoseStamped()
            msg.header.stamp, msg.header.frame_id = time_msg(t_ns), frame
            msg.pose.position.x, msg.pose.position.y, msg.pose.orientation.w = float(x), float(y), 1.0
            return bytes(serialize_message(msg))

    return Replayer()


def replay(args: argparse.Namespace) -> tuple[int, int]:
    """Play the bag; returns (scans played, navigator messages recorded: commands and status)."""
    import rclpy
    from tqdm import tqdm

    bag, out = Path(args.bag), Path(args.out)
    inputs = read_inputs(bag, args.scan_topic, args.odom_topic, args.goal_topic)
    if args.goal is not None:
        goals = [(inputs.messages[0][0], *args.goal, inputs.odom_frame)]
    elif inputs.goals:
        goals = inputs.goals
    else:
        goals = [(inputs.messages[0][0], *hindsight_goal(inputs), inputs.odom_frame)]
    messages = inputs.messages
    if args.duration > 0:
        end = messages[0][0] + args.duration * 1e9
        messages = [m for m in messages if m[0] <= end]
        goals = [g for g in goals if g[0] <= end]
    timeline = sorted([(t, "goal", None, g) for t, *g in goals] + [(t, role, data, None) for t, role, data in messages],
                      key=lambda item: (item[0], item[1] != "goal"))  # a goal before what happens at its time
    writer = BagWriter(out)
    init_rclpy_for_a_command()
    node = make_replayer(args, writer)
    scans, playing = 0, False
    try:
        deadline = time.monotonic() + args.wait
        while not node.navigator_ready():
            spin_once(node, timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise ReplayError(f"no navigator on {args.scan_topic}, {args.odom_topic}, {args.goal_topic}, "
                                  f"{args.cmd_topic} and {args.status_topic} after {args.wait:g} s: start "
                                  "`ros2 run iltd3_nav navigator --ros-args -p use_sim_time:=true` first")
        preroll = [next((role, data) for _, r, data, _ in timeline if r == role) for role in ("odom", "scan")]
        _sync_clock(node, timeline[0][0], preroll, args.wait)
        playing = True
        start_wall, start_bag = time.monotonic(), timeline[0][0]
        after_goal = False  # the next scan is the first after a new goal: answered whatever state the status showed
        last_goal = None
        for t_ns, role, data, goal in tqdm(timeline, desc="replay", unit="msg", disable=not args.progress):
            if args.rate > 0:
                wait = start_wall + (t_ns - start_bag) * 1e-9 / args.rate - time.monotonic()
                while wait > 0:
                    spin_once(node, timeout_sec=min(wait, 0.05))
                    wait = start_wall + (t_ns - start_bag) * 1e-9 / args.rate - time.monotonic()
            answered = node.answers
            node.play(role, t_ns, node.goal_message(t_ns, *goal) if role == "goal" else data)
            if role == "goal":
                after_goal, last_goal = after_goal or is_new_goal(goal, last_goal), goal
            if role == "scan":
                scans += 1
                if args.lockstep:
                    _wait_for_answer(node, answered, args.response_timeout, after_goal)
                after_goal = False
            elif args.lockstep:
                _settle(node, args.settle)
            spin_once(node, timeout_sec=0)
        end = time.monotonic() + 0.5  # the answer to the last scan and the final status
        while time.monotonic() < end:
            spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        writer.close()
        if not playing:  # nothing was played: leave no bag blocking a rerun with this --out
            shutil.rmtree(out, ignore_errors=True)
    return scans, writer.message_count - len(timeline)


def is_new_goal(goal: tuple[float, float, str], previous: tuple[float, float, str] | None) -> bool:
    """Whether the navigator takes ``goal`` (x, y, frame) as a new one after ``previous``: the goal being pursued
    sent again changes nothing (``safety.SAME_GOAL_DISTANCE``), and then no scan need be answered."""
    return previous is None or goal[2] != previous[2] or math.hypot(
        goal[0] - previous[0], goal[1] - previous[1]) > SAME_GOAL_DISTANCE


def shifted_stamp(data: bytes, offset_ns: int) -> bytes:
    """A serialized message that starts with a std_msgs/Header (LaserScan, Odometry, PoseStamped), its stamp
    moved by ``offset_ns``; an unset (zero) stamp stays unset."""
    if not offset_ns:
        return data
    order = "<" if data[1] == 1 else ">"  # the CDR encapsulation: 0x0001 little-endian, 0x0000 big-endian
    sec, nanosec = struct.unpack_from(order + "iI", data, 4)
    if sec == 0 and nanosec == 0:
        return data
    out = bytearray(data)
    struct.pack_into(order + "iI", out, 4, *divmod(sec * 1_000_000_000 + nanosec + offset_ns, 1_000_000_000))
    return bytes(out)


CLOCK_PROBE = 1.2
"""s of wall time with /clock standing still after the sync: a navigator on its own clock sends its 2 Hz status
heartbeat in it (2 or more), one on /clock at most a late one for the last tick (its timers wait for the clock)."""


def _sync_clock(node, start_ns: int, preroll: list[tuple[str, bytes]], timeout: float) -> None:
    """Tick /clock in 0.1 s steps towards ``start_ns``, sending the first odometry and scan each tick, until
    two navigator status messages arrived, then check that it follows /clock (``CLOCK_PROBE``). Its heartbeat
    runs on our clock, so then it hears us: best-effort readers drop samples until both sides have matched, and
    this way only these pre-roll copies are lost (the navigator has no goal yet, so a scan only refreshes its
    freshness watch, never the policy)."""

    preroll_ns = 30_000_000_000
    node.clock_offset_ns = max(0, preroll_ns + 1_000_000_000 - start_ns)  # a sim bag starts near t = 0
    heard, t_ns = node.statuses, start_ns - preroll_ns
    deadline = time.monotonic() + timeout
    while node.statuses < heard + 2 or t_ns < start_ns - 1:  # end on a fresh copy at the start time
        if time.monotonic() > deadline:
            raise ReplayError(f"the navigator does not follow /clock after {timeout:g} s: start it with "
                              "use_sim_time:=true")
        if node.statuses >= heard + 2:
            t_ns = start_ns - 1
        node.tick(t_ns)
        for role, data in preroll:
            node.publish(role, data, start_ns - t_ns)
        t_ns = min(t_ns + 100_000_000, start_ns - 1)
        spin_once(node, timeout_sec=0.02)
    _settle(node, 0.2)
    heard = node.statuses
    _settle(node, CLOCK_PROBE)
    if node.statuses >= heard + 2:
        raise ReplayError("the navigator runs on its own clock, not /clock (its status heartbeat went on while "
                          "/clock stood still): start it with use_sim_time:=true")


def _settle(node, seconds: float) -> None:
    """Spin a moment so the navigator handles what was just sent before the next scan: DDS delivers each
    topic on its own, and the navigator takes a ready scan before ready odometry."""

    end = time.monotonic() + seconds
    while time.monotonic() < end:
        spin_once(node, timeout_sec=min(0.05, max(0.0, end - time.monotonic())))  # Ctrl-C held 50 ms at most


def _wait_for_answer(node, answered: int, timeout: float, after_goal: bool) -> None:
    """Spin until the navigator answered the scan just played. Once it has answered before and is no longer
    pursuing a goal (reached, idle) it answers no more scans: no waiting then, unless a goal was played since the
    last scan (the navigator publishes its new state only when it decides on this scan)."""

    deadline = time.monotonic() + timeout
    while node.answers == answered and time.monotonic() < deadline:
        if node.answers > 0 and node.state not in ACTIVE_STATES and not after_goal:
            return
        spin_once(node, timeout_sec=0.01)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="iltd3 replay", description=__doc__.split("\n\n")[0],
                                     formatter_class=HelpFormatter)
    parser.add_argument("bag", help="input bag (rosbag2 MCAP/sqlite3 directory or ROS 1 .bag)")
    parser.add_argument("--out", required=True, help="output bag directory (never overwritten)")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed (1: recorded, 0: unpaced)")
    parser.add_argument("--goal", type=float, nargs=2, metavar=("X", "Y"),
                        help="goal in the odometry frame (default: the bag's goals, else the hindsight goal)")
    parser.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=True,
                        help="wait for the navigator's answer to each scan before the next one")
    parser.add_argument("--settle", type=float, default=0.01,
                        help="lockstep: s to let the navigator handle odometry and goals before the next scan")
    parser.add_argument("--response-timeout", type=float, default=2.0, help="s to wait for an answer per scan")
    parser.add_argument("--duration", type=float, default=0.0, help="play only this many s of the bag (0: all)")
    parser.add_argument("--wait", type=float, default=30.0, help="s to wait for the navigator to appear")
    parser.add_argument("--scan-topic", default="/scan", help="scan topic (in the bag and played)")
    parser.add_argument("--odom-topic", default="/odom", help="odometry topic (in the bag and played)")
    parser.add_argument("--goal-topic", default="/goal_pose", help="goal topic (in the bag and played)")
    parser.add_argument("--cmd-topic", default="/cmd_vel", help="the navigator's command topic")
    parser.add_argument("--status-topic", default="/navigator/status", help="the navigator's status topic")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="progress bar")
    args = parser.parse_args(argv)
    if args.rate < 0 or not math.isfinite(args.rate):
        parser.error("--rate must be >= 0")
    try:
        scans, recorded = replay(args)
    except (ReplayError, BagError) as err:
        print(f"iltd3 replay: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("iltd3 replay: interrupted", file=sys.stderr)
        return 130
    print(f"replayed {scans} scans from {args.bag}; recorded {recorded} navigator messages to {args.out}")
    return 0
