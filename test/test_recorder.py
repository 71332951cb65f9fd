"""Recorder node over real DDS: byte-exact round trip, real offered QoS, SIGINT/SIGTERM close, SIGKILL survival."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
import yaml
from conftest import executable, wait_for
from mcap.reader import make_reader

from iltd3_nav.bagio import BagError, read_mcap

pytestmark = pytest.mark.ros


@pytest.fixture
def node(ros_node):
    return ros_node("recorder_test_publisher")


def spin(node):
    import rclpy

    return lambda: rclpy.spin_once(node, timeout_sec=0.02)


def serialized(msg) -> bytes:
    from rclpy.serialization import serialize_message

    return bytes(serialize_message(msg))


def same_payloads(received: list[bytes], sent: list[bytes]) -> bool:
    """DDS pads each payload with up to 3 zero bytes; the recorder keeps exactly what arrived."""
    return len(received) == len(sent) and all(
        r[: len(s)] == s and set(r[len(s):]) <= {0} and len(r) - len(s) < 4
        for r, s in zip(received, sent, strict=True))


def start_recorder(launch, bag: Path, *params: str, **popen):
    return launch([*executable("recorder"), "--ros-args", "-p", f"output:={bag}", *params], **popen)


def string_publisher(node, topic="/episode", depth=100):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    return node.create_publisher(String, topic, QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE))


def published_strings(node, publisher, texts, recorder_proc):
    from std_msgs.msg import String

    assert wait_for(lambda: publisher.get_subscription_count() > 0, 15.0, spin(node)), \
        f"recorder never subscribed: {recorder_proc.stdout.read() if recorder_proc.poll() is not None else ''}"
    out = []
    for text in texts:
        msg = String(data=text)
        publisher.publish(msg)
        out.append(serialized(msg))
    return out


def mcap_count(path: Path) -> int:
    try:
        return len(read_mcap(path).messages)
    except Exception:  # the file may not exist or be empty yet
        return 0


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM])
def test_round_trip_same_bytes_real_qos_and_complete_bag(tmp_path, launch, node, stop) -> None:
    from rclpy.qos import qos_profile_sensor_data
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import LaserScan

    bag = tmp_path / "rec"
    recorder = start_recorder(launch, bag)
    scans = node.create_publisher(LaserScan, "/scan", qos_profile_sensor_data)
    episode = string_publisher(node)
    texts = published_strings(node, episode, [f"end {i}" for i in range(20)], recorder)
    assert wait_for(lambda: scans.get_subscription_count() > 0, 15.0, spin(node))
    scan = LaserScan(angle_min=-3.14, angle_increment=0.01, range_min=0.1, range_max=5.0,
                     ranges=[1.5] * 628)
    scan.header.frame_id = "laser"
    scan_bytes = serialized(scan)
    # best-effort scans may drop while the connection settles; keep publishing until some are recorded
    assert wait_for(lambda: (scans.publish(scan), mcap_count(bag / "rec_0.mcap") >= 25)[1], 20.0, spin(node))
    recorder.send_signal(stop)
    assert recorder.wait(timeout=15) == 0

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["ros_distro"] == "jazzy"
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert topics["/scan"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert topics["/episode"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert topics["/scan"]["topic_metadata"]["type_description_hash"].startswith("RIHS01_")

    with AnyReader([bag]) as reader:  # needs the summary: the bag was closed properly
        by_topic: dict[str, list[bytes]] = {}
        for conn, _, data in reader.messages():
            by_topic.setdefault(conn.topic, []).append(bytes(data))
    assert same_payloads(by_topic["/episode"], texts)
    assert same_payloads(by_topic["/scan"], [scan_bytes] * len(by_topic["/scan"]))
    assert topics["/scan"]["message_count"] == len(by_topic["/scan"])
    with (bag / "rec_0.mcap").open("rb") as stream:
        mcap = make_reader(stream)
        assert [m.data for _, c, m in mcap.iter_messages() if c.topic == "/episode"] == by_topic["/episode"]
        channels = {c.topic: c for c in mcap.get_summary().channels.values()}
        assert channels["/scan"].metadata["topic_type_hash"].startswith("RIHS01_")


def test_messages_acknowledged_before_the_stop_signal_are_all_in_the_bag(tmp_path, launch, node) -> None:
    """DDS acknowledges a message on arrival, before the recorder has taken it: a script that publishes a burst,
    waits for the acknowledgements and stops the recorder at once still finds every message in the bag (the
    recorder shares this process's CPU, so a backlog is often left for the signal to find; the drain itself is
    tested deterministically below)."""
    from rclpy.duration import Duration

    bag = tmp_path / "burst"
    cpu = {min(os.sched_getaffinity(0))}
    recorder = start_recorder(launch, bag, "-p", "topics:=[/episode]",
                              preexec_fn=lambda: os.sched_setaffinity(0, cpu))
    episode = string_publisher(node, depth=1000)
    everywhere = os.sched_getaffinity(0)
    os.sched_setaffinity(0, cpu)
    try:
        texts = published_strings(node, episode, [f"{i:04d}" + "x" * 20_000 for i in range(1000)], recorder)
        assert episode.wait_for_all_acked(Duration(seconds=10))
        recorder.send_signal(signal.SIGINT)
    finally:
        os.sched_setaffinity(0, everywhere)
    assert recorder.wait(timeout=15) == 0
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == len(texts)


def test_the_drain_takes_every_message_delivered_but_not_taken(tmp_path, node) -> None:
    """In-process: the recorder subscribes, then is not spun while a burst arrives and is acknowledged, so all of
    it waits in its reader; ``_drain`` (what a stop signal runs) writes every message."""
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from iltd3_nav.nodes.common import _drain
    from iltd3_nav.nodes.recorder import Recorder

    recorder = Recorder(parameter_overrides=[Parameter("output", value=str(tmp_path / "drained")),
                                             Parameter("topics", value=["/episode"])])
    executor = SingleThreadedExecutor()
    executor.add_node(recorder)
    try:
        episode = string_publisher(node, depth=1000)
        assert wait_for(lambda: episode.get_subscription_count() > 0, 15.0,
                        lambda: executor.spin_once(timeout_sec=0.05))
        texts = published_strings(node, episode, [f"mark {i}" for i in range(300)], None)
        assert episode.wait_for_all_acked(Duration(seconds=10))
        assert recorder.writer.message_count == 0, "nothing taken before the drain"
        _drain(executor, recorder, lambda n: n.writer.message_count)
        assert recorder.writer.message_count == len(texts)
    finally:
        recorder.close()
        executor.shutdown(timeout_sec=0)
        recorder.destroy_node()


def test_sigkill_loses_under_a_second(tmp_path, launch, node) -> None:
    bag = tmp_path / "killed"
    recorder = start_recorder(launch, bag, "-p", "max_bag_size:=2000", "-p", "compression:=none")
    episode = string_publisher(node)
    published_strings(node, episode, ["start"], recorder)
    rate_hz, sent = 50, 1
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.5:  # a steady 50 Hz stream, like a lidar
        published_strings(node, episode, [f"tick {sent}"], recorder)
        sent += 1
        spin(node)()
        time.sleep(1.0 / rate_hz)
    recorder.send_signal(signal.SIGKILL)
    recorder.wait(timeout=10)
    files = sorted(bag.glob("killed_*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    assert len(files) > 1, "max_bag_size must split the recording"
    readable = sum(len(read_mcap(f).messages) for f in files)
    assert read_mcap(files[-1]).problem is not None  # the open file has no footer
    assert sent - readable <= rate_hz * 1.0, f"lost {sent - readable} of {sent} messages"


def test_unwritable_output_is_a_clear_error(tmp_path, launch) -> None:
    (tmp_path / "file").write_text("")
    proc = start_recorder(launch, tmp_path / "file" / "bag")
    assert proc.wait(timeout=20) == 1
    assert "cannot create bag directory" in proc.stdout.read()


def test_a_bad_topic_name_refuses_to_start_with_one_line_and_no_bag(tmp_path, launch) -> None:
    proc = start_recorder(launch, tmp_path / "bag", "-p", "topics:=[scan, 2scan]")
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 1 and len(out.strip().splitlines()) == 1, out
    assert "cannot start: parameter topics='2scan' is not a topic name: topic name token must not start with a " \
           "number" in out
    assert not (tmp_path / "bag").exists()


def test_in_a_namespace_the_default_topics_are_the_namespaced_ones(tmp_path, launch, node) -> None:
    """As ``ros2 run iltd3_nav recorder --ros-args -r __ns:=/robot1`` beside a namespaced robot: /robot1/episode
    is recorded under that name, the same topic outside the namespace is not."""
    from std_msgs.msg import String

    bag = tmp_path / "ns"
    recorder = start_recorder(launch, bag, "-r", "__ns:=/robot1")
    inside, outside = string_publisher(node, "/robot1/episode"), string_publisher(node, "/episode")
    texts = published_strings(node, inside, ["start", "end reached"], recorder)
    outside.publish(String(data="start"))
    assert wait_for(lambda: mcap_count(bag / "ns_0.mcap") >= 2, 15.0, spin(node))
    assert outside.get_subscription_count() == 0
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=15) == 0
    contents = read_mcap(bag / "ns_0.mcap")
    assert {contents.channels[m.channel_id].topic for m in contents.messages} == {"/robot1/episode"}
    assert same_payloads([m.data for m in contents.messages], texts)


def test_help_lists_the_parameters(ros_env) -> None:
    import subprocess

    run = subprocess.run([*executable("recorder"), "--help"], env=ros_env, capture_output=True, text=True,
                         timeout=30)
    assert run.returncode == 0
    for name in ("output", "topics", "compression", "flush_period", "max_bag_size", "max_bag_duration"):
        assert name in run.stdout


def _file_size_limit(size: int = 300_000) -> None:
    """In the recorder's process: writes past ``size`` bytes fail with EFBIG (SIG_IGN survives exec), like a full
    disk."""
    import resource

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))


def test_full_disk_stops_recording_with_a_clear_error_and_keeps_the_data(tmp_path, launch, node) -> None:
    from sensor_msgs.msg import LaserScan

    bag = tmp_path / "full"
    recorder = launch([*executable("recorder"), "--ros-args", "-p", f"output:={bag}", "-p", "compression:=none",
                       "-p", "chunk_size:=20000"], preexec_fn=_file_size_limit)
    scans = node.create_publisher(LaserScan, "/scan", 100)
    assert wait_for(lambda: scans.get_subscription_count() > 0, 15.0, spin(node))
    scan = LaserScan(angle_min=-3.14, angle_increment=0.01, range_min=0.1, range_max=5.0, ranges=[1.0] * 2000)
    assert wait_for(lambda: (scans.publish(scan), recorder.poll() is not None)[1], 30.0, spin(node))
    assert recorder.wait(timeout=10) == 1
    output = recorder.stdout.read()
    assert "recording stopped" in output and "full_0.mcap" in output
    contents = read_mcap(bag / "full_0.mcap")
    assert len(contents.messages) > 10 and contents.channels[1].topic == "/scan"


def test_a_disk_full_while_closing_is_one_error_line_and_status_1(tmp_path, launch, node) -> None:
    """The messages wait in the open chunk (no flush for an hour) and the disk takes only 4 kB, so finishing the
    file at SIGINT fails: one error line, exit status 1, no traceback, and metadata.yaml counts what arrived."""
    from rclpy.duration import Duration

    bag = tmp_path / "late"
    recorder = launch([*executable("recorder"), "--ros-args", "-p", f"output:={bag}", "-p", "topics:=[/episode]",
                       "-p", "flush_period:=3600.0", "-p", "compression:=none"],
                      preexec_fn=lambda: _file_size_limit(4000))
    episode = string_publisher(node)
    published_strings(node, episode, ["x" * 500] * 20, recorder)  # 10 kB, all in the unflushed chunk
    assert episode.wait_for_all_acked(Duration(seconds=10))
    time.sleep(0.5)  # acked by DDS; let the recorder's callbacks take them before the signal
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=10) == 1
    output = recorder.stdout.read()
    assert "cannot write" in output and "Traceback" not in output, output
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == 20


def recorded_strings(path: Path) -> list[tuple[int, str]]:
    """(log time ns, text) of each std_msgs/String in an MCAP file so far (flushed chunks; none yet: [])."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    try:
        contents = read_mcap(path)
    except BagError:  # not created, or nothing written yet
        return []
    return [(m.log_time, deserialize_message(m.data, String).data) for m in contents.messages]


def test_mixed_qos_publishers_are_both_recorded_best_effort(tmp_path, launch, node) -> None:
    """One reliable and one best-effort publisher on a topic: the recorder subscribes best effort (a reliable
    subscription would leave the best-effort publisher unmatched), records both, and metadata.yaml lists both
    offered profiles."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    reliable = string_publisher(node)
    best_effort = node.create_publisher(String, "/episode",
                                        QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    bag = tmp_path / "mixed"
    recorder = start_recorder(launch, bag, "-p", "topics:=[/episode]", "-p", "flush_period:=0.1")
    assert wait_for(lambda: reliable.get_subscription_count() > 0 and best_effort.get_subscription_count() > 0,
                    15.0, spin(node)), recorder.poll()
    (subscription,) = node.get_subscriptions_info_by_topic("/episode")
    assert subscription.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT

    def both_recorded() -> bool:
        reliable.publish(String(data="reliable"))
        best_effort.publish(String(data="best effort"))
        return {"reliable", "best effort"} <= {text for _, text in recorded_strings(bag / "mixed_0.mcap")}

    assert wait_for(both_recorded, 15.0, spin(node))
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=15) == 0
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    (topic,) = info["topics_with_message_count"]
    offered = topic["topic_metadata"]["offered_qos_profiles"]
    assert sorted(p["reliability"] for p in offered) == ["best_effort", "reliable"]
    assert topic["message_count"] == len(recorded_strings(bag / "mixed_0.mcap"))


def test_a_latched_message_published_before_the_recorder_started_is_recorded(tmp_path, launch, node) -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    latched = node.create_publisher(String, "/episode", QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    latched.publish(String(data="start"))  # nobody listens yet
    bag = tmp_path / "latched"
    recorder = start_recorder(launch, bag, "-p", "topics:=[/episode]", "-p", "flush_period:=0.1")
    assert wait_for(lambda: recorded_strings(bag / "latched_0.mcap"), 15.0, spin(node)), recorder.poll()
    (subscription,) = node.get_subscriptions_info_by_topic("/episode")
    assert subscription.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=15) == 0
    assert [text for _, text in recorded_strings(bag / "latched_0.mcap")] == ["start"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    (topic,) = info["topics_with_message_count"]
    assert topic["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"


def test_with_use_sim_time_messages_are_logged_at_the_clock_time(tmp_path, launch, node) -> None:
    """use_sim_time:=true: each message's log time is /clock's time when it arrived, not the wall clock."""
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    from iltd3_nav.nodes.common import time_msg

    first, second = 1_000_250_000_000, 2_000_500_000_000  # ns of simulated time, far from the wall clock's
    clock = node.create_publisher(Clock, "/clock", 10)
    episode = string_publisher(node)
    bag = tmp_path / "sim_time"
    recorder = start_recorder(launch, bag, "-p", "topics:=[/episode]", "-p", "flush_period:=0.1",
                              "-p", "use_sim_time:=true")
    # The recorder's /clock subscription exists from its start; /episode is subscribed once discovered, by which
    # time it has had the first clock.
    assert wait_for(lambda: (clock.publish(Clock(clock=time_msg(first))),
                             clock.get_subscription_count() > 0 and episode.get_subscription_count() > 0)[1],
                    15.0, spin(node)), recorder.poll()
    for _ in range(5):
        clock.publish(Clock(clock=time_msg(first)))
    sent = published_strings(node, episode, ["a"] * 5, recorder)
    assert wait_for(lambda: len(recorded_strings(bag / "sim_time_0.mcap")) == len(sent), 15.0, spin(node))

    def clock_moved_on() -> bool:  # the recorder follows /clock when it changes
        clock.publish(Clock(clock=time_msg(second)))
        episode.publish(String(data="b"))
        recorded = recorded_strings(bag / "sim_time_0.mcap")
        return recorded[-1] == (second, "b")

    assert wait_for(clock_moved_on, 15.0, spin(node))
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=15) == 0
    recorded = recorded_strings(bag / "sim_time_0.mcap")
    assert recorded[:5] == [(first, "a")] * 5
    assert {t for t, _ in recorded[5:]} <= {first, second}  # never the wall clock (about 1.8e18 ns now)


def test_a_publisher_without_a_type_hash_gets_none_in_the_metadata() -> None:
    from rclpy.type_hash import TypeHash

    from iltd3_nav.nodes.recorder import type_hash_text

    assert type_hash_text(TypeHash()) == ""  # rclpy reads it "INVALID"; the bag then takes the standard type's
    assert type_hash_text(TypeHash(version=1, value=bytes(32))) == "RIHS01_" + "00" * 32
