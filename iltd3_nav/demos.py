"""``iltd3 demos --world train-1 --episodes N -o bags/NAME``: expert demonstrations recorded through ROS.

The path a person's teleop takes, with the simulator's privileged expert at the keyboard: this command starts
the sim node (``ros2 run iltd3_nav sim``) and the recorder (``ros2 run iltd3_nav recorder``) as separate
processes, and drives the robot from an in-process node that sees only what a teleoperator would get over
ROS - /odom (the sim's odometry is the world frame), the goal (/sim/episode), the moving obstacles
(/sim/obstacles) - and answers each /scan with a stamped /cmd_vel (TwistStamped carrying the stamp of the scan
it answers, so ``iltd3 dataset`` pairs them exactly). The recorder runs on sim time; the bag holds /scan,
/odom, /cmd_vel, /goal_pose (one per episode), /episode (``end <outcome>``) and /sim/outcome (JSON).

Episodes are sampled from the world (seeded); before each one the expert plans its cost field, then asks
the sim for that start and goal (/sim/reset), so no command is late. Train from the bag with
``iltd3 dataset BAG -o data.npz`` or ``iltd3 train --algo il --bags BAG``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rclpy.node import Node

    from iltd3_nav.sim.world import Run, World

from iltd3_nav.bagio import COMPRESSIONS
from iltd3_nav.cli import HelpFormatter
from iltd3_nav.perception import yaw_from_quaternion
from iltd3_nav.processes import init_rclpy_for_a_command, node_command, spin_once, stop_processes
from iltd3_nav.sim.robot import ActionLimits, RobotConfig

RECORDED_TOPICS = ["/scan", "/odom", "/cmd_vel", "/goal_pose", "/episode", "/sim/outcome"]


def ros_list(values: list) -> str:
    """A list parameter value for ``--ros-args -p name:=VALUE``."""
    return json.dumps(values)


class Processes:
    """Child nodes, stopped in reverse start order (``stop_processes``: the recorder last, so it closes its bag
    after the others)."""

    def __init__(self) -> None:
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, cmd: list[str], log: Path) -> subprocess.Popen:
        proc = subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, env=dict(os.environ))
        self.procs.append((name, proc))
        return proc

    def dead(self) -> str | None:
        return next((name for name, proc in self.procs if proc.poll() is not None), None)

    def stop(self, grace: float = 15.0) -> None:
        stop_processes([proc for _, proc in reversed(self.procs)], grace)


def make_driver(world: World, runs: list[Run], limits: ActionLimits, rate: float) -> Node:
    """The expert as a ROS node (built here so importing this module needs no rclpy)."""
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import LaserScan
    from std_msgs.msg import String
    from visualization_msgs.msg import MarkerArray

    from iltd3_nav.sim.expert import Expert

    radius = RobotConfig().radius

    class Driver(Node):
        def __init__(self) -> None:
            super().__init__("demo_expert")
            reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
            latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.cmd_pub = self.create_publisher(TwistStamped, "/cmd_vel", 10)
            self.mark_pub = self.create_publisher(String, "/episode", reliable)
            self.reset_pub = self.create_publisher(String, "/sim/reset", reliable)
            self.create_subscription(LaserScan, "/scan", self.on_scan, qos_profile_sensor_data)
            self.create_subscription(Odometry, "/odom", self.on_odom, 10)
            self.create_subscription(MarkerArray, "/sim/obstacles", self.on_obstacles, 10)
            self.create_subscription(String, "/sim/episode", self.on_episode, latched)
            self.create_subscription(String, "/sim/outcome", self.on_outcome, reliable)
            self.expert = Expert(world, radius, limits, dt=1.0 / rate)
            self.runs, self.index = runs, 0
            self.expert.reset(np.array([runs[0].goal]))
            self.pose: np.ndarray | None = None
            self.active = False
            self.driving = False  # set once the recorder listens to everything
            self.obstacles = (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), None)
            self.outcomes: list[dict] = []

        def on_odom(self, msg) -> None:
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            self.pose = np.array([p.x, p.y, yaw_from_quaternion(q.x, q.y, q.z, q.w)])

        def on_obstacles(self, msg) -> None:
            if not msg.markers:
                return
            t = msg.markers[0].header.stamp.sec + msg.markers[0].header.stamp.nanosec * 1e-9
            positions = np.array([[m.pose.position.x, m.pose.position.y] for m in msg.markers])
            radii = np.array([m.scale.x / 2 for m in msg.markers])
            previous, _, _, t_prev = self.obstacles
            velocities = np.zeros_like(positions)
            if t_prev is not None and previous.shape == positions.shape and t > t_prev:
                velocities = (positions - previous) / (t - t_prev)
            self.obstacles = (positions, velocities, radii, t)

        def on_episode(self, msg) -> None:
            info = json.loads(msg.data)
            goal = self.runs[self.index].goal
            self.active = np.allclose(info["goal"], goal, atol=1e-6)
            # the reset moved the discs: a difference across it is a jump, not a velocity (tens of m/s)
            positions, _, radii, _ = self.obstacles
            self.obstacles = (positions, np.zeros_like(positions), radii, None)

        def on_scan(self, msg) -> None:
            if not (self.active and self.driving and self.pose is not None):
                return
            positions, velocities, radii, _ = self.obstacles
            # over ROS the discs' futures are unknown: predict them at constant velocity, (1, T + 1, M, 2)
            tracks = positions[None, None] + self.expert.track_times[None, :, None, None] * velocities[None, None]
            v, w = self.expert.command(self.pose[None], np.array([self.runs[self.index].goal]), np.array([radius]),
                                       tracks, radii)
            cmd = TwistStamped()
            cmd.header.stamp, cmd.header.frame_id = msg.header.stamp, "base_link"
            cmd.twist.linear.x, cmd.twist.angular.z = float(v[0]), float(w[0])
            self.cmd_pub.publish(cmd)

        def on_outcome(self, msg) -> None:
            if not self.active:
                return
            report = json.loads(msg.data)
            self.active = False
            self.outcomes.append(report)
            self.mark_pub.publish(String(data=f"end {report['outcome']}"))
            self.index += 1
            if self.index < len(self.runs):
                run = self.runs[self.index]
                self.expert.reset(np.array([run.goal]))
                self.reset_pub.publish(String(data=json.dumps({"start": list(run.start), "goal": list(run.goal)})))

        def recorder_listening(self) -> bool:
            """The recorder (besides this node and the sim) subscribes to every recorded topic."""
            others = {"/scan": 2, "/odom": 2, "/cmd_vel": 2, "/goal_pose": 1, "/episode": 1, "/sim/outcome": 2}
            return all(self.count_subscribers(topic) >= n for topic, n in others.items())

    return Driver()


def record_demos(world_name: str, episodes: int, output: Path, *, beams: int = 1800, speed_up: float = 2.0,
                 seed: int = 0, compression: str = "zstd", startup_timeout: float = 60.0,
                 progress: bool = True) -> list[dict]:
    """Record ``episodes`` expert episodes into the bag ``output``; returns the sim's outcome reports."""
    import rclpy
    from tqdm import tqdm

    from iltd3_nav.sim.world import load_world

    if output.exists():
        raise FileExistsError(f"{output} already exists; a bag is never overwritten: choose another -o")
    world = load_world(world_name)
    rng = np.random.default_rng(seed)
    runs = [world.sample_episode(rng) for _ in range(episodes)]
    rate = 1.0 / RobotConfig().dt
    logs = Path(tempfile.mkdtemp(prefix="iltd3-demos-"))  # the nodes' output; kept only when something fails
    init_rclpy_for_a_command()
    children = Processes()
    driver = make_driver(world, runs, ActionLimits(), rate)
    try:
        children.start("recorder", [*node_command("recorder"), "--ros-args", "-p", f"output:={output}",
                                    "-p", f"topics:={ros_list(RECORDED_TOPICS)}", "-p", "use_sim_time:=true",
                                    "-p", f"compression:={compression}"], logs / "recorder.log")
        first = runs[0]
        children.start("sim", [*node_command("sim"), "--ros-args", "-p", f"world:={world_name}",
                               "-p", f"start:={ros_list(list(first.start))}",
                               "-p", f"goal:={ros_list(list(first.goal))}", "-p", "on_done:=hold",
                               "-p", f"beams:={beams}", "-p", f"speed_up:={speed_up}", "-p", f"seed:={seed}",
                               "-p", "cmd_vel_stamped:=true"],
                       logs / "sim.log")
        deadline = time.monotonic() + startup_timeout
        while not driver.recorder_listening():
            spin_once(driver, timeout_sec=0.05)
            if children.dead() or time.monotonic() > deadline:
                raise RuntimeError(f"{children.dead() or 'the recorder'} did not come up in {startup_timeout:.0f} s;"
                                   f" see the logs in {logs}")
        driver.driving = True
        budget = (world.time_limit / speed_up + 30.0) * episodes + 30.0
        deadline = time.monotonic() + budget
        with tqdm(total=episodes, desc="demos", unit="episode", disable=not progress) as bar:
            while len(driver.outcomes) < episodes:
                spin_once(driver, timeout_sec=0.05)
                if len(driver.outcomes) > bar.n:
                    bar.update(len(driver.outcomes) - bar.n)
                if children.dead():
                    raise RuntimeError(f"the {children.dead()} node exited; see {logs}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"only {len(driver.outcomes)} of {episodes} episodes in {budget:.0f} s")
        end = time.monotonic() + 1.0  # let the last mark and outcome reach the recorder
        while time.monotonic() < end:
            spin_once(driver, timeout_sec=0.05)
    finally:
        children.stop()
        driver.destroy_node()
        rclpy.try_shutdown()
    shutil.rmtree(logs, ignore_errors=True)
    return driver.outcomes


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="iltd3 demos", description=__doc__.split("\n\n")[0],
                                     formatter_class=HelpFormatter)
    parser.add_argument("--world", default="train-1", help="world name or YAML path")
    parser.add_argument("--episodes", type=int, default=5, help="expert episodes to record")
    parser.add_argument("-o", "--output", required=True, help="bag directory to create (never overwritten)")
    parser.add_argument("--beams", type=int, default=1800, help="lidar beams (360 makes a small bag)")
    parser.add_argument("--speed-up", type=float, default=2.0, help="simulated seconds per wall second")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sampled episodes and the sim")
    parser.add_argument("--compression", choices=tuple(COMPRESSIONS), default="zstd", help="MCAP chunk compression")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    output = Path(args.output)
    try:
        outcomes = record_demos(args.world, args.episodes, output, beams=args.beams, speed_up=args.speed_up,
                                seed=args.seed, compression=args.compression)
    except (FileExistsError, RuntimeError, ValueError) as err:
        print(f"iltd3 demos: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("iltd3 demos: interrupted", file=sys.stderr)
        return 130
    counts = {o: sum(r["outcome"] == o for r in outcomes) for o in ("reached", "collision", "timeout")}
    size = sum(f.stat().st_size for f in output.glob("*.mcap")) / 1e6
    print(f"recorded {len(outcomes)} episodes to {output} ({size:.2f} MB): "
          + ", ".join(f"{n} {o}" for o, n in counts.items()))
    return 0
