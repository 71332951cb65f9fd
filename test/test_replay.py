"""iltd3 replay against the real navigator over DDS: finite commands within limits, deterministic per input."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, executable, wait_for

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DEMO_BAG = REPO / "bags" / "train-1-expert"


@pytest.fixture
def navigator(launch, tmp_path: Path):
    """Start a fresh navigator on sim time with an untrained real model; call again for another fresh one."""
    from iltd3_nav.export import export_random_policy

    model = export_random_policy(tmp_path / "model.pt", seed=3)
    running = []

    def stop_all():
        for proc in running:  # on a frozen sim clock the navigator's spin never wakes for SIGINT: kill it
            proc.kill()
            proc.wait(timeout=15)

    def start():
        stop_all()
        log = (tmp_path / f"navigator{len(running)}.log").open("w")  # a pipe nobody reads could fill up
        running.append(launch([*executable("navigator"), "--ros-args", "-p", "use_sim_time:=true",
                               "-p", f"model_path:={model}"], stdout=log))

    yield start
    stop_all()


def replay(bag: Path, out: Path, env: dict, *extra: str) -> subprocess.CompletedProcess:
    run = subprocess.run([*executable("iltd3"), "replay", str(bag), "--out", str(out), "--rate", "0",
                          "--no-progress", *extra], env=env, capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stdout + run.stderr
    return run


def commands(bag: Path) -> list[tuple[int, float, float]]:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/cmd_vel"]
        out = []
        for conn, t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            twist = getattr(msg, "twist", msg)
            out.append((t, twist.linear.x, twist.angular.z))
    return out


def check_limits(cmds: list[tuple[int, float, float]]) -> None:
    v, w = np.array(cmds)[:, 1:].T
    assert np.isfinite(v).all() and np.isfinite(w).all()
    assert v.min() >= 0.0 and v.max() <= 0.5 + 1e-9 and np.abs(w).max() <= 1.0 + 1e-9


def scan_times(bag: Path) -> list[int]:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        return [t for _, t, _ in reader.messages([c for c in reader.connections if c.topic == "/scan"])]


def test_replay_is_deterministic_for_the_same_bag_and_model(tmp_path, ros_env, navigator) -> None:
    """Two goals (the second at 20.8 s): the first scan after a goal the navigator had reached is answered too,
    each command is logged at the time of the scan it answers, and the played stamps follow the replay's clock."""
    runs = []
    for name in ("a", "b"):
        navigator()  # each replay meets a navigator fresh from start-up
        replay(DEMO_BAG, tmp_path / name, ros_env, "--duration", "26")
        runs.append(commands(tmp_path / name))
    first, second = runs
    assert len(first) > 30
    check_limits(first)
    assert first == second  # same commands, logged at the times of the scans they answer
    times = [t for t, _, _ in first]
    assert set(times) <= set(scan_times(tmp_path / "a")) and len(times) == len(set(times))  # one answer per scan
    logs = "".join(log.read_text() for log in tmp_path.glob("navigator*.log"))
    assert "off the node clock" not in logs  # the history is sampled on the played stamps


def test_real_neato_teleop_replays_cleanly(tmp_path, ros_env, navigator,
                                                                 shared_data: Path) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = shared_data / "real-bags" / "neato-lds-teleop" / "test-bag"
    navigator()
    run = replay(bag, tmp_path / "neato", ros_env, "--goal", "-3", "3")  # off the drive: never reached
    assert "replayed 243 scans" in run.stdout
    cmds = commands(tmp_path / "neato")
    assert len(cmds) > 100
    check_limits(cmds)
    with AnyReader([tmp_path / "neato"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        states = {reader.deserialize(raw, c.msgtype).data.split('"state":"')[1].split('"')[0]
                  for c, _, raw in reader.messages([c for c in reader.connections
                                                    if c.topic == "/navigator/status"])}
    assert counts["/scan"] == 243 and counts["/odom"] == 290 and counts["/goal_pose"] == 1
    assert "navigating" in states and "error" not in states


def test_replay_without_a_navigator_says_so(tmp_path, ros_env) -> None:
    run = subprocess.run([*executable("iltd3"), "replay", str(DEMO_BAG), "--out", str(tmp_path / "x"), "--wait",
                          "2"], env=ros_env, capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and "no navigator" in run.stderr
    assert not (tmp_path / "x").exists()  # no empty bag left to block a rerun


def test_replay_refuses_a_navigator_on_its_own_clock(tmp_path, ros_env, launch) -> None:
    """Started without use_sim_time, the navigator would sample its history on receive times and the replay would
    no longer be deterministic: one line that says how to start it, and no bag left."""
    from iltd3_nav.export import export_random_policy

    model = export_random_policy(tmp_path / "model.pt", seed=3)
    launch([*executable("navigator"), "--ros-args", "-p", f"model_path:={model}"],
           stdout=(tmp_path / "navigator.log").open("w"))
    run = subprocess.run([*executable("iltd3"), "replay", str(DEMO_BAG), "--out", str(tmp_path / "x"), "--rate",
                          "0", "--no-progress"], env=ros_env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 1, run.stdout + run.stderr
    assert run.stderr.strip().endswith("the navigator runs on its own clock, not /clock (its status heartbeat went "
                                       "on while /clock stood still): start it with use_sim_time:=true")
    assert not (tmp_path / "x").exists()


def test_a_missing_bag_is_one_plain_line(tmp_path, ros_env) -> None:
    run = subprocess.run([*executable("iltd3"), "replay", str(tmp_path / "nope"), "--out", str(tmp_path / "x")],
                         env=ros_env, capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and run.stderr == f"iltd3 replay: {tmp_path / 'nope'}: no such bag\n"


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_replay_says_so_and_exits_130(tmp_path, ros_node, stop) -> None:
    """Ctrl-C or SIGTERM while it waits for a navigator: one line, status 130, no traceback (rclpy's handlers
    end the spin with ExternalShutdownException)."""
    import os

    watcher = ros_node("replay_watcher")
    proc = subprocess.Popen([*executable("iltd3"), "replay", str(DEMO_BAG), "--out", str(tmp_path / "x"),
                             "--wait", "60"], env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    # its node is up, so rclpy's handlers are installed: it waits for a navigator that never comes
    assert wait_for(lambda: "replay" in watcher.get_node_names(), 30.0)
    proc.send_signal(stop)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and "iltd3 replay: interrupted" in err and "Traceback" not in err, err


def test_inputs_and_hindsight_goal_without_ros(shared_data: Path) -> None:
    from iltd3_nav.replay import ReplayError, hindsight_goal, read_inputs

    neato = read_inputs(shared_data / "real-bags" / "neato-lds-teleop" / "test-bag", "/scan", "/odom", "/goal_pose")
    assert sum(role == "scan" for _, role, _ in neato.messages) == 243 and not neato.goals
    assert neato.odom_frame == "odom"
    times = [t for t, _, _ in neato.messages]
    assert times == sorted(times)
    gx, gy = hindsight_goal(neato)
    assert np.hypot(gx, gy) > 1.5  # the far end of a drive that returns near its start
    demo = read_inputs(DEMO_BAG, "/scan", "/odom", "/goal_pose")
    assert len(demo.goals) == 6
    with pytest.raises(ReplayError, match="needs LaserScan on /scan and Odometry on /odom"):
        read_inputs(shared_data / "real-bags" / "barc-rplidar" / "intersection.bag", "/scan", "/odom", "/goal_pose")


def test_shifted_stamps_move_with_the_replay_clock_and_unset_ones_stay_unset() -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import LaserScan

    from iltd3_nav.replay import shifted_stamp

    scan = LaserScan(ranges=[1.0, 2.0])
    scan.header.stamp.sec, scan.header.stamp.nanosec, scan.header.frame_id = 1, 400_000_000, "laser"
    moved = deserialize_message(shifted_stamp(bytes(serialize_message(scan)), 29_600_000_000), LaserScan)
    assert (moved.header.stamp.sec, moved.header.stamp.nanosec) == (31, 0)
    assert moved.header.frame_id == "laser" and list(moved.ranges) == [1.0, 2.0]
    unset = bytes(serialize_message(LaserScan()))
    assert shifted_stamp(unset, 29_600_000_000) == unset


def test_only_a_new_goal_makes_the_next_scan_wait_for_its_answer() -> None:
    from iltd3_nav.replay import is_new_goal

    assert is_new_goal((1.0, 2.0, "odom"), None)
    assert not is_new_goal((1.01, 2.0, "odom"), (1.0, 2.0, "odom"))  # a 1 Hz goal publisher's repeat
    assert is_new_goal((1.5, 2.0, "odom"), (1.0, 2.0, "odom")) and is_new_goal((1.0, 2.0, "map"), (1.0, 2.0, "odom"))


def test_lockstep_waits_in_every_state_in_which_the_navigator_answers() -> None:
    from iltd3_nav.replay import ACTIVE_STATES
    from iltd3_nav.safety import Decision, State

    answering = {state.value for state in State if Decision(0.0, 0.0, state, "", None, False).active}
    assert answering == ACTIVE_STATES
