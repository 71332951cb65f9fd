"""``ros2 run iltd3_nav recorder``: record teleop demonstrations to a rosbag2 MCAP bag.

A thin adapter over ``iltd3_nav.bagio.BagWriter``: it discovers the wanted topics, subscribes raw with a QoS
compatible with every publisher it has then (as ``ros2 bag record`` does; one that joins later with a QoS the
subscription cannot match, best effort after reliable, stays unrecorded), and writes the CDR bytes as received, stamped
with the node clock (``use_sim_time:=true`` records simulation time from /clock).

Episodes: the bag keeps ``/goal_pose`` (a goal starts a demonstration, the next goal ends it) and
``/episode`` (std_msgs/String an operator or ``iltd3 demos`` publishes: ``start``, ``end``, or
``end <outcome>`` such as ``end reached``); ``iltd3 dataset`` cuts episodes from them, and falls back to
hindsight goals when a bag has neither.

Parameters: ``PARAMETERS`` (``--help`` lists them).
SIGINT/SIGTERM close a complete, indexed bag. A write error (disk full, directory gone) logs a clear error,
stops recording and exits with status 1; what was flushed stays readable.
"""

from __future__ import annotations

import importlib
import inspect
import sys
import time
from collections.abc import Callable
from functools import partial

from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from iltd3_nav.bagio import COMPRESSIONS, BagError, BagWriter, TopicInfo, qos_profile
from iltd3_nav.nodes.common import (
    ConfiguredNode,
    Param,
    StartupError,
    check_cli,
    read_parameters,
    resolve_topic,
    run_node,
)

NODE_NAME = "recorder"
DEFAULT_TOPICS = ["scan", "odom", "cmd_vel", "goal_pose", "episode"]
SUBSCRIPTION_DEPTH = 1000
WRITER = {name: p.default for name, p in inspect.signature(BagWriter).parameters.items()}
"""BagWriter's defaults, which the bag parameters below take."""
PARAMETERS = [
    Param("output", "", "bag directory; empty: rosbag2_YYYY_MM_DD-HH_MM_SS; an existing one is never overwritten"),
    Param("topics", DEFAULT_TOPICS, "topics to record; relative names resolve in the node's namespace (/scan "
                                     "without one), and remaps apply"),
    Param("compression", WRITER["compression"], "per MCAP chunk: zstd | none"),
    Param("chunk_size", WRITER["chunk_size"], "bytes per MCAP chunk before it is closed"),
    Param("flush_period", WRITER["flush_period"], "s between forced chunk flushes: the most a SIGKILL can lose"),
    Param("max_bag_size", WRITER["max_bag_size"], "split to a new file after this many bytes (0: never)"),
    Param("max_bag_duration", WRITER["max_bag_duration"], "split to a new file after this many seconds (0: never)"),
]
CHOICES = {"compression": tuple(COMPRESSIONS)}
SUMMARY = """Records teleop demonstrations (/scan, /odom, /cmd_vel, goals, /episode) to a rosbag2 MCAP bag, stamped
with the node clock (use_sim_time:=true: simulation time from /clock). SIGINT/SIGTERM close a complete, indexed
bag; a write error stops recording with status 1.
Episodes: a /goal_pose starts a demonstration and the next one ends it; /episode (std_msgs/String: start, end,
or end <outcome> such as end reached) marks them explicitly; `iltd3 dataset` cuts episodes from these, and
gives a bag with neither hindsight goals."""


def offered_qos(profile: QoSProfile) -> dict:
    """A publisher's rclpy QoS as the rosbag2 v9 dict ``bagio`` writes."""
    return qos_profile(
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        history=profile.history.name.lower(),
        depth=profile.depth,
        deadline_ns=profile.deadline.nanoseconds,
        lifespan_ns=profile.lifespan.nanoseconds,
        liveliness=profile.liveliness.name.lower(),
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


def subscription_qos(offered: list[QoSProfile]) -> QoSProfile:
    """Reliable / transient-local only when every publisher offers it, so no publisher is left unmatched."""
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=SUBSCRIPTION_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def type_hash_text(type_hash: object) -> str:
    """A publisher's type hash as metadata.yaml writes it: ``RIHS01_...``, or "" where the publisher sent none
    (rclpy's unset hash reads "INVALID", which rosbag2 never writes; the bag then takes the standard type's)."""
    text = str(type_hash)
    return "" if text == "INVALID" else text


def message_class(type_name: str) -> type | None:
    """``pkg/msg/Type`` -> its Python class; None when that interface package is not installed."""
    package, _, name = type_name.rpartition("/")
    try:
        return getattr(importlib.import_module(package.replace("/", ".")), name)
    except (ImportError, AttributeError):
        return None


class Recorder(ConfiguredNode):
    """Subscribes the recorded topics as they appear and writes every message, serialized, to one bag."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__(NODE_NAME, **node_kwargs)

    def _setup(self) -> None:
        get = read_parameters(self, PARAMETERS, CHOICES).__getitem__
        self.wanted = {resolve_topic(self, "topics", name) for name in get("topics")}
        try:
            self.writer = BagWriter(
                get("output") or time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S"), compression=get("compression"),
                chunk_size=get("chunk_size"), flush_period=get("flush_period"), max_bag_size=get("max_bag_size"),
                max_bag_duration=get("max_bag_duration"))
        except BagError as err:
            raise StartupError(str(err)) from err
        self.error: str | None = None
        self.subscriptions_by_topic: dict[str, object] = {}
        # Wall-clock timers: with use_sim_time a paused or absent /clock must not stop discovery or flushing.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.2, self._discover, clock=steady)
        self.create_timer(self.writer.flush_period, self._flush, clock=steady)
        self.get_logger().info(f"recording {sorted(self.wanted)} to {self.writer.path}")
        self._discover()

    def _discover(self) -> None:
        """Subscribe to each wanted topic once it has a publisher (its QoS and type are known then)."""
        for name, types in self.get_topic_names_and_types():
            if name not in self.wanted or name in self.subscriptions_by_topic:
                continue
            publishers = self.get_publishers_info_by_topic(name)
            cls = message_class(types[0])
            if not publishers:
                continue
            if cls is None:
                self.get_logger().warning(f"not recording {name}: type {types[0]} is not installed")
                self.subscriptions_by_topic[name] = None
                continue
            info = TopicInfo(name, types[0], tuple(offered_qos(p.qos_profile) for p in publishers),
                             type_hash=type_hash_text(publishers[0].topic_type_hash))
            topic_id = self._guarded(self.writer.add_topic, info)
            if topic_id is None:
                return
            self.subscriptions_by_topic[name] = self.create_subscription(
                cls, name, partial(self._on_message, topic_id),
                subscription_qos([p.qos_profile for p in publishers]), raw=True)
            self.get_logger().info(f"recording {name} ({types[0]})")

    def _on_message(self, topic_id: int, data: bytes) -> None:
        if self.error is None:
            self._guarded(self.writer.write, topic_id, self.get_clock().now().nanoseconds, data)

    def _flush(self) -> None:
        if self.error is None:
            self._guarded(self.writer.flush)

    def _guarded(self, function: Callable[..., object], *args: object) -> object:
        """A writer call's result; a write error stops recording instead (logged once, then exit status 1)."""
        try:
            return function(*args)
        except BagError as err:
            self.error = str(err)
            self.get_logger().error(self.error)
            return None

    def close(self) -> None:
        error = self.error
        self._guarded(self.writer.close)  # finishing the file can fail too (disk full): one error line, status 1
        if self.error is error:
            self.get_logger().info(f"closed {self.writer.path}: {self.writer.message_count} messages "
                                   f"in {len(self.writer.files)} file(s)")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    if (status := check_cli(argv, NODE_NAME, SUMMARY, PARAMETERS)) is not None:
        return status
    return run_node(argv, NODE_NAME, Recorder, keep_going=lambda node: node.error is None,
                    stop=Recorder.close, status=lambda node: 1 if node.error else 0,
                    drain=lambda node: node.writer.message_count)


if __name__ == "__main__":
    sys.exit(main())
