"""Simulator throughput: env-steps/s of VecNavEnv in the test world, and IR-SIM on an equivalent world.

    python bench/sim_throughput.py [--envs 1 16 256] [--beams 360 1800] [--seconds 3] [--no-irsim]

Our figure is env-steps/s (num_envs x vector steps per second) with random actions, autoreset on, lidar
abstracted through perception each step. IR-SIM (PyPI ``ir-sim``, an optional bench-only dependency: not in
requirements.txt) runs one robot with a 360 deg lidar of the same beam count and range in a 12 m x 12 m world
with the same number of obstacles (the test world's static boxes/discs, its moving discs, and its walls as
line strings). Both run in this process; IR-SIM is measured before and after our rates at each beam count and
its better figure is used, so a load swing on a shared machine cannot flatter the ratio.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from iltd3_nav.cli import HelpFormatter  # noqa: E402
from iltd3_nav.sim import VecNavEnv, load_world  # noqa: E402


def rate(step, seconds: float, batch: int) -> float:
    """Env-steps/s of ``step()`` over at least ``seconds`` (after a short warm-up)."""
    for _ in range(3):
        step()
    n, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds or n < 3:
        step()
        n += 1
    return n * batch / elapsed


def ours(num_envs: int, beams: int, seconds: float) -> float:
    env = VecNavEnv("test", num_envs, beams=beams, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (64, num_envs, 2))
    counter = iter(range(10**12))
    return rate(lambda: env.step(actions[next(counter) % 64]), seconds, num_envs)


def irsim_world(beams: int, directory: Path) -> Path:
    """An IR-SIM world equivalent to our test world: same size, obstacle count, beams and range."""
    world = load_world("test")
    obstacles = [{"shape": {"name": "circle", "radius": float(r)}, "state": [float(x), float(y), 0.0]}
                 for x, y, r in world.circles]
    obstacles += [{"shape": {"name": "polygon", "vertices": poly.tolist()}, "state": [0.0, 0.0, 0.0]}
                  for poly in world.polygons]
    walls = world.segments[4:len(world.segments) - sum(len(p) for p in world.polygons)]  # after the outer 4
    obstacles += [{"shape": {"name": "linestring", "vertices": [seg[:2].tolist(), seg[2:].tolist()]},
                   "state": [0.0, 0.0, 0.0]} for seg in walls]
    obstacles += [{"shape": {"name": "circle", "radius": m.radius}, "kinematics": {"name": "omni"},
                   "behavior": {"name": "dash", "range_low": [0.5, 0.5, -3.14], "range_high": [11.5, 11.5, 3.14],
                                "wander": True},
                   "vel_max": [m.speed, m.speed], "state": [1.0 + k, 5.0 + 0.5 * (k % 2), 0.0],
                   "goal": [11.0 - k, 6.5, 0.0]} for k, m in enumerate(world.moving)]
    config = {
        "world": {"height": 12, "width": 12, "step_time": 0.1, "sample_time": 0.1, "offset": [0, 0],
                  "collision_mode": "unobstructed"},
        "robot": [{"kinematics": {"name": "diff"}, "shape": {"name": "circle", "radius": 0.2},
                   "state": [1.0, 1.0, 0.0], "goal": [11.0, 11.0, 0.0], "vel_max": [0.5, 1.0],
                   "sensors": [{"type": "lidar2d", "range_min": 0.12, "range_max": 10.0,
                                "angle_range": 6.283185, "number": beams}]}],
        "obstacle": obstacles,
    }
    path = directory / f"irsim_{beams}.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def irsim(beams: int, seconds: float) -> float | None:
    try:
        import irsim as ir
    except ImportError:
        return None
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(io.StringIO()):
        env = ir.make(str(irsim_world(beams, Path(tmp))), display=False, log_level="ERROR")
        command = np.array([[0.3], [0.2]])

        def step():
            env.step(command)
            env.get_lidar_scan()

        return rate(step, seconds, 1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 16, 256], help="batch sizes (default: 1 16 256)")
    parser.add_argument("--beams", type=int, nargs="+", default=[360, 1800], help="beam counts (default: 360 1800)")
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement (default: 3)")
    parser.add_argument("--no-irsim", action="store_true", help="skip the IR-SIM comparison")
    args = parser.parse_args(argv)
    print(f"{'beams':>6} {'envs':>5} {'ours env-steps/s':>17} {'IR-SIM steps/s':>15} {'ratio':>8}")
    for beams in args.beams:
        before = None if args.no_irsim else irsim(beams, args.seconds)
        mine = {num_envs: ours(num_envs, beams, args.seconds) for num_envs in args.envs}
        after = None if before is None else irsim(beams, args.seconds)
        # the machine is shared: IR-SIM is measured before and after ours and its better rate is used
        theirs = None if before is None else max(before, after)
        for num_envs, rate_ in mine.items():
            ratio = f"{rate_ / theirs:7.0f}x" if theirs else "     n/a"
            their_text = f"{theirs:15.1f}" if theirs else f"{'absent':>15}"
            print(f"{beams:>6} {num_envs:>5} {rate_:17.0f} {their_text} {ratio}", flush=True)
    if not args.no_irsim and theirs is None:
        print("IR-SIM is not installed (pip install ir-sim==2.12.0 into the venv to compare)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
