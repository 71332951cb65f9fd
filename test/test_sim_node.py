"""The simulator's ROS face over real DDS: scan rate and QoS, /cmd_vel kinematics, episodes, resets, outcomes.

Each test runs the installed ``sim`` executable (as ``ros2 run iltd3_nav sim`` would) on its own ROS_DOMAIN_ID
and talks to it from an in-process probe node. Motion tests use a small open world written to tmp_path, so
nothing but the commanded motion can move the robot.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import executable, wait_for

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import LaserScan  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from iltd3_nav.nodes.sim import main, parse_request  # noqa: E402
from iltd3_nav.sim.robot import integrate_pose  # noqa: E402
from iltd3_nav.sim.world import Run, load_world  # noqa: E402

pytestmark = pytest.mark.ros
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture
def probe(ros_node):
    return ros_node("sim_test_probe")


@pytest.fixture
def open_world(tmp_path: Path) -> Path:
    """A 20 m x 20 m room with one wall at x = 14 and one fixed run; nothing moves."""
    path = tmp_path / "open.yaml"
    path.write_text(yaml.safe_dump({
        "name": "open", "bounds": [0.0, 0.0, 20.0, 20.0], "walls": [[14.0, 2.0, 14.0, 18.0]],
        "time_limit": 60.0, "goal_tolerance": 0.3,
        "runs": [{"start": [10.0, 10.0, 0.0], "goal": [10.0, 15.0]}],
    }))
    return path


def spin(node):
    return lambda: rclpy.spin_once(node, timeout_sec=0.02)


def collect(node, msg_type, topic: str, qos=10) -> list:
    """Subscribe and keep (wall time, message) pairs."""
    received: list = []
    node.create_subscription(msg_type, topic, lambda m: received.append((time.monotonic(), m)), qos)
    return received


def start_sim(launch, *params: str):
    """``params`` as NAME=VALUE; each becomes ``-p NAME:=VALUE``."""
    args = [arg for p in params for arg in ("-p", p.replace("=", ":=", 1))]
    return launch([*executable("sim"), "--ros-args", *args])


def seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def pose_of(msg: Odometry) -> np.ndarray:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return np.array([p.x, p.y, math.atan2(2.0 * q.w * q.z, 1.0 - 2.0 * q.z * q.z)])


def alive(proc) -> bool:
    return proc.poll() is None


# --- without DDS ----------------------------------------------------------------------------------------

def test_help_lists_parameters_and_topics(capsys):
    assert main(["sim", "--help"]) == 0
    out = capsys.readouterr().out
    for word in ("world", "run", "speed_up", "scan_rate", "cmd_vel_stamped", "cmd_vel_timeout", "on_done"):
        assert word in out


def test_reset_requests_parse_or_explain():
    assert parse_request({}) is None
    assert parse_request({"run": 3}) == 3
    assert parse_request({"start": [1, 2, 0.5], "goal": [3, 4]}) == Run((1.0, 2.0, 0.5), (3.0, 4.0))
    assert parse_request({"start": [1, 2, 0.5], "goal": [3, 4], "t0": 12.5}) == Run((1.0, 2.0, 0.5), (3.0, 4.0), 12.5)
    for bad in ([], {"run": "3"}, {"run": True}, {"start": [1, 2], "goal": [3, 4]}, {"goal": [1, 2]},
                {"start": [1, 2, 0], "goal": [float("nan"), 0]}, {"runs": 1},
                {"start": [1, 2, 0], "goal": [3, 4], "t0": -1}, {"start": [1, 2, 0], "goal": [3, 4], "t0": "5"}):
        with pytest.raises(ValueError):
            parse_request(bad)


# --- over DDS -------------------------------------------------------------------------------------------

def test_scans_arrive_at_the_configured_rate_with_sensor_qos(launch, probe):
    rate, speed_up, beams = 20.0, 2.0, 360
    sim = start_sim(launch, "world=test", f"scan_rate={rate}", f"speed_up={speed_up}", f"beams={beams}")
    scans = collect(probe, LaserScan, "/scan", qos_profile_sensor_data)
    reliable = collect(probe, LaserScan, "/scan", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    clocks = collect(probe, Clock, "/clock", QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    late_goals = collect(probe, PoseStamped, "/goal_pose", 10)  # volatile, joins after the first episode began
    assert wait_for(lambda: len(scans) >= 40, timeout=20.0, spin=spin(probe)), sim.stdout and alive(sim)

    (info,) = probe.get_publishers_info_by_topic("/scan")
    assert info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert reliable == []  # a reliable subscriber cannot match a best-effort publisher: proves the QoS

    stamps = np.array([seconds(m.header.stamp) for _, m in scans])
    walls = np.array([t for t, _ in scans])
    steps = np.round(np.diff(stamps) * rate)
    assert np.allclose(np.diff(stamps), steps / rate, atol=1e-6) and steps.min() >= 1  # whole control periods
    # Simulated time runs speed_up times faster than the wall clock (loose: two shared cores).
    factor = (stamps[-1] - stamps[0]) / (walls[-1] - walls[0])
    assert 0.6 * speed_up < factor < 1.4 * speed_up
    assert len(scans) / (walls[-1] - walls[0]) > 0.6 * rate * speed_up  # few drops

    msg = scans[-1][1]
    assert len(msg.ranges) == beams and msg.header.frame_id == "laser"
    assert msg.angle_min == pytest.approx(-math.pi) and msg.angle_increment == pytest.approx(2 * math.pi / beams)
    assert msg.scan_time == pytest.approx(1.0 / rate)
    ranges = np.asarray(msg.ranges)
    assert np.all((np.isinf(ranges)) | ((ranges >= msg.range_min) & (ranges <= msg.range_max)))
    assert clocks and max(seconds(c.clock) for _, c in clocks) >= stamps[0]
    # A navigator that subscribes mid-episode (volatile QoS, like most) is sent the goal: run 0's.
    assert wait_for(lambda: late_goals, timeout=10.0, spin=spin(probe))
    goal = late_goals[0][1].pose.position
    assert (goal.x, goal.y) == load_world("test").runs[0].goal


@pytest.mark.parametrize("stamped", [False, True])
def test_cmd_vel_moves_the_robot_as_the_kinematics_say(launch, probe, open_world, stamped):
    v, w, rate, timeout = 0.3, 0.5, 10.0, 0.5
    sim = start_sim(launch, f"world={open_world}", f"scan_rate={rate}", "speed_up=2.0", "beams=90",
                    f"cmd_vel_stamped={str(stamped).lower()}", f"cmd_vel_timeout={timeout}")
    odoms = collect(probe, Odometry, "/odom")
    cmd = probe.create_publisher(TwistStamped if stamped else Twist, "/cmd_vel", 10)
    assert wait_for(lambda: cmd.get_subscription_count() >= 1 and len(odoms) >= 2, timeout=20.0,
                    spin=spin(probe)), alive(sim)
    start_pose = pose_of(odoms[-1][1])
    assert np.allclose(start_pose, [10.0, 10.0, 0.0])

    twist = Twist()
    twist.linear.x, twist.angular.z = v, w
    message = TwistStamped(twist=twist) if stamped else twist
    moving = []

    def drive() -> bool:
        cmd.publish(message)
        moving[:] = [m for _, m in odoms if m.twist.twist.linear.x > 0.0]
        return len(moving) >= 25

    assert wait_for(drive, timeout=20.0, spin=spin(probe)), alive(sim)
    # Every control step under a constant command is an exact unicycle arc of one period.
    pairs = [(a, b) for a, b in itertools.pairwise(moving)
             if round((seconds(b.header.stamp) - seconds(a.header.stamp)) * rate) == 1]
    assert len(pairs) >= 15
    for a, b in pairs:
        assert a.twist.twist.linear.x == pytest.approx(v) and a.twist.twist.angular.z == pytest.approx(w)
        expected = integrate_pose(pose_of(a), np.float64(v), np.float64(w), 1.0 / rate)
        assert np.allclose(pose_of(b), expected, atol=1e-6)
    # Over the whole drive: heading turned w * t and the robot stayed on the circle of radius v / w.
    first, last = pose_of(moving[0]), pose_of(moving[-1])
    elapsed = seconds(moving[-1].header.stamp) - seconds(moving[0].header.stamp)
    assert (last[2] - first[2]) % (2 * math.pi) == pytest.approx((w * elapsed) % (2 * math.pi), abs=1e-6)
    centre = first[:2] + v / w * np.array([-math.sin(first[2]), math.cos(first[2])])
    radii = [np.hypot(*(pose_of(m)[:2] - centre)) for m in moving]
    assert np.allclose(radii, v / w, atol=1e-6)

    # Commands stop: within cmd_vel_timeout of simulated time the robot stands still.
    last_command = seconds(odoms[-1][1].header.stamp)
    assert wait_for(lambda: seconds(odoms[-1][1].header.stamp) > last_command + timeout + 0.3, timeout=10.0,
                    spin=spin(probe))
    late = [m for _, m in odoms if seconds(m.header.stamp) > last_command + timeout + 0.15]
    assert late and all(m.twist.twist.linear.x == 0.0 and m.twist.twist.angular.z == 0.0 for m in late)


def test_episodes_report_outcomes_and_reset_to_given_runs(launch, probe, open_world):
    sim = start_sim(launch, f"world={open_world}", "speed_up=4.0", "beams=90", "time_limit=3.0")
    outcomes = collect(probe, String, "/sim/outcome")
    episodes = collect(probe, String, "/sim/episode", LATCHED)
    goals = collect(probe, PoseStamped, "/goal_pose", LATCHED)
    cmd = probe.create_publisher(Twist, "/cmd_vel", 10)
    reset = probe.create_publisher(String, "/sim/reset", 10)
    assert wait_for(lambda: goals and episodes and reset.get_subscription_count() >= 1
                    and cmd.get_subscription_count() >= 1, timeout=20.0, spin=spin(probe)), alive(sim)
    goal = goals[-1][1]
    assert goal.header.frame_id == "odom" and (goal.pose.position.x, goal.pose.position.y) == (10.0, 15.0)
    assert json.loads(episodes[-1][1].data)["run"] == 0

    def episode(request: dict | None, v: float, w: float = 0.0) -> dict:
        """Reset (if asked), drive at (v, w) until the episode ends, return its outcome report."""
        seen = len(outcomes)
        if request is not None:
            count = len(episodes)
            reset.publish(String(data=json.dumps(request)))
            assert wait_for(lambda: len(episodes) > count, timeout=10.0, spin=spin(probe))
        twist = Twist()
        twist.linear.x, twist.angular.z = v, w

        def ended() -> bool:
            cmd.publish(twist)
            return len(outcomes) > seen

        assert wait_for(ended, timeout=20.0, spin=spin(probe)), alive(sim)
        return json.loads(outcomes[-1][1].data)

    # Fixed run 0 faces east, its goal is 5 m north: driving straight on, it times out after the 3 s limit.
    report = episode({"run": 0}, 0.5)
    assert report["outcome"] == "timeout" and report["run"] == 0
    # 0.5 m/s for 3 s, less the steps before the first command arrived (a reset starts the robot at rest).
    assert report["time_s"] == pytest.approx(3.0) and 1.0 < report["path_length_m"] <= 1.5 + 1e-9

    report = episode({"start": [2.0, 2.0, 0.0], "goal": [3.0, 2.0]}, 0.5)  # 1 m straight ahead
    assert report["outcome"] == "reached" and report["run"] is None
    assert report["path_length_m"] == pytest.approx(0.7, abs=0.03)  # stops within goal_tolerance 0.3 m
    assert goals[-1][1].pose.position.x == 3.0

    report = episode({"start": [13.0, 10.0, 0.0], "goal": [12.0, 4.0]}, 0.5)  # the wall is 1 m ahead
    assert report["outcome"] == "collision"
    assert report["final_pose"][0] == pytest.approx(14.0 - 0.2, abs=0.03)  # robot radius 0.2 m touches it
    assert report["min_clearance_m"] < 0.02

    reset.publish(String(data='{"run": 7}'))  # out of range: logged and ignored, the node lives on
    reset.publish(String(data="not json"))
    report = episode({"run": 0}, 0.0)
    assert report["outcome"] == "timeout" and report["run"] == 0 and report["path_length_m"] == 0.0
    assert report["episode"] == 4 and alive(sim)  # episode 0 began at start-up, then four resets
    sim.send_signal(15)  # SIGTERM: the node ends cleanly (SIGINT is ignored under background jobs)
    log = sim.communicate(timeout=10)[0]
    assert "no run 7" in log and "/sim/reset ignored" in log


def twist_of(v: float, w: float) -> Twist:
    twist = Twist()
    twist.linear.x, twist.angular.z = v, w
    return twist


def test_non_finite_cmd_vel_stops_the_robot_and_the_sim_goes_on(launch, probe, open_world):
    """A NaN or inf in either component is a stop command (both zero), not a held or clipped one: with
    cmd_vel_timeout 0 (never) only the stop itself can halt the robot."""
    sim = start_sim(launch, f"world={open_world}", "speed_up=2.0", "beams=90", "cmd_vel_timeout=0.0")
    odoms = collect(probe, Odometry, "/odom")
    cmd = probe.create_publisher(Twist, "/cmd_vel", 10)
    assert wait_for(lambda: cmd.get_subscription_count() >= 1 and odoms, timeout=20.0, spin=spin(probe)), alive(sim)

    def twist_now() -> tuple[float, float]:
        t = odoms[-1][1].twist.twist
        return t.linear.x, t.angular.z

    def stop_with(bad: Twist) -> int:
        """Drive, send ``bad`` once (a held (0.3, 0.5) would drive on for ever); the index of the first stopped
        odometry, after five more steps have come."""
        moving = twist_of(0.3, 0.5)
        assert wait_for(lambda: (cmd.publish(moving), twist_now() == pytest.approx((0.3, 0.5)))[1],
                        timeout=10.0, spin=spin(probe)), alive(sim)
        cmd.publish(bad)
        assert wait_for(lambda: twist_now() == (0.0, 0.0), timeout=5.0, spin=spin(probe)), twist_now()
        stopped = len(odoms) - 1
        assert wait_for(lambda: len(odoms) >= stopped + 6, timeout=5.0, spin=spin(probe)), alive(sim)
        return stopped

    for v, w in [(math.nan, 0.5), (0.3, math.inf), (-math.inf, math.nan)]:
        stopped = stop_with(twist_of(v, w))
        still = [pose_of(m) for _, m in odoms[stopped:]]
        assert all(np.isfinite(p).all() for p in still) and all(np.array_equal(p, still[0]) for p in still)
        assert all(twist == (0.0, 0.0) for twist in
                   ((m.twist.twist.linear.x, m.twist.twist.angular.z) for _, m in odoms[stopped:]))
    assert alive(sim)


@pytest.mark.parametrize("timeout", [2.0, 0.0])  # 0: commands never time out (held until the reset cleared them)
def test_a_reset_starts_the_robot_at_rest_whatever_was_commanded_before(launch, probe, open_world, timeout):
    """README: a reset teleports the robot; it starts at rest and ignores the command in effect before it."""
    sim = start_sim(launch, f"world={open_world}", "speed_up=1.0", "beams=90", f"cmd_vel_timeout={timeout}")
    odoms = collect(probe, Odometry, "/odom")
    episodes = collect(probe, String, "/sim/episode", LATCHED)
    cmd = probe.create_publisher(Twist, "/cmd_vel", 10)
    reset = probe.create_publisher(String, "/sim/reset", 10)
    assert wait_for(lambda: episodes and odoms and reset.get_subscription_count() >= 1
                    and cmd.get_subscription_count() >= 1, timeout=20.0, spin=spin(probe)), alive(sim)
    forward = twist_of(0.5, 0.0)
    assert wait_for(lambda: (cmd.publish(forward), odoms[-1][1].twist.twist.linear.x == 0.5)[1], timeout=10.0,
                    spin=spin(probe)), alive(sim)
    # Two more steps without commands, so none is still on its way when the reset goes out; the last one is still
    # in effect (0.2 s old, well within cmd_vel_timeout) and drives the robot.
    count = len(odoms)
    assert wait_for(lambda: len(odoms) >= count + 2, timeout=5.0, spin=spin(probe))
    assert odoms[-1][1].twist.twist.linear.x == 0.5
    start = [5.0, 5.0, math.pi / 2]
    reset.publish(String(data=json.dumps({"start": start, "goal": [5.0, 8.0]})))
    assert wait_for(lambda: len(episodes) >= 2, timeout=10.0, spin=spin(probe)), alive(sim)
    began = json.loads(episodes[-1][1].data)["stamp"]
    assert wait_for(lambda: seconds(odoms[-1][1].header.stamp) >= began + 1.0, timeout=10.0, spin=spin(probe))
    after = [m for _, m in odoms if seconds(m.header.stamp) > began]
    assert len(after) >= 8
    for m in after:  # no further command came: the robot stands where it was put
        assert np.allclose(pose_of(m), start, atol=1e-9) and m.twist.twist.linear.x == 0.0


@pytest.mark.parametrize("drift", [0.0, 0.2])
def test_odom_drift_scales_odometry_per_episode_and_without_it_odom_is_the_true_pose(launch, probe, open_world,
                                                                                     drift):
    """/odom integrates the true twist times 1 + drift * N(0, 1), drawn per episode for v and w; the true pose is
    the outcome's final_pose. With odom_drift 0 the two agree exactly."""
    v, w, rate = 0.3, 0.5, 10.0
    sim = start_sim(launch, f"world={open_world}", f"scan_rate={rate}", "speed_up=2.0", "beams=90",
                    "time_limit=1.5", f"odom_drift={drift}", "seed=3")
    odoms = collect(probe, Odometry, "/odom", 1000)  # counted exactly: none may drop if this process stalls
    outcomes = collect(probe, String, "/sim/outcome")
    cmd = probe.create_publisher(Twist, "/cmd_vel", 10)
    reset = probe.create_publisher(String, "/sim/reset", 10)
    assert wait_for(lambda: odoms and reset.get_subscription_count() >= 1 and cmd.get_subscription_count() >= 1,
                    timeout=20.0, spin=spin(probe)), alive(sim)
    start = np.array([10.0, 10.0, 0.0])

    def drive_to_the_end() -> dict:
        """Drive at (v, w) until the episode times out; its outcome report, once /odom has gone past its end."""
        seen = len(outcomes)
        assert wait_for(lambda: (cmd.publish(twist_of(v, w)), len(outcomes) > seen)[1], timeout=20.0,
                        spin=spin(probe)), alive(sim)
        report = json.loads(outcomes[-1][1].data)
        assert report["outcome"] == "timeout"
        assert wait_for(lambda: seconds(odoms[-1][1].header.stamp) > report["stamp"], timeout=5.0, spin=spin(probe))
        return report

    ratios = []
    for _ in range(2):  # the first episode may time out before this probe hears its outcome: reset to run 0
        reset.publish(String(data='{"run": 0}'))
        report = drive_to_the_end()
        began = report["stamp"] - report["time_s"]  # the reset; the odometry after it is this episode's
        episode = [m for _, m in odoms if began + 0.5 / rate < seconds(m.header.stamp) <= report["stamp"] + 1e-6]
        assert len(episode) == round(report["time_s"] * rate)
        twists = {(m.twist.twist.linear.x, m.twist.twist.angular.z) for m in episode} - {(0.0, 0.0)}
        assert len(twists) == 1, twists  # one error for the whole episode
        (odom_v, odom_w), = twists
        ratios.append((odom_v / v, odom_w / w))
        steps = sum(m.twist.twist.linear.x != 0.0 for m in episode)
        assert steps >= 10
        # Every moving step is one exact arc: at (v, w) for the true pose, at the odometry's twist for /odom.
        true_end = integrate_pose(start, np.float64(v), np.float64(w), steps / rate)
        odom_end = integrate_pose(start, np.float64(odom_v), np.float64(odom_w), steps / rate)
        assert np.allclose(report["final_pose"], true_end, atol=1e-6)
        assert np.allclose(pose_of(episode[-1]), odom_end, atol=1e-6)
        if drift == 0.0:
            assert ratios[-1] == (1.0, 1.0)
            assert np.allclose(pose_of(episode[-1]), report["final_pose"], atol=1e-9)
        else:
            assert all(0.0 < abs(r - 1.0) < 5 * drift for r in ratios[-1]) and ratios[-1][0] != ratios[-1][1]
            assert np.hypot(*(pose_of(episode[-1])[:2] - report["final_pose"][:2])) > 1e-3
    if drift:
        assert ratios[0] != ratios[1]  # drawn again for the next episode
    assert alive(sim)


@pytest.mark.parametrize(("params", "message"), [
    (["world=nowhere"], "unknown world"),
    (["speed_up=0.0"], "speed_up must be > 0"),
    (["start=[1.0, 2.0, 0.0]"], "set both"),
    (["run=99"], "no run 99"),
    (["on_done=loop"], "on_done"),
    (["dropout_value=2.0"], "dropout_value"),
])
def test_bad_parameters_refuse_to_start_with_one_line(launch, params, message):
    proc = start_sim(launch, *params)
    out = proc.communicate(timeout=20)[0]
    assert proc.returncode == 1
    assert message in out and "Traceback" not in out and len(out.strip().splitlines()) == 1
