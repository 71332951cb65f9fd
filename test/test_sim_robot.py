"""ActionLimits (the one normalised <-> SI mapping) and exact differential-drive integration."""

import math

import numpy as np
import pytest

from iltd3_nav.sim.robot import ActionLimits, integrate_pose


def test_action_limits_round_trip_and_defaults():
    limits = ActionLimits()
    v, w = limits.to_si(np.array([[-1.0, -1.0], [0.0, 0.5], [1.0, 1.0], [3.0, -3.0]]))
    np.testing.assert_allclose(v, [0.0, 0.25, 0.5, 0.5])
    np.testing.assert_allclose(w, [-1.0, 0.5, 1.0, -1.0])
    np.testing.assert_allclose(limits.to_normalized(v[:3], w[:3]), [[-1, -1], [0, 0.5], [1, 1]])
    assert ActionLimits.from_dict(ActionLimits(0.1, 0.8, 2.0).to_dict()) == ActionLimits(0.1, 0.8, 2.0)
    with pytest.raises(ValueError):
        ActionLimits(v_min=0.5, v_max=0.5)


def test_one_action_gives_floats_equal_to_the_batch():
    limits = ActionLimits(0.1, 0.8, 2.0)
    actions = np.random.default_rng(0).uniform(-1.5, 1.5, (500, 2)).astype(np.float32)
    v, w = limits.to_si(actions)
    for action, expected in zip(actions, zip(v, w, strict=True), strict=True):
        one = limits.to_si(action)
        assert one == expected and all(type(value) is float for value in one)
    assert all(math.isnan(value) for value in limits.to_si(np.array([np.nan, np.nan], np.float32)))


def test_integration_is_exact_for_lines_and_arcs():
    start = np.array([1.0, 2.0, 0.0])
    np.testing.assert_allclose(integrate_pose(start, 0.5, 0.0, 2.0), [2.0, 2.0, 0.0])
    half_turn = integrate_pose(start, 0.5, 0.5, math.pi / 0.5)  # radius 1 m semicircle to the left
    np.testing.assert_allclose(half_turn[:2], [1.0, 4.0], atol=1e-12)
    assert abs(half_turn[2]) == pytest.approx(math.pi)
    # many small steps compose to one big one (the closed form has no integration error)
    pose = start
    for _ in range(50):
        pose = integrate_pose(pose, 0.4, -0.7, 0.02)
    np.testing.assert_allclose(pose, integrate_pose(start, 0.4, -0.7, 1.0), atol=1e-12)


def test_defaults_match_the_documented_robot():
    from iltd3_nav.sim.robot import RobotConfig

    robot = RobotConfig()
    assert robot.radius == 0.2 and robot.dt == 0.1 and robot.range_min == 0.12 and robot.range_max == 10.0
    assert robot.limits == ActionLimits(0.0, 0.5, 1.0) and robot.accel_v is None and robot.accel_w is None


def test_limits_with_a_minimum_speed_and_clipping_back():
    limits = ActionLimits(0.1, 0.8, 2.0)
    v, w = limits.to_si(np.array([[-1.0, 0.0], [1.0, 1.0]]))
    np.testing.assert_allclose(v, [0.1, 0.8])
    np.testing.assert_allclose(w, [0.0, 2.0])
    np.testing.assert_allclose(limits.to_normalized(np.array([0.0, 2.0]), np.array([-5.0, 5.0])), [[-1, -1], [1, 1]])
    with pytest.raises(ValueError):
        ActionLimits(w_max=0.0)


def test_yaw_wraps_and_small_turns_are_exact_arcs():
    pose = integrate_pose(np.array([0.0, 0.0, 3.0]), 0.0, 1.0, 1.0)
    assert pose[2] == pytest.approx(4.0 - 2 * math.pi) and -math.pi <= pose[2] < math.pi
    v, w, dt = 0.5, 1e-3, 1.0  # dyaw = 1e-3: still an arc
    pose = integrate_pose(np.array([0.0, 0.0, 0.0]), v, w, dt)
    np.testing.assert_allclose(pose[:2], [v / w * math.sin(w * dt), v / w * (1 - math.cos(w * dt))], atol=1e-13)
