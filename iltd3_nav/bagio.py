"""rosbag2-layout bags, ROS-free: a crash-safe MCAP writer and a lenient MCAP reader for damaged files.

A bag is what ``ros2 bag record -s mcap`` on Jazzy writes: a directory ``NAME/`` with ``metadata.yaml``
(rosbag2 version 9, ``ros_distro: jazzy``) and ``NAME_0.mcap``, ``NAME_1.mcap`` ... (one per split). Each
MCAP file has the ``ros2`` profile, ``ros2msg`` schemas, ``cdr`` channels whose metadata holds the
publishers' offered QoS and the topic type hash, and zstd-compressed (or plain) chunks. Messages are written
as the serialized bytes received: this module never deserialises.

Crash safety: the open chunk is closed and flushed to the OS at least every ``flush_period`` seconds, so a
SIGKILL loses at most that much data; ``read_mcap`` then reads every complete chunk of the footer-less file.
A failed write (disk full, file size limit, vanished directory) raises ``BagError`` once and stops the
writer; what was flushed before stays readable.
"""

from __future__ import annotations

import contextlib
import io
import os
import struct
import time
from collections import Counter
from collections.abc import Callable, Container, Iterable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.writer import CompressionType, Writer

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

ROS_DISTRO = "jazzy"
ROSBAG2_VERSION = 9
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "none": CompressionType.NONE}
INFINITE_NS = 2**63 - 1
"""rmw's "infinite" duration (deadline, lifespan, lease), which rosbag2 writes as 9223372036 s 854775807 ns."""


class BagError(RuntimeError):
    """A bag that cannot be written or read; the message names the file and says what went wrong."""


def qos_profile(
    *,
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "keep_last",
    depth: int = 10,
    deadline_ns: int = INFINITE_NS,
    lifespan_ns: int = INFINITE_NS,
    liveliness: str = "automatic",
    liveliness_lease_duration_ns: int = INFINITE_NS,
    avoid_ros_namespace_conventions: bool = False,
) -> dict:
    """One offered QoS profile in the rosbag2 v9 layout (enum names lower case, durations as sec/nsec)."""

    def duration(ns: int) -> dict:
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

    return {
        "history": history,
        "depth": depth,
        "reliability": reliability,
        "durability": durability,
        "deadline": duration(deadline_ns),
        "lifespan": duration(lifespan_ns),
        "liveliness": liveliness,
        "liveliness_lease_duration": duration(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": avoid_ros_namespace_conventions,
    }


@dataclass(frozen=True)
class TopicInfo:
    """A recorded topic: name, ROS type (``pkg/msg/Type``), offered QoS of its publishers and type hash.

    ``schema`` is the ros2msg definition text (with dependencies, rosbag2's ``MSG:`` separators); when
    None it is generated (``message_definition``), and left empty for a type no installed package defines.
    """

    name: str
    type: str
    offered_qos: tuple[dict, ...] = ()
    type_hash: str = ""
    schema: str | None = None


@lru_cache(maxsize=1)
def jazzy_store() -> Typestore:
    """rosbags' type store of the standard ROS 2 Jazzy messages (schemas, hashes, CDR (de)serialisation)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def message_definition(type_name: str, prefixes: Iterable[str] | None = None) -> tuple[str, str]:
    """ros2msg definition and RIHS01 hash of ``type_name`` (``pkg/msg/Type``): a standard type's from rosbags'
    Jazzy store, any other's from the ``share/<pkg>/msg/*.msg`` files of the installed packages (``prefixes``,
    default ``$AMENT_PREFIX_PATH``), where ``ros2 bag record`` finds them too, so Foxglove and rosbags can decode
    a robot's own messages. Empty strings for a type no package defines: the bag still records its bytes."""
    store = jazzy_store()
    try:
        if type_name not in store.types:
            from rosbags.typesys import Stores, get_typestore

            store = get_typestore(Stores.ROS2_JAZZY)  # a fresh one: the shared store stays the standard set
            paths = os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if prefixes is None else prefixes
            store.register(_installed_messages(type_name, store.types, [Path(p) for p in paths if p]))
        return store.generate_msgdef(type_name, ros_version=2)[0], store.hash_rihs01(type_name)
    except Exception:  # rosbags and its .msg parser raise several types; a definition we cannot read is no schema
        return "", ""


def _installed_messages(type_name: str, known: Container[str], prefixes: list[Path]) -> dict:
    """rosbags' parsed ``.msg`` definitions of ``type_name`` and the types it uses that ``known`` lacks."""
    from rosbags.typesys import get_types_from_msg

    found: dict = {}
    wanted = [type_name]
    while wanted:
        name = wanted.pop()
        if name in found or name in known:
            continue
        package, kind, short = name.split("/")
        path = next((path for path in (prefix / "share" / package / kind / f"{short}.msg" for prefix in prefixes)
                     if path.exists()), None)
        if path is None:
            raise FileNotFoundError(f"no installed package defines {name}")
        found.update(get_types_from_msg(path.read_text(), name))
        wanted += [used for _, field_type in found[name][1] for used in _used_types(field_type)]
    return found


def _used_types(field_type: tuple) -> list[str]:
    """The message types a parsed field refers to (itself, or its arrays' and sequences' element type)."""
    from rosbags.typesys.base import Nodetype

    kind, detail = field_type
    if kind == Nodetype.NAME:
        return [detail]
    return _used_types(detail[0]) if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE) else []


@dataclass
class _Topic:
    info: TopicInfo
    schema: str
    type_hash: str
    count: int = 0  # messages in the whole bag
    file_channel: int = 0  # channel id in the currently open file


@dataclass
class _FileStats:
    path: str
    start_ns: int | None = None
    end_ns: int = 0
    count: int = 0
    counts_before: dict[str, int] = field(default_factory=dict)  # each topic's messages in the earlier files


class BagWriter:
    """Writes one rosbag2 MCAP bag directory; see the module docstring for layout and crash behaviour.

    ``max_bag_size`` (bytes) and ``max_bag_duration`` (seconds of message time) start a new file when
    exceeded (0 = never), like ``ros2 bag record -b/-d``. Use as a context manager or call ``close()``.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        compression: str = "zstd",
        chunk_size: int = 1024 * 1024,
        flush_period: float = 0.5,
        max_bag_size: int = 0,
        max_bag_duration: float = 0.0,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise BagError(f"unknown compression {compression!r}; choose one of {sorted(COMPRESSIONS)}")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} already exists; a bag is never overwritten: choose another output")
        try:
            self.path.mkdir(parents=True)
        except OSError as err:
            raise BagError(f"cannot create bag directory {self.path}: {err.strerror or err}") from err
        self.compression = compression
        self.chunk_size = chunk_size
        self.flush_period = flush_period
        self.max_bag_size = max_bag_size
        self.max_bag_duration_ns = int(max_bag_duration * 1e9)
        self._topics: list[_Topic] = []
        self._files: list[_FileStats] = []
        self._stream: io.BufferedWriter | None = None
        self._mcap: Writer | None = None
        self._last_flush = time.monotonic()
        self.failed: str | None = None
        self.closed = False
        self._guard(self._open_file)

    # -- public API -------------------------------------------------------------------------------

    @property
    def files(self) -> list[Path]:
        return [self.path / f.path for f in self._files]

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics)

    def add_topic(self, info: TopicInfo) -> int:
        """Register a topic (any time, also mid-recording); returns the id ``write`` takes."""
        schema, known_hash = (info.schema, "") if info.schema is not None else message_definition(info.type)
        topic = _Topic(info, schema, info.type_hash or known_hash)
        self._topics.append(topic)
        self._guard(self._register, topic)
        return len(self._topics) - 1

    def write(self, topic_id: int, log_time_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized message received at ``log_time_ns``; may split and flush."""
        if self.failed or self.closed:
            raise BagError(f"bag {self.path} is not recording ({self.failed or 'closed'})")
        self._guard(self._write, self._topics[topic_id], int(log_time_ns), bytes(data))

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS: what a SIGKILL after this cannot lose."""
        self._guard(self._flush)

    def close(self) -> None:
        """Finish the open file (summary, index, footer) and write the final metadata.yaml. Idempotent."""
        if self.closed:
            return
        self.closed = True
        if self.failed:
            self._abandon_file()
            self._recount_last_file()
            self._try_metadata()
            return
        try:
            self._guard(self._finish_file)
        except BagError:
            self._try_metadata()
            raise
        self._guard(self._write_metadata)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals --------------------------------------------------------------------------------

    def _guard(self, function: Callable[..., object], *args: object) -> None:
        """Run a step that touches the disk; turn an OS error into one BagError and stop the writer."""
        try:
            function(*args)
        except OSError as err:
            where = self.files[-1] if self._files else self.path
            self.failed = f"cannot write {where}: {err.strerror or err}"
            self._abandon_file()
            raise BagError(f"{self.failed}; recording stopped, the data written before stays readable") from err

    def _open_file(self) -> None:
        name = f"{self.path.name}_{len(self._files)}.mcap"
        self._stream = open(self.path / name, "xb")  # noqa: SIM115 - lives until the split or close
        self._mcap = Writer(self._stream, chunk_size=self.chunk_size,
                            compression=COMPRESSIONS[self.compression])
        self._mcap.start(profile="ros2", library="iltd3_nav.bagio (mcap-python)")
        self._files.append(_FileStats(name, counts_before={t.info.name: t.count for t in self._topics}))
        for topic in self._topics:
            self._register(topic)
        self._stream.flush()  # a crash right after a split leaves the header only: `iltd3 dataset` skips such a file
        self._write_metadata()

    def _register(self, topic: _Topic) -> None:
        assert self._mcap is not None
        schema_id = self._mcap.register_schema(topic.info.type, "ros2msg", topic.schema.encode())
        qos = yaml.safe_dump(list(topic.info.offered_qos), sort_keys=False) if topic.info.offered_qos else ""
        metadata = {"offered_qos_profiles": qos, "topic_type_hash": topic.type_hash}
        topic.file_channel = self._mcap.register_channel(topic.info.name, "cdr", schema_id, metadata)

    def _write(self, topic: _Topic, log_time: int, data: bytes) -> None:
        current = self._files[-1]
        too_big = self.max_bag_size and current.count and self._stream.tell() >= self.max_bag_size
        too_long = (self.max_bag_duration_ns and current.start_ns is not None
                    and log_time - current.start_ns >= self.max_bag_duration_ns)
        if too_big or too_long:
            self._finish_file()
            self._open_file()
            current = self._files[-1]
        assert self._mcap is not None
        self._mcap.add_message(topic.file_channel, log_time=log_time, data=data, publish_time=log_time,
                               sequence=topic.count)
        topic.count += 1
        current.count += 1
        current.start_ns = log_time if current.start_ns is None else min(current.start_ns, log_time)
        current.end_ns = max(current.end_ns, log_time)
        if time.monotonic() - self._last_flush >= self.flush_period:
            self._flush()

    def _flush(self) -> None:
        assert self._mcap is not None and self._stream is not None
        # mcap 1.6's Writer closes chunks only by size; its private finaliser is the one way to bound the
        # data a crash can lose by time (mcap is pinned in requirements.txt; test_bagio checks this works).
        self._mcap._Writer__finalize_chunk()  # type: ignore[attr-defined]
        self._stream.flush()
        self._last_flush = time.monotonic()

    def _finish_file(self) -> None:
        assert self._mcap is not None and self._stream is not None
        self._mcap.finish()
        self._stream.close()
        self._mcap = self._stream = None

    def _abandon_file(self) -> None:
        """After a write error: release the file without writing more (the reader recovers its chunks)."""
        if self._stream is not None:
            # the buffered tail cannot be written either; what is already on disk stays readable
            with contextlib.suppress(OSError):
                self._stream.close()
        self._mcap = self._stream = None

    def _recount_last_file(self) -> None:
        """After a write error: count what the abandoned file holds readable, not what was handed to it (the
        failed write and the unflushed tail are lost), so metadata.yaml tells what a reader will find."""
        if not self._files:
            return
        last = self._files[-1]
        try:
            contents = read_mcap(self.path / last.path)
        except BagError:  # not even its header reached the disk
            contents = McapContents(self.path / last.path)
        messages = [m for m in contents.messages if m.channel_id in contents.channels]
        readable = Counter(contents.channels[m.channel_id].topic for m in messages)
        for topic in self._topics:
            topic.count = last.counts_before.get(topic.info.name, 0) + readable[topic.info.name]
        times = [message.log_time for message in messages]
        last.count, last.start_ns, last.end_ns = len(times), min(times, default=None), max(times, default=0)

    def _try_metadata(self) -> None:
        """After a write error: metadata.yaml with the counts so far, if the disk takes even that."""
        with contextlib.suppress(OSError):
            self._write_metadata()

    def _write_metadata(self) -> None:
        """metadata.yaml as rosbag2 v9 writes it; rewritten at each split and at close (atomic replace)."""
        starts = [f.start_ns for f in self._files if f.start_ns is not None]
        start = min(starts) if starts else 0
        end = max((f.end_ns for f in self._files), default=0)
        info = {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": end - start if starts else 0},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.info.name,
                        "type": t.info.type,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": list(t.info.offered_qos),
                        "type_description_hash": t.type_hash,
                    },
                    "message_count": t.count,
                }
                for t in self._topics
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [f.path for f in self._files],
            "files": [
                {
                    "path": f.path,
                    "starting_time": {"nanoseconds_since_epoch": f.start_ns or 0},
                    "duration": {"nanoseconds": f.end_ns - f.start_ns if f.start_ns is not None else 0},
                    "message_count": f.count,
                }
                for f in self._files
            ],
            "custom_data": {},
            "ros_distro": ROS_DISTRO,
        }
        tmp = self.path / ".metadata.yaml.tmp"
        tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
        os.replace(tmp, self.path / "metadata.yaml")


# -- reading ----------------------------------------------------------------------------------------


class RawMessage(NamedTuple):
    """One message as stored: its channel, log time (ns) and serialized bytes."""

    channel_id: int
    log_time: int
    data: bytes


@dataclass
class McapContents:
    """Everything readable from one MCAP file, in file order; ``problem`` says why reading stopped early."""

    path: Path
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[RawMessage] = field(default_factory=list)
    problem: str | None = None
    truncated: bool = False
    """Reading stopped at the end of the file, not at damaged bytes: a writer killed before it finished."""

    def add(self, record: object) -> None:
        if isinstance(record, Message):
            self.messages.append(RawMessage(record.channel_id, record.log_time, record.data))
        elif isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record


_RECORD = struct.Struct("<BQ")  # opcode, length
_MESSAGE = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time; then the data


def _read_chunk(chunk: Chunk, contents: McapContents) -> None:
    """Decompress and CRC-check a chunk, then split its records in place. mcap's reader builds a Python
    record object per message, which made it the slowest step of reading a bag (profiled)."""
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    data = memoryview(stream.read(size))
    position = 0
    while position < size:
        opcode, length = _RECORD.unpack_from(data, position)
        body, position = position + 9, position + 9 + length
        if position > size:
            raise ValueError(f"a record of {length} bytes runs past the end of its chunk")
        if opcode == Opcode.MESSAGE:
            channel_id, _, log_time, _ = _MESSAGE.unpack_from(data, body)
            contents.messages.append(RawMessage(channel_id, log_time, bytes(data[body + _MESSAGE.size:position])))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            record_type = Schema if opcode == Opcode.SCHEMA else Channel
            contents.add(record_type.read(ReadDataStream(io.BytesIO(data[body:position]))))


def read_mcap(path: str | os.PathLike) -> McapContents:
    """Read an MCAP file front to back without needing its summary, validating chunk CRCs.

    A file that is not MCAP at all (empty, wrong magic, no header) raises ``BagError``. A damaged one
    (truncated, no footer, CRC mismatch, bad lengths) returns what precedes the damage with ``problem`` set,
    so a recording killed mid-write still yields every flushed chunk. Never reads past the file's size.
    """
    path = Path(path)
    contents = McapContents(path)
    try:
        size = path.stat().st_size
        stream = path.open("rb")
    except OSError as err:
        raise BagError(f"cannot open {path}: {err.strerror or err}") from err
    with stream:
        head = stream.read(9)
        if len(head) < 9 or head[:8] != b"\x89MCAP0\r\n" or head[8] != 0x01:
            what = "empty" if not head else "no MCAP header" if head[:8] == b"\x89MCAP0\r\n" else "not MCAP"
            raise BagError(f"{path} is not a readable MCAP file ({what})")
        stream.seek(0)
        reader = StreamReader(stream, emit_chunks=True, validate_crcs=True, record_size_limit=size)
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    _read_chunk(record, contents)
                else:
                    contents.add(record)
        except Exception as err:  # any decoding failure of damaged bytes (mcap, zstd, struct) is damage
            # Cut short (a killed writer, a full disk) wherever the cut falls: mid-record the reader runs out of
            # bytes (EndOfFile, or a partial field that fails to unpack at the file's end), or the record's
            # length is more than the whole file (``record_size_limit``); damaged bytes fail before the end.
            contents.truncated = isinstance(err, (EndOfFile, RecordLengthLimitExceeded)) or stream.tell() >= size
            detail = "the file ends early (no footer: a killed writer?)" if contents.truncated \
                else str(err) or type(err).__name__
            contents.problem = f"damaged after {len(contents.messages)} readable messages: {detail}"
    return contents


def write_bag(path: str | os.PathLike, messages: Iterable[tuple[str, str, int, object]], **writer_options) -> Path:
    """Serialize (topic, type, log_time_ns, message) tuples into a new bag: for fixtures and benches.

    Messages are rosbags objects (see ``make_scan`` ...); the recording hot path never comes here.
    """
    store = jazzy_store()
    with BagWriter(path, **writer_options) as writer:
        ids: dict[str, int] = {}
        for topic, type_name, log_time, message in messages:
            if topic not in ids:
                ids[topic] = writer.add_topic(TopicInfo(topic, type_name, (qos_profile(),)))
            writer.write(ids[topic], log_time, store.serialize_cdr(message, type_name))
    return Path(path)


def ros_types() -> dict[str, type]:
    """rosbags' Jazzy message classes by ``pkg/msg/Type`` name, to build messages for ``write_bag``."""
    return jazzy_store().types


def _header(t_ns: int, frame: str):
    types = ros_types()
    stamp = types["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def make_scan(t_ns: int, ranges, angle_min: float, angle_increment: float, range_min: float = 0.1,
              range_max: float = 10.0, frame: str = "laser") -> tuple[str, object]:
    """(type, message) of a LaserScan for ``write_bag``."""
    import numpy as np

    ranges = np.asarray(ranges, dtype=np.float32)
    msg = ros_types()["sensor_msgs/msg/LaserScan"](
        header=_header(t_ns, frame), angle_min=angle_min,
        angle_max=angle_min + angle_increment * (len(ranges) - 1), angle_increment=angle_increment,
        time_increment=0.0, scan_time=0.1, range_min=range_min, range_max=range_max, ranges=ranges,
        intensities=np.zeros(0, dtype=np.float32))
    return "sensor_msgs/msg/LaserScan", msg


def make_odom(t_ns: int, x: float, y: float, yaw: float, v: float = 0.0, w: float = 0.0) -> tuple[str, object]:
    """(type, message) of an Odometry in frame odom -> base_link."""
    import math

    import numpy as np

    t = ros_types()
    pose = t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
    twist = make_twist(v, w)[1]
    msg = t["nav_msgs/msg/Odometry"](
        header=_header(t_ns, "odom"), child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))
    return "nav_msgs/msg/Odometry", msg


def make_twist(v: float, w: float) -> tuple[str, object]:
    t = ros_types()
    vector = t["geometry_msgs/msg/Vector3"]
    return "geometry_msgs/msg/Twist", t["geometry_msgs/msg/Twist"](
        linear=vector(x=v, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=w))


def make_goal(t_ns: int, x: float, y: float, frame: str = "odom") -> tuple[str, object]:
    t = ros_types()
    pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                       orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
    return "geometry_msgs/msg/PoseStamped", t["geometry_msgs/msg/PoseStamped"](header=_header(t_ns, frame),
                                                                             pose=pose)


def make_string(text: str) -> tuple[str, object]:
    return "std_msgs/msg/String", ros_types()["std_msgs/msg/String"](data=text)
