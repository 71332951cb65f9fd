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


# ---------------------------------------------------------------- audit: outcomes, flags, limits, resets

def _drive(env, actions, steps):
    out = []
    for _ in range(steps):
        out.append(env.step(np.asarray(actions, dtype=np.float64)))
    return out


def test_an_episode_ending_on_its_last_step_keeps_its_outcome_and_flags():
    """time_limit 0.7 s is 7 steps (0.7 / 0.1 rounds, it does not truncate to 6): a goal reached or a wall hit on
    the 7th step is that outcome, terminated and not truncated, with its terminal reward; standing still times out
    on exactly that step, truncated only, with the shaped reward."""
    env = VecNavEnv(EMPTY, 3, beams=16, autoreset=False, time_limit=0.7)
    env.reset(options={"runs": [Run((2.0, 5.0, 0.0), (2.62, 5.0)), Run((9.48, 5.0, 0.0), (1.0, 1.0)),
                                Run((5.0, 5.0, 0.0), (5.0, 8.0))]})
    assert env.max_steps == 7
    steps = _drive(env, [[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]], 7)
    for _, _, terminated, truncated, _ in steps[:6]:
        assert not terminated.any() and not truncated.any()
    _, reward, terminated, truncated, info = steps[-1]
    assert env.outcome.tolist() == ["reached", "collision", "timeout"] == info["outcome"].tolist()
    assert terminated.tolist() == [True, True, False] and truncated.tolist() == [False, False, True]
    assert reward[0] == 2500.0 and reward[1] == -2000.0 and -10.0 < reward[2] < 0.0
    assert env.steps.tolist() == [7, 7, 7]


def test_contact_wins_over_a_goal_within_tolerance():
    """Any contact is a collision, even where the robot's centre is already within the goal tolerance."""
    env = VecNavEnv(EMPTY, 1, beams=16, autoreset=False)
    env.reset(options={"runs": [Run((9.85, 5.0, 0.0), (9.9, 5.0))]})  # overlapping the wall x = 10, on the goal
    _, reward, terminated, truncated, info = env.step_velocities(0.0, 0.0)
    assert env.outcome[0] == "collision" == info["outcome"][0] and reward[0] == -2000.0
    assert terminated[0] and not truncated[0]


def test_goal_tolerance_comes_from_the_world_and_is_inclusive():
    world = world_from_dict({"name": "wide", "bounds": [0, 0, 10, 10], "goal_tolerance": 0.5, "time_limit": 0.2})
    env = VecNavEnv(world, 3, beams=16, autoreset=False)
    env.reset(options={"runs": [Run((2.0, 5.0, 0.0), (2.5, 5.0)),  # exactly at the tolerance: reached
                                Run((2.0, 2.0, 0.0), (2.0, 2.45)),  # within 0.5, outside the default 0.3
                                Run((6.0, 5.0, 0.0), (6.0, 5.5 + 1e-6))]})  # just outside
    env.step_velocities(0.0, 0.0)
    assert env.outcome.tolist() == ["reached", "reached", ""]


def test_the_goal_test_uses_the_true_pose_not_the_drifting_odometry():
    env = VecNavEnv(EMPTY, 1, beams=16, seed=3, randomization=Randomization(odom_drift=0.3), autoreset=False)
    env.reset(options={"runs": [Run((2.0, 5.0, 0.0), (5.0, 5.0))]})
    assert env._odom_error[0, 0] > 1.3  # this seed's odometry overestimates v by 30+ %
    while env.outcome[0] == "":
        env.step_velocities(0.5, 0.0)
    assert env.outcome[0] == "reached"
    assert np.hypot(*(env.pose[0, :2] - env.goal[0])) <= env.world.goal_tolerance
    assert env.pose[0, 0] == pytest.approx(5.0 - env.world.goal_tolerance, abs=0.02)
    assert env.path_length[0] == pytest.approx(env.pose[0, 0] - 2.0, abs=1e-9)  # the true path, not odometry's


def test_a_finished_env_without_autoreset_holds_still_with_no_reward_and_no_new_outcome():
    env = VecNavEnv(EMPTY, 2, beams=16, autoreset=False)
    env.reset(options={"runs": [Run((9.7, 5.0, 0.0), (1.0, 1.0)), Run((5.0, 5.0, 0.0), (5.0, 9.0))]})
    rewards = []
    while env.outcome[0] == "":
        _, reward, *_ = env.step(np.array([[1.0, 0.0], [0.0, 0.5]]))
        rewards.append(reward[0])
    assert env.outcome[0] == "collision" and env.twist[0].tolist() == [0.0, 0.0]
    ret, steps, path = env.episode_return[0], env.steps[0], env.path_length[0]
    assert ret == pytest.approx(sum(rewards))
    _, reward, terminated, truncated, info = env.step(np.array([[1.0, 0.0], [0.0, 0.5]]))
    assert reward[0] == 0.0 and not terminated[0] and not truncated[0] and info["outcome"].tolist() == ["", ""]
    assert not info["_episode"].any()
    assert env.episode_return[0] == ret and env.steps[0] == steps and env.path_length[0] == path
    assert env.twist[0].tolist() == [0.0, 0.0] and env.outcome[0] == "collision"


def test_reached_goal_stops_the_robot():
    env = VecNavEnv(EMPTY, 1, beams=16, autoreset=False)
    env.reset(options={"runs": [Run((2.0, 5.0, 0.0), (2.4, 5.0))]})
    while env.outcome[0] == "":
        env.step_velocities(0.5, 0.3)
    assert env.outcome[0] == "reached" and env.twist[0].tolist() == [0.0, 0.0]


def test_episode_statistics_in_info_are_those_of_the_finished_episode():
    """info["episode"] is a snapshot taken before the autoreset: return (sum of the rewards), length, time and
    path length of the episode that ended, per env."""
    env = VecNavEnv(EMPTY, 2, beams=16, seed=0, time_limit=0.5)
    env.reset(options={"runs": [Run((2.0, 2.0, 0.0), (8.0, 8.0)), Run((5.0, 5.0, 1.0), (8.0, 2.0))]})
    total = np.zeros(2)
    for _ in range(5):
        _, reward, _, truncated, info = env.step(np.array([[1.0, 0.2], [-1.0, 0.0]]))
        total += reward
    assert truncated.all() and info["_episode"].all()
    np.testing.assert_allclose(info["episode"]["r"], total, rtol=1e-5)
    assert np.all(info["episode"]["r"] < 0.0)
    np.testing.assert_allclose(info["episode"]["path_length"], [0.25, 0.0], atol=1e-12)
    np.testing.assert_allclose(info["episode"]["t"], [0.5, 0.5])
    assert env.episode_return.tolist() == [0.0, 0.0] and env.path_length.tolist() == [0.0, 0.0]


def test_velocity_commands_are_clipped_to_the_limits_and_their_randomised_scale():
    env = VecNavEnv(EMPTY, 1, beams=16, autoreset=False)
    env.reset(options={"runs": [Run((5.0, 5.0, 0.0), (9.0, 9.0))]})
    env.step_velocities(2.0, 5.0)
    np.testing.assert_allclose(env.twist[0], [0.5, 1.0])
    env.step_velocities(-1.0, -5.0)  # no reversing
    np.testing.assert_allclose(env.twist[0], [0.0, -1.0])
    scaled = VecNavEnv(EMPTY, 2, beams=16, autoreset=False, randomization=Randomization(velocity_scale=0.8))
    scaled.reset(options={"runs": [Run((5.0, 5.0, 0.0), (9.0, 9.0)), Run((2.0, 2.0, 0.0), (9.0, 9.0))]})
    scaled.step(np.array([[1.0, 1.0], [1.0, -1.0]]))
    np.testing.assert_allclose(scaled.twist, [[0.4, 0.8], [0.4, -0.8]])


def test_acceleration_limits_ramp_the_twist_per_substep():
    robot = RobotConfig(accel_v=0.5, accel_w=2.0)
    env = VecNavEnv(EMPTY, 1, beams=16, robot=robot, autoreset=False)
    env.reset(options={"runs": [Run((5.0, 5.0, 0.0), (9.0, 9.0))]})
    env.step_velocities(0.5, 1.0)
    np.testing.assert_allclose(env.twist[0], [0.05, 0.2], atol=1e-12)  # 0.1 s at 0.5 m/s^2 and 2 rad/s^2
    # the pose follows the ramped twist substep by substep (not the command)
    h = env.dt / env.substeps
    pose = np.array([5.0, 5.0, 0.0])
    for k in range(1, env.substeps + 1):
        pose = integrate_pose(pose, 0.5 * h * k, 2.0 * h * k, h)
    np.testing.assert_allclose(env.pose[0], pose, atol=1e-12)
    for _ in range(9):
        env.step_velocities(0.5, 1.0)
    np.testing.assert_allclose(env.twist[0], [0.5, 1.0], atol=1e-12)


def test_odometry_errors_on_v_and_w_are_independent():
    env = VecNavEnv(EMPTY, 1, beams=16, seed=3, randomization=Randomization(odom_drift=0.3), autoreset=False)
    env.reset(options={"runs": [Run((5.0, 5.0, 0.0), (9.0, 9.0))]})
    env.step_velocities(0.2, 0.5)
    ratio = env.odom_twist[0] / env.twist[0]
    assert abs(ratio[0] - ratio[1]) > 0.1


def test_step_reward_is_the_configured_reward_of_the_true_pose_and_the_undelayed_sectors():
    from iltd3_nav.sim.reward import RewardConfig, compute_reward

    cfg = RewardConfig(goal_angle_weight=0.3, goal_distance_weight=0.2, velocity_weight=0.05, obstacle_weight=0.5)
    env = VecNavEnv(EMPTY, 1, beams=90, seed=3, randomization=Randomization(odom_drift=0.3, latency_steps=2),
                    reward=cfg, autoreset=False)
    env.reset(options={"runs": [Run((8.0, 3.0, 0.5), (1.0, 8.0))]})
    env._latency[:] = 2
    for _ in range(6):
        _, reward, *_ = env.step_velocities(0.4, -0.6)
        assert env.outcome[0] == ""
        d, a = goal_features(env.pose[:, 0], env.pose[:, 1], env.pose[:, 2], env.goal[:, 0], env.goal[:, 1])
        expected = compute_reward(env.lidar_ground_truth / env.spec.max_range, d, a, env.twist[:, 0],
                                  env.twist[:, 1], np.array([False]), np.array([False]), cfg)
        np.testing.assert_allclose(reward, expected, rtol=1e-6)
    assert env.lidar_ground_truth.min() < env.spec.max_range / 2  # the obstacle term is in play


def test_reset_envs_clears_only_the_reset_envs_state():
    env = VecNavEnv(EMPTY, 3, beams=36, autoreset=False, randomization=Randomization(latency_steps=2))
    env.reset(options={"runs": [Run((2.0, 5.0, 0.0), (8.0, 5.0)), Run((9.7, 5.0, 0.0), (1.0, 1.0)),
                                Run((5.0, 2.0, 1.5), (5.0, 8.0))]})
    for _ in range(4):
        env.step(np.array([[1.0, 0.3], [1.0, 0.0], [0.5, -0.2]]))
    assert env.outcome.tolist() == ["", "collision", ""]
    keep = {name: np.array(getattr(env, name)[1]) for name in
            ("pose", "twist", "steps", "outcome", "episode_return", "path_length", "contact_gap", "_history")}
    scan1 = env.scan(1).copy()
    obs = env.reset_envs([0, 2], [Run((3.0, 3.0, 0.0), (8.0, 8.0)), Run((7.0, 7.0, 2.0), (1.0, 1.0))])
    for name, value in keep.items():
        np.testing.assert_array_equal(getattr(env, name)[1], value, err_msg=name)
    np.testing.assert_array_equal(env.scan(1), scan1)
    for i in (0, 2):
        assert env.steps[i] == 0 and env.outcome[i] == "" and env.twist[i].tolist() == [0.0, 0.0]
        assert env.episode_return[i] == 0.0 and env.path_length[i] == 0.0
    # each reset env's stored raw scan is its own, and its observation is that scan's perception
    sectors = abstract_scan(env.scans, env.angle_min, env.angle_increment, env.range_min, env.range_max,
                            max_range=env.spec.max_range)
    np.testing.assert_array_equal(sectors, env.lidar_ground_truth)
    np.testing.assert_allclose(obs[:, :36], sectors[[0, 2]] / env.spec.max_range, rtol=1e-6)
    assert not np.allclose(env.scan(0), env.scan(2))


def test_reset_envs_with_mixed_beam_counts_stores_each_envs_scan():
    env = VecNavEnv(EMPTY, 3, beams=36, seed=2, autoreset=False, randomization=Randomization(beams=(36, 72)))
    runs = [Run((2.0, 5.0, 0.0), (8.0, 5.0)), Run((8.5, 5.0, 0.0), (1.0, 1.0)), Run((5.0, 1.0, 1.5), (5.0, 8.0))]
    env.reset(options={"runs": runs})
    env.reset_envs([2, 0], [runs[2], runs[0]])
    assert len(set(env.beams.tolist())) == 2
    for i in range(3):
        scan = env.scan(i)
        assert len(scan) == env.beams[i]
        sectors = abstract_scan(scan[None], env.angle_min, env.angle_increments[i], env.range_min, env.range_max,
                                max_range=env.spec.max_range)
        np.testing.assert_array_equal(sectors[0], env.lidar_ground_truth[i])


def test_a_new_episode_checks_contact_from_its_first_substep():
    """The clearance bound carried over from the last episode (far from anything) must not let a new episode that
    starts in contact go unnoticed."""
    env = VecNavEnv(EMPTY, 1, beams=16, autoreset=False)
    env.reset(options={"runs": [Run((5.0, 5.0, 0.0), (9.0, 9.0))]})
    env.step_velocities(0.0, 0.0)
    env.reset_envs([0], [Run((9.85, 5.0, 0.0), (1.0, 1.0))])
    env.step_velocities(0.0, 0.0)
    assert env.outcome[0] == "collision"


def test_fixed_runs_cycle_in_order_and_a_seeded_reset_restarts_them():
    env = VecNavEnv("test", 2, beams=8, autoreset=False)
    runs = env.world.runs
    env.reset(seed=0)
    np.testing.assert_allclose(env.pose, [runs[0].start, runs[1].start])
    env.reset()
    np.testing.assert_allclose(env.pose, [runs[2].start, runs[3].start])
    env.reset_envs([1])
    np.testing.assert_allclose(env.pose[1], runs[4].start)
    env.reset(seed=0)
    np.testing.assert_allclose(env.pose, [runs[0].start, runs[1].start])


LOOP_WORLD = world_from_dict({"name": "loop", "bounds": [0, 0, 10, 10], "moving": [
    {"radius": 0.3, "speed": 0.5, "waypoints": [[2, 2], [6, 2], [6, 6], [2, 6]], "phase": 0.25}],
    "runs": [{"start": [8.5, 8.5, 0.0], "goal": [9.0, 1.0], "t0": 2.0}]})


def test_loop_discs_start_at_phase_plus_t0():
    env = VecNavEnv(LOOP_WORLD, 1, beams=16, autoreset=False)
    env.reset(options={"runs": [Run((8.5, 8.5, 0.0), (9.0, 1.0))]})  # t0 = 0: a quarter of the 16 m loop
    np.testing.assert_allclose(env.obstacle_positions[0, 0], [6.0, 2.0], atol=1e-12)
    env.reset(options={"runs": [0]})  # the world's run, t0 = 2 s at 0.5 m/s: 1 m further
    np.testing.assert_allclose(env.obstacle_positions[0, 0], [6.0, 3.0], atol=1e-12)
    env.step_velocities(0.0, 0.0)
    np.testing.assert_allclose(env.obstacle_velocities[0, 0], [0.0, 0.5], atol=1e-9)
    np.testing.assert_allclose(env.obstacle_positions[0, 0], [6.0, 3.05], atol=1e-9)


def test_obstacle_speed_scale_is_drawn_per_env():
    env = VecNavEnv(LOOP_WORLD, 4, beams=16, seed=1, autoreset=False,
                    randomization=Randomization(obstacle_speed_scale=(0.5, 1.5)))
    env.reset(options={"runs": [Run((8.5, 8.5, 0.0), (9.0, 1.0))] * 4})
    env.step_velocities(0.0, 0.0)
    speed = np.linalg.norm(env.obstacle_velocities[:, 0], axis=-1)
    assert np.all((speed >= 0.25 - 1e-9) & (speed <= 0.75 + 1e-9))
    assert np.ptp(speed) > 0.05


def test_blocked_loop_discs_turn_back_and_a_reset_restores_them_as_new():
    """Two discs on one lane meet head on, wait and turn back; after reset_envs they start again exactly as in a
    fresh env (direction, positions, velocities)."""
    world = world_from_dict({"name": "lane", "bounds": [0, 0, 10, 10], "moving": [
        {"radius": 0.3, "speed": 0.5, "waypoints": [[2, 5], [8, 5]], "phase": 0.0},
        {"radius": 0.3, "speed": 0.5, "waypoints": [[2, 5], [8, 5]], "phase": 0.5}]})
    run = Run((5.0, 8.0, 0.0), (9.0, 9.0))
    env = VecNavEnv(world, 1, beams=16, autoreset=False)
    env.reset(options={"runs": [run]})
    turned = False
    for _ in range(80):
        env.step_velocities(0.0, 0.0)
        gap = np.linalg.norm(env.obstacle_positions[0, 0] - env.obstacle_positions[0, 1])
        assert gap >= 0.6 - 1e-9
        turned |= env.obstacle_velocities[0, 0, 0] < -0.1  # disc 0 started towards +x
    assert turned and env.obstacle_positions[0, 0, 0] < 4.0
    env.reset_envs([0], [run])
    fresh = VecNavEnv(world, 1, beams=16, autoreset=False)
    fresh.reset(options={"runs": [run]})
    np.testing.assert_array_equal(env.obstacle_velocities, fresh.obstacle_velocities)
    for _ in range(3):
        env.step_velocities(0.0, 0.0)
        fresh.step_velocities(0.0, 0.0)
        np.testing.assert_allclose(env.obstacle_positions, fresh.obstacle_positions, atol=1e-12)


def test_a_loop_through_a_wall_makes_its_disc_wait_and_turn_back():
    world = world_from_dict({"name": "blocked", "bounds": [0, 0, 10, 10], "walls": [[5, 3, 5, 7]], "moving": [
        {"radius": 0.3, "speed": 0.5, "waypoints": [[3, 5], [7, 5]], "phase": 0.0}]})
    env = VecNavEnv(world, 1, beams=16, autoreset=False)
    env.reset(options={"runs": [Run((8.0, 8.0, 0.0), (9.0, 9.0))]})
    for _ in range(60):
        env.step_velocities(0.0, 0.0)
        assert world.static_clearance(env.obstacle_positions[0, 0]) >= 0.3 - 1e-9
    assert env.obstacle_positions[0, 0, 0] < 5.0


def test_a_disc_placed_in_contact_moves_out_of_it_and_never_deeper():
    # loop 0 grazes the circle where its phase puts it (x = 5); loops 1 and 2 start on the same point
    world = world_from_dict({"name": "graze", "bounds": [0, 0, 10, 10], "circles": [[5.0, 5.3, 0.3]], "moving": [
        {"radius": 0.25, "speed": 0.4, "waypoints": [[2, 5], [8, 5]], "phase": 0.25},
        {"radius": 0.25, "speed": 0.3, "waypoints": [[1, 2], [4, 2]], "phase": 0.25},
        {"radius": 0.25, "speed": 0.3, "waypoints": [[2.5, 0.5], [2.5, 3.5]], "phase": 0.25}]})
    env = VecNavEnv(world, 1, beams=16, autoreset=False)
    env.reset(options={"runs": [Run((8.0, 8.0, 0.0), (9.0, 9.0))]})
    clearance = world.static_clearance(env.obstacle_positions[0, 0])
    separation = np.linalg.norm(env.obstacle_positions[0, 1] - env.obstacle_positions[0, 2])
    assert clearance < 0.25 and separation < 0.5
    for _ in range(40):
        env.step_velocities(0.0, 0.0)
        now = world.static_clearance(env.obstacle_positions[0, 0])
        apart = np.linalg.norm(env.obstacle_positions[0, 1] - env.obstacle_positions[0, 2])
        assert now >= min(clearance, 0.25) - 1e-9 and apart >= min(separation, 0.5) - 1e-9
        clearance, separation = now, apart
    assert clearance >= 0.25 and separation >= 0.5


def test_random_walkers_start_away_from_the_robot_and_predictions_extrapolate_their_velocity():
    world = world_from_dict({"name": "pen", "bounds": [0, 0, 10, 10], "moving": [
        {"radius": 0.3, "speed": 0.5, "area": [1.0, 1.0, 9.0, 9.0]}]})
    env = VecNavEnv(world, 8, beams=16, seed=0, autoreset=False)
    for _ in range(4):
        env.reset(options={"runs": [Run((5.0, 5.0, 0.0), (9.0, 9.0))] * 8})
        assert np.all(np.hypot(*(env.obstacle_positions[:, 0] - [5.0, 5.0]).T) > 0.3 + 1.0)
    for _ in range(3):
        env.step_velocities(0.0, 0.0)
    predicted = env.predict_obstacles(np.array([0.0, 0.7]))
    np.testing.assert_allclose(predicted[:, 0, 0], env.obstacle_positions[:, 0])
    expected = env.obstacle_positions[:, 0] + 0.7 * env.obstacle_velocities[:, 0]
    np.testing.assert_allclose(predicted[:, 1, 0], expected)
    assert np.count_nonzero(np.linalg.norm(env.obstacle_velocities[:, 0], axis=-1)) >= 4


def _inside_inset(p, area, r):
    return (p[..., 0] >= area[0] + r - 1e-9) & (p[..., 0] <= area[2] - r + 1e-9) & (
        p[..., 1] >= area[1] + r - 1e-9) & (p[..., 1] <= area[3] - r + 1e-9)


PEN = world_from_dict({"name": "pen", "bounds": [0, 0, 10, 10], "moving": [
    {"radius": 0.3, "speed": 0.5, "area": [3.0, 3.0, 5.0, 4.0]}]})


def test_random_walkers_start_and_stay_inside_their_area_inset_by_their_radius_and_move():
    env = VecNavEnv(PEN, 8, beams=16, seed=0, autoreset=False)
    env.reset(options={"runs": [Run((8.0, 8.0, 0.0), (9.0, 9.0))] * 8})
    start = env.obstacle_positions[:, 0].copy()
    assert np.all(_inside_inset(start, PEN.moving[0].area, 0.3))
    for _ in range(40):
        env.step_velocities(0.0, 0.0)
        assert np.all(_inside_inset(env.obstacle_positions[:, 0], PEN.moving[0].area, 0.3))
    assert np.all(np.linalg.norm(env.obstacle_positions[:, 0] - start, axis=-1) > 0.0)


def test_no_walker_of_the_fixed_test_runs_stands_still():
    env = VecNavEnv("test", 50, beams=8, seed=0, autoreset=False)
    env.reset(seed=0)
    start = env.obstacle_positions[:, env._is_walker].copy()
    for _ in range(50):
        env.step_velocities(0.0, 0.0)
    assert np.all(np.linalg.norm(env.obstacle_positions[:, env._is_walker] - start, axis=-1) > 0.0)


def test_sampled_starts_keep_clear_of_the_discs():
    env = VecNavEnv("train-3", 16, beams=8, seed=0)
    env.reset()
    gap = np.hypot(*(env.obstacle_positions - env.pose[:, None, :2]).transpose(2, 0, 1)) - env.obstacle_radii
    assert np.all(gap.min(axis=1) > env.radius + 0.5)


def test_substeps_bound_the_combined_motion_under_randomisation():
    world = world_from_dict({"name": "fast", "bounds": [0, 0, 10, 10], "moving": [
        {"radius": 0.3, "speed": 1.0, "waypoints": [[2, 2], [8, 2]]}]})
    rand = Randomization(velocity_scale=(0.8, 1.2), obstacle_speed_scale=(0.5, 2.0))
    env = VecNavEnv(world, 1, beams=16, randomization=rand)
    assert (0.5 * 1.2 + 1.0 * 2.0) * env.dt / env.substeps <= MAX_SUBSTEP_MOTION
    assert VecNavEnv("test", 1, beams=8).substeps == 5


def test_radius_randomisation_is_drawn_per_env_and_used_for_contact():
    env = VecNavEnv(EMPTY, 6, beams=16, seed=0, autoreset=False, randomization=Randomization(radius=(0.18, 0.24)))
    env.reset(options={"runs": [Run((9.77, 5.0, 0.0), (1.0, 1.0))] * 6})  # centre 0.23 m from the wall
    assert np.all((env.radius >= 0.18) & (env.radius <= 0.24)) and np.ptp(env.radius) > 0.01
    env.step_velocities(0.0, 0.0)
    np.testing.assert_array_equal(env.outcome == "collision", env.radius > 0.23 + 1e-9)


def test_training_randomization_matches_the_documented_preset():
    r = training_randomization()
    assert r.noise_std == (0.0, 0.02) and r.dropout == (0.0, 0.05) and set(r.dropout_values) == {"inf", "zero", "nan"}
    assert r.beams == (360, 720, 1080, 1440, 1800) and r.radius == (0.18, 0.24) and r.velocity_scale == (0.8, 1.0)
    assert r.latency_steps == 1 and r.obstacle_speed_scale == (0.7, 1.3) and r.odom_drift == 0.01
    with pytest.raises(ValueError):
        Randomization(latency_steps=-1)
    with pytest.raises(ValueError):
        Randomization(beams=(4,))
    with pytest.raises(ValueError):
        Randomization(dropout_values=("bogus",))


def test_latency_is_drawn_per_env_over_zero_to_latency_steps_and_stays_fixed():
    env = VecNavEnv(EMPTY, 12, beams=36, seed=0, autoreset=False, randomization=Randomization(latency_steps=2))
    runs = [Run((1.0 + 0.6 * i, 1.0 + 0.3 * i, 0.3 * i), (9.5, 9.5)) for i in range(12)]
    env.reset(options={"runs": runs})
    truth = []
    lags = set()
    for k in range(8):
        obs, *_ = env.step_velocities(0.5, 0.4)
        truth.append(env.lidar_ground_truth.copy())
        if k < 2:
            continue
        step_lags = []
        for i in range(12):
            match = [lag for lag in range(3) if np.allclose(obs[i, :36] * 5.0, truth[-1 - lag][i], rtol=1e-5)]
            assert len(match) == 1, (k, i, match)
            step_lags.append(match[0])
        lags.add(tuple(step_lags))
    assert len(lags) == 1 and set(next(iter(lags))) == {0, 1, 2}


def test_noise_and_dropouts_are_per_env_and_absent_when_disabled():
    from iltd3_nav.sim.geometry import cast_rays

    def exact(env):
        circles = env._circles(np.arange(env.num_envs))
        d, _ = cast_rays(env.pose[:, :2], env.pose[:, 2], env.beams, env.world.segments, circles, env.range_max)
        return d.reshape(env.num_envs, -1)

    runs = [Run((3.0, 4.0, 0.3), (9.0, 9.0)), Run((6.0, 6.0, -1.0), (1.0, 1.0)), Run((5.0, 2.0, 2.0), (1.0, 9.0))]
    plain = VecNavEnv(EMPTY, 3, beams=720, seed=0, autoreset=False)
    plain.reset(options={"runs": runs})
    np.testing.assert_array_equal(plain.scans, exact(plain).astype(np.float32))

    drop_only = VecNavEnv(EMPTY, 3, beams=720, seed=0, autoreset=False,
                          randomization=Randomization(dropout=0.2, dropout_values=("zero",)))
    drop_only.reset(options={"runs": runs})
    kept = drop_only.scans != 0.0
    np.testing.assert_array_equal(drop_only.scans[kept], exact(drop_only).astype(np.float32)[kept])

    env = VecNavEnv(EMPTY, 3, beams=1800, seed=4, autoreset=False,
                    randomization=Randomization(noise_std=(0.0, 0.06), dropout=(0.0, 0.4), dropout_values=("zero",)))
    env.reset(options={"runs": runs})
    noise, dropout = env._noise.copy(), env._dropout.copy()
    assert np.ptp(noise) > 0.02 and np.ptp(dropout) > 0.1
    scans, truth = env.scans, exact(env)
    for i in range(3):
        dropped = scans[i] == 0.0
        assert abs(dropped.mean() - dropout[i]) < 0.05
        residual = scans[i][~dropped] - truth[i][~dropped]
        assert residual.std() == pytest.approx(noise[i], rel=0.15)


def test_noisy_ranges_keep_the_range_encodings():
    """With noise: beams truly beyond range_max read +inf, no finite reading exceeds range_max or is negative,
    and -inf marks the beams truly closer than range_min."""
    from iltd3_nav.sim.geometry import cast_rays

    robot = RobotConfig(radius=0.05, range_max=2.0)
    env = VecNavEnv(EMPTY, 2, beams=720, seed=0, autoreset=False, robot=robot,
                    randomization=Randomization(noise_std=0.15))
    env.reset(options={"runs": [Run((2.0, 5.0, 0.0), (9.0, 9.0)), Run((0.1, 5.0, 0.0), (9.0, 9.0))]})
    truth, _ = cast_rays(env.pose[:, :2], env.pose[:, 2], env.beams, env.world.segments, np.zeros((2, 0, 3)), 100.0)
    truth = truth.reshape(2, -1)
    scans = env.scans
    assert np.all(np.isposinf(scans[truth > 2.0]))
    finite = np.isfinite(scans)
    assert np.all(scans[finite] <= 2.0) and np.all(scans[finite] >= 0.0)
    np.testing.assert_array_equal(np.isneginf(scans), truth < env.range_min)
    assert np.isneginf(scans).any() and (finite & (truth > 1.7)).any() and (scans[finite] < 0.05).any()


def test_reset_envs_leaves_a_running_envs_twist_and_sector_history_alone():
    env = VecNavEnv(EMPTY, 2, beams=36, autoreset=False, randomization=Randomization(latency_steps=2))
    env.reset(options={"runs": [Run((2.0, 5.0, 0.0), (8.0, 5.0)), Run((5.0, 2.0, 1.5), (5.0, 8.0))]})
    for _ in range(3):
        env.step(np.array([[1.0, 0.3], [0.5, -0.2]]))
    twist, history = env.twist[1].copy(), env._history[1].copy()
    env.reset_envs([0])
    np.testing.assert_array_equal(env.twist[1], twist)
    np.testing.assert_array_equal(env._history[1], history)
