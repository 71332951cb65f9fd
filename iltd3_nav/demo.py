"""``iltd3 demo`` (``make demo``): the shipped policy drives the simulated robot to a sequence of goals over ROS 2.

Two separate processes, exactly as on a robot: the simulator node (``sim``: /scan, /odom, /clock out, /cmd_vel
in) and the navigator (``navigator`` with the shipped model, on simulated time). This process is only the
operator: it asks the simulator for each goal in turn (/sim/reset; the simulator then publishes the goal on
/goal_pose for the navigator), watches /odom, /sim/obstacles and /sim/outcome, prints per goal the outcome, time,
path length and minimum clearance, and draws every trajectory into one PNG (like the paper's real-robot figure).
Node logs go to the output folder.

Two routes through the unseen test world. ``tour`` (default): a fixed waypoint tour, legs of 1.5-4.1 m through
both halves and the doorway, the way a mapless local planner is used behind a global planner that hands it
waypoints; each leg starts at its waypoint facing the next (a leg that failed restarts the robot there, as an
operator would carry it), and the moving obstacles keep their time across legs (the operator puts the robot down
only once every patrolling disc is 0.5 m clear of the waypoint and stays so for 2 s). ``runs``: the benchmark's fixed
start/goal runs (5-14 m, most across the dividing wall), the ones ``iltd3 evaluate`` scores.

Everything runs on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) on its own ROS domain, so the demo's
/cmd_vel never reaches a real robot on the network.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from iltd3_nav.cli import HelpFormatter
from iltd3_nav.evaluation import Trajectory
from iltd3_nav.perception import yaw_from_quaternion
from iltd3_nav.processes import NotInstalledError, init_rclpy_for_a_command, installed_node, spin_once, stop_processes
from iltd3_nav.sim.world import World, WorldError, load_world

WORLD = "test"
READY_TIMEOUT = 90.0  # s of wall time for both nodes to come up (torch and the model load on a busy machine)
DRIVING = ("navigating", "blocked", "reached")
"""Navigator states that show it has a goal and fresh scans, odometry and clock from the simulator."""
SLACK = 30.0  # s of wall time beyond an episode's simulated time limit before the demo gives up on it


TOUR = ((4.3, 8.4), (5.8, 9.2), (4.0, 10.8), (2.0, 7.2), (4.4, 6.8), (7.4, 6.6), (9.0, 6.6), (9.0, 5.0),
        (8.0, 3.9), (8.6, 1.8), (5.6, 1.6), (4.6, 4.6))
"""The tour's waypoints in the test world (m), chosen once by hand on its free space, not tuned to a policy."""


class DemoError(Exception):
    """Something that stops the demo (not a failed goal): the message says what and where to look."""


@dataclass(frozen=True)
class Options:
    route: str
    runs: list[int]
    """Fixed-run indices (route ``runs``) or tour leg numbers (leg k drives TOUR[k] -> TOUR[k + 1])."""
    speed_up: float
    model: Path
    out: Path
    beams: int
    domain_id: int


def parse_args(argv: list[str]) -> Options:
    parser = argparse.ArgumentParser(prog="iltd3 demo", description=__doc__,
                                     formatter_class=HelpFormatter)
    parser.add_argument("--route", choices=("tour", "runs"), default="tour", help="tour: the waypoint tour "
                        f"({len(TOUR) - 1} legs); runs: the benchmark's fixed test runs (default tour)")
    parser.add_argument("--goals", type=int, default=None, help="how many goals to drive (default: the whole "
                        "tour, or 5 runs)")
    parser.add_argument("--first-run", type=int, default=0, help="route runs: index of the first test-world run "
                        "(default 0); the demo drives runs first-run, first-run + 1, ...")
    parser.add_argument("--speed-up", type=float, default=4.0, help="simulated seconds per wall-clock second "
                        "(default 4; the navigator follows /clock)")
    parser.add_argument("--model", type=Path, default=None, help="exported policy (default: the shipped "
                        "models/iltd3.pt)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder for the PNG, "
                        "results.json and node logs (default ./out/demo)")
    parser.add_argument("--beams", type=int, default=1800, help="simulated lidar beams (default 1800, the paper's)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for the demo's nodes "
                        "(default: $ROS_DOMAIN_ID, else 42)")
    args = parser.parse_args(argv)
    world = load_world(WORLD)
    legs = len(TOUR) - 1
    goals = args.goals if args.goals is not None else (legs if args.route == "tour" else 5)
    if goals < 1 or (args.route == "tour" and goals > legs):
        parser.error(f"--goals must be >= 1 (at most {legs} on the tour)")
    if not 0 <= args.first_run < len(world.runs):
        parser.error(f"--first-run must be in 0..{len(world.runs) - 1}")
    if not (math.isfinite(args.speed_up) and args.speed_up > 0):
        parser.error("--speed-up must be > 0")
    if args.beams < 8:
        parser.error("--beams must be >= 8")
    domain = args.domain_id if args.domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID", 42))
    if not 0 <= domain <= 232:
        parser.error("--domain-id must be in 0..232")
    if args.model is None:
        from iltd3_nav.nodes.navigator import default_model_path

        args.model = default_model_path()
    if not args.model.is_file():
        parser.error(f"model {args.model} does not exist: train and export one (`iltd3 train`, `iltd3 export`) "
                     "or pass --model")
    runs = list(range(goals)) if args.route == "tour" else [(args.first_run + k) % len(world.runs)
                                                              for k in range(goals)]
    return Options(args.route, runs, args.speed_up, args.model.resolve(), args.out, args.beams, domain)


START_CLEARANCE = 0.5
"""Gap (m) every patrolling disc keeps from the robot when a tour leg starts (the env's rule for sampled starts)."""
START_LOOKAHEAD = 2.0
"""s after a tour leg starts during which the patrolling discs keep ``START_CLEARANCE`` from the waypoint: a disc
that would reach the spot sooner is coming at the robot and has not passed."""


def tour_leg(leg: int, t0: float, world: World | None = None) -> dict:
    """The /sim/reset request of tour leg ``leg``: from its waypoint, facing the next, obstacles at ``t0``, or
    at the first time after it (0.5 s steps) from which the discs that patrol loops stay ``START_CLEARANCE``
    clear of the waypoint for ``START_LOOKAHEAD`` s: an operator waits for a disc to pass before putting the
    robot down on its path (the random walkers are not predictable, so they are not waited for)."""
    from iltd3_nav.sim.env import VecNavEnv
    from iltd3_nav.sim.world import Run

    (x, y), goal = TOUR[leg], TOUR[leg + 1]
    start = (x, y, math.atan2(goal[1] - y, goal[0] - x))
    env = VecNavEnv(world or load_world(WORLD), 1, beams=8, autoreset=False)
    env.reset(options={"runs": [Run(start, goal, t0)]})
    patrols = np.array([m.area is None for m in env.world.moving], dtype=bool)
    step, ahead = 0.5, round(START_LOOKAHEAD / 0.5)
    times = np.arange(0.0, 60.0 + START_LOOKAHEAD + step / 2, step)  # waits of 0-59.5 s, each with its look-ahead
    tracks = env.predict_obstacles(times)[0][:, patrols]  # (times, patrols, 2): exact for loop followers
    gap = np.hypot(*np.moveaxis(tracks - start[:2], -1, 0)) - env.obstacle_radii[patrols] - env.radius[0]
    apart = np.all(gap > START_CLEARANCE, axis=-1)  # (times,)
    clear = np.flatnonzero(np.lib.stride_tricks.sliding_window_view(apart, ahead + 1).all(axis=-1)[:-1])
    wait = float(times[clear[0]]) if clear.size else 0.0
    return {"start": list(start), "goal": list(goal), "t0": t0 + wait}


def executable(name: str) -> str:
    """The installed node (never the source tree: the demo shows what ``ros2 run`` runs)."""
    try:
        return str(installed_node(name))
    except NotInstalledError as error:
        raise DemoError(f"{error} (or run `make demo`)") from None


class Nodes:
    """The simulator and navigator processes, logging into the output folder; stopped (SIGTERM) on exit."""

    def __init__(self, options: Options, env: dict[str, str]) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs = {name: options.out / f"{name}.log" for name in ("sim", "navigator")}
        params = {
            "sim": {"world": WORLD, "run": options.runs[0] if options.route == "runs" else 0,
                    "speed_up": options.speed_up, "beams": options.beams,
                    "on_done": "hold", "publish_goal": True},
            "navigator": {"model_path": str(options.model), "use_sim_time": True},
        }
        commands = {name: [executable(name), "--ros-args", *(arg for key, value in values.items()
                                                                 for arg in ("-p", f"{key}:={_ros_value(value)}"))]
                    for name, values in params.items()}
        for name, command in commands.items():
            with self.logs[name].open("w") as log:
                self.procs[name] = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)

    def check_alive(self) -> None:
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                tail = self.logs[name].read_text().strip().splitlines()[-3:]
                raise DemoError(f"{name} exited with code {proc.returncode}: " + " | ".join(tail)
                                + f" (log: {self.logs[name]})")

    def stop(self) -> None:
        stop_processes(self.procs.values())


def _ros_value(value: object) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)


class Operator:
    """The demo's own ROS node: sends resets, records what the simulator reports."""

    def __init__(self) -> None:
        import rclpy
        from nav_msgs.msg import Odometry
        from rclpy.qos import DurabilityPolicy, QoSProfile
        from std_msgs.msg import String
        from visualization_msgs.msg import MarkerArray

        self.node = rclpy.create_node("iltd3_demo")
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.String = String
        self.reset_pub = self.node.create_publisher(String, "/sim/reset", 10)
        self.poses: list[tuple[int, tuple[float, float, float]]] = []  # (stamp ns, pose)
        self.obstacles: list[tuple[int, np.ndarray]] = []
        self.episodes: list[dict] = []
        self.outcomes: list[dict] = []
        self.navigator_status: dict | None = None
        self.node.create_subscription(Odometry, "/odom", self._on_odom, 10)
        self.node.create_subscription(MarkerArray, "/sim/obstacles", self._on_obstacles, 10)
        self.node.create_subscription(String, "/sim/episode", lambda m: self.episodes.append(json.loads(m.data)),
                                      latched)
        self.node.create_subscription(String, "/sim/outcome", lambda m: self.outcomes.append(json.loads(m.data)), 10)
        self.node.create_subscription(String, "/navigator/status", self._on_status, latched)

    def _on_odom(self, msg) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
        self.poses.append((_nanoseconds(msg.header.stamp), (p.x, p.y, yaw)))

    def _on_obstacles(self, msg) -> None:
        if msg.markers:
            stamp = _nanoseconds(msg.markers[0].header.stamp)
            self.obstacles.append((stamp, np.array([(m.pose.position.x, m.pose.position.y) for m in msg.markers])))

    def _on_status(self, msg) -> None:
        self.navigator_status = json.loads(msg.data)

    def wait(self, predicate: Callable[[], bool], timeout: float, nodes: Nodes) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            nodes.check_alive()
            spin_once(self.node, timeout_sec=0.05)
        return predicate()

    def wait_ready(self, nodes: Nodes) -> None:
        """Both nodes up and connected to each other: the navigator drives toward the goal of the simulator's first
        episode, so the simulator's /goal_pose, /scan, /odom and /clock reach it. Without that wait the first leg's
        clock could start before discovery between the two had finished, and the robot stood for seconds of it,
        which moved every later leg's disc phases with the discovery time."""
        ready = self.wait(lambda: self.navigator_status is not None and self.episodes
                          and self.navigator_status["state"] in DRIVING
                          and self.reset_pub.get_subscription_count() >= 1, READY_TIMEOUT, nodes)
        if not ready:
            raise DemoError(f"the nodes did not come up within {READY_TIMEOUT:g} s (logs: {nodes.logs['sim']}, "
                            f"{nodes.logs['navigator']})")

    def drive(self, run: int, request: dict, world: World, speed_up: float,
              nodes: Nodes) -> tuple[Trajectory, dict]:
        """Reset the simulator with ``request`` (goal number ``run``), wait for the episode's outcome; returns what
        happened."""
        seen = len(self.episodes)
        self.reset_pub.publish(self.String(data=json.dumps(request)))
        if not self.wait(lambda: len(self.episodes) > seen, 10.0, nodes):
            raise DemoError("the simulator did not start the episode (no /sim/episode after /sim/reset)")
        episode = self.episodes[-1]
        done = len(self.outcomes)

        def ended() -> bool:
            return any(o["episode"] == episode["episode"] for o in self.outcomes[done:])

        if not self.wait(ended, world.time_limit / speed_up + SLACK, nodes):
            raise DemoError(f"goal {run} did not end within its time limit: is the machine overloaded? "
                            f"(logs in {nodes.logs['sim'].parent})")
        report = next(o for o in self.outcomes[done:] if o["episode"] == episode["episode"])
        t0, t1 = round(episode["stamp"] * 1e9), round(report["stamp"] * 1e9)
        poses = np.array([p for t, p in self.poses if t0 < t <= t1] or [report["start"]])
        obstacles = [o for t, o in self.obstacles if t0 < t <= t1]
        trajectory = Trajectory(
            run=run, poses=np.vstack([report["start"], poses]),
            obstacles=np.stack(obstacles) if obstacles else np.zeros((0, len(world.moving), 2)),
            goal=np.array(report["goal"]), outcome=report["outcome"], time_s=report["time_s"],
            reward=report["return"], path_length=report["path_length_m"], min_clearance=report["min_clearance_m"])
        return trajectory, report

    def close(self) -> None:
        self.node.destroy_node()


def _nanoseconds(stamp) -> int:
    """Stamps compared as integers: the simulator's steps are whole nanoseconds, floats would blur them."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def run_demo(options: Options) -> int:
    import rclpy
    from tqdm import tqdm

    from iltd3_nav.sim.render import reached_summary, save_png

    world = load_world(WORLD)
    options.out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "ROS_DOMAIN_ID": str(options.domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    os.environ.update(ROS_DOMAIN_ID=env["ROS_DOMAIN_ID"], ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    route = f"tour legs 0-{options.runs[-1]}" if options.route == "tour" else f"runs {options.runs}"
    print(f"iltd3 demo: model {options.model}, {WORLD} world {route}, speed-up {options.speed_up:g}, "
          f"ROS domain {options.domain_id}; node logs in {options.out}/")
    nodes = Nodes(options, env)
    init_rclpy_for_a_command()
    operator = Operator()
    results: list[dict] = []
    trajectories: list[Trajectory] = []
    try:
        operator.wait_ready(nodes)
        label = "leg" if options.route == "tour" else "run"
        header = f"{label:>4}  {'outcome':<9}  {'time s':>6}  {'path m':>6}  {'min clearance m':>15}"
        print(header)
        clock = 0.0  # tour: obstacle time carried over from leg to leg
        with tqdm(options.runs, unit="goal", desc="demo", file=sys.stderr, leave=False) as bar:
            for run in bar:
                request = tour_leg(run, clock, world) if options.route == "tour" else {"run": run}
                trajectory, report = operator.drive(run, request, world, options.speed_up, nodes)
                clock = request.get("t0", 0.0) + report["time_s"]
                trajectories.append(trajectory)
                results.append({label: run, **{k: report[k] for k in ("outcome", "time_s", "path_length_m",
                                                                     "min_clearance_m", "start", "goal")}})
                bar.write(f"{run:>4}  {report['outcome']:<9}  {report['time_s']:>6.1f}  "
                          f"{report['path_length_m']:>6.2f}  {report['min_clearance_m']:>15.2f}", file=sys.stdout)
    finally:
        operator.close()
        rclpy.try_shutdown()
        nodes.stop()
    figure = save_png(world, trajectories, options.out / "trajectories.png", label=label,
                      title=f"iltd3 demo: {world.name} world, {reached_summary(trajectories, label)} ({label} numbers)")
    (options.out / "results.json").write_text(json.dumps(
        {"model": str(options.model), "world": WORLD, "route": options.route, "speed_up": options.speed_up,
         "beams": options.beams,
         "goals": results}, indent=2) + "\n")
    reached = [r for r in results if r["outcome"] == "reached"]
    mean_time = f", mean time {np.mean([r['time_s'] for r in reached]):.1f} s" if reached else ""
    print(f"reached {len(reached)}/{len(results)} goals{mean_time}; figure {figure}, "
          f"results {options.out / 'results.json'}")
    return 0


def main(argv: list[str]) -> int:
    try:
        options = parse_args(argv)
        return run_demo(options)
    except (DemoError, WorldError) as error:
        print(f"iltd3 demo: error: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("iltd3 demo: interrupted", file=sys.stderr)
        return 130
