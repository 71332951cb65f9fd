"""The paper's reward, in one place, with every constant configurable.

r = +2500 on success, -2000 on collision, otherwise
r = -0.7 |theta_goal| - 0.1 d_goal + r_obs - 0.1 (|w| + |v|),   r_obs = sum_i w_i (1 - P[i]).

The paper leaves P's scale and the weights w_i open. Here P[i] is sector i's minimum range divided by P_max
(so 1 - P[i] is 0 for nothing within P_max and 1 at contact) and w_i = -obstacle_weight * (1 + front_bias *
cos(bearing_i)) / (1 + front_bias): non-positive, largest in magnitude straight ahead and smallest behind, so
closeness is penalised and closeness in the direction of travel most. Velocities are in SI units (m/s, rad/s),
distances in metres, angles in radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from iltd3_nav.perception import sector_centers


@dataclass(frozen=True)
class RewardConfig:
    success: float = 2500.0
    collision: float = -2000.0
    goal_angle_weight: float = 0.7
    goal_distance_weight: float = 0.1
    velocity_weight: float = 0.1
    obstacle_weight: float = 0.1
    front_bias: float = 1.0

    def sector_weights(self, sectors: int) -> np.ndarray:
        """The non-positive w_i of r_obs, per sector in perception's sector order."""
        shape = 1.0 + self.front_bias * np.cos(sector_centers(sectors))
        return -self.obstacle_weight * shape / (1.0 + self.front_bias)


def obstacle_term(closeness_p: np.ndarray, config: RewardConfig) -> np.ndarray:
    """r_obs = sum_i w_i (1 - P[i]) for normalised sector ranges P (..., sectors) in [0, 1]."""
    p = np.clip(np.asarray(closeness_p, dtype=np.float64), 0.0, 1.0)
    return (1.0 - p) @ config.sector_weights(p.shape[-1])


def compute_reward(
    normalized_sectors: np.ndarray,
    goal_distance: np.ndarray,
    goal_angle: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    reached: np.ndarray,
    collided: np.ndarray,
    config: RewardConfig,
) -> np.ndarray:
    """Per-env reward (...,): the terminal bonus/penalty where an episode just ended so, else the shaped terms."""
    shaped = (
        -config.goal_angle_weight * np.abs(goal_angle)
        - config.goal_distance_weight * np.asarray(goal_distance)
        + obstacle_term(normalized_sectors, config)
        - config.velocity_weight * (np.abs(w) + np.abs(v))
    )
    return np.where(reached, config.success, np.where(collided, config.collision, shaped))
