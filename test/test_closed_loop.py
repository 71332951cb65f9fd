"""Closed loop over real DDS: the sim node and the navigator as separate processes, as on a robot.

The installed executables run on this test's own ROS_DOMAIN_ID; an in-process probe only watches (and, for the
bad-scan case, adds malformed scans). Reaching a goal needs a trained policy, so that test uses the shipped
model and skips until it exists; the safety behaviours use an untrained export of the real architecture.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, executable, wait_for

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import Twist  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile  # noqa: E402
from sensor_msgs.msg import LaserScan  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from iltd3_nav.export import export_random_policy  # noqa: E402

pytestmark = pytest.mark.ros
SHIPPED_MODEL = REPO / "models" / "iltd3.pt"
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
STALE_TIMEOUT = 0.5
# A short episode in the test world's north-middle, clear of static and moving obstacles: a trained policy
# must reach it every time (the demo and `iltd3 evaluate` measure the hard fixed runs).
REACH = {"start": [4.3, 8.4, 0.0], "goal": [5.8, 9.2]}


@pytest.fixture(scope="module")
def random_model(tmp_path_factory) -> Path:
    return export_random_policy(tmp_path_factory.mktemp("model") / "random.pt")


@pytest.fixture
def probe(ros_node):
    return ros_node("closed_loop_probe")


class Watch:
    """What the probe hears: commands (wall time, v, w), navigator states, simulator outcomes."""

    def __init__(self, node, namespace: str = "") -> None:
        self.commands: list[tuple[float, float, float]] = []
        self.states: list[tuple[float, dict]] = []
        self.outcomes: list[dict] = []
        node.create_subscription(Twist, f"{namespace}/cmd_vel", lambda m: self.commands.append(
            (time.monotonic(), m.linear.x, m.angular.z)), 50)
        node.create_subscription(String, f"{namespace}/navigator/status", lambda m: self.states.append(
            (time.monotonic(), json.loads(m.data))), LATCHED)
        node.create_subscription(String, f"{namespace}/sim/outcome",
                                 lambda m: self.outcomes.append(json.loads(m.data)), 10)

    def state(self) -> str | None:
        return self.states[-1][1]["state"] if self.states else None


def spin(node):
    return lambda: rclpy.spin_once(node, timeout_sec=0.02)


def ros_args(params: dict, namespace: str = "") -> list[str]:
    values = {k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in params.items()}
    return ["--ros-args", *(arg for k, v in values.items() for arg in ("-p", f"{k}:={v}")),
            *(("-r", f"__ns:={namespace}") if namespace else ())]


def start_loop(launch, model: Path, sim: dict, navigator: dict | None = None, namespace: str = ""):
    sim_proc = launch([*executable("sim"), *ros_args({"world": "test", "beams": 720, **sim}, namespace)])
    nav_proc = launch([*executable("navigator"), *ros_args({"model_path": str(model), "stale_timeout": STALE_TIMEOUT,
                                                            **(navigator or {})}, namespace)])
    return sim_proc, nav_proc


def alive(*procs) -> bool:
    return all(p.poll() is None for p in procs)


def logs(*procs) -> str:
    """Stop the processes and return the tail of their output: the assertion message of a failed loop."""
    for proc in procs:
        proc.send_signal(signal.SIGTERM)
    return "\n".join(line for proc in procs for line in proc.communicate(timeout=15)[0].splitlines()[-25:])


@pytest.mark.parametrize("namespace", ["", "/robot1"], ids=["no-namespace", "namespace"])
def test_sim_and_navigator_reach_a_goal_in_the_test_world(launch, probe, namespace):
    """Also with both in a namespace (``-r __ns:=/robot1``), as a multi-robot setup runs them: every topic moves
    under it but /clock, which the navigator (use_sim_time) still follows."""
    if not SHIPPED_MODEL.is_file():
        pytest.skip(f"{SHIPPED_MODEL} is not trained and shipped yet (untrained policies do not reach goals)")
    speed_up = 4.0
    sim, nav = start_loop(launch, SHIPPED_MODEL, {"start": REACH["start"], "goal": REACH["goal"],
                                                  "speed_up": speed_up, "beams": 1800}, {"use_sim_time": True},
                          namespace)
    watch = Watch(probe, namespace)
    reset = probe.create_publisher(String, f"{namespace}/sim/reset", 10)
    # Restart the run once the navigator listens, so the whole episode is driven by the policy.
    assert wait_for(lambda: watch.states and reset.get_subscription_count() >= 1
                    and probe.count_subscribers(f"{namespace}/goal_pose") >= 1, timeout=60.0, spin=spin(probe)), \
        alive(sim, nav)
    seen = len(watch.outcomes)
    reset.publish(String(data=json.dumps(REACH)))
    assert wait_for(lambda: len(watch.outcomes) > seen, timeout=90.0 / speed_up + 30.0, spin=spin(probe)), \
        alive(sim, nav)
    report = watch.outcomes[-1]
    assert report["outcome"] == "reached", (report, logs(sim, nav))
    assert wait_for(lambda: watch.state() == "reached", timeout=10.0, spin=spin(probe))  # the navigator agrees


def test_stale_input_stops_the_robot_within_the_timeout(launch, probe, random_model):
    sim, nav = start_loop(launch, random_model, {"run": 0})
    watch = Watch(probe)
    assert wait_for(lambda: watch.state() in ("navigating", "blocked") and len(watch.commands) >= 5
                    and any(v != 0.0 or w != 0.0 for _, v, w in watch.commands[-5:]),
                    timeout=60.0, spin=spin(probe)), alive(sim, nav)
    sim.send_signal(signal.SIGSTOP)  # the lidar and odometry freeze, as a crashed driver would
    try:
        frozen = time.monotonic()
        assert wait_for(lambda: watch.state() == "stale-input", timeout=10.0, spin=spin(probe))
        stale_at = next(t for t, s in watch.states if t >= frozen and s["state"] == "stale-input")
        # Loose bound: timeout + watchdog period + DDS and scheduling delays on two shared cores.
        assert stale_at - frozen < STALE_TIMEOUT + 0.5
        wait_for(lambda: False, timeout=0.5, spin=spin(probe))  # listen a while longer, frozen
        after = [(v, w) for t, v, w in watch.commands if t > stale_at]
        assert after and all(v == 0.0 and w == 0.0 for v, w in after)
    finally:
        sim.send_signal(signal.SIGCONT)
    assert wait_for(lambda: watch.state() in ("navigating", "blocked"), timeout=10.0, spin=spin(probe))
    assert alive(sim, nav)


def malformed_scans() -> list[LaserScan]:
    """What broken drivers send: no beams, zero increment, non-finite geometry, inverted limits."""
    scans = []
    for beams, increment, angle_min, limits in ((0, 0.01, -math.pi, (0.1, 10.0)), (360, 0.0, -math.pi, (0.1, 10.0)),
                                                (360, 0.01, math.nan, (0.1, 10.0)), (360, 0.01, 0.0, (5.0, 1.0))):
        msg = LaserScan()
        msg.header.frame_id = "laser"
        msg.angle_min, msg.angle_increment = angle_min, increment
        msg.range_min, msg.range_max = limits
        msg.ranges = np.full(beams, 2.0, dtype=np.float32)
        scans.append(msg)
    return scans


def test_bad_scans_yield_zero_velocity_not_a_crash(launch, probe, random_model):
    # Every beam of the simulated lidar reads NaN; then the probe adds malformed scans on top.
    sim, nav = start_loop(launch, random_model, {"run": 0, "lidar_dropout": 1.0, "dropout_value": "nan"})
    watch = Watch(probe)
    assert wait_for(lambda: watch.state() == "error" and len(watch.commands) >= 10, timeout=60.0,
                    spin=spin(probe)), alive(sim, nav)
    assert "usable" in watch.states[-1][1]["detail"]
    bad = probe.create_publisher(LaserScan, "/scan", 10)
    assert wait_for(lambda: bad.get_subscription_count() >= 1, timeout=10.0, spin=spin(probe))
    count = len(watch.commands)
    for msg in malformed_scans() * 5:
        bad.publish(msg)
        rclpy.spin_once(probe, timeout_sec=0.01)
    assert wait_for(lambda: len(watch.commands) >= count + 20, timeout=10.0, spin=spin(probe))
    assert all(v == 0.0 and w == 0.0 for _, v, w in watch.commands)
    assert watch.state() == "error" and alive(sim, nav)
