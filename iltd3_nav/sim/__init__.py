"""Built-in 2D simulator (ROS-free): YAML worlds, exact lidar, vectorised envs, the paper's reward.

Importing this package registers the Gymnasium id ``iltd3_nav/Nav-v0`` (``gymnasium.make("iltd3_nav/Nav-v0",
world="train-1")``).
"""

import gymnasium as gym

from iltd3_nav.sim.env import NavEnv, Randomization, VecNavEnv, training_randomization
from iltd3_nav.sim.reward import RewardConfig
from iltd3_nav.sim.robot import ActionLimits, RobotConfig
from iltd3_nav.sim.world import Run, World, WorldError, load_world

ENV_ID = "iltd3_nav/Nav-v0"
if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="iltd3_nav.sim.env:NavEnv")

__all__ = [
    "ENV_ID", "ActionLimits", "NavEnv", "Randomization", "RewardConfig", "RobotConfig", "Run", "VecNavEnv",
    "World", "WorldError", "load_world", "training_randomization",
]
