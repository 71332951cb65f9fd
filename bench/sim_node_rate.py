"""How fast the sim node runs over real DDS: achieved speed-up against the requested one, and its cost per step.

    python bench/sim_node_rate.py [--beams 360 1800] [--speed-ups 1 4 10 20] [--seconds 5]

Run it through the ROS environment (``source env.sh``). For each beam count and requested speed-up it starts the
installed ``sim`` executable (test world, fixed run 0, nobody commanding: the robot stands while the obstacles move)
on a private ROS_DOMAIN_ID over loopback, listens to /clock for ``--seconds`` of wall time, and prints the achieved
speed-up (simulated seconds per wall second), control steps per wall second, the node's CPU time per step (utime +
stime from /proc) and, as the baseline measured in the same run, the steps per second of the bare ``VecNavEnv`` (one
env, same beams, no ROS) - the ceiling the node could reach. Choose the demo's ``--speed-up`` below the point where
achieved falls behind requested.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from iltd3_nav.processes import cpu_seconds, stop_processes

CONNECT_TIMEOUT_S = 30.0


def env_steps_per_second(beams: int, steps: int = 50, repeats: int = 5) -> float:
    """The baseline: one bare VecNavEnv stepping the test world (what the node wraps); the fastest of
    ``repeats`` batches, since on a shared machine the slower ones measure the neighbours."""
    from iltd3_nav.sim import VecNavEnv

    env = VecNavEnv("test", 1, beams, seed=0, autoreset=False)
    env.reset_envs([0], [0])
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            env.step_velocities(0.0, 0.0)
        best = min(best, time.perf_counter() - start)
    return steps / best


def measure(node, executable: str, env: dict, beams: int, speed_up: float,
            seconds: float) -> tuple[float, float, float]:
    """(achieved speed-up, steps per wall second, node CPU ms per step) for one configuration."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    proc = subprocess.Popen([executable, "--ros-args", "-p", "world:=test", "-p", f"beams:={beams}",
                             "-p", f"speed_up:={speed_up}"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.STDOUT)
    ticks: list[tuple[float, float]] = []
    sub = node.create_subscription(Clock, "/clock", lambda m: ticks.append(
        (time.monotonic(), m.clock.sec + m.clock.nanosec * 1e-9)), QoSProfile(depth=100,
                                                                            reliability=ReliabilityPolicy.RELIABLE))
    try:
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while len(ticks) < 5:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("the sim node did not start publishing /clock")
            rclpy.spin_once(node, timeout_sec=0.05)
        start, cpu0, count0 = time.monotonic(), cpu_seconds(proc.pid), len(ticks)
        while time.monotonic() - start < seconds:
            rclpy.spin_once(node, timeout_sec=0.05)
        cpu = cpu_seconds(proc.pid) - cpu0
        window = ticks[count0:]
        wall = window[-1][0] - window[0][0]
        achieved = (window[-1][1] - window[0][1]) / wall
        steps = len(window) - 1
        return achieved, steps / wall, 1e3 * cpu / max(steps, 1)
    finally:
        node.destroy_subscription(sub)
        stop_processes([proc])


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--beams", type=int, nargs="+", default=[360, 1800],
                        help="lidar beam counts to run (default: 360 1800)")
    parser.add_argument("--speed-ups", type=float, nargs="+", default=[1.0, 4.0, 10.0, 20.0],
                        help="simulated seconds per wall-clock second to ask the node for (default: 1 4 10 20)")
    parser.add_argument("--seconds", type=float, default=5.0,
                        help="wall seconds measured per configuration (default: 5)")
    args = parser.parse_args(argv)

    import rclpy

    from iltd3_nav.processes import NotInstalledError, installed_node

    try:
        executable = str(installed_node("sim"))
    except NotInstalledError as error:
        print(f"sim_node_rate: {error}", file=sys.stderr)
        return 1
    env = {**os.environ, "ROS_DOMAIN_ID": str(150 + os.getpid() % 50), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    os.environ.update(ROS_DOMAIN_ID=env["ROS_DOMAIN_ID"], ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    rclpy.init()
    node = rclpy.create_node("sim_node_rate_bench")
    print(f"{'beams':>5}  {'speed-up':>8}  {'achieved':>8}  {'steps/s':>7}  {'env-only steps/s':>16}  "
          f"{'node/env':>8}  {'node CPU ms/step':>16}")
    try:
        for beams in args.beams:
            baseline = env_steps_per_second(beams)
            for speed_up in args.speed_ups:
                achieved, rate, cpu_ms = measure(node, executable, env, beams, speed_up, args.seconds)
                print(f"{beams:>5}  {speed_up:>8g}  {achieved:>8.2f}  {rate:>7.1f}  {baseline:>16.1f}  "
                      f"{rate / baseline:>8.2f}  {cpu_ms:>16.2f}", flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
