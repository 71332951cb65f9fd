"""Training throughput on one core: env-steps/s and gradient updates/s per algorithm.

For each actor-critic algorithm: the simulator alone (random actions; the baseline), collection with the agent
acting (its networks + history windows + replay writes), and gradient updates/s at the paper's batch of 80.
The last column is the whole training loop's env-steps/s at ``--updates-per-step`` (what ``iltd3 train`` runs).

    python bench/train_speed.py [--num-envs 8] [--seconds 5] [--updates-per-step 0.25] [--world train-3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from iltd3_nav.agents.config import AgentConfig, network_configs
from iltd3_nav.agents.replay import HistoryWindow, ReplayBuffer
from iltd3_nav.agents.td3 import ActorCritic
from iltd3_nav.cli import HelpFormatter
from iltd3_nav.models import Actor
from iltd3_nav.sim.env import VecNavEnv, training_randomization


def rate(step, seconds: float) -> float:
    """Calls of ``step`` per second over about ``seconds`` (after one warm-up call); step returns its units."""
    step()
    done, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        done += step()
    return done / (time.perf_counter() - t0)


class Collector:
    """The training loop's acting half: agent proposals + exploration, env step, replay write, history push."""

    def __init__(self, agent: ActorCritic, env: VecNavEnv, rng: np.random.Generator) -> None:
        self.agent, self.env, self.rng, n = agent, env, rng, env.num_envs
        window = agent.config.window
        self.buffer = ReplayBuffer(n, agent.config.buffer_size, 38, 2, window)
        self.window = HistoryWindow(n, window, 38)
        self.obs, _ = env.reset(seed=0)
        self.window.push(self.obs, np.ones(n, bool))
        self.step = np.zeros(n, np.int64)

    def __call__(self) -> int:
        action, *_ = self.agent.explore(*self.window.tensors(), self.rng)
        next_obs, reward, terminated, truncated, _ = self.env.step(action)
        done = terminated | truncated
        self.buffer.add(self.obs, action, reward, next_obs, terminated, self.step)
        self.step = np.where(done, 0, self.step + 1)
        self.obs = next_obs
        self.window.push(next_obs, done)
        return self.env.num_envs


def measure(algorithm: str, env: VecNavEnv, seconds: float, rng: np.random.Generator) -> tuple[float, float]:
    """(collection env-steps/s, gradient updates/s) of one algorithm."""
    config = AgentConfig(algorithm=algorithm)
    il = Actor(network_configs("il")["il_actor"]) if algorithm == "il-td3" else None
    agent = ActorCritic(config, il_actor=il)
    collect = Collector(agent, env, rng)
    collected = rate(collect, seconds)
    while len(collect.buffer) < 2000:
        collect()

    def update() -> int:
        agent.update(collect.buffer.sample(config.batch_size))
        return 1

    return collected, rate(update, seconds)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--num-envs", type=int, default=8, help="vectorised envs, as iltd3 train --num-envs")
    parser.add_argument("--seconds", type=float, default=5.0, help="s per measurement")
    parser.add_argument("--updates-per-step", type=float, default=AgentConfig.updates_per_step,
                        help="gradient updates per collected transition, as iltd3 train")
    parser.add_argument("--world", default="train-3", help="world name or YAML path")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    env = VecNavEnv(args.world, args.num_envs, seed=0, randomization=training_randomization())
    env.reset(seed=0)

    def sim_only() -> int:
        env.step(rng.uniform(-1, 1, (args.num_envs, 2)))
        return args.num_envs

    sim = rate(sim_only, args.seconds)
    print(f"{args.world}, {args.num_envs} envs, training randomisation, 1 torch thread")
    print(f"simulator alone (baseline): {sim:8.0f} env-steps/s")
    print(f"{'algorithm':<10} {'collect env-steps/s':>20} {'vs sim':>7} {'updates/s':>10} {'vs ddpg':>8} "
          f"{'loop env-steps/s @ ' + str(args.updates_per_step) + ' upd/step':>30}")
    ddpg_updates = None
    for algorithm in ("ddpg", "td3", "td3-lstm", "il-td3"):
        collected, updates = measure(algorithm, env, args.seconds, rng)
        ddpg_updates = ddpg_updates or updates
        loop = 1.0 / (1.0 / collected + args.updates_per_step / updates)
        print(f"{algorithm:<10} {collected:20.0f} {collected / sim:7.2f} {updates:10.0f} "
              f"{updates / ddpg_updates:8.2f} {loop:30.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
