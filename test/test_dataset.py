"""dataset: alignment on hand-made bags with known timing, episodes, stationary drops, damage, real bags."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from iltd3_nav.bagio import (
    BagWriter,
    make_goal,
    make_odom,
    make_scan,
    make_string,
    make_twist,
    ros_types,
    write_bag,
)
from iltd3_nav.dataset import DatasetError, ExtractOptions, extract, extract_bag, load_dataset, main
from iltd3_nav.perception import ObservationSpec, abstract_scan
from iltd3_nav.sim.robot import ActionLimits

S = 1_000_000_000
BEAMS = 360
INCREMENT = 2 * math.pi / BEAMS


def drive(t: float) -> tuple[float, float, float]:
    """Known trajectory: 0.25 m/s along x, turning 0.1 rad/s."""
    return 0.25 * t, 0.0, 0.1 * t


def hand_made_bag(path: Path, *, goal=None, marks=(), commands=((0.0, 0.2, 0.0), (1.0, 0.4, 0.5)),
                  still=None, seconds=4.0, extra=(), stamp_offset=0.0, gap=None, odom_gap=None,
                  yaw_offset=0.0, scan_range=lambda t: 2.0, stamped_commands=False, reverse=False,
                  writer=write_bag, **writer_options) -> Path:
    """Odometry at 10 Hz on the grid, scans at 10 Hz half-way between, known commands; stamps are the
    log times plus ``stamp_offset`` s (a sender clock that is off); nothing recorded in ``gap`` (start, stop) s,
    no odometry in ``odom_gap`` (start, stop) s. Every scan reads ``scan_range(t)`` m; commands are TwistStamped
    (stamped like the rest) with ``stamped_commands``; ``reverse`` writes the file in reverse time order; ``writer``
    (``write_bag``'s signature) writes the bag with ``writer_options``."""
    off = int(stamp_offset * S)
    messages = []
    for k in range(int(seconds * 10) + 1):
        t = k / 10
        moving_time = t if still is None else min(t, still[0]) + max(0.0, t - still[1])  # stands still between
        x, y, yaw = drive(moving_time)
        odom = make_odom(int(t * S) + off, x, y, math.remainder(yaw + yaw_offset, 2 * math.pi))[1]
        messages.append(("/odom", "nav_msgs/msg/Odometry", int(t * S), odom))
        ts = t + 0.05
        messages.append(("/scan", "sensor_msgs/msg/LaserScan", int(ts * S),
                         make_scan(int(ts * S) + off, np.full(BEAMS, scan_range(ts)), -math.pi, INCREMENT)[1]))
    if stamped_commands:
        messages += [("/cmd_vel", "geometry_msgs/msg/TwistStamped", int(t * S), twist_stamped(int(t * S) + off, v, w))
                     for t, v, w in commands]
    else:
        messages += [("/cmd_vel", "geometry_msgs/msg/Twist", int(t * S), make_twist(v, w)[1])
                     for t, v, w in commands]
    if goal is not None:
        messages.append(("/goal_pose", "geometry_msgs/msg/PoseStamped", 1, make_goal(1, *goal)[1]))
    messages += [("/episode", "std_msgs/msg/String", int(t * S), make_string(text)[1]) for t, text in marks]
    messages += list(extra)
    if gap is not None:
        messages = [m for m in messages if not gap[0] * S <= m[2] < gap[1] * S]
    if odom_gap is not None:
        messages = [m for m in messages if not (m[0] == "/odom" and odom_gap[0] * S <= m[2] < odom_gap[1] * S)]
    messages.sort(key=lambda m: m[2], reverse=reverse)
    return writer(path, messages, **writer_options)


def twist_stamped(t_ns: int, v: float, w: float):
    types = ros_types()
    stamp = types["builtin_interfaces/msg/Time"](sec=t_ns // S, nanosec=t_ns % S)
    header = types["std_msgs/msg/Header"](stamp=stamp, frame_id="base_link")
    return types["geometry_msgs/msg/TwistStamped"](header=header, twist=make_twist(v, w)[1])


def test_alignment_interpolates_odometry_and_takes_the_command_in_effect(tmp_path: Path) -> None:
    bag = hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0))
    data, report = extract_bag(bag)
    assert report.scans == 41 and report.dropped == {"no odometry at scan time": 1}  # the last scan: after odom
    expected = np.array([drive(t) for t in data.times])
    np.testing.assert_allclose(data.poses, expected, atol=1e-9)  # exact between odom samples (linear motion)
    np.testing.assert_allclose(data.times[:3], [0.05, 0.15, 0.25])
    before = data.times < 1.0
    np.testing.assert_allclose(data.commands[before], [[0.2, 0.0]] * before.sum())
    np.testing.assert_allclose(data.commands[~before], [[0.4, 0.5]] * (~before).sum())
    np.testing.assert_allclose(data.actions[0], ActionLimits().to_normalized(0.2, 0.0), rtol=1e-6)
    spec = ObservationSpec()
    np.testing.assert_allclose(data.obs[:, :36], 2.0 / spec.max_range, rtol=1e-6)
    x, _, yaw = drive(data.times[10])
    np.testing.assert_allclose(data.obs[10, 36], (5.0 - x) / spec.goal_distance_scale, rtol=1e-6)
    np.testing.assert_allclose(data.obs[10, 37], -yaw / math.pi, rtol=1e-5)
    assert data.obs.dtype == np.float32 and data.obs.shape == (40, spec.size)
    assert data.num_episodes == 1 and data.episode_starts[0] and not data.episode_starts[1:].any()


def test_a_command_timeout_turns_old_commands_into_stops(tmp_path: Path) -> None:
    """Commands at 0 s and 1 s; with a 0.3 s timeout (a driver watchdog) a scan more than 0.3 s after the last
    command pairs with a stop, not with that command held."""
    data, _ = extract_bag(hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0)), ExtractOptions(command_timeout=0.3))
    since = data.times - np.where(data.times < 1.0, 0.0, 1.0)  # s since the command in effect was sent
    np.testing.assert_allclose(data.commands[since > 0.3], 0.0)
    np.testing.assert_allclose(data.commands[(since <= 0.3) & (data.times < 1.0)], [[0.2, 0.0]] * 3)
    np.testing.assert_allclose(data.commands[(since <= 0.3) & (data.times > 1.0)], [[0.4, 0.5]] * 3)


def test_commands_outside_the_action_limits_are_clipped_to_them_in_the_actions(tmp_path: Path) -> None:
    """Reversing, too fast forward with too fast a right turn, inside, exactly at the limits (0..0.5 m/s, 1 rad/s):
    the actions are clipped, ``commands`` keeps what was sent, and only the scans outside count as clipped."""
    commands = ((0.0, -0.2, 0.0), (1.0, 0.8, -2.0), (2.0, 0.3, 0.5), (3.0, 0.5, 1.0))
    data, report = extract_bag(hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), commands=commands))
    second = np.floor(data.times).astype(int)
    np.testing.assert_allclose(data.actions, np.array([[-1.0, 0.0], [1.0, -1.0], [0.2, 0.5], [1.0, 1.0]])[second],
                               atol=1e-6)
    np.testing.assert_allclose(data.commands, np.array([c[1:] for c in commands])[second])
    assert report.clipped_commands == 20  # 0.05 .. 1.95
    assert "commands clipped to the action limits: 20" in report.summary()


def test_a_command_stamped_at_a_scans_time_labels_that_scan(tmp_path: Path) -> None:
    """The command in effect is the last one at or before the scan: one sent at the very time a scan was taken
    labels it (a controller that stamps its command with the scan it answers). On receive times both times are
    the same float."""
    bag = hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), commands=((0.05, 0.2, 0.0), (1.05, 0.4, 0.5)))
    data, report = extract_bag(bag, ExtractOptions(clock="log"))
    assert report.dropped == {"no odometry at scan time": 1}  # the first scan, at 0.05 s, has its command
    np.testing.assert_allclose(data.times[[0, 9, 10]], [0.05, 0.95, 1.05])
    np.testing.assert_allclose(data.commands[[0, 9, 10]], [[0.2, 0.0], [0.2, 0.0], [0.4, 0.5]])


def test_odometry_yaw_is_interpolated_across_pi(tmp_path: Path) -> None:
    """Heading 3.04 rad turning left at 0.1 rad/s: it wraps to -pi at 1 s; a scan between two odometry samples
    on either side of the wrap must read about pi, not the mean of +3.1 and -3.1 (0)."""
    bag = hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), yaw_offset=math.pi - 0.1)
    data, _ = extract_bag(bag)
    expected = (0.1 * data.times + math.pi - 0.1 + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(np.cos(data.poses[:, 2] - expected), 1.0, atol=1e-9)
    assert np.all(np.abs(data.poses[:, 2]) <= math.pi), "poses keep odometry's wrapped yaw, not the unwrapped one"


def test_a_lidar_ahead_of_the_base_centre_is_abstracted_as_the_navigator_does(tmp_path: Path) -> None:
    data, _ = extract_bag(hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0)), ExtractOptions(lidar_x_offset=0.5))
    seen = abstract_scan(np.full(BEAMS, 2.0), -math.pi, INCREMENT, 0.1, 10.0, max_range=5.0, lidar_x_offset=0.5)
    np.testing.assert_allclose(data.obs[:, :36], np.broadcast_to(seen / 5.0, (len(data.obs), 36)), rtol=1e-6)
    assert seen[0] == pytest.approx(1.5) and seen[18] == pytest.approx(2.5, abs=0.02)  # behind, ahead


def test_clock_uses_stamps_unless_they_are_off_the_receive_times(tmp_path: Path) -> None:
    late = hand_made_bag(tmp_path / "late", stamp_offset=0.3)  # a sender clock 0.3 s ahead: stamps are trusted
    data, report = extract_bag(late)
    assert next(iter(report.clock.values())).startswith("header stamps (unstamped topics moved")
    np.testing.assert_allclose(data.times[:2], [0.35, 0.45])
    # the unstamped commands (received at 0.0 and 1.0 s) moved onto the stamp clock with the scans' offset: each
    # scan takes the command in effect when it was received, never the next second's
    received = data.times - 0.3
    np.testing.assert_allclose(data.commands[received < 1.0], [[0.2, 0.0]] * int((received < 1.0).sum()))
    np.testing.assert_allclose(data.commands[received > 1.0], [[0.4, 0.5]] * int((received > 1.0).sum()))
    off = hand_made_bag(tmp_path / "off", stamp_offset=100.0)  # an unsynchronised robot clock
    data, report = extract_bag(off)
    assert next(iter(report.clock.values())) == "receive times" and any("different clocks" in w
                                                                       for w in report.warnings)
    assert len(data) == 40
    forced, _ = extract_bag(off, ExtractOptions(clock="header"))  # the commands move with the clock offset too
    np.testing.assert_allclose(forced.commands, extract_bag(off, ExtractOptions(clock="log"))[0].commands)
    np.testing.assert_allclose(extract_bag(off, ExtractOptions(clock="log"))[0].times[0], 0.05)


def test_reaching_the_goal_ends_the_episode_and_later_scans_are_dropped(tmp_path: Path) -> None:
    data, report = extract_bag(hand_made_bag(tmp_path / "bag", goal=(0.5, 0.0)), ExtractOptions(goal_tolerance=0.1))
    # x reaches 0.4 (within 0.1 m of the goal) at t = 1.6: the scan at 1.65 is the last of the episode
    assert data.times[-1] == pytest.approx(1.65)
    assert report.dropped["outside any episode"] == 40 - len(data)


def test_a_repeated_goal_continues_its_episode(tmp_path: Path) -> None:
    again = [("/goal_pose", "geometry_msgs/msg/PoseStamped", int(1.5 * S), make_goal(int(1.5 * S), 5.0, 0.0)[1])]
    data, _ = extract_bag(hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), extra=again))
    assert data.num_episodes == 1 and len(data) == 40


def test_period_resamples_episodes_like_the_runtime_history(tmp_path: Path) -> None:
    bag = hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0))  # 40 usable scans at 10 Hz
    held, _ = extract_bag(bag, ExtractOptions(period=0.05))  # a lidar at half the control rate: each scan held
    assert len(held) == 79 and held.num_episodes == 1
    np.testing.assert_allclose(held.times[:4], [0.05, 0.05, 0.15, 0.15])
    thinned, report = extract_bag(bag, ExtractOptions(period=0.2))  # twice the control rate: every other scan
    assert len(thinned) == 20 and report.dropped["scans between control steps"] == 20
    np.testing.assert_allclose(np.diff(thinned.times), 0.2)


def test_a_time_gap_starts_a_new_episode_and_period_does_not_fill_it(tmp_path: Path) -> None:
    """Nothing recorded for 2 s (a lidar and odometry dropout): the navigator would have stopped on stale input,
    so no history may span the gap, and ``--period`` must not fill it with the last scan held."""
    gapped = hand_made_bag(tmp_path / "gapped", goal=(5.0, 0.0), gap=(1.0, 3.0))
    data, _ = extract_bag(gapped)
    assert data.num_episodes == 2 and np.all(np.diff(data.times[data.episode_ids == 0]) < 0.2)
    held, _ = extract_bag(gapped, ExtractOptions(period=0.1))
    assert held.num_episodes == 2 and len(held) == len(data)  # a 10 Hz lidar at a 0.1 s period: nothing held
    bridged, _ = extract_bag(gapped, ExtractOptions(max_odom_gap=3.0))  # odometry interpolated across the gap ...
    assert bridged.num_episodes == 2, "... which is still one between scans: the two tolerances are not one"
    assert extract_bag(gapped, ExtractOptions(max_scan_gap=3.0))[0].num_episodes == 1


def test_scans_in_an_odometry_gap_are_dropped_and_split_the_episode(tmp_path: Path) -> None:
    """Odometry stops for 0.6 s (0.9 .. 1.5 s), longer than ``max_odom_gap`` (0.5 s), while the lidar goes on: a
    pose interpolated across that long is a guess, so the scans in it go, and the drive before and after are two
    episodes."""
    bag = hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), odom_gap=(1.0, 1.5))
    data, report = extract_bag(bag)
    assert report.dropped == {"no odometry at scan time": 7}  # 0.95 .. 1.45 and the last scan, after the odometry
    assert not np.any((data.times > 0.9) & (data.times < 1.5))
    assert data.num_episodes == 2 and data.times[data.episode_starts][1] == pytest.approx(1.55)
    np.testing.assert_allclose(data.poses, [drive(t) for t in data.times], atol=1e-9)
    bridged, report = extract_bag(bag, ExtractOptions(max_odom_gap=0.7))
    assert len(bridged) == 40 and bridged.num_episodes == 1 and report.dropped == {"no odometry at scan time": 1}
    np.testing.assert_allclose(bridged.poses, [drive(t) for t in bridged.times], atol=1e-9)  # linear motion
    exact = hand_made_bag(tmp_path / "exact", goal=(5.0, 0.0), odom_gap=(1.05, 1.5))  # odometry at 1.0 s, 1.5 s
    assert len(extract_bag(exact)[0]) == 40, "a gap of max_odom_gap (0.5 s, exact in floats here) is bridged"
    at_sample = [("/scan", "sensor_msgs/msg/LaserScan", int(t * S), make_scan(int(t * S), np.full(BEAMS, 2.0),
                                                                               -math.pi, INCREMENT)[1])
                 for t in (0.9, 1.5)]  # scans at the times of the odometry samples either side of the gap
    data, _ = extract_bag(hand_made_bag(tmp_path / "at", goal=(5.0, 0.0), odom_gap=(1.0, 1.5), extra=at_sample))
    assert 0.9 in data.times and 1.5 in data.times and len(data) == 36, "its pose is known at a sample's time"


def test_hindsight_goal_is_where_the_drive_ended_and_segments_cut_episodes(tmp_path: Path) -> None:
    bag = hand_made_bag(tmp_path / "bag")
    data, report = extract_bag(bag)
    assert "hindsight" in next(iter(report.goal_mode.values()))
    np.testing.assert_allclose(data.goals, np.broadcast_to(data.poses[-1, :2], data.goals.shape))
    assert data.obs[-1, 36] == pytest.approx(0.0)
    segmented, _ = extract_bag(bag, ExtractOptions(hindsight_segment=1.0))
    assert segmented.num_episodes == 4
    for e in range(4):
        rows = segmented.episode_ids == e
        np.testing.assert_allclose(segmented.goals[rows], np.broadcast_to(segmented.poses[rows][-1, :2],
                                                                          (rows.sum(), 2)))


def test_episode_marks_start_and_end_episodes(tmp_path: Path) -> None:
    bag = hand_made_bag(tmp_path / "bag", marks=[(0.0, "start"), (1.0, "end reached"), (2.0, "start"),
                                                 (3.0, "end operator")])
    data, report = extract_bag(bag)
    assert data.num_episodes == 2
    assert np.all((data.times < 1.0) | ((data.times >= 2.0) & (data.times < 3.0)))
    assert report.dropped["outside any episode"] == 20  # 1.05 .. 1.95 and 3.05 .. 3.95
    crashed = hand_made_bag(tmp_path / "crashed", marks=[(0.0, "start"), (1.0, "end collision"), (2.0, "start"),
                                                         (3.0, "end reached")])
    data, report = extract_bag(crashed)
    assert data.num_episodes == 1 and data.times.min() >= 2.0 and report.dropped["episodes ending 'collision'"] == 10
    assert extract_bag(crashed, ExtractOptions(drop_outcomes=()))[0].num_episodes == 2


def test_end_marks_without_goals_cut_a_teleop_drive_into_hindsight_episodes(tmp_path: Path) -> None:
    """Plain teleop where the operator only says "end": each mark ends a drive, the next starts at once, and a
    drive ending in a dropped outcome goes."""
    bag = hand_made_bag(tmp_path / "bag", marks=[(1.0, "end"), (2.5, "end collision")])
    data, report = extract_bag(bag)
    assert data.num_episodes == 2 and len(data) == 25  # 0.05 .. 0.95 and 2.55 .. 3.95
    assert report.dropped["episodes ending 'collision'"] == 15 and "outside any episode" not in report.dropped
    assert "hindsight" in next(iter(report.goal_mode.values()))
    for e in range(2):
        rows = data.episode_ids == e
        np.testing.assert_allclose(data.goals[rows], np.broadcast_to(data.poses[rows][-1, :2], (rows.sum(), 2)))


def test_a_dropped_episode_is_not_counted_again_as_outside_any(tmp_path: Path) -> None:
    bag = hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), marks=[(1.0, "end collision"), (2.0, "start")])
    data, report = extract_bag(bag)
    assert report.dropped["episodes ending 'collision'"] == 10  # 0.05 .. 0.95
    assert report.dropped["outside any episode"] == 10  # 1.05 .. 1.95
    assert report.scans == len(data) + sum(report.dropped.values())


def test_episodes_shorter_than_min_episode_steps_are_dropped(tmp_path: Path) -> None:
    bag = hand_made_bag(tmp_path / "bag", marks=[(0.0, "start"), (0.3, "end"), (1.0, "start"), (1.4, "end")])
    data, report = extract_bag(bag, ExtractOptions(min_episode_steps=4))  # episodes of 3 and 4 scans
    assert data.num_episodes == 1 and len(data) == 4
    np.testing.assert_allclose(data.times, [1.05, 1.15, 1.25, 1.35])
    assert report.dropped["episodes shorter than 4 steps"] == 3
    assert extract_bag(bag, ExtractOptions(min_episode_steps=3))[0].num_episodes == 2


def test_min_episode_steps_counts_the_control_steps_a_period_writes(tmp_path: Path) -> None:
    """With ``--period`` an episode's length is its control steps, not its scans: 0.05-0.15 s is one 0.2 s step,
    1.05-1.35 s two; at 0.05 s the 2 scans fill 3 steps (one held), the 4 scans 7."""
    bag = hand_made_bag(tmp_path / "bag", marks=[(0.0, "start"), (0.2, "end"), (1.0, "start"), (1.4, "end")])
    data, report = extract_bag(bag, ExtractOptions(period=0.2, min_episode_steps=2))
    assert data.num_episodes == 1 and np.bincount(data.episode_ids).tolist() == [2]
    assert report.dropped["episodes shorter than 2 steps"] == 1  # the one scan left of the first episode
    assert report.scans == len(np.unique(data.times)) + sum(report.dropped.values())
    data, report = extract_bag(bag, ExtractOptions(period=0.05, min_episode_steps=5))
    assert np.bincount(data.episode_ids).tolist() == [7] and report.dropped["episodes shorter than 5 steps"] == 2


def test_stationary_stretches_are_dropped_and_split_the_episode(tmp_path: Path) -> None:
    commands = ((0.0, 0.25, 0.1), (1.0, 0.0, 0.0), (2.5, 0.25, 0.1))
    bag = hand_made_bag(tmp_path / "bag", commands=commands, still=(1.0, 2.5))
    kept, _ = extract_bag(bag)
    dropped, report = extract_bag(bag, ExtractOptions(drop_stationary=True))
    assert report.dropped["stationary"] >= 12 and len(dropped) == len(kept) - report.dropped["stationary"]
    assert dropped.num_episodes == 2
    assert not np.any((dropped.times > 1.15) & (dropped.times < 2.4))


def test_unknown_and_mistyped_topics_are_skipped(tmp_path: Path) -> None:
    extra = [("/cmd_vel_unused", "std_msgs/msg/String", 5, make_string("x")[1]),
             ("/goal_pose", "std_msgs/msg/String", 6, make_string("not a pose")[1])]
    bag = hand_made_bag(tmp_path / "bag", extra=extra)
    data, report = extract_bag(bag)
    assert len(data) == 40
    assert any("skipping /goal_pose" in w for w in report.warnings)


def test_a_missing_stream_is_named_with_the_topics_of_its_type_the_bag_has(tmp_path: Path) -> None:
    """A mistyped --odom-topic (or a driver's own name) drops every scan: the warning says which topic of that type
    the bag has, and the flag that picks it."""
    bag = hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0))
    data, report = extract_bag(bag, ExtractOptions(odom_topic="/odometry", cmd_topic="/teleop/cmd_vel"))
    assert len(data) == 0 and report.dropped == {"no odometry at scan time": 41}
    assert report.warnings == [
        f"{bag}: no nav_msgs/msg/Odometry messages on /odometry; the bag has them on /odom (--odom-topic)",
        f"{bag}: no geometry_msgs/msg/Twist or geometry_msgs/msg/TwistStamped messages on /teleop/cmd_vel; the bag "
        "has them on /cmd_vel (--cmd-topic)"]
    _, report = extract_bag(bag, ExtractOptions(scan_topic="/base_scan"))
    assert report.warnings == [f"{bag}: no sensor_msgs/msg/LaserScan messages on /base_scan; the bag has them on "
                               "/scan (--scan-topic)"]
    assert extract_bag(bag)[1].warnings == []


def test_killed_recording_reads_its_flushed_part_with_a_warning(tmp_path: Path) -> None:
    bag = hand_made_bag(tmp_path / "bag")
    mcap = bag / "bag_0.mcap"
    whole = mcap.read_bytes()
    mcap.write_bytes(whole[: len(whole) - 300])  # footer and summary gone, like a SIGKILL
    data, report = extract_bag(bag)
    assert len(data) == 40 and any("ends early" in w for w in report.warnings)


def test_a_recording_killed_right_after_a_split_keeps_its_earlier_files(tmp_path: Path) -> None:
    """The split file holds only its header (schemas and channels wait in the unflushed chunk): skipped with a
    warning, the complete files before it used."""
    bag = hand_made_bag(tmp_path / "bag")
    with BagWriter(tmp_path / "other") as writer:  # a writer that has just opened its file: the header only
        header_only = writer.files[0].read_bytes()
    (bag / "bag_1.mcap").write_bytes(header_only)
    data, report = extract_bag(bag)
    assert len(data) == 40 and any("bag_1.mcap: no messages, the file ends early" in w for w in report.warnings)
    (bag / "bag_2.mcap").write_bytes((bag / "bag_0.mcap").read_bytes())  # now a middle file: data was lost
    with pytest.raises(DatasetError, match=r"bag_1\.mcap is damaged and has no readable messages"):
        extract_bag(bag)


def test_damaged_bags_give_errors_naming_the_file(tmp_path: Path, shared_data: Path) -> None:
    broken = shared_data / "mcap-conformance" / "derived-broken"
    for name in ("empty", "magic_only", "bad_leading_magic", "truncated_mid_chunk", "chunk_crc_mismatch"):
        with pytest.raises(DatasetError, match=f"{name}.mcap"):
            extract_bag(broken / f"{name}.mcap")
    _, report = extract_bag(broken / "no_end_magic.mcap")  # recoverable: warning, no LaserScans in it
    assert any("ends early" in w for w in report.warnings)
    for valid in sorted((shared_data / "mcap-conformance" / "selected").glob("*.mcap")):
        data, report = extract_bag(valid)  # accepted: no scans, no error
        assert len(data) == 0
    with pytest.raises(DatasetError, match="no such bag"):
        extract_bag(tmp_path / "missing")


def test_neato_teleop_extracts_with_hindsight_goals_same_from_sqlite3_and_mcap(shared_data: Path) -> None:
    neato = shared_data / "real-bags" / "neato-lds-teleop"
    sqlite = load_dataset(neato / "test-bag")
    mcap = load_dataset([neato / "derived-rosbag2-mcap" / "test-bag_mcap"])
    report = sqlite.metadata["report"]
    assert report["scans"] == 243 and len(sqlite) == report["kept"] > 200
    assert "hindsight" in next(iter(report["goal_mode"].values()))
    for name in ("obs", "actions", "times", "poses"):
        np.testing.assert_array_equal(getattr(sqlite, name), getattr(mcap, name))
    assert np.isfinite(sqlite.obs).all() and np.abs(sqlite.obs).max() <= 1.0
    assert np.abs(sqlite.actions).max() <= 1.0 and np.abs(sqlite.actions[:, 1]).max() > 0.5  # it turns
    assert sqlite.obs[:, :36].min() < 0.5 < sqlite.obs[:, :36].max()  # walls near and far


def test_ros1_bags_without_odometry_yield_no_samples_and_say_why(shared_data: Path) -> None:
    data, report = extract_bag(shared_data / "real-bags" / "hokuyo-urg" / "laser_scan_matcher_demo.repaired.bag")
    assert report.scans == 360 and len(data) == 0 and report.dropped == {"no odometry at scan time": 360}
    with pytest.raises(DatasetError, match="no usable samples"):
        load_dataset(shared_data / "real-bags" / "barc-rplidar" / "intersection.bag")


def test_cli_writes_a_loadable_npz_and_never_overwrites(tmp_path: Path, capsys) -> None:
    bags = [hand_made_bag(tmp_path / "a", goal=(5.0, 0.0)), hand_made_bag(tmp_path / "b")]
    out = tmp_path / "data.npz"
    assert main([str(b) for b in bags] + ["-o", str(out)]) == 0
    assert "kept: 80 in 2 episodes" in capsys.readouterr().out
    data = load_dataset(out)
    direct, _ = extract(bags)
    np.testing.assert_array_equal(data.obs, direct.obs)
    np.testing.assert_array_equal(data.episode_ids, np.repeat([0, 1], 40))
    assert data.metadata["observation"] == ObservationSpec().to_dict()
    assert data.metadata["action_limits"] == ActionLimits().to_dict()
    assert data.metadata["sample_period"] == pytest.approx(0.1)
    assert main([str(bags[0]), "-o", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    shutil.rmtree(bags[1])
    assert main([str(bags[1]), "-o", str(tmp_path / "x.npz")]) == 1
    assert "no such bag" in capsys.readouterr().err


def test_in_place_cdr_reading_matches_rosbags_deserialisation(shared_data: Path, tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    from iltd3_nav.bagio import jazzy_store
    from iltd3_nav.dataset import Streams, _add, _add_cdr_fast

    bags = [shared_data / "real-bags" / "neato-lds-teleop" / "derived-rosbag2-mcap" / "test-bag_mcap",
            hand_made_bag(tmp_path / "bag", goal=(1.0, 2.0))]
    roles = {"/scan": "scan", "/odom": "odom", "/cmd_vel": "cmd"}
    for bag in bags:
        fast, slow = Streams(), Streams()
        with AnyReader([bag], default_typestore=jazzy_store()) as reader:
            wanted = [c for c in reader.connections if c.topic in roles]
            for conn, stamp, raw in reader.messages(connections=wanted):
                assert _add_cdr_fast(fast, roles[conn.topic], stamp, raw)
                _add(slow, roles[conn.topic], stamp, reader.deserialize(raw, conn.msgtype))
        assert len(fast.scans) > 10 and len(fast.odom) > 10 and len(fast.cmds) > 1
        np.testing.assert_array_equal(fast.scans, slow.scans)
        np.testing.assert_array_equal(fast.odom, slow.odom)
        np.testing.assert_array_equal(np.asarray(fast.cmds)[:, [0, 2, 3]], np.asarray(slow.cmds)[:, [0, 2, 3]])
        assert fast.scan_geometry == slow.scan_geometry
        for a, b in zip(fast.scan_ranges, slow.scan_ranges, strict=True):
            np.testing.assert_array_equal(a, b)


def test_a_corrupt_message_is_skipped_not_fatal(tmp_path: Path) -> None:
    from iltd3_nav.bagio import BagWriter, TopicInfo, jazzy_store

    store = jazzy_store()
    with BagWriter(tmp_path / "bag") as writer:
        ids = {topic: writer.add_topic(TopicInfo(topic, type_name)) for topic, type_name in (
            ("/scan", "sensor_msgs/msg/LaserScan"), ("/odom", "nav_msgs/msg/Odometry"),
            ("/cmd_vel", "geometry_msgs/msg/Twist"))}
        writer.write(ids["/cmd_vel"], 0, store.serialize_cdr(make_twist(0.2, 0.0)[1], "geometry_msgs/msg/Twist"))
        for k in range(10):
            t = k * S // 10
            writer.write(ids["/odom"], t, store.serialize_cdr(make_odom(t, 0.0, 0.0, 0.0)[1], "nav_msgs/msg/Odometry"))
            scan = make_scan(t + S // 20, np.full(BEAMS, 2.0), -math.pi, INCREMENT)[1]
            payload = store.serialize_cdr(scan, "sensor_msgs/msg/LaserScan")
            writer.write(ids["/scan"], t + S // 20, payload[:40] if k == 4 else payload)  # one truncated scan
    data, report = extract_bag(tmp_path / "bag")
    assert len(data) == 8  # 9 good scans; the last is after the odometry ends
    assert any("1 undecodable messages skipped" in w for w in report.warnings)


def test_neato_samples_train_behaviour_cloning(shared_data: Path) -> None:
    """The contract with the learning code: load_dataset's arrays go straight into behaviour cloning."""
    torch = pytest.importorskip("torch")
    from iltd3_nav.agents.bc import train_bc

    torch.set_num_threads(1)
    data = load_dataset(shared_data / "real-bags" / "neato-lds-teleop" / "test-bag")
    _, losses = train_bc(data.obs, data.actions, progress=False)
    assert losses[-1] < 0.5 * losses[0]


def test_lidar_flags_also_take_the_navigators_parameter_names():
    from iltd3_nav.dataset import _parser

    ours = _parser().parse_args(["bag", "-o", "x.npz", "--yaw-offset", "3.14", "--zero-means", "no_return",
                                 "--above-max-means", "invalid"])
    navigators = _parser().parse_args(["bag", "-o", "x.npz", "--lidar-yaw-offset", "3.14", "--zero-range-means",
                                       "no_return", "--above-max-range-means", "invalid"])
    assert vars(ours) == vars(navigators)
    assert (ours.yaw_offset, ours.zero_means, ours.above_max_means) == (3.14, "no_return", "invalid")


# -- mutation audit: behaviour the tests above did not pin ------------------------------------------------------


def test_stamps_within_the_first_second_are_stamps_and_a_zero_stamp_is_none(tmp_path: Path) -> None:
    """Sim time starts at 0: a stamp of 0 s + some ns is a real stamp; only an all-zero one means "unstamped"."""
    from iltd3_nav.dataset import Report, read_bag

    unstamped = [("/scan", "sensor_msgs/msg/LaserScan", 2 * S + 1,
                  make_scan(0, np.full(BEAMS, 2.0), -math.pi, INCREMENT)[1])]
    bag = hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), stamp_offset=0.02, extra=unstamped)
    streams = read_bag(bag, ExtractOptions(), Report())
    np.testing.assert_allclose(streams.scans[0], (0.05, 0.07))
    np.testing.assert_allclose(streams.odom[0][:2], (0.0, 0.02))
    assert sum(math.isnan(stamp) for _, stamp in streams.scans) == 1


def write_bag_big_endian(path: Path, messages) -> Path:
    """``write_bag`` with big-endian CDR (encapsulation CDR_BE), which a ROS 2 publisher may send."""
    from iltd3_nav.bagio import TopicInfo, jazzy_store

    store = jazzy_store()
    with BagWriter(path) as writer:
        ids: dict[str, int] = {}
        for topic, type_name, log_time, message in messages:
            if topic not in ids:
                ids[topic] = writer.add_topic(TopicInfo(topic, type_name))
            writer.write(ids[topic], log_time, store.serialize_cdr(message, type_name, little_endian=False))
    return path


def test_big_endian_cdr_reads_like_little_endian(tmp_path: Path) -> None:
    """The in-place reader handles little-endian CDR only; big-endian messages go through rosbags, same values."""
    little, _ = extract_bag(hand_made_bag(tmp_path / "le", goal=(5.0, 0.0), scan_range=lambda t: 1.0 + t / 4))
    big, report = extract_bag(hand_made_bag(tmp_path / "be", goal=(5.0, 0.0), scan_range=lambda t: 1.0 + t / 4,
                                            writer=write_bag_big_endian))
    assert report.warnings == [] and len(big) == 40
    for name in ("obs", "times", "poses", "commands", "episode_ids"):
        np.testing.assert_array_equal(getattr(big, name), getattr(little, name), err_msg=name)


def test_twist_stamped_commands_label_scans_like_twists(tmp_path: Path) -> None:
    """/cmd_vel as TwistStamped (Jazzy's teleop_twist_keyboard with stamped:=true): the header is skipped, not
    read as the velocities."""
    plain, _ = extract_bag(hand_made_bag(tmp_path / "twist", goal=(5.0, 0.0)))
    stamped, report = extract_bag(hand_made_bag(tmp_path / "stamped", goal=(5.0, 0.0), stamped_commands=True))
    assert report.warnings == [] and len(stamped) == 40
    np.testing.assert_array_equal(stamped.commands, plain.commands)
    np.testing.assert_array_equal(stamped.actions, plain.actions)


def test_split_files_are_read_in_numeric_order_so_the_last_split_is_the_last_file(tmp_path: Path) -> None:
    """bag_13.mcap comes after bag_9.mcap: a recording stopped right after its 14th split (the file empty or with
    its header only) keeps the files before it; a file sorted by name would be taken for a damaged middle one."""
    bag = hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), max_bag_duration=0.3)
    files = sorted(bag.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    assert len(files) == 14 and files[-1].name == "bag_13.mcap"
    whole, _ = extract_bag(bag)
    assert len(whole) == 40
    with BagWriter(tmp_path / "other") as writer:
        header_only = writer.files[0].read_bytes()
    files[-1].write_bytes(b"")
    data, report = extract_bag(bag)
    assert any("bag_13.mcap: empty split file" in w for w in report.warnings)
    assert 0 < len(data) < 40 and data.times[-1] < whole.times[-1]
    files[-1].write_bytes(header_only)
    data, report = extract_bag(bag)
    assert any("bag_13.mcap: no messages, the file ends early" in w for w in report.warnings) and 0 < len(data) < 40


def test_a_damaged_last_split_without_messages_is_an_error_not_skipped(tmp_path: Path) -> None:
    """Only a last split cut short (a killed recorder) is skipped; one with damaged bytes means lost data."""
    bag = hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0))
    first = (bag / "bag_0.mcap").read_bytes()
    with BagWriter(tmp_path / "other") as writer:
        header = len(writer.files[0].read_bytes())
    damaged = bytearray(first)
    damaged[header + 120] ^= 0xFF  # inside the first chunk's compressed records
    (bag / "bag_1.mcap").write_bytes(bytes(damaged))
    with pytest.raises(DatasetError, match=r"bag_1\.mcap is damaged and has no readable messages"):
        extract_bag(bag)


def test_channels_not_in_cdr_are_not_decoded_as_cdr(tmp_path: Path) -> None:
    """A /scan channel in another encoding (a JSON bridge's) is not the LaserScan stream: not "undecodable"."""
    from mcap.writer import Writer

    path = tmp_path / "json.mcap"
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="", library="test")
        schema = writer.register_schema("sensor_msgs/msg/LaserScan", "jsonschema", b"{}")
        channel = writer.register_channel("/scan", "json", schema)
        for k in range(5):
            writer.add_message(channel, log_time=k * S, publish_time=k * S, data=b'{"ranges": [1.0, 2.0, 3.0]}')
        writer.finish()
    data, report = extract_bag(path)
    assert len(data) == 0 and report.scans == 0
    assert not any("undecodable" in w for w in report.warnings), report.warnings


def test_a_sender_clock_far_behind_also_falls_back_to_receive_times(tmp_path: Path) -> None:
    """The clock check compares |stamp - receive time|: a robot clock 100 s behind is as unusable as one ahead,
    and the fallback is said once, not once per stream."""
    data, report = extract_bag(hand_made_bag(tmp_path / "behind", goal=(5.0, 0.0), stamp_offset=-100.0))
    assert next(iter(report.clock.values())) == "receive times"
    assert sum("different clocks" in w for w in report.warnings) == 1
    assert len(data) == 40 and data.times[0] == pytest.approx(0.05)


def test_episode_marks_move_onto_the_stamp_clock_with_the_other_unstamped_topics(tmp_path: Path) -> None:
    """Stamps 0.3 s ahead of the receive times: /episode marks (std_msgs/String, unstamped) received at 0 s and
    1 s open and close the episode at 0.3 s and 1.3 s of the stamp clock."""
    bag = hand_made_bag(tmp_path / "bag", marks=[(0.0, "start"), (1.0, "end")], stamp_offset=0.3)
    data, report = extract_bag(bag)
    assert next(iter(report.clock.values())).startswith("header stamps")
    np.testing.assert_allclose(data.times, np.arange(10) / 10 + 0.35, atol=1e-9)


def test_scans_at_the_first_and_last_odometry_samples_are_kept(tmp_path: Path) -> None:
    """The pose is known at an odometry sample's time: a scan exactly at the first or the last one is inside
    the odometry's span, even when the gap after the first sample is longer than max_odom_gap."""
    def scan_at(t: float):
        return ("/scan", "sensor_msgs/msg/LaserScan", int(t * S),
                make_scan(int(t * S), np.full(BEAMS, 2.0), -math.pi, INCREMENT)[1])

    data, report = extract_bag(hand_made_bag(tmp_path / "ends", extra=[scan_at(0.0), scan_at(4.0)]))
    assert data.times[0] == 0.0 and data.times[-1] == 4.0 and len(data) == 42
    assert report.dropped == {"no odometry at scan time": 1}  # 4.05 s only
    np.testing.assert_allclose(data.poses[[0, -1]], [drive(0.0), drive(4.0)], atol=1e-9)
    gap_after_first = hand_made_bag(tmp_path / "gap", extra=[scan_at(0.0)], odom_gap=(0.05, 0.6))  # 0.0, 0.6 ...
    data, report = extract_bag(gap_after_first, ExtractOptions(min_episode_steps=1))
    assert data.times[0] == 0.0 and report.dropped == {"no odometry at scan time": 7}  # 0.05 .. 0.55, 4.05


def test_messages_out_of_time_order_in_the_file_are_aligned_by_time(tmp_path: Path) -> None:
    """MCAP does not require log-time order (several writers, late chunks): the same recording written in reverse
    gives the same samples, each scan's own ranges with the pose and command of its time."""
    forward, _ = extract_bag(hand_made_bag(tmp_path / "fwd", goal=(5.0, 0.0), scan_range=lambda t: 1.0 + t / 4))
    backward, _ = extract_bag(hand_made_bag(tmp_path / "bwd", goal=(5.0, 0.0), scan_range=lambda t: 1.0 + t / 4,
                                            reverse=True))
    assert len(forward) == 40 and np.ptp(forward.obs[:, 0]) > 0.1  # the scans differ from each other
    for name in ("obs", "actions", "times", "poses", "commands", "episode_ids", "goals"):
        np.testing.assert_array_equal(getattr(backward, name), getattr(forward, name), err_msg=name)


def test_a_scan_at_a_marks_time_belongs_to_the_episode_the_mark_opens(tmp_path: Path) -> None:
    scan_at_one = [("/scan", "sensor_msgs/msg/LaserScan", S, make_scan(S, np.full(BEAMS, 2.0), -math.pi,
                                                                       INCREMENT)[1])]
    hindsight, _ = extract_bag(hand_made_bag(tmp_path / "end", marks=[(1.0, "end")], extra=scan_at_one),
                               ExtractOptions(clock="log"))
    assert hindsight.num_episodes == 2
    np.testing.assert_allclose(hindsight.times[hindsight.episode_starts], [0.05, 1.0])
    started, _ = extract_bag(hand_made_bag(tmp_path / "start", marks=[(1.0, "start")], extra=scan_at_one),
                             ExtractOptions(clock="log"))
    assert started.num_episodes == 1 and started.times[0] == 1.0


def test_hindsight_segments_are_counted_from_each_drives_start(tmp_path: Path) -> None:
    """An end mark at 1.5 s, 0.72 s segments: the drive after the mark is cut 0.72 s after its own first scan
    (1.55 s), not on the first drive's grid."""
    bag = hand_made_bag(tmp_path / "bag", marks=[(1.5, "end")])
    data, _ = extract_bag(bag, ExtractOptions(hindsight_segment=0.72))
    np.testing.assert_allclose(data.times[data.episode_starts], [0.05, 0.85, 1.55, 2.35, 3.05, 3.75])


def test_the_same_goal_sent_after_an_end_mark_starts_a_new_episode(tmp_path: Path) -> None:
    """A repeated goal continues the open episode; after an end mark there is none open, so it starts one."""
    again = [("/goal_pose", "geometry_msgs/msg/PoseStamped", 2 * S, make_goal(2 * S, 5.0, 0.0)[1])]
    data, report = extract_bag(hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), marks=[(1.0, "end reached")],
                                             extra=again))
    assert data.num_episodes == report.episodes == 2 and len(data) == 30  # 0.05 .. 0.95, 2.05 .. 3.95
    assert "kept: 30 in 2 episodes" in report.summary()
    np.testing.assert_allclose(data.goals, [[5.0, 0.0]] * 30)


def test_other_episode_messages_neither_end_nor_start_an_episode(tmp_path: Path) -> None:
    data, report = extract_bag(hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), marks=[(2.0, "note: a person")]))
    assert data.num_episodes == 1 and len(data) == 40 and "outside any episode" not in report.dropped


def test_episode_marks_ignore_case_and_extra_spaces(tmp_path: Path) -> None:
    bag = hand_made_bag(tmp_path / "bag", marks=[(0.0, "Start"), (1.0, " END  Collision "), (2.0, "START"),
                                                 (3.0, "End")])
    data, report = extract_bag(bag)
    assert data.num_episodes == 1 and report.dropped["episodes ending 'collision'"] == 10
    assert data.times.min() > 2.0 and data.times.max() < 3.0


def test_a_stationary_stretch_splits_the_episode_even_without_a_time_gap(tmp_path: Path) -> None:
    """With a max_scan_gap longer than the dropped stretch, the cut itself still starts a new episode."""
    commands = ((0.0, 0.25, 0.1), (1.0, 0.0, 0.0), (2.5, 0.25, 0.1))
    bag = hand_made_bag(tmp_path / "bag", commands=commands, still=(1.0, 2.5))
    data, report = extract_bag(bag, ExtractOptions(drop_stationary=True, max_scan_gap=5.0))
    assert report.dropped["stationary"] >= 12 and data.num_episodes == 2


def test_standing_still_needs_both_a_zero_command_and_no_motion(tmp_path: Path) -> None:
    """Commanded but not moving (stuck, or odometry frozen) and moving on a zero command (pushed, coasting) are
    not the stationary stretches ``drop_stationary`` removes."""
    stuck = hand_made_bag(tmp_path / "stuck", commands=((0.0, 0.25, 0.1),), still=(1.0, 2.5))
    data, report = extract_bag(stuck, ExtractOptions(drop_stationary=True))
    assert "stationary" not in report.dropped and len(data) == 40
    pushed = hand_made_bag(tmp_path / "pushed", commands=((0.0, 0.25, 0.1), (1.0, 0.0, 0.0), (2.5, 0.25, 0.1)))
    data, report = extract_bag(pushed, ExtractOptions(drop_stationary=True))
    assert "stationary" not in report.dropped and len(data) == 40


def test_a_turn_rate_outside_the_limits_alone_counts_as_clipped(tmp_path: Path) -> None:
    data, report = extract_bag(hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), commands=((0.0, 0.3, -2.0),)))
    assert report.clipped_commands == 40
    np.testing.assert_allclose(data.actions[:, 1], -1.0)


def test_scans_with_unusable_geometry_are_dropped_and_counted(tmp_path: Path) -> None:
    bad = [("/scan", "sensor_msgs/msg/LaserScan", int(t * S),
            make_scan(int(t * S), np.full(BEAMS, 2.0), -math.pi, INCREMENT, range_min=5.0, range_max=1.0)[1])
           for t in (1.0, 2.0)]
    data, report = extract_bag(hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), extra=bad))
    assert report.dropped == {"no odometry at scan time": 1, "unusable scan geometry": 2}
    assert len(data) == 40 and 1.0 not in data.times and 2.0 not in data.times


def test_dropped_episodes_count_only_their_usable_scans(tmp_path: Path) -> None:
    """The first command comes at 0.3 s and that drive ends in a collision: its first scans count as "no command
    yet", the rest as the dropped episode, each scan once."""
    bag = hand_made_bag(tmp_path / "bag", marks=[(1.0, "end collision")], commands=((0.3, 0.2, 0.0),))
    data, report = extract_bag(bag)
    assert report.dropped == {"no command yet": 3, "episodes ending 'collision'": 7, "no odometry at scan time": 1}
    assert report.scans == len(data) + sum(report.dropped.values())


def test_an_undecodable_message_in_a_sqlite3_bag_is_skipped_with_a_warning(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer

    from iltd3_nav.bagio import jazzy_store

    store = jazzy_store()
    with Writer(tmp_path / "bag", version=9) as writer:
        connections = {topic: writer.add_connection(topic, type_name, typestore=store) for topic, type_name in (
            ("/scan", "sensor_msgs/msg/LaserScan"), ("/odom", "nav_msgs/msg/Odometry"),
            ("/cmd_vel", "geometry_msgs/msg/Twist"))}
        writer.write(connections["/cmd_vel"], 0, store.serialize_cdr(make_twist(0.2, 0.0)[1],
                                                                      "geometry_msgs/msg/Twist"))
        for k in range(10):
            t = k * S // 10
            writer.write(connections["/odom"], t, store.serialize_cdr(make_odom(t, 0.0, 0.0, 0.0)[1],
                                                                       "nav_msgs/msg/Odometry"))
            payload = store.serialize_cdr(make_scan(t + S // 20, np.full(BEAMS, 2.0), -math.pi, INCREMENT)[1],
                                          "sensor_msgs/msg/LaserScan")
            writer.write(connections["/scan"], t + S // 20, payload[:40] if k == 4 else payload)
    data, report = extract_bag(tmp_path / "bag")
    assert len(data) == 8
    assert any(w.startswith(f"{tmp_path / 'bag'}: 1 undecodable messages skipped") for w in report.warnings)


def test_saved_datasets_check_their_format_and_take_no_extraction_options(tmp_path: Path) -> None:
    from iltd3_nav.dataset import Dataset

    data, _ = extract([hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0))], ExtractOptions(period=0.2))
    assert data.metadata["sample_period"] == 0.2
    path = data.save(tmp_path / "data")  # the suffix is added, and the path returned is the file written
    assert path == tmp_path / "data.npz" and path.exists()
    np.testing.assert_array_equal(load_dataset(path).obs, data.obs)
    with pytest.raises(DatasetError, match="options apply to bags"):
        load_dataset(path, ExtractOptions())
    future = Dataset(**{k: getattr(data, k) for k in Dataset.ARRAYS}, metadata={**data.metadata, "format_version": 2})
    future.save(tmp_path / "future.npz")
    with pytest.raises(DatasetError, match="unknown dataset format_version 2"):
        load_dataset(tmp_path / "future.npz")


def test_cli_adds_the_npz_suffix_and_overwrites_only_with_force(tmp_path: Path, capsys) -> None:
    bag = str(hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0)))
    assert main([bag, "-o", str(tmp_path / "out"), "--no-progress"]) == 0
    assert (tmp_path / "out.npz").exists() and not (tmp_path / "out").exists()
    assert f"wrote {tmp_path / 'out.npz'}" in capsys.readouterr().out
    assert main([bag, "-o", str(tmp_path / "out"), "--no-progress"]) == 2  # out.npz exists
    assert "exists" in capsys.readouterr().err
    assert main([bag, "-o", str(tmp_path / "out.npz"), "--no-progress", "--force", "--period", "0.2"]) == 0
    assert len(load_dataset(tmp_path / "out.npz")) == 20


def test_two_odometry_samples_are_enough_to_interpolate(tmp_path: Path) -> None:
    messages = [("/cmd_vel", "geometry_msgs/msg/Twist", 0, make_twist(0.2, 0.0)[1])]
    messages += [("/odom", "nav_msgs/msg/Odometry", k * S // 10, make_odom(k * S // 10, k / 10, 0.0, 0.0)[1])
                 for k in (1, 5)]
    messages += [("/scan", "sensor_msgs/msg/LaserScan", k * S // 10,
                  make_scan(k * S // 10, np.full(BEAMS, 2.0), -math.pi, INCREMENT)[1]) for k in (2, 3, 4)]
    data, _ = extract_bag(write_bag(tmp_path / "bag", sorted(messages, key=lambda m: m[2])))
    np.testing.assert_allclose(data.poses[:, 0], [0.2, 0.3, 0.4])


def test_a_few_late_messages_do_not_make_the_clock_check_distrust_the_stamps(tmp_path: Path) -> None:
    """The clock check takes the median offset: two scans delivered 3 s late (a stalled driver) stay on the
    stamp clock with the rest, no fallback to receive times."""
    late = [("/scan", "sensor_msgs/msg/LaserScan", int((t + 3.0) * S),
             make_scan(int(t * S), np.full(BEAMS, 2.0), -math.pi, INCREMENT)[1]) for t in (1.0, 2.0)]
    data, report = extract_bag(hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), extra=late))
    assert next(iter(report.clock.values())) == "header stamps" and report.warnings == []
    assert 1.0 in data.times and 2.0 in data.times and len(data) == 42


def test_a_command_exactly_command_timeout_old_still_holds(tmp_path: Path) -> None:
    """"Older than" the timeout expires; a scan 0.5 s after the command (exact in floats) still takes it."""
    at = [("/scan", "sensor_msgs/msg/LaserScan", S // 2, make_scan(S // 2, np.full(BEAMS, 2.0), -math.pi,
                                                                   INCREMENT)[1])]
    data, _ = extract_bag(hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), extra=at),
                          ExtractOptions(clock="log", command_timeout=0.5))
    np.testing.assert_allclose(data.commands[np.isin(data.times, [0.45, 0.5, 0.55])], [[0.2, 0.0], [0.2, 0.0],
                                                                                         [0.0, 0.0]])


def test_standing_still_facing_the_yaw_wrap_is_stationary(tmp_path: Path) -> None:
    """Heading jitter of 0.2 mrad around +-pi flips the wrapped yaw between +pi and -pi: that is no turn."""
    heading = math.pi - 1e-4
    messages = [("/cmd_vel", "geometry_msgs/msg/Twist", 0, make_twist(0.0, 0.0)[1])]
    messages += [("/odom", "nav_msgs/msg/Odometry", k * S // 10, make_odom(k * S // 10, 1.0, 1.0,
                                                                            heading * (-1) ** k)[1])
                 for k in range(31)]
    messages += [("/scan", "sensor_msgs/msg/LaserScan", k * S // 10 + S // 50,
                  make_scan(k * S // 10 + S // 50, np.full(BEAMS, 2.0), -math.pi, INCREMENT)[1]) for k in range(30)]
    bag = write_bag(tmp_path / "bag", sorted(messages, key=lambda m: m[2]))
    kept, _ = extract_bag(bag)
    assert len(kept) == 30 and np.abs(kept.poses[:, 2]).min() > 3.14
    data, report = extract_bag(bag, ExtractOptions(drop_stationary=True))
    assert len(data) == 0 and report.dropped == {"stationary": 30}


def test_a_last_split_cut_inside_its_first_chunk_keeps_the_earlier_files(tmp_path: Path) -> None:
    bag = hand_made_bag(tmp_path / "bag", goal=(5.0, 0.0), max_bag_duration=3.0)
    last = bag / "bag_1.mcap"
    with BagWriter(tmp_path / "other") as writer:
        header = len(writer.files[0].read_bytes())
    last.write_bytes(last.read_bytes()[:header + 20])  # killed while writing the file's first chunk
    data, report = extract_bag(bag)
    assert 0 < len(data) < 40 and any("bag_1.mcap" in w for w in report.warnings)
