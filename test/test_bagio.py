"""bagio: rosbag2 v9 MCAP layout, splits, never-overwrite, crash and disk-full behaviour, lenient reading."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from iltd3_nav.bagio import BagError, BagWriter, TopicInfo, message_definition, qos_profile, read_mcap

STORE = get_typestore(Stores.ROS2_JAZZY)


def string_cdr(text: str) -> bytes:
    return bytes(STORE.serialize_cdr(STORE.types["std_msgs/msg/String"](data=text), "std_msgs/msg/String"))


def write_strings(path: Path, count: int, **kwargs) -> list[bytes]:
    payloads = [string_cdr(f"message {i}") for i in range(count)]
    with BagWriter(path, **kwargs) as writer:
        topic = writer.add_topic(TopicInfo("/chat", "std_msgs/msg/String",
                                           (qos_profile(reliability="best_effort"),)))
        for i, payload in enumerate(payloads):
            writer.write(topic, 1_000_000_000 + i * 10_000_000, payload)
    return payloads


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_round_trip_is_a_jazzy_rosbag2_v9_bag(tmp_path: Path, compression: str) -> None:
    bag = tmp_path / "demo"
    payloads = write_strings(bag, 50, compression=compression)

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == ["demo_0.mcap"] and info["message_count"] == 50
    topic = info["topics_with_message_count"][0]
    assert topic["message_count"] == 50
    assert topic["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert topic["topic_metadata"]["type_description_hash"] == STORE.hash_rihs01("std_msgs/msg/String")

    with AnyReader([bag]) as reader:
        got = [bytes(data) for _, _, data in reader.messages()]
        assert reader.connections[0].ext.offered_qos_profiles[0].depth == 10
    assert got == payloads

    with (bag / "demo_0.mcap").open("rb") as stream:
        mcap = make_reader(stream)
        assert mcap.get_header().profile == "ros2"
        summary = mcap.get_summary()
        channel = next(iter(summary.channels.values()))
        assert channel.message_encoding == "cdr" and "topic_type_hash" in channel.metadata
        assert yaml.safe_load(channel.metadata["offered_qos_profiles"])[0]["reliability"] == "best_effort"
        schema = next(iter(summary.schemas.values()))
        assert schema.encoding == "ros2msg" and schema.data == b"string data\n"
        chunks = summary.chunk_indexes
        assert chunks and {c.compression for c in chunks} == {"" if compression == "none" else "zstd"}
        assert [m.data for _, _, m in mcap.iter_messages()] == payloads


CUSTOM = {"my_robot_msgs/msg/Reading": "# a robot's own message\nstd_msgs/Header header\nmy_units_msgs/Level level\n"
                                         "float64[] values\n",
          "my_units_msgs/msg/Level": "uint8 LOW=0\nuint8 HIGH=1\nuint8 value\n"}
"""A custom message using a standard one and a custom one of another package."""


def install_messages(prefix: Path, definitions: dict[str, str]) -> None:
    """``.msg`` files where colcon installs them: ``PREFIX/share/<package>/msg/<Type>.msg``."""
    for name, text in definitions.items():
        package, kind, short = name.split("/")
        (prefix / "share" / package / kind).mkdir(parents=True, exist_ok=True)
        (prefix / "share" / package / kind / f"{short}.msg").write_text(text)


def test_a_custom_message_gets_its_installed_definition_so_readers_decode_it(tmp_path: Path, monkeypatch) -> None:
    from rosbags.typesys import get_types_from_msg

    robot, units = tmp_path / "robot_ws", tmp_path / "units_ws"  # two workspaces, as overlays are
    install_messages(robot, {"my_robot_msgs/msg/Reading": CUSTOM["my_robot_msgs/msg/Reading"]})
    install_messages(units, {"my_units_msgs/msg/Level": CUSTOM["my_units_msgs/msg/Level"]})
    monkeypatch.setenv("AMENT_PREFIX_PATH", os.pathsep.join([str(tmp_path / "missing"), str(robot), str(units)]))
    store = get_typestore(Stores.ROS2_JAZZY)
    for name, text in CUSTOM.items():
        store.register(get_types_from_msg(text, name))
    types = store.types
    header = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=3, nanosec=5),
                                          frame_id="base_link")
    message = types["my_robot_msgs/msg/Reading"](header=header, level=types["my_units_msgs/msg/Level"](value=1),
                                                 values=np.array([0.5, 2.0]))
    bag = tmp_path / "bag"
    with BagWriter(bag) as writer:
        topic = writer.add_topic(TopicInfo("/reading", "my_robot_msgs/msg/Reading"))
        writer.add_topic(TopicInfo("/unknown", "nobody_msgs/msg/Thing"))  # no package defines it: no schema
        writer.write(topic, 1_000_000_000, bytes(store.serialize_cdr(message, "my_robot_msgs/msg/Reading")))

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    hashes = {t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
              for t in info["topics_with_message_count"]}
    assert hashes == {"/reading": store.hash_rihs01("my_robot_msgs/msg/Reading"), "/unknown": ""}
    with AnyReader([bag]) as reader:  # decodes with the types the bag's own schemas define
        (connection, _, data), = reader.messages(connections=[c for c in reader.connections if c.topic == "/reading"])
        got = reader.deserialize(data, connection.msgtype)
    assert (got.header.frame_id, got.header.stamp.sec, got.level.value) == ("base_link", 3, 1)
    np.testing.assert_array_equal(got.values, [0.5, 2.0])
    schemas = {s.name: s.data.decode() for s in read_mcap(bag / "bag_0.mcap").schemas.values()}
    assert schemas["nobody_msgs/msg/Thing"] == "" and "MSG: my_units_msgs/Level" in schemas["my_robot_msgs/msg/Reading"]


def test_installed_message_files_give_the_standard_definitions_and_hashes() -> None:
    """The .msg files the ROS install carries, parsed for a custom type, give what rosbags' Jazzy store holds:
    the same text and RIHS01 hash the recorder writes for standard types (LaserScan, with Header and Time)."""
    from rosbags.typesys.store import Typestore

    from iltd3_nav.bagio import _installed_messages

    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    parsed = _installed_messages("sensor_msgs/msg/LaserScan", (), prefixes)
    assert sorted(parsed) == ["builtin_interfaces/msg/Time", "sensor_msgs/msg/LaserScan", "std_msgs/msg/Header"]
    store = Typestore()
    store.register(parsed)
    assert store.hash_rihs01("sensor_msgs/msg/LaserScan") == STORE.hash_rihs01("sensor_msgs/msg/LaserScan")
    assert store.generate_msgdef("sensor_msgs/msg/LaserScan", ros_version=2) == \
        STORE.generate_msgdef("sensor_msgs/msg/LaserScan", ros_version=2)
    # nav_msgs/Goals is newer than rosbags' Jazzy store: its hash against the one rosidl generated at build time
    generated = next((p / "share/nav_msgs/msg/Goals.json" for p in prefixes
                      if (p / "share/nav_msgs/msg/Goals.json").exists()), None)
    if generated is not None:
        hashes = {h["type_name"]: h["hash_string"] for h in json.loads(generated.read_text())["type_hashes"]}
        assert message_definition("nav_msgs/msg/Goals")[1] == hashes["nav_msgs/msg/Goals"]


def test_split_by_size_and_duration(tmp_path: Path) -> None:
    by_size = write_strings(tmp_path / "size", 200, chunk_size=300, max_bag_size=1500)
    files = sorted((tmp_path / "size").glob("*.mcap"))
    assert len(files) > 2
    with AnyReader([tmp_path / "size"]) as reader:
        assert [bytes(d) for _, _, d in reader.messages()] == by_size
    write_strings(tmp_path / "time", 200, max_bag_duration=0.5)  # 2 s of messages at 100 Hz
    assert len(list((tmp_path / "time").glob("*.mcap"))) == 4


def test_never_overwrites_and_reports_unwritable_output(tmp_path: Path) -> None:
    write_strings(tmp_path / "bag", 1)
    with pytest.raises(BagError, match="already exists"):
        BagWriter(tmp_path / "bag")
    (tmp_path / "file").write_text("x")
    with pytest.raises(BagError, match="cannot create bag directory"):
        BagWriter(tmp_path / "file" / "bag")
    with pytest.raises(BagError, match="unknown compression"):
        BagWriter(tmp_path / "other", compression="lz5")


WRITE_UNTIL_FULL = """
import resource, signal, sys
from iltd3_nav.bagio import BagError, BagWriter, TopicInfo
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)       # writes past the limit fail with EFBIG, like ENOSPC
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))
writer = BagWriter(sys.argv[1], compression="none", chunk_size=20_000, flush_period=0.0)
topic = writer.add_topic(TopicInfo("/blob", "std_msgs/msg/String"))
for i in range(1000):
    try:
        writer.write(topic, i * 1000, bytes(1000))
    except BagError as err:
        print("ERROR", err, flush=True)
        writer.close()
        sys.exit(3)
"""


def test_disk_full_gives_a_clear_error_and_keeps_written_data(tmp_path: Path) -> None:
    bag = tmp_path / "full"
    run = subprocess.run([sys.executable, "-c", WRITE_UNTIL_FULL, str(bag)], capture_output=True, text=True,
                         timeout=60, cwd=Path(__file__).resolve().parents[1])
    assert run.returncode == 3, run.stderr
    assert "full_0.mcap" in run.stdout and "recording stopped" in run.stdout
    contents = read_mcap(bag / "full_0.mcap")
    assert contents.problem is not None and len(contents.messages) > 100
    assert all(m.data == bytes(1000) for m in contents.messages)


def test_unflushed_tail_is_bounded_by_flush_and_recovered_without_footer(tmp_path: Path) -> None:
    """A writer that dies after flush() leaves a footer-less file; every flushed message is readable."""
    bag = tmp_path / "killed"
    writer = BagWriter(bag, flush_period=3600.0)
    topic = writer.add_topic(TopicInfo("/chat", "std_msgs/msg/String"))
    for i in range(30):
        writer.write(topic, i, string_cdr(str(i)))
    writer.flush()
    writer.write(topic, 99, string_cdr("lost"))  # still in the open chunk: a crash loses it
    snapshot = tmp_path / "snapshot.mcap"
    snapshot.write_bytes((bag / "killed_0.mcap").read_bytes())
    writer.close()
    contents = read_mcap(snapshot)
    assert len(contents.messages) == 30 and "ends early" in contents.problem
    assert contents.channels[1].topic == "/chat"


def conformance_expected_messages(json_path: Path) -> list[list[int]]:
    records = json.loads(json_path.read_text())["records"]
    return [[int(b) for b in dict(r["fields"])["data"]] for r in records if r["type"] == "Message"]


def test_reads_every_conformance_file_as_specified(shared_data: Path) -> None:
    files = sorted((shared_data / "mcap-conformance" / "selected").glob("*.mcap"))
    assert files
    for path in files:
        contents = read_mcap(path)
        assert contents.problem is None, path
        assert [list(m.data) for m in contents.messages] == conformance_expected_messages(
            path.with_suffix(".json")), path


@pytest.mark.parametrize("name,readable", [
    ("empty", None), ("magic_only", None), ("bad_leading_magic", None), ("no_end_magic", 10),
    ("no_footer_no_end_magic", 10), ("truncated_mid_chunk", 0), ("chunk_crc_mismatch", 0),
    ("chunk_length_overflows_file", 0),
])
def test_damaged_files_fail_clearly_or_yield_their_readable_part(shared_data: Path, name: str,
                                                                readable: int | None) -> None:
    path = shared_data / "mcap-conformance" / "derived-broken" / f"{name}.mcap"
    if readable is None:
        with pytest.raises(BagError, match=f"{name}.mcap is not a readable MCAP file"):
            read_mcap(path)
        return
    contents = read_mcap(path)
    assert contents.problem and len(contents.messages) == readable


def test_failed_writer_refuses_further_writes(tmp_path: Path) -> None:
    writer = BagWriter(tmp_path / "bag", flush_period=0.0)
    topic = writer.add_topic(TopicInfo("/chat", "std_msgs/msg/String"))
    writer.write(topic, 0, string_cdr("kept"))
    os.close(writer._stream.fileno())  # the file descriptor goes away under the writer (like a yanked disk)
    with pytest.raises(BagError, match="recording stopped"):
        writer.write(topic, 1, string_cdr("fails"))
    with pytest.raises(BagError, match="not recording"):
        writer.write(topic, 2, string_cdr("refused"))
    writer.close()
    assert [m.data for m in read_mcap(tmp_path / "bag" / "bag_0.mcap").messages] == [string_cdr("kept")]
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == 1, "metadata.yaml counts what is readable, not the write that failed"
    assert [t["message_count"] for t in info["topics_with_message_count"]] == [1]
    assert info["files"][0]["message_count"] == 1 and info["duration"]["nanoseconds"] == 0


# -- mutation audit: behaviour the tests above did not pin ------------------------------------------------------


def bag_info(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def test_qos_durations_are_seconds_and_nanoseconds() -> None:
    profile = qos_profile(deadline_ns=1_500_000_001)
    assert profile["deadline"] == {"sec": 1, "nsec": 500_000_001}
    assert profile["lifespan"] == {"sec": 9223372036, "nsec": 854775807}  # rmw's infinite, as rosbag2 writes it


def test_split_metadata_gives_each_files_count_start_and_duration(tmp_path: Path) -> None:
    """200 messages from 1 s at 100 Hz split every 0.5 s: four files of exactly 50, each 0.49 s long; the message
    at 1.5 s (0.5 s after its file's first) opens the next file."""
    write_strings(tmp_path / "bag", 200, max_bag_duration=0.5)
    info = bag_info(tmp_path / "bag")
    assert info["starting_time"] == {"nanoseconds_since_epoch": 1_000_000_000}
    assert info["duration"] == {"nanoseconds": 1_990_000_000} and info["message_count"] == 200
    assert info["relative_file_paths"] == [f"bag_{k}.mcap" for k in range(4)]
    assert info["files"] == [{"path": f"bag_{k}.mcap",
                              "starting_time": {"nanoseconds_since_epoch": 1_000_000_000 + k * 500_000_000},
                              "duration": {"nanoseconds": 490_000_000}, "message_count": 50} for k in range(4)]


def test_metadata_times_span_messages_written_out_of_time_order(tmp_path: Path) -> None:
    """Starting time is the earliest message, duration up to the latest, in one file and across splits; a split
    by size puts at least one message in each file (no empty file when the header alone exceeds the size)."""
    with BagWriter(tmp_path / "one") as writer:
        topic = writer.add_topic(TopicInfo("/chat", "std_msgs/msg/String"))
        for t in (2, 1, 3, 1.5):
            writer.write(topic, int(t * 1e9), string_cdr("x"))
    info = bag_info(tmp_path / "one")
    assert info["starting_time"]["nanoseconds_since_epoch"] == 1_000_000_000
    assert info["duration"]["nanoseconds"] == 2_000_000_000
    assert info["files"][0]["starting_time"]["nanoseconds_since_epoch"] == 1_000_000_000
    with BagWriter(tmp_path / "split", max_bag_size=1) as writer:
        topic = writer.add_topic(TopicInfo("/chat", "std_msgs/msg/String"))
        for t in (3, 1, 2):
            writer.write(topic, t * 1_000_000_000, string_cdr(str(t)))
    info = bag_info(tmp_path / "split")
    assert [f["message_count"] for f in info["files"]] == [1, 1, 1]
    assert info["starting_time"]["nanoseconds_since_epoch"] == 1_000_000_000
    assert info["duration"]["nanoseconds"] == 2_000_000_000
    assert [len(read_mcap(tmp_path / "split" / f["path"]).messages) for f in info["files"]] == [1, 1, 1]


def test_messages_carry_publish_time_and_a_sequence_per_topic(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "bag") as writer:
        a = writer.add_topic(TopicInfo("/a", "std_msgs/msg/String"))
        b = writer.add_topic(TopicInfo("/b", "std_msgs/msg/String"))
        for k, topic in enumerate((a, b, a, a, b)):
            writer.write(topic, 1_000 + k, string_cdr(str(k)))
    with (tmp_path / "bag" / "bag_0.mcap").open("rb") as stream:
        got = [(channel.topic, message.sequence, message.log_time, message.publish_time)
               for _, channel, message in make_reader(stream).iter_messages(log_time_order=False)]
    assert got == [("/a", 0, 1000, 1000), ("/b", 0, 1001, 1001), ("/a", 1, 1002, 1002), ("/a", 2, 1003, 1003),
                   ("/b", 1, 1004, 1004)]


def test_metadata_is_written_when_a_file_opens_and_after_a_failed_write(tmp_path: Path) -> None:
    """A recording killed before close still has a metadata.yaml naming its file; after a write error, close()
    rewrites it with the counts so far."""
    writer = BagWriter(tmp_path / "bag", flush_period=0.0)
    info = bag_info(tmp_path / "bag")
    assert info["relative_file_paths"] == ["bag_0.mcap"] and info["message_count"] == 0
    topic = writer.add_topic(TopicInfo("/chat", "std_msgs/msg/String"))
    writer.write(topic, 0, string_cdr("kept"))
    os.close(writer._stream.fileno())
    with pytest.raises(BagError, match="recording stopped"):
        writer.write(topic, 1, string_cdr("fails"))
    writer.close()
    assert bag_info(tmp_path / "bag")["message_count"] >= 1


def test_unreadable_files_say_why(tmp_path: Path) -> None:
    magic = b"\x89MCAP0\r\n"
    cases = {"empty": (b"", "empty"), "magic": (magic, "no MCAP header"),
             "footer_first": (magic + b"\x02" + bytes(28) + magic, "no MCAP header"),
             "text": (b"hello, this is not a bag at all", "not MCAP")}
    for name, (content, why) in cases.items():
        (tmp_path / f"{name}.mcap").write_bytes(content)
        with pytest.raises(BagError, match=rf"{name}\.mcap is not a readable MCAP file \({why}\)"):
            read_mcap(tmp_path / f"{name}.mcap")
    with pytest.raises(BagError, match=r"cannot open .*missing\.mcap"):
        read_mcap(tmp_path / "missing.mcap")


def test_damaged_bytes_are_not_taken_for_a_file_cut_short(tmp_path: Path) -> None:
    write_strings(tmp_path / "bag", 20, compression="none")
    whole = (tmp_path / "bag" / "bag_0.mcap").read_bytes()
    damaged = bytearray(whole)
    damaged[whole.index(b"message 7")] ^= 0x01  # one flipped bit inside the chunk: its CRC fails
    (tmp_path / "damaged.mcap").write_bytes(bytes(damaged))
    contents = read_mcap(tmp_path / "damaged.mcap")
    assert "crc" in contents.problem.lower() and not contents.truncated
    (tmp_path / "cut.mcap").write_bytes(whole[:whole.rindex(b"\x89MCAP0\r\n")])  # no end magic
    assert read_mcap(tmp_path / "cut.mcap").truncated


def test_a_record_running_past_the_end_of_its_chunk_is_damage(tmp_path: Path) -> None:
    """A chunk whose last message record claims more bytes than the chunk holds (CRC recomputed, so only the
    lengths tell): reading stops there instead of returning a message cut to the chunk's end."""
    import struct
    import zlib

    write_strings(tmp_path / "bag", 5, compression="none")
    data = bytearray((tmp_path / "bag" / "bag_0.mcap").read_bytes())
    position = 8
    while data[position] != 0x06:  # the first chunk
        position += 9 + struct.unpack_from("<Q", data, position + 1)[0]
    body = position + 9
    compression_length = struct.unpack_from("<I", data, body + 28)[0]
    records_length_at = body + 32 + compression_length
    records_start = records_length_at + 8
    records_end = records_start + struct.unpack_from("<Q", data, records_length_at)[0]
    record, last = records_start, None
    while record < records_end:
        last = record
        record += 9 + struct.unpack_from("<Q", data, record + 1)[0]
    assert data[last] == 0x05  # a message record
    struct.pack_into("<Q", data, last + 1, struct.unpack_from("<Q", data, last + 1)[0] + 100)
    struct.pack_into("<I", data, body + 24, zlib.crc32(bytes(data[records_start:records_end])))
    (tmp_path / "long.mcap").write_bytes(bytes(data))
    contents = read_mcap(tmp_path / "long.mcap")
    assert "runs past the end of its chunk" in contents.problem
    assert [m.data for m in contents.messages] == [string_cdr(f"message {i}") for i in range(4)]


def test_a_given_schema_type_hash_and_no_qos_are_recorded_as_given(tmp_path: Path) -> None:
    """The recorder passes each publisher's definition and hash (TopicInfo.schema, type_hash): they win over the
    generated ones; a topic without offered QoS gets an empty profile list in its channel."""
    given_hash = "RIHS01_" + "ab" * 32
    with BagWriter(tmp_path / "bag") as writer:
        writer.add_topic(TopicInfo("/given", "std_msgs/msg/String", schema="string data # as published\n",
                                   type_hash=given_hash))
        writer.add_topic(TopicInfo("/generated", "std_msgs/msg/String"))
    contents = read_mcap(tmp_path / "bag" / "bag_0.mcap")
    channels = {c.topic: c for c in contents.channels.values()}
    assert contents.schemas[channels["/given"].schema_id].data == b"string data # as published\n"
    assert contents.schemas[channels["/generated"].schema_id].data == b"string data\n"
    assert channels["/given"].metadata == {"offered_qos_profiles": "", "topic_type_hash": given_hash}
    assert channels["/generated"].metadata["topic_type_hash"] == STORE.hash_rihs01("std_msgs/msg/String")
    hashes = {t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
              for t in bag_info(tmp_path / "bag")["topics_with_message_count"]}
    assert hashes == {"/given": given_hash, "/generated": STORE.hash_rihs01("std_msgs/msg/String")}


def test_close_is_idempotent_and_a_closed_writer_says_so(tmp_path: Path) -> None:
    writer = BagWriter(tmp_path / "bag")
    topic = writer.add_topic(TopicInfo("/chat", "std_msgs/msg/String"))
    writer.write(topic, 0, string_cdr("x"))
    writer.close()
    writer.close()
    with pytest.raises(BagError, match=r"is not recording \(closed\)"):
        writer.write(topic, 1, string_cdr("late"))
    assert bag_info(tmp_path / "bag")["message_count"] == 1


def test_a_custom_message_with_a_sequence_of_custom_messages_gets_their_definitions(tmp_path: Path) -> None:
    install_messages(tmp_path, {"my_robot_msgs/msg/Readings": "my_units_msgs/Level[] levels\n",
                                "my_units_msgs/msg/Level": CUSTOM["my_units_msgs/msg/Level"]})
    text, type_hash = message_definition("my_robot_msgs/msg/Readings", [str(tmp_path)])
    assert "MSG: my_units_msgs/Level" in text and type_hash.startswith("RIHS01_")


def test_fixture_messages_have_the_geometry_and_motion_asked_for() -> None:
    from iltd3_nav.bagio import make_odom, make_scan

    _, scan = make_scan(0, [1.0, 2.0, 3.0], -1.0, 0.5)
    assert (scan.angle_min, scan.angle_max, scan.angle_increment) == (-1.0, 0.0, 0.5)
    _, odom = make_odom(0, 1.0, 2.0, 0.5, v=0.3, w=-0.2)
    assert (odom.twist.twist.linear.x, odom.twist.twist.angular.z) == (0.3, -0.2)


def test_a_file_cut_inside_a_record_counts_as_cut_short(tmp_path: Path) -> None:
    """A writer killed (or out of disk) mid-write leaves a partial record at the end, wherever the cut falls."""
    write_strings(tmp_path / "bag", 100, compression="none")
    whole = (tmp_path / "bag" / "bag_0.mcap").read_bytes()
    for cut in (100, len(whole) // 2, len(whole) - 1):
        (tmp_path / "cut.mcap").write_bytes(whole[:cut])
        contents = read_mcap(tmp_path / "cut.mcap")
        assert contents.truncated and "ends early" in contents.problem, (cut, contents.problem)
