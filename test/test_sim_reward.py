"""The paper's reward: terminal values, shaped terms, and the r_obs interpretation (non-positive, front-heavy)."""

import math

import numpy as np
import pytest

from iltd3_nav.perception import sector_centers
from iltd3_nav.sim.reward import RewardConfig, compute_reward, obstacle_term


def test_terminal_rewards_replace_shaping():
    cfg = RewardConfig()
    p = np.full((3, 36), 0.5)
    r = compute_reward(p, np.array([1.0, 1.0, 1.0]), np.zeros(3), np.zeros(3), np.zeros(3),
                       np.array([True, False, False]), np.array([False, True, False]), cfg)
    assert r[0] == 2500.0 and r[1] == -2000.0 and r[2] < 0


def test_shaped_reward_matches_the_formula():
    cfg = RewardConfig()
    p = np.ones(36)  # nothing within P_max: r_obs = 0
    r = compute_reward(p, 4.0, -0.5, 0.3, -0.8, False, False, cfg)
    assert r == pytest.approx(-0.7 * 0.5 - 0.1 * 4.0 - 0.1 * (0.8 + 0.3))


def test_obstacle_weights_are_non_positive_and_heaviest_in_front():
    w = RewardConfig().sector_weights(36)
    assert np.all(w <= 0)
    front = np.argmin(np.abs(sector_centers(36)))
    back = np.argmin(np.abs(np.abs(sector_centers(36)) - math.pi))
    assert w[front] == w.min() and w[back] == w.max()


def test_closeness_is_penalised_more_ahead_than_behind():
    cfg = RewardConfig()
    ahead, behind = np.ones(36), np.ones(36)
    ahead[18] = 0.1
    behind[0] = 0.1
    assert obstacle_term(ahead, cfg) < obstacle_term(behind, cfg) < 0.0 == obstacle_term(np.ones(36), cfg)
    assert obstacle_term(np.zeros(36), cfg) == pytest.approx(RewardConfig().sector_weights(36).sum())


def test_obstacle_weights_are_minus_0_1_ahead_and_sum_to_minus_1_8():
    w = RewardConfig().sector_weights(36)
    front = np.argmin(np.abs(sector_centers(36)))
    assert w[front] == pytest.approx(-0.1 * (1 + math.cos(sector_centers(36)[front])) / 2)
    assert w[front] < -0.099 and w.max() > -0.001
    assert obstacle_term(np.zeros(36), RewardConfig()) == pytest.approx(-1.8)


def test_obstacle_term_clips_p_to_zero_one():
    cfg = RewardConfig()
    assert obstacle_term(np.full(36, 2.0), cfg) == 0.0
    assert obstacle_term(np.full(36, -1.0), cfg) == pytest.approx(obstacle_term(np.zeros(36), cfg))


def test_every_reward_constant_is_used():
    cfg = RewardConfig(success=10.0, collision=-5.0, goal_angle_weight=0.3, goal_distance_weight=0.2,
                       velocity_weight=0.05, obstacle_weight=0.4, front_bias=0.0)
    p = np.full(36, 0.5)
    r = compute_reward(np.stack([p] * 3), np.full(3, 2.0), np.full(3, 0.5), np.full(3, 0.4), np.full(3, -0.6),
                       np.array([True, False, False]), np.array([False, True, False]), cfg)
    shaped = -0.3 * 0.5 - 0.2 * 2.0 + 36 * -0.4 * 0.5 - 0.05 * (0.6 + 0.4)
    assert r[0] == 10.0 and r[1] == -5.0 and r[2] == pytest.approx(shaped)
