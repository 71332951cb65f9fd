"""VecNavEnv / NavEnv: kinematics, collisions, outcomes, autoreset, determinism, sensing, randomisation."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import iltd3_nav.sim
from iltd3_nav.perception import ObservationSpec, abstract_scan, goal_features, normalize_observation, sector_index
from iltd3_nav.sim import NavEnv, Randomization, Run, VecNavEnv, training_randomization
from iltd3_nav.sim.env import MAX_SUBSTEP_MOTION
from iltd3_nav.sim.robot import RobotConfig, integrate_pose
from iltd3_nav.sim.world import world_from_dict

EMPTY = world_from_dict({"name": "empty", "bounds": [0, 0, 10, 10], "time_limit": 20.0})


def test_observation_is_perception_of_the_raw_scan():
    env = VecNavEnv("train-2", 3, beams=720, seed=2)
    obs, _ = env.reset()
    assert obs.shape == (3, 38) and obs.dtype == np.float32 and np.all(np.abs(obs) <= 1.0)
    spec = ObservationSpec()
    sectors = abstract_scan(env.scans, env.angle_min, env.angle_increment, env.range_min, env.range_max,
                            max_range=spec.max_range)
    d, a = goal_features(env.odom_pose[:, 0], env.odom_pose[:, 1], env.odom_pose[:, 2], env.goal[:, 0],
                         env.goal[:, 1])
    np.testing.assert_array_equal(obs, normalize_observation(sectors, d, a, spec))
    assert env.scans.dtype == np.float32 and env.scans.shape == (3, 720)


def test_constant_command_follows_the_exact_arc():
    env = VecNavEnv(EMPTY, 1, beams=64, autoreset=False)
    env.reset(options={"runs": [Run((5.0, 3.0, 0.0), (9.0, 9.0))]})
    for _ in range(10):
        env.step_velocities(0.5, 0.5)
    expected = integrate_pose(np.array([5.0, 3.0, 0.0]), 0.5, 0.5, 1.0)
    np.testing.assert_allclose(env.pose[0], expected, atol=1e-9)
    np.testing.assert_allclose(env.twist[0], [0.5, 0.5])
    assert env.path_length[0] == pytest.approx(0.5)


def test_normalised_actions_map_through_action_limits():
    env = VecNavEnv(EMPTY, 1, beams=64, autoreset=False)
    env.reset(options={"runs": [Run((5.0, 5.0, 0.0), (9.0, 9.0))]})
    env.step(np.array([[1.0, 0.0]]))  # full speed ahead: 0.5 m/s for 0.1 s
    np.testing.assert_allclose(env.pose[0], [5.05, 5.0, 0.0], atol=1e-12)
    env.step(np.array([[-1.0, -1.0]]))  # stop, turn right at 1 rad/s
    assert env.pose[0, 2] == pytest.approx(-0.1) and env.pose[0, 0] == pytest.approx(5.05)


def test_collision_with_wall_is_detected_before_penetration():
    env = VecNavEnv(EMPTY, 1, beams=64, autoreset=False)
    env.reset(options={"runs": [Run((9.48, 5.0, 0.0), (1.0, 1.0))]})  # 0.32 m gap to the wall x = 10
    outcomes = []
    for _ in range(10):
        _, reward, terminated, _, info = env.step(np.array([[1.0, 0.0]]))
        outcomes.append(info["outcome"][0])
        if terminated[0]:
            break
    assert outcomes[-1] == "collision" and len(outcomes) == 7  # 0.32 m at 0.5 m/s: during the 7th step
    assert reward[0] == -2000.0
    assert -MAX_SUBSTEP_MOTION <= env.clearance()[0] < 0.0
    assert env.contact_gap[0] == env.clearance()[0] and not env.contact_moving[0]  # a wall does not move on
    before = env.pose.copy()
    env.step(np.array([[1.0, 0.0]]))  # a finished env without autoreset holds still
    np.testing.assert_array_equal(env.pose, before)


def test_goal_reached_and_timeout():
    env = VecNavEnv(EMPTY, 2, beams=64, autoreset=False, time_limit=1.0)
    env.reset(options={"runs": [Run((2.0, 5.0, 0.0), (2.62, 5.0)), Run((2.0, 2.0, 0.0), (8.0, 8.0))]})
    rewards = []
    while np.any(env.outcome == ""):
        _, reward, terminated, truncated, _ = env.step(np.array([[1.0, 0.0], [-1.0, 0.0]]))
        rewards.append(reward.copy())
    assert env.outcome.tolist() == ["reached", "timeout"]
    assert env.steps[0] == 7 and rewards[6][0] == 2500.0  # 0.32 m to within tolerance at 0.5 m/s
    assert env.steps[1] == 10 and truncated[1] and not terminated[1]


def test_autoreset_same_step_returns_next_episode():
    env = VecNavEnv(EMPTY, 2, beams=64, seed=0, time_limit=0.5)
    env.reset()
    for _ in range(4):
        env.step(np.zeros((2, 2)))
    obs, _, _, truncated, info = env.step(np.zeros((2, 2)))
    assert truncated.all() and info["_final_obs"].all() and info["_episode"].all()
    assert info["outcome"].tolist() == ["timeout", "timeout"] and info["episode"]["l"].tolist() == [5, 5]
    assert (env.steps == 0).all() and (env.outcome == "").all()
    assert not np.array_equal(info["final_obs"], obs)  # new start/goal


def test_same_seed_same_trajectory_different_seed_differs():
    def rollout(seed):
        env = VecNavEnv("train-3", 4, beams=180, seed=seed, randomization=training_randomization())
        obs, _ = env.reset()
        rng = np.random.default_rng(0)
        trace = [obs]
        for _ in range(40):
            obs, reward, *_ = env.step(rng.uniform(-1, 1, (4, 2)))
            trace += [obs, reward[:, None]]
        return np.concatenate(trace, axis=None)

    np.testing.assert_array_equal(rollout(5), rollout(5))
    assert not np.array_equal(rollout(5), rollout(6))


def test_dropouts_use_driver_encodings_and_never_reach_the_observation_as_nan():
    rand = Randomization(noise_std=0.01, dropout=0.3, dropout_values=("inf", "zero", "nan"),
                         beams=(360, 720))
    env = VecNavEnv("train-1", 12, beams=1800, seed=1, randomization=rand)
    obs, _ = env.reset()
    scans = env.scans
    assert set(env.beams.tolist()) == {360, 720} and isinstance(scans, list)
    encodings = set()
    for scan in scans:
        encodings |= {"nan"} if np.isnan(scan).any() else set()
        encodings |= {"zero"} if (scan == 0.0).any() else set()
        encodings |= {"inf"} if np.isposinf(scan).any() else set()
    assert encodings == {"inf", "zero", "nan"}
    assert np.isfinite(obs).all()
    assert env.angle_increments.tolist() == [2 * math.pi / b for b in env.beams]
    with pytest.raises(ValueError, match="different beam counts"):
        _ = env.angle_increment


def test_latency_delays_the_sectors():
    env = VecNavEnv(EMPTY, 1, beams=360, randomization=Randomization(latency_steps=3), seed=3, autoreset=False)
    env.reset(options={"runs": [Run((5.0, 5.0, 0.0), (9.0, 5.0))]})
    env._latency[:] = 3
    seen = [env.step(np.array([[1.0, 0.0]]))[0][0, :36] for _ in range(6)]
    truth = env.lidar_ground_truth[0] / 5.0
    np.testing.assert_allclose(seen[-1], env._history[0, 3] / 5.0, rtol=1e-6)
    assert not np.allclose(seen[-1], truth)


def test_odometry_drift_shows_in_the_odometry_twist_and_pose_alike():
    """A wheel encoder that misjudges speed reports the wrong twist and integrates it into the wrong pose: the
    twist /odom carries moves the odometry pose as measured, not as the robot truly moved."""
    env = VecNavEnv(EMPTY, 1, beams=360, randomization=Randomization(odom_drift=0.2), seed=5, autoreset=False)
    env.reset(options={"runs": [Run((5.0, 5.0, 0.0), (9.0, 5.0))]})
    for _ in range(10):  # reach the commanded speed
        env.step_velocities(0.3, 0.0)
    before = env.odom_pose[0, 0]
    env.step_velocities(0.3, 0.0)
    measured = env.odom_twist[0, 0]
    assert measured != pytest.approx(env.twist[0, 0])  # the drift is on
    assert env.odom_pose[0, 0] - before == pytest.approx(measured * env.robot.dt, rel=1e-6)


def test_goal_features_come_from_the_drifting_odometry_not_the_true_pose():
    """The policy sees what the robot would: goal distance and bearing from its odometry, which drifts away from
    the true pose (the reward and the outcomes keep the truth)."""
    env = VecNavEnv(EMPTY, 1, beams=360, randomization=Randomization(odom_drift=0.2), seed=5, autoreset=False)
    env.reset(options={"runs": [Run((2.0, 5.0, 0.0), (9.0, 5.0))]})
    for _ in range(30):
        obs, *_ = env.step_velocities(0.5, 0.3)
    assert env.outcome[0] == ""

    def observation(pose):  # no latency: the policy sees the latest sectors
        d, a = goal_features(pose[:, 0], pose[:, 1], pose[:, 2], env.goal[:, 0], env.goal[:, 1])
        return normalize_observation(env.lidar_ground_truth, d, a, env.spec)

    np.testing.assert_array_equal(obs, observation(env.odom_pose))
    assert np.all(np.abs(obs[0, -2:] - observation(env.pose)[0, -2:]) > 0.005)  # distance and bearing both drifted


def test_beams_closer_than_range_min_read_minus_inf_and_count_as_range_min():
    """REP 117: a return under range_min is -inf ("too close"), never clamped or dropped; the sectors it falls in
    then hold range_min, an obstacle as close as the lidar can see."""
    env = VecNavEnv(EMPTY, 1, beams=360, robot=RobotConfig(radius=0.05), autoreset=False)
    obs, _ = env.reset(options={"runs": [Run((9.9, 5.0, 0.0), (1.0, 5.0))]})  # lidar 0.1 m from the wall x = 10
    bearing = env.angle_min + np.arange(360) * env.angle_increment
    too_close = np.cos(bearing) * env.range_min > 0.1  # the wall nearer than range_min along the beam
    near = np.unique(sector_index(bearing[too_close], env.spec.sectors))
    far = np.setdiff1d(np.arange(env.spec.sectors), near)
    assert too_close.sum() == 67 and near.tolist() == list(range(14, 22))
    for _ in range(2):  # at the reset and after a step standing still
        scan = env.scan(0)
        np.testing.assert_array_equal(np.flatnonzero(np.isneginf(scan)), np.flatnonzero(too_close))
        assert np.all(scan[~too_close] >= env.range_min)
        np.testing.assert_allclose(env.lidar_ground_truth[0, near], env.range_min, rtol=1e-6)
        assert np.all(env.lidar_ground_truth[0, far] > env.range_min + 1e-3)
        np.testing.assert_allclose(obs[0, near], env.range_min / env.spec.max_range, rtol=1e-6)
        obs, *_ = env.step_velocities(0.0, 0.0)
        assert env.outcome[0] == ""


def test_a_collision_keeps_the_gap_and_the_disc_of_its_contact():
    """A disc runs into a standing robot: the gap at the substep of contact is its depth (at most a substep's
    motion), not the end of the step, by which the disc has moved on into the robot; and it was a disc."""
    world = world_from_dict({"name": "lane", "bounds": [0, 0, 10, 10], "time_limit": 60.0, "moving": [
        {"radius": 0.3, "speed": 0.5, "waypoints": [[9.0, 5.0], [1.0, 5.0]], "phase": 0.0}]})
    env = VecNavEnv(world, 1, beams=36, autoreset=False)
    env.reset(options={"runs": [Run((5.0, 5.0, math.pi / 2), (5.0, 9.0))]})
    assert env.contact_gap[0] == np.inf
    while not env.outcome[0]:
        env.step_velocities(0.0, 0.0)
    assert env.outcome[0] == "collision" and env.contact_moving[0]
    per_substep = 0.5 * env.dt / env.substeps
    assert -per_substep - 1e-9 <= env.contact_gap[0] < 0.0
    assert env.clearance()[0] < env.contact_gap[0] - per_substep  # the end of the step: deeper
    env.reset(options={"runs": [Run((5.0, 5.0, math.pi / 2), (5.0, 9.0))]})
    assert env.contact_gap[0] == np.inf and not env.contact_moving[0]


def test_moving_obstacles_stay_out_of_walls_each_other_and_the_robot():
    env = VecNavEnv("train-3", 8, beams=64, seed=4)
    env.reset()
    r = env.obstacle_radii
    speed_limit = env._speed.max() + 1e-9
    for _ in range(100):
        env.step(np.zeros((8, 2)))  # the robots stand still: nothing may run into them
        assert np.all(env.world.static_clearance(env.obstacle_positions) >= r - 1e-9)
        pair = np.linalg.norm(env.obstacle_positions[:, :, None] - env.obstacle_positions[:, None], axis=-1)
        pair[:, np.arange(r.size), np.arange(r.size)] = np.inf
        assert np.all(pair >= r[:, None] + r[None, :] - 1e-9)
        assert np.all(np.linalg.norm(env.obstacle_velocities, axis=-1) <= speed_limit)
    assert np.all(env.outcome != "collision")


def test_fixed_runs_are_used_in_order():
    env = VecNavEnv("test", 3, beams=64, autoreset=False)
    env.reset(options={"runs": [4, 0, 7]})
    runs = env.world.runs
    np.testing.assert_allclose(env.pose, [runs[4].start, runs[0].start, runs[7].start])
    np.testing.assert_allclose(env.goal, [runs[4].goal, runs[0].goal, runs[7].goal])
    with pytest.raises(ValueError, match="no index 99"):
        env.reset(options={"runs": [99, 0, 1]})


def test_gymnasium_registration_and_check_env():
    assert iltd3_nav.sim.ENV_ID in gym.registry
    env = gym.make(iltd3_nav.sim.ENV_ID, world="train-3", beams=360)
    check_env(env.unwrapped, skip_render_check=True)
    _, info = env.reset(seed=1)
    assert info["scan"].shape == (360,) and info["pose"].shape == (3,) and info["outcome"] == ""
    _, _, _, _, info = env.step(env.action_space.sample())
    assert set(info) >= {"scan", "pose", "twist", "goal", "outcome"}


def test_nav_env_accepts_an_explicit_run():
    env = NavEnv("test", beams=90)
    _, info = env.reset(options={"run": 3})
    np.testing.assert_allclose(info["pose"], env.vec.world.runs[3].start)


def test_predicted_loop_positions_match_the_simulation():
    world = world_from_dict({"bounds": [0, 0, 10, 10], "moving": [
        {"radius": 0.2, "speed": 0.4, "waypoints": [[2, 2], [8, 2], [8, 8]], "phase": 0.1},
        {"radius": 0.3, "speed": 0.3, "waypoints": [[2, 8], [5, 8]], "phase": 0.5}]})
    env = VecNavEnv(world, 2, beams=32, seed=0, autoreset=False)
    env.reset(options={"runs": [Run((5.0, 5.0, 0.0), (6.0, 6.0)), Run((1.0, 5.0, 0.0), (1.0, 1.0))]})
    predicted = env.predict_obstacles(np.array([0.0, 1.5, 4.0]))
    np.testing.assert_allclose(predicted[:, 0], env.obstacle_positions)
    for step in range(40):
        env.step(np.tile([-1.0, 0.0], (2, 1)))
        if step == 14:
            np.testing.assert_allclose(env.obstacle_positions, predicted[:, 1], atol=1e-9)
    np.testing.assert_allclose(env.obstacle_positions, predicted[:, 2], atol=1e-9)
