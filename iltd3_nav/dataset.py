"""Bags -> imitation-learning arrays: ``iltd3 dataset BAG... -o data.npz`` and ``load_dataset``.

Each LaserScan becomes one sample, aligned in time with the other topics. Times are header stamps where a
message has one and receive (log) times moved by the scans' median stamp - receive offset otherwise (Twist,
String), unless stamps and receive times disagree by more than ``max_clock_offset`` (unsynchronised clocks):
then receive times for all (``clock``: auto, header, log). With that clock:
- pose: the odometry linearly interpolated at the scan's time (yaw unwrapped first); scans outside the
  odometry's span or in a gap longer than ``max_odom_gap`` are dropped;
- action: the command in effect, i.e. the last /cmd_vel (Twist or TwistStamped) at or before the scan;
  keyboard teleop publishes only on key presses, so a command holds until the next one unless
  ``command_timeout`` > 0 makes it expire to a stop (a driver watchdog);
- observation: ``perception.abstract_scan`` + ``normalize_observation``, the code the robot runs.

Episodes (a drive from a start to a goal): a /goal_pose message starts one; the next goal, reaching the goal
(within ``goal_tolerance``) or an /episode ``end ...`` message ends it; an /episode ``start`` without a goal
starts one whose goal is where it ends; episodes whose end mark names an outcome in ``drop_outcomes``
(default: collision) are dropped as failed demonstrations. A bag without goals uses hindsight goals: the
pose where the drive ended, per bag, per ``hindsight_segment`` seconds, and per /episode ``end`` mark. A gap
longer than ``max_scan_gap`` between kept scans splits an episode. ``drop_stationary`` removes
stretches of at least ``stationary_time`` s in which the command is zero and the robot does not move (the
episode is split there so no history spans the cut). Commands outside the action limits (e.g. reversing)
are clipped and counted. ``period`` > 0 resamples each episode to one sample per control period, the way the
runtime samples its observation history (a slower lidar's scan is held, extra scans are dropped).

Bags: MCAP (rosbag2 directories and bare ``.mcap`` files) chunk by chunk with ``bagio.read_mcap``, which
also reads killed recordings without summary and the intact part of damaged files (with a warning);
rosbag2 sqlite3 directories and ROS 1 ``.bag`` files via rosbags' AnyReader. Topics of other or unknown
types are skipped.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import struct
import sys
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import get_args

import numpy as np

from iltd3_nav.bagio import BagError, jazzy_store, read_mcap
from iltd3_nav.cli import HelpFormatter
from iltd3_nav.perception import (
    AboveMaxMeaning,
    ObservationSpec,
    ScanError,
    ZeroMeaning,
    abstract_scan,
    goal_features,
    normalize_observation,
    wrap_angle,
    yaw_from_quaternion,
)
from iltd3_nav.sim.robot import ActionLimits

FORMAT_VERSION = 1
SCAN_TYPE = "sensor_msgs/msg/LaserScan"
ODOM_TYPE = "nav_msgs/msg/Odometry"
COMMAND_TYPES = ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped")
GOAL_TYPE = "geometry_msgs/msg/PoseStamped"
MARK_TYPE = "std_msgs/msg/String"


class DatasetError(ValueError):
    """A bag or dataset file that cannot be used; the message names the file."""


@dataclass(frozen=True)
class ExtractOptions:
    """How bags become samples; every field is also an ``iltd3 dataset`` flag."""

    scan_topic: str = "/scan"
    odom_topic: str = "/odom"
    cmd_topic: str = "/cmd_vel"
    goal_topic: str = "/goal_pose"
    episode_topic: str = "/episode"
    spec: ObservationSpec = field(default_factory=ObservationSpec)
    limits: ActionLimits = field(default_factory=ActionLimits)
    yaw_offset: float = 0.0
    lidar_x_offset: float = 0.0
    zero_means: ZeroMeaning = "invalid"
    above_max_means: AboveMaxMeaning = "no_return"
    clock: str = "auto"
    max_clock_offset: float = 1.0
    goal_tolerance: float = 0.3
    hindsight_segment: float = 0.0
    command_timeout: float = 0.0
    max_odom_gap: float = 0.5
    max_scan_gap: float = 0.5
    drop_stationary: bool = False
    stationary_time: float = 1.0
    stationary_speed: float = 0.01
    stationary_turn: float = 0.02
    min_episode_steps: int = 2
    period: float = 0.0
    drop_outcomes: tuple[str, ...] = ("collision",)

    def to_dict(self) -> dict:
        data = {f.name: getattr(self, f.name) for f in fields(self)}
        return {**data, "spec": self.spec.to_dict(), "limits": self.limits.to_dict()}


@dataclass
class Report:
    """What extraction kept and dropped, per reason, plus warnings (damaged bags, skipped topics)."""

    scans: int = 0
    kept: int = 0
    episodes: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    clipped_commands: int = 0
    goal_mode: dict[str, str] = field(default_factory=dict)
    clock: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def drop(self, reason: str, count: int) -> None:
        if count:
            self.dropped[reason] = self.dropped.get(reason, 0) + int(count)

    def summary(self) -> str:
        lines = [f"scans read: {self.scans}, kept: {self.kept} in {self.episodes} episodes"]
        lines += [f"  dropped ({reason}): {count}" for reason, count in sorted(self.dropped.items())]
        if self.clipped_commands:
            lines.append(f"  commands clipped to the action limits: {self.clipped_commands}")
        lines += [f"  {bag}: {mode}; aligned on {self.clock.get(bag, '?')}" for bag, mode in self.goal_mode.items()]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


@dataclass
class Dataset:
    """Training arrays, one row per kept scan, episodes contiguous and in time order.

    obs (N, spec.size) float32 normalised; actions (N, 2) float32 normalised (``ActionLimits.to_normalized``);
    episode_starts (N,) bool, True at each episode's first row; episode_ids (N,) int64; times (N,) s;
    poses (N, 3) odom x, y, yaw; goals (N, 2); commands (N, 2) v, w in SI as recorded (before clipping).
    """

    obs: np.ndarray
    actions: np.ndarray
    episode_starts: np.ndarray
    episode_ids: np.ndarray
    times: np.ndarray
    poses: np.ndarray
    goals: np.ndarray
    commands: np.ndarray
    metadata: dict

    ARRAYS = ("obs", "actions", "episode_starts", "episode_ids", "times", "poses", "goals", "commands")

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def num_episodes(self) -> int:
        return int(self.episode_starts.sum())

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        np.savez_compressed(path, **{k: getattr(self, k) for k in self.ARRAYS},
                            metadata=np.array(json.dumps(self.metadata)))
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    def load(cls, path: str | os.PathLike) -> Dataset:
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in cls.ARRAYS}
                metadata = json.loads(str(data["metadata"]))
        except (OSError, KeyError, ValueError) as err:
            raise DatasetError(f"{path} is not a dataset written by `iltd3 dataset`: {err}") from err
        if metadata.get("format_version") != FORMAT_VERSION:
            raise DatasetError(f"{path}: unknown dataset format_version {metadata.get('format_version')!r}")
        return cls(**arrays, metadata=metadata)

    @classmethod
    def concatenate(cls, parts: Sequence[Dataset], metadata: dict) -> Dataset:
        offsets = np.cumsum([0] + [p.num_episodes for p in parts[:-1]])
        arrays = {k: np.concatenate([getattr(p, k) for p in parts]) for k in cls.ARRAYS if k != "episode_ids"}
        ids = np.concatenate([p.episode_ids + o for p, o in zip(parts, offsets, strict=True)])
        return cls(**arrays, episode_ids=ids.astype(np.int64), metadata=metadata)


# -- reading bags -----------------------------------------------------------------------------------


@dataclass
class Streams:
    """The messages extraction needs from one bag. Each row starts with its receive (log) time and its
    header stamp (NaN for messages without one or with a zero stamp), both in seconds."""

    scans: list[tuple[float, float]] = field(default_factory=list)
    scan_ranges: list[np.ndarray] = field(default_factory=list)
    scan_geometry: list[tuple[float, float, float, float]] = field(default_factory=list)
    odom: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    cmds: list[tuple[float, float, float, float]] = field(default_factory=list)
    goals: list[tuple[float, float, float, float]] = field(default_factory=list)
    marks: list[tuple[float, float, str]] = field(default_factory=list)
    topics: set[tuple[str, str]] = field(default_factory=set)
    """Every (topic, type) the bag has, used or not: a missing stream's warning names the candidates."""


def _stamp(sec: int, nanosec: int) -> float:
    return sec + nanosec * 1e-9 if sec or nanosec else math.nan


def _topic_roles(options: ExtractOptions) -> dict[str, tuple[str, tuple[str, ...]]]:
    return {
        options.scan_topic: ("scan", (SCAN_TYPE,)),
        options.odom_topic: ("odom", (ODOM_TYPE,)),
        options.cmd_topic: ("cmd", COMMAND_TYPES),
        options.goal_topic: ("goal", (GOAL_TYPE,)),
        options.episode_topic: ("mark", (MARK_TYPE,)),
    }


def _add(streams: Streams, role: str, t: float, msg) -> None:
    """Append one deserialised message (any ROS version) to the stream of its role."""
    header = getattr(msg, "header", None)
    stamp = _stamp(header.stamp.sec, header.stamp.nanosec) if header is not None else math.nan
    if role == "scan":
        _add_scan(streams, t, stamp, np.asarray(msg.ranges, dtype=np.float32),
                  (float(msg.angle_min), float(msg.angle_increment), float(msg.range_min), float(msg.range_max)))
    elif role == "odom":
        pose = msg.pose.pose
        q = pose.orientation
        streams.odom.append((t, stamp, pose.position.x, pose.position.y, yaw_from_quaternion(q.x, q.y, q.z, q.w)))
    elif role == "cmd":
        twist = getattr(msg, "twist", msg)  # TwistStamped wraps a Twist
        streams.cmds.append((t, stamp, twist.linear.x, twist.angular.z))
    elif role == "goal":
        streams.goals.append((t, stamp, msg.pose.position.x, msg.pose.position.y))
    else:
        streams.marks.append((t, stamp, str(msg.data).strip().lower()))


def _add_scan(streams: Streams, t: float, stamp: float, ranges: np.ndarray,
              geometry: tuple[float, float, float, float]) -> None:
    streams.scans.append((t, stamp))
    streams.scan_ranges.append(ranges)
    streams.scan_geometry.append(geometry)


def _cdr_string_end(raw: bytes | memoryview, offset: int) -> int:
    """Offset just past a CDR string starting at ``offset`` (uint32 length incl. NUL, then the bytes)."""
    return offset + 4 + _UINT32.unpack_from(raw, offset)[0]


def _align(offset: int, size: int) -> int:
    """CDR aligns relative to the byte after the 4-byte encapsulation header."""
    return 4 + (offset - 4 + size - 1) // size * size


_UINT32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_SCAN_FIELDS = struct.Struct("<7fI")  # angle_min, angle_max, increment, time_inc, scan_time, range_min/max, count
_POSE = struct.Struct("<7d")  # position x, y, z, orientation x, y, z, w
_TWIST = struct.Struct("<6d")


def _add_cdr_fast(streams: Streams, role: str, t: float, raw: bytes | memoryview) -> bool:
    """Little-endian ROS 2 CDR of the three hot types, read in place (rosbags builds whole message
    objects, several times slower for the scan + odometry stream); False when this path does not apply."""
    if len(raw) < 16 or raw[1] != 0x01:  # encapsulation CDR_LE only
        return False
    if role == "scan":
        start = _align(_cdr_string_end(raw, 12), 4)  # header: stamp (8 bytes), frame_id
        angle_min, _, increment, _, _, range_min, range_max, count = _SCAN_FIELDS.unpack_from(raw, start)
        _add_scan(streams, t, _stamp(*_STAMP.unpack_from(raw, 4)), np.frombuffer(raw, "<f4", count, start + 32),
                  (angle_min, increment, range_min, range_max))
    elif role == "odom":
        child_end = _cdr_string_end(raw, _align(_cdr_string_end(raw, 12), 4))
        x, y, _, qx, qy, qz, qw = _POSE.unpack_from(raw, _align(child_end, 8))
        streams.odom.append((t, _stamp(*_STAMP.unpack_from(raw, 4)), x, y, yaw_from_quaternion(qx, qy, qz, qw)))
    elif role == "cmd" and len(raw) == 52:  # a plain Twist: two Vector3 of float64 right after the header
        v, _, _, _, _, w = _TWIST.unpack_from(raw, 4)
        streams.cmds.append((t, math.nan, v, w))
    else:
        return False
    return True


def _mcap_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path] if path.suffix == ".mcap" else []
    return sorted(path.glob("*.mcap"), key=lambda p: (len(p.stem), p.stem))  # name_2 before name_10


def _missing_stream(path: str | os.PathLike, topics: set[tuple[str, str]], topic: str, types: tuple[str, ...],
                    flag: str) -> str:
    """The warning for a stream a bag lacks, naming its topics of the right type (a driver's own name for it)."""
    candidates = sorted(name for name, msgtype in topics if msgtype in types and name != topic)
    where = f"; the bag has them on {', '.join(candidates)} ({flag})" if candidates else ""
    return f"{path}: no {' or '.join(types)} messages on {topic}{where}"


def read_bag(path: str | os.PathLike, options: ExtractOptions, report: Report) -> Streams:
    """The scan, odom, command, goal and episode messages of one bag; warnings go to ``report``."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such bag")
    roles = _topic_roles(options)
    store = jazzy_store()
    streams = Streams()
    files = _mcap_files(path)
    if files:  # bagio's chunk reader: faster than rosbags' and it reads killed or damaged files too
        for k, file in enumerate(files):
            _read_mcap_file(file, roles, store, streams, report, last_split=0 < k == len(files) - 1)
        return streams
    from rosbags.highlevel import AnyReader

    try:
        with AnyReader([path], default_typestore=store) as reader:
            connections = _usable(path, [(c.topic, c.msgtype) for c in reader.connections], roles, streams,
                                  report)
            wanted = [c for c in reader.connections if (c.topic, c.msgtype) in connections]
            bad = 0
            for conn, stamp, raw in reader.messages(connections=wanted):
                bad += not _decode(streams, roles[conn.topic][0], stamp * 1e-9, raw, reader.is2,
                                   lambda r=raw, c=conn: reader.deserialize(r, c.msgtype))
        _warn_undecodable(path, bad, report)
        return streams
    except Exception as err:  # rosbags raises many types for damaged bags; all mean "cannot read"
        if path.suffix == ".bag":
            return _read_ros1_standard_types(path, roles, err, report)
        raise DatasetError(f"{path}: cannot read bag: {err}") from err


def _read_ros1_standard_types(path: Path, roles: dict, cause: Exception, report: Report) -> Streams:
    """A ROS 1 bag whose embedded definitions rosbags cannot resolve (e.g. 2010's ``roslib/Header``):
    decode with the standard Noetic definitions, which have the same wire layout."""
    from rosbags.rosbag1 import Reader
    from rosbags.typesys import Stores, get_typestore

    store, streams = get_typestore(Stores.ROS1_NOETIC), Streams()
    try:
        with Reader(path) as reader:
            usable = _usable(path, [(c.topic, c.msgtype) for c in reader.connections], roles, streams, report)
            wanted = [c for c in reader.connections if (c.topic, c.msgtype) in usable]
            for conn, stamp, raw in reader.messages(connections=wanted):
                _add(streams, roles[conn.topic][0], stamp * 1e-9, store.deserialize_ros1(raw, conn.msgtype))
    except Exception as err:  # damaged beyond that too
        raise DatasetError(f"{path}: cannot read bag: {cause}; with standard ROS 1 types: {err}") from err
    report.warnings.append(f"{path}: {cause}; decoded with the standard ROS 1 Noetic message definitions")
    return streams


def _read_mcap_file(file: Path, roles: dict, store, streams: Streams, report: Report, *,
                    last_split: bool = False) -> None:
    """One MCAP file into ``streams``. ``last_split``: the last of a split bag's files, which a recording stopped
    right after its split leaves empty or with its header only (skipped with a warning)."""
    try:
        contents = read_mcap(file)
    except BagError as err:
        if last_split and file.stat().st_size == 0:
            report.warnings.append(f"{file}: empty split file (recording stopped right after a split)")
            return
        raise DatasetError(str(err)) from err
    if contents.problem:
        if last_split and contents.truncated and not contents.messages:
            report.warnings.append(f"{file}: no messages, the file ends early (recording stopped right after a "
                                   "split); the files before it are used")
            return
        if not contents.messages:
            raise DatasetError(f"{file} is damaged and has no readable messages ({contents.problem})")
        report.warnings.append(f"{file}: {contents.problem}; using the readable part")
    channels = {c.id: (c.topic, contents.schemas[c.schema_id].name if c.schema_id in contents.schemas else "")
                for c in contents.channels.values() if c.message_encoding == "cdr"}
    usable = _usable(file, list(set(channels.values())), roles, streams, report)
    bad = 0
    for message in contents.messages:
        topic_type = channels.get(message.channel_id)
        if topic_type in usable:
            bad += not _decode(streams, roles[topic_type[0]][0], message.log_time * 1e-9, message.data, True,
                               lambda m=message, tt=topic_type: store.deserialize_cdr(m.data, tt[1]))
    _warn_undecodable(file, bad, report)


def _decode(streams: Streams, role: str, t: float, raw: bytes, is_cdr: bool, deserialize) -> bool:
    """Add one message (in place if it is ROS 2 CDR of a hot type); False for a corrupt payload, which is
    skipped: one bad message inside an intact chunk must not cost the bag."""
    try:
        if not (is_cdr and _add_cdr_fast(streams, role, t, raw)):
            _add(streams, role, t, deserialize())
    except Exception:  # struct, numpy and rosbags errors all mean "these bytes are not that message"
        return False
    return True


def _warn_undecodable(path: Path, count: int, report: Report) -> None:
    if count:
        report.warnings.append(f"{path}: {count} undecodable messages skipped")


def _usable(path: Path, topic_types: Iterable[tuple[str, str]], roles: dict, streams: Streams,
            report: Report) -> set:
    """Topics extraction can use; a known topic with an unexpected type is skipped with a warning. Every topic
    goes to ``streams.topics``."""
    usable = set()
    topic_types = list(topic_types)
    streams.topics.update(topic_types)
    for topic, msgtype in topic_types:
        if topic not in roles:
            continue
        if msgtype in roles[topic][1]:
            usable.add((topic, msgtype))
        else:
            report.warnings.append(f"{path}: skipping {topic}: type {msgtype or 'unknown'} "
                                   f"(expected {' or '.join(roles[topic][1])})")
    return usable


# -- alignment, episodes, observations ---------------------------------------------------------------


@dataclass
class Timeline:
    """Streams on one clock: arrays whose first column is the chosen time (s)."""

    scans: np.ndarray  # (S,)
    odom: np.ndarray  # (O, 4) t, x, y, yaw
    cmds: np.ndarray  # (C, 3) t, v, w
    goals: np.ndarray  # (G, 3) t, x, y
    marks: list[tuple[float, str]]


def _timeline(streams: Streams, options: ExtractOptions, report: Report, name: str) -> Timeline:
    """Pick header stamps or receive times (``options.clock``) and put every stream on that clock.

    "header": stamps where a message has one, receive times moved by the scans' clock offset for the rest
    (Twist, String) - exact when the recorder and the senders share a clock (one machine, or sim time), and a
    sender clock a little off moves the commands with it. "auto" does that unless some topic's
    stamps and receive times differ by more than ``max_clock_offset`` (unsynchronised clocks), and then
    uses receive times for everything, with a warning. "log": receive times only.
    """
    arrays = {key: np.asarray(getattr(streams, key), dtype=np.float64).reshape(-1, width)
              for key, width in (("scans", 2), ("odom", 5), ("cmds", 4), ("goals", 4))}
    marks = np.asarray([row[:2] for row in streams.marks], dtype=np.float64).reshape(-1, 2)
    use_header = options.clock != "log"
    if options.clock == "auto":
        for key, values in arrays.items():
            stamped = values[np.isfinite(values[:, 1])]
            offset = float(np.median(np.abs(stamped[:, 1] - stamped[:, 0]))) if len(stamped) else 0.0
            if offset > options.max_clock_offset:
                report.warnings.append(f"{name}: {key} header stamps are {offset:.2f} s off the receive times "
                                       "(different clocks?): aligning everything on receive times")
                use_header = False
                break

    # On the stamp clock an unstamped message (Twist, String) sits at its receive time plus the scans' median
    # stamp - receive offset: a sender clock off by less than max_clock_offset must not pair a scan with the
    # commands of the next second; a command then pairs with the scans as they were received.
    scans = arrays["scans"][np.isfinite(arrays["scans"][:, 1])]
    shift = float(np.median(scans[:, 1] - scans[:, 0])) if use_header and len(scans) else 0.0

    def on_clock(values: np.ndarray) -> np.ndarray:
        t = np.where(use_header & np.isfinite(values[:, 1]), values[:, 1], values[:, 0] + shift)
        return np.column_stack([t, values[:, 2:]])

    report.clock[name] = ("header stamps" + (f" (unstamped topics moved by the scans' clock offset, {shift:+.3f} s)"
                                             if abs(shift) >= 0.0005 else "")) if use_header else "receive times"
    return Timeline(on_clock(arrays["scans"])[:, 0], on_clock(arrays["odom"]), on_clock(arrays["cmds"]),
                    on_clock(arrays["goals"]),
                    [(float(t), text) for t, (_, _, text) in zip(on_clock(marks)[:, 0], streams.marks, strict=True)])


def _interpolate_odom(t: np.ndarray, odom: np.ndarray, max_gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses (len(t), 3) interpolated at ``t`` and a mask of the scans odometry covers: within its span, between
    samples at most ``max_gap`` apart or at a sample's time (its pose is known then, however long the gap)."""
    if len(odom) < 2:
        return np.zeros((len(t), 3)), np.zeros(len(t), dtype=bool)
    order = np.argsort(odom[:, 0], kind="stable")
    ot, ox, oy, oyaw = odom[order].T
    yaw = np.unwrap(oyaw)
    right = np.clip(np.searchsorted(ot, t), 1, len(ot) - 1)
    gap = ot[right] - ot[right - 1]
    ok = (t >= ot[0]) & (t <= ot[-1]) & ((gap <= max_gap) | (t == ot[right]) | (t == ot[right - 1]))
    poses = np.stack([np.interp(t, ot, ox), np.interp(t, ot, oy), np.interp(t, ot, yaw)], axis=-1)
    poses[:, 2] = wrap_angle(poses[:, 2])
    return poses, ok


def _commands_in_effect(t: np.ndarray, cmds: np.ndarray, timeout: float) -> tuple[np.ndarray, np.ndarray]:
    """(v, w) of the last command received at or before each scan, and a mask of scans that have one."""
    if len(cmds) == 0:
        return np.zeros((len(t), 2)), np.zeros(len(t), dtype=bool)
    cmds = cmds[np.argsort(cmds[:, 0], kind="stable")]
    index = np.searchsorted(cmds[:, 0], t, side="right") - 1
    has = index >= 0
    out = cmds[np.maximum(index, 0), 1:3].copy()
    if timeout > 0:
        out[has & (t - cmds[np.maximum(index, 0), 0] > timeout)] = 0.0
    return out, has


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index ranges where ``mask`` is True."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _mark(text: str) -> tuple[str, str]:
    """An /episode message as (kind, outcome): "end collision" -> ("end", "collision")."""
    kind, _, outcome = text.partition(" ")
    return kind, outcome.strip()


def _without_repeated_goals(events: list[tuple]) -> list[tuple]:
    """Drop a goal that repeats the open episode's goal (latched goals re-sent to late subscribers): the
    same goal again continues the drive, it does not start a new one."""
    out, open_goal = [], None
    for event in events:
        if event[1] == "goal":
            if open_goal is not None and np.allclose(event[2], open_goal, atol=1e-6):
                continue
            open_goal = event[2]
        elif event[1] in ("start", "end"):
            open_goal = None
        out.append(event)
    return out


DROPPED = -2
"""Episode id, while episodes are assigned, of the scans of an episode dropped for its outcome."""


def _hindsight_episodes(t: np.ndarray, ends: list[tuple[float, str]], options: ExtractOptions, valid: np.ndarray,
                        report: Report) -> np.ndarray:
    """Episode ids of a drive without goals (plain teleop): each /episode ``end`` mark ends a drive and the next
    begins at once (scans from the mark's time on belong to it), ``hindsight_segment`` cuts each drive further,
    and a drive whose mark names a dropped outcome gets -1."""
    if not len(t):
        return np.zeros(0, dtype=np.int64)
    drive = np.searchsorted(np.array([t0 for t0, _ in ends]), t, side="right")
    first = t[np.searchsorted(drive, drive, side="left")]  # each scan's drive starts at that drive's first scan
    segment = options.hindsight_segment
    piece = ((t - first) // segment).astype(np.int64) if segment > 0 else np.zeros(len(t), dtype=np.int64)
    starts = np.ones(len(t), dtype=bool)
    starts[1:] = (drive[1:] != drive[:-1]) | (piece[1:] != piece[:-1])
    episode = np.cumsum(starts) - 1
    for k, (_, outcome) in enumerate(ends):
        if outcome in options.drop_outcomes:
            ended = drive == k
            report.drop(f"episodes ending '{outcome}'", int((ended & valid).sum()))
            episode[ended] = -1
    return episode


def _episodes(t: np.ndarray, poses: np.ndarray, valid: np.ndarray, timeline: Timeline, options: ExtractOptions,
              report: Report, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Episode id per scan (-1: in no episode) and the goal per scan, from goals, marks or hindsight."""
    episode = np.full(len(t), -1, dtype=np.int64)
    goals = np.full((len(t), 2), np.nan)
    events = _without_repeated_goals(sorted([(g[0], "goal", (g[1], g[2])) for g in timeline.goals.tolist()]
                                            + [(m_t, *_mark(text)) for m_t, text in timeline.marks if text]))
    if not any(kind in ("goal", "start") for _, kind, _ in events):
        ends = [(t0, outcome) for t0, kind, outcome in events if kind == "end"]
        report.goal_mode[name] = "no goals: hindsight goals (pose where the drive ended)" + (
            f"; {len(ends)} /episode end marks cut the drive" if ends else "")
        episode[:] = _hindsight_episodes(t, ends, options, valid, report)
    else:
        report.goal_mode[name] = f"{len(timeline.goals)} goals, {len(timeline.marks)} episode marks"
        current, goal = -1, None
        for k, (t0, kind, value) in enumerate(events):
            if kind == "goal":
                current, goal = current + 1, value
            elif kind == "start":
                current, goal = current + 1, None
            elif kind == "end":
                goal = None
                continue
            else:
                continue
            # the next goal, start or end mark closes the episode; so does reaching its goal
            following = [ev for ev in events[k + 1:] if ev[1] in ("goal", "start", "end")]
            stop = following[0][0] if following else math.inf
            inside = (t >= t0) & (t < stop)
            outcome = following[0][2] if following and following[0][1] == "end" else ""
            if outcome in options.drop_outcomes:
                report.drop(f"episodes ending '{outcome}'", int((inside & valid).sum()))
                episode[inside] = DROPPED  # counted once: not again as outside any episode
                continue
            episode[inside] = current
            if goal is not None:
                goals[inside] = goal
                near = inside & valid & (np.hypot(poses[:, 0] - goal[0], poses[:, 1] - goal[1])
                                         < options.goal_tolerance)
                if near.any():
                    first = np.flatnonzero(near)[0]
                    episode[first + 1:][inside[first + 1:]] = -1
        report.drop("outside any episode", int(((episode == -1) & valid).sum()))
        episode[episode == DROPPED] = -1
    # hindsight goal where none was given: the last usable pose of the episode
    for e in np.unique(episode[episode >= 0]):
        rows = np.flatnonzero((episode == e) & valid)
        if len(rows) and np.isnan(goals[rows[0], 0]):
            goals[episode == e] = poses[rows[-1], :2]
    return episode, goals


def _stationary(t: np.ndarray, poses: np.ndarray, commands: np.ndarray, options: ExtractOptions) -> np.ndarray:
    """Scans inside a stretch >= stationary_time where the command is zero and the robot stays put."""
    speed = np.zeros(len(t))
    turn = np.zeros(len(t))
    if len(t) > 1:
        dt = np.maximum(np.diff(t), 1e-6)
        speed[:-1] = np.hypot(*np.diff(poses[:, :2], axis=0).T) / dt
        turn[:-1] = np.abs(np.diff(np.unwrap(poses[:, 2]))) / dt
        speed[-1], turn[-1] = speed[-2], turn[-2]
    still = ((np.abs(commands[:, 0]) < options.stationary_speed) & (np.abs(commands[:, 1]) < options.stationary_turn)
             & (speed < options.stationary_speed) & (turn < options.stationary_turn))
    out = np.zeros(len(t), dtype=bool)
    for start, stop in _runs(still):
        if t[stop - 1] - t[start] >= options.stationary_time:
            out[start:stop] = True
    return out


PERCEPTION_BATCH = 64
"""Scans abstracted per call: perception's (64, beams) float64 temporaries stay in the CPU cache, which
makes whole-bag extraction several times faster than one call on every scan at once."""


def _observations(streams: Streams, rows: np.ndarray, poses: np.ndarray, goals: np.ndarray,
                  options: ExtractOptions) -> tuple[np.ndarray, np.ndarray]:
    """Normalised observations for ``rows``, batched per scan geometry; plus a mask of abstractable scans."""
    spec = options.spec
    obs = np.zeros((len(rows), spec.size), dtype=np.float32)
    ok = np.ones(len(rows), dtype=bool)
    groups: dict[tuple, list[int]] = {}
    for i, row in enumerate(rows):
        groups.setdefault((*streams.scan_geometry[row], len(streams.scan_ranges[row])), []).append(i)
    for (angle_min, increment, range_min, range_max, _), members in groups.items():
        for first in range(0, len(members), PERCEPTION_BATCH):
            index = np.asarray(members[first:first + PERCEPTION_BATCH])
            ranges = np.stack([streams.scan_ranges[rows[i]] for i in index])
            try:
                sectors = abstract_scan(ranges, angle_min, increment, range_min, range_max,
                                        sectors=spec.sectors, max_range=spec.max_range,
                                        yaw_offset=options.yaw_offset, lidar_x_offset=options.lidar_x_offset,
                                        zero_means=options.zero_means, above_max_means=options.above_max_means)
            except ScanError:
                ok[np.asarray(members)] = False
                break
            distance, angle = goal_features(poses[index, 0], poses[index, 1], poses[index, 2],
                                            goals[index, 0], goals[index, 1])
            obs[index] = normalize_observation(sectors, distance, angle, spec)
    return obs, ok


def extract_bag(path: str | os.PathLike, options: ExtractOptions = ExtractOptions(),
                report: Report | None = None) -> tuple[Dataset, Report]:
    """One bag -> Dataset (episodes numbered from 0) and what was kept and dropped."""
    report = report if report is not None else Report()
    name = str(path)
    streams = read_bag(path, options, report)
    timeline = _timeline(streams, options, report, name)
    t = timeline.scans
    report.scans += len(t)
    for rows, topic, types, flag in ((streams.scans, options.scan_topic, (SCAN_TYPE,), "--scan-topic"),
                                     (streams.odom, options.odom_topic, (ODOM_TYPE,), "--odom-topic"),
                                     (streams.cmds, options.cmd_topic, COMMAND_TYPES, "--cmd-topic")):
        if not rows:
            report.warnings.append(_missing_stream(path, streams.topics, topic, types, flag))
    order = np.argsort(t, kind="stable")
    t = t[order]
    poses, has_odom = _interpolate_odom(t, timeline.odom, options.max_odom_gap)
    commands, has_cmd = _commands_in_effect(t, timeline.cmds, options.command_timeout)
    report.drop("no odometry at scan time", int((~has_odom).sum()))
    report.drop("no command yet", int((has_odom & ~has_cmd).sum()))
    valid = has_odom & has_cmd
    episode, goals = _episodes(t, poses, valid, timeline, options, report, name)
    keep = valid & (episode >= 0)
    if options.drop_stationary:
        still = _stationary(t, poses, commands, options) & keep
        report.drop("stationary", int(still.sum()))
        keep &= ~still
    rows = np.flatnonzero(keep)
    obs, abstractable = _observations(streams, order[rows], poses[rows], goals[rows], options)
    report.drop("unusable scan geometry", int((~abstractable).sum()))
    rows = rows[abstractable]
    obs = obs[abstractable]
    # episode starts: a new episode id, a dropped stationary stretch, or a time gap longer than max_scan_gap (the
    # navigator stops on input that stale, and `--period` would fill the gap with the last scan held)
    starts = np.ones(len(rows), dtype=bool)
    if len(rows) > 1:
        cut = np.diff(t[rows]) > options.max_scan_gap
        if options.drop_stationary:
            cut |= np.diff(rows) > 1
        starts[1:] = (episode[rows][1:] != episode[rows][:-1]) | cut
    if options.period > 0:
        picks, starts = _control_steps(t[rows], starts, options.period)
        report.drop("scans between control steps", len(rows) - len(np.unique(picks)))
        rows, obs = rows[picks], obs[picks]
    # episode length in the samples written (control steps with --period), so none is shorter than asked
    ids = np.cumsum(starts) - 1
    long_enough = np.bincount(ids)[ids] >= options.min_episode_steps
    report.drop(f"episodes shorter than {options.min_episode_steps} steps", len(np.unique(rows[~long_enough])))
    rows, obs, starts = rows[long_enough], obs[long_enough], starts[long_enough]
    ids = np.cumsum(starts) - 1
    clipped = ((commands[rows, 0] < options.limits.v_min) | (commands[rows, 0] > options.limits.v_max)
               | (np.abs(commands[rows, 1]) > options.limits.w_max))
    report.clipped_commands += int(clipped.sum())
    report.kept += len(rows)
    report.episodes += int(starts.sum())
    dataset = Dataset(
        obs=obs,
        actions=options.limits.to_normalized(commands[rows, 0], commands[rows, 1]).astype(np.float32),
        episode_starts=starts,
        episode_ids=ids.astype(np.int64),
        times=t[rows],
        poses=poses[rows],
        goals=goals[rows],
        commands=commands[rows],
        metadata={},
    )
    return dataset, report


def _control_steps(times: np.ndarray, starts: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """One row per control period, the way ``runtime.NavigationPolicy`` builds its history: steps open at
    t0 + k * period; the first scan at (or, within the runtime's tolerance, just before) a boundary opens
    it; a step no scan opens holds the previous one (a lidar slower than 1/period). Returns row indices
    (with repeats) and the new episode starts."""
    from iltd3_nav.runtime import STEP_BOUNDARY_TOLERANCE

    bounds = [*np.flatnonzero(starts).tolist(), len(times)]
    picks, new_starts = [], []
    for first, stop in itertools.pairwise(bounds):
        steps = np.floor((times[first:stop] - times[first]) / period + STEP_BOUNDARY_TOLERANCE).astype(np.int64)
        openers = np.flatnonzero(np.diff(np.concatenate([[-1], steps])) > 0)
        held = np.searchsorted(steps[openers], np.arange(steps[openers][-1] + 1), side="right") - 1
        picks.append(first + openers[held])
        new_starts.append(np.arange(len(held)) == 0)
    if not picks:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
    return np.concatenate(picks), np.concatenate(new_starts)


def _metadata(sources: list[str], options: ExtractOptions, report: Report, dataset: Dataset | None) -> dict:
    periods = [float(np.median(np.diff(dataset.times[dataset.episode_ids == e])))
               for e in range(dataset.num_episodes)
               if (dataset.episode_ids == e).sum() > 1] if dataset is not None else []
    return {
        "format_version": FORMAT_VERSION,
        "sources": sources,
        "observation": options.spec.to_dict(),
        "action_limits": options.limits.to_dict(),
        "sample_period": options.period if options.period > 0 else float(np.median(periods)) if periods else None,
        "options": options.to_dict(),
        "report": asdict(report),
    }


def extract(bags: Sequence[str | os.PathLike], options: ExtractOptions = ExtractOptions(),
            progress: bool = False) -> tuple[Dataset, Report]:
    """Several bags -> one Dataset (episodes never cross bags) and the combined report."""
    from tqdm import tqdm

    parts, report = [], Report()
    for bag in tqdm(list(bags), desc="bags", unit="bag", disable=not progress):
        part, _ = extract_bag(bag, options, report)
        parts.append(part)
    if not parts:
        raise DatasetError("no bags given")
    dataset = Dataset.concatenate(parts, {})
    dataset.metadata = _metadata([str(b) for b in bags], options, report, dataset)
    return dataset, report


def load_dataset(path_or_bags: str | os.PathLike | Sequence[str | os.PathLike],
                 options: ExtractOptions | None = None, *, progress: bool = False) -> Dataset:
    """Training arrays from a ``.npz`` written by ``iltd3 dataset`` or straight from one or more bags.

    Raises ``DatasetError`` (a ValueError naming the file) for unreadable inputs or when nothing usable
    remains; extraction warnings are in ``dataset.metadata["report"]["warnings"]``.
    """
    paths = [path_or_bags] if isinstance(path_or_bags, str | os.PathLike) else list(path_or_bags)
    if len(paths) == 1 and Path(paths[0]).suffix == ".npz":
        if options is not None:
            raise DatasetError(f"{paths[0]}: extraction options apply to bags, not to a saved dataset")
        return Dataset.load(paths[0])
    dataset, report = extract(paths, options or ExtractOptions(), progress=progress)
    if not len(dataset):
        raise DatasetError(f"no usable samples in {', '.join(map(str, paths))}:\n{report.summary()}")
    return dataset


# -- command line --------------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    d = ExtractOptions()
    p = argparse.ArgumentParser(
        prog="iltd3 dataset", description=__doc__.split("\n\n")[0],
        epilog="Episodes: /goal_pose starts one; the next goal, reaching it or an /episode 'end' message ends it; "
               "bags without goals get hindsight goals (where the drive ended).",
        formatter_class=HelpFormatter)
    p.add_argument("bags", nargs="+", metavar="BAG", help="rosbag2 directory (MCAP/sqlite3), .mcap or ROS 1 .bag")
    p.add_argument("-o", "--output", required=True, help="output .npz")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no tqdm progress bar")
    for name in ("scan_topic", "odom_topic", "cmd_topic", "goal_topic", "episode_topic"):
        p.add_argument(f"--{name.replace('_', '-')}", default=getattr(d, name), help=f"{name.split('_')[0]} topic")
    p.add_argument("--sectors", type=int, default=d.spec.sectors, help="scan sectors (observation)")
    p.add_argument("--max-range", type=float, default=d.spec.max_range, help="P_max: sector ranges cap (m)")
    p.add_argument("--goal-distance-scale", type=float, default=d.spec.goal_distance_scale,
                   help="goal distance normalisation (m)")
    p.add_argument("--v-min", type=float, default=d.limits.v_min, help="action limit: min linear speed (m/s)")
    p.add_argument("--v-max", type=float, default=d.limits.v_max, help="action limit: max linear speed (m/s)")
    p.add_argument("--w-max", type=float, default=d.limits.w_max, help="action limit: max turn rate (rad/s)")
    p.add_argument("--yaw-offset", "--lidar-yaw-offset", type=float, default=d.yaw_offset,
                   help="lidar yaw in the robot frame (rad; the navigator's lidar_yaw_offset)")
    p.add_argument("--lidar-x-offset", type=float, default=d.lidar_x_offset,
                   help="m the lidar sits ahead of the base centre (the navigator's lidar_x_offset)")
    p.add_argument("--zero-means", "--zero-range-means", choices=get_args(ZeroMeaning),
                   default=d.zero_means, help="what a 0.0 range means (the navigator's zero_range_means)")
    p.add_argument("--above-max-means", "--above-max-range-means", choices=get_args(AboveMaxMeaning),
                   default=d.above_max_means,
                   help="what a range above range_max means (the navigator's above_max_range_means)")
    p.add_argument("--clock", choices=["auto", "header", "log"], default=d.clock,
                   help="align on header stamps (receive times for unstamped messages) or receive times; auto: "
                        "header unless they are more than --max-clock-offset off the receive times")
    p.add_argument("--max-clock-offset", type=float, default=d.max_clock_offset,
                   help="auto clock: the largest median stamp - receive time difference still trusted (s)")
    p.add_argument("--goal-tolerance", type=float, default=d.goal_tolerance, help="goal reached within (m)")
    p.add_argument("--hindsight-segment", type=float, default=d.hindsight_segment,
                   help="bags without goals: cut drives into episodes of this many seconds (0 = whole bag)")
    p.add_argument("--command-timeout", type=float, default=d.command_timeout,
                   help="a command older than this counts as stop (s; 0 = holds until the next one)")
    p.add_argument("--max-odom-gap", type=float, default=d.max_odom_gap,
                   help="drop scans in odometry gaps longer than this (s)")
    p.add_argument("--max-scan-gap", type=float, default=d.max_scan_gap,
                   help="start a new episode after a longer gap between kept scans (s; the navigator's "
                        "stale_timeout: it stops on input that old)")
    p.add_argument("--drop-stationary", action="store_true", help="drop stretches where the robot stands still")
    p.add_argument("--stationary-time", type=float, default=d.stationary_time,
                   help="shortest standstill dropped (s)")
    p.add_argument("--stationary-speed", type=float, default=d.stationary_speed,
                   help="standing: commanded and odometry speed below this (m/s)")
    p.add_argument("--stationary-turn", type=float, default=d.stationary_turn,
                   help="standing: commanded and odometry turn rate below this (rad/s)")
    p.add_argument("--drop-outcomes", nargs="*", default=list(d.drop_outcomes), metavar="OUTCOME",
                   help="drop episodes whose /episode end mark names one of these (e.g. collision timeout)")
    p.add_argument("--period", type=float, default=d.period,
                   help="one sample per control period (s), as the runtime samples its history: scans "
                        "between steps dropped, a slower lidar's scans held (0: one sample per scan)")
    p.add_argument("--min-episode-steps", type=int, default=d.min_episode_steps, help="drop shorter episodes")
    return p


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    output = Path(args.output)
    if output.suffix != ".npz":
        output = output.with_name(output.name + ".npz")
    if output.exists() and not args.force:
        print(f"iltd3 dataset: {output} exists (use --force to overwrite)", file=sys.stderr)
        return 2
    try:
        options = ExtractOptions(
            scan_topic=args.scan_topic, odom_topic=args.odom_topic, cmd_topic=args.cmd_topic,
            goal_topic=args.goal_topic, episode_topic=args.episode_topic,
            spec=ObservationSpec(args.sectors, args.max_range, args.goal_distance_scale),
            limits=ActionLimits(args.v_min, args.v_max, args.w_max), yaw_offset=args.yaw_offset,
            lidar_x_offset=args.lidar_x_offset, zero_means=args.zero_means, above_max_means=args.above_max_means,
            clock=args.clock, max_clock_offset=args.max_clock_offset, goal_tolerance=args.goal_tolerance,
            hindsight_segment=args.hindsight_segment,
            command_timeout=args.command_timeout, max_odom_gap=args.max_odom_gap, max_scan_gap=args.max_scan_gap,
            drop_stationary=args.drop_stationary, stationary_time=args.stationary_time,
            stationary_speed=args.stationary_speed, stationary_turn=args.stationary_turn,
            min_episode_steps=args.min_episode_steps, period=args.period, drop_outcomes=tuple(args.drop_outcomes))
        dataset, report = extract(args.bags, options, progress=args.progress)
    except (DatasetError, ValueError) as err:
        print(f"iltd3 dataset: {err}", file=sys.stderr)
        return 1
    print(report.summary())
    if not len(dataset):
        print("iltd3 dataset: no usable samples; nothing written", file=sys.stderr)
        return 1
    output.parent.mkdir(parents=True, exist_ok=True)
    dataset.save(output)
    print(f"wrote {output}: {len(dataset)} samples, {dataset.num_episodes} episodes")
    return 0
