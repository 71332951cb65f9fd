"""Agents: replay windows respect episodes, the TD3 target on a hand-made batch, IL-TD3 selection, smoke runs."""

import copy
import math

import numpy as np
import pytest
import torch
from torch import nn

from iltd3_nav.agents.bc import Demonstrations, actor_driver, collect_demonstrations, imitation_loss, train_bc
from iltd3_nav.agents.config import AgentConfig, network_configs
from iltd3_nav.agents.replay import Batch, HistoryWindow, ReplayBuffer, episode_windows
from iltd3_nav.agents.td3 import ActorCritic, with_exploration_noise
from iltd3_nav.models import Actor, NetworkConfig

SMALL = {"hidden": (32, 32), "lstm_hidden": 8, "history": 3, "learning_starts": 0}


def fill(buffer: ReplayBuffer, steps: int, episode_length: int) -> None:
    """obs[e, t] = [serial, env, step in episode, ...]: windows can then be checked by value."""
    for serial in range(steps):
        step = serial % episode_length
        obs = np.zeros((buffer.num_envs, 38), np.float32)
        obs[:, 0], obs[:, 1], obs[:, 2] = serial, np.arange(buffer.num_envs), step
        next_obs = obs.copy()
        next_obs[:, 0] += 0.5  # marks "the next state of serial"
        done = np.full(buffer.num_envs, step == episode_length - 1)
        buffer.add(obs, np.zeros((buffer.num_envs, 2)), np.ones(buffer.num_envs), next_obs, done,
                   np.full(buffer.num_envs, step))


def test_windows_stop_at_episode_starts_and_overwritten_slots():
    buffer = ReplayBuffer(num_envs=2, capacity=20, obs_dim=38, act_dim=2, history=4, seed=0)
    fill(buffer, steps=13, episode_length=5)  # 10 slots per env; serials 3..12 kept
    assert len(buffer) == 20
    env, pos = np.array([0, 1, 0, 1]), np.array([12 % 10, 7 % 10, 11 % 10, 3 % 10])
    seq, valid, next_seq = buffer.windows(env, pos)
    assert seq.shape == (4, 4, 38) and valid.shape == (4, 4)
    # serial 12 is step 2 of its episode (started at 10): 3 valid steps, serials 10..12.
    assert valid[0].tolist() == [False, True, True, True] and seq[0, 1:, 0].tolist() == [10, 11, 12]
    # serial 7 is step 2 (episode started at 5).
    assert valid[1].tolist() == [False, True, True, True] and seq[1, 1:, 0].tolist() == [5, 6, 7]
    # serial 11 is step 1.
    assert valid[2].tolist() == [False, False, True, True]
    # serial 3 is step 3 of the episode from 0, but serials 0..2 were overwritten: only itself is valid.
    assert valid[3].tolist() == [False, False, False, True] and seq[3, -1, 0] == 3
    assert (seq[:, :, 1] == env[:, None]).all(), "windows never mix envs"
    assert np.allclose(next_seq[:, -1, 0], seq[:, -1, 0] + 0.5) and np.allclose(next_seq[:, :-1], seq[:, 1:])
    batch = buffer.sample(16)
    assert batch.seq.shape == (16, 4, 38) and batch.next_valid[:, -1].all()
    assert (batch.valid[:, -1]).all() and batch.action.shape == (16, 2) and batch.reward.shape == (16,)
    # what each sampled row holds is its own transition's: terminated at an episode's last step, the next window
    # its window moved on by one (validity too), the next state the one stored with it
    torch.testing.assert_close(batch.terminated, (batch.seq[:, -1, 2] == 4).float())
    assert torch.equal(batch.next_valid[:, :-1], batch.valid[:, 1:])
    torch.testing.assert_close(batch.next_seq[:, -1, 0], batch.seq[:, -1, 0] + 0.5)
    young = ReplayBuffer(num_envs=2, capacity=20, obs_dim=38, act_dim=2, history=4, seed=0)
    fill(young, steps=3, episode_length=5)  # 3 of its 10 slots per env written
    assert (young.sample(64).reward == 1.0).all(), "only written slots are sampled (fill stores reward 1)"


def test_history_window_matches_what_the_buffer_rebuilds():
    window = HistoryWindow(num_envs=1, history=3, obs_dim=38)
    buffer = ReplayBuffer(1, 50, 38, 2, history=3)
    rng = np.random.default_rng(0)
    step = 0
    for t in range(12):
        obs = rng.standard_normal((1, 38)).astype(np.float32)
        window.push(obs, new_episode=np.array([step == 0]))
        buffer.add(obs, np.zeros((1, 2)), np.zeros(1), obs, np.array([step == 4]), np.array([step]))
        seq, valid, _ = buffer.windows(np.array([0]), np.array([t]))
        np.testing.assert_array_equal(window.valid, valid)
        np.testing.assert_array_equal(window.seq[window.valid], seq[valid])
        step = 0 if step == 4 else step + 1


class Constant(nn.Module):
    """Stand-in critic returning a fixed Q per call and recording the states and actions it scored."""

    def __init__(self, value: float) -> None:
        super().__init__()
        self.value, self.seen, self.states = value, [], []

    def forward(self, seq, valid, action):
        self.seen.append(action.clone())
        self.states.append(seq.clone())
        return torch.full((len(action),), self.value)


class Steady(nn.Module):
    """Stand-in actor proposing ``value`` everywhere and recording the states it was asked about."""

    def __init__(self, value: float) -> None:
        super().__init__()
        self.value, self.states = value, []

    def forward(self, seq, valid):
        self.states.append(seq.clone())
        return torch.full((len(seq), 2), self.value)


def hand_batch() -> Batch:
    """s (zeros) and s' (ones) told apart, so a target built from the wrong one shows."""
    seq, next_seq = torch.zeros(3, 1, 38), torch.ones(3, 1, 38)
    valid = torch.ones(3, 1, dtype=torch.bool)
    return Batch(seq, valid, torch.zeros(3, 2), torch.tensor([100.0, -200.0, 0.0]), next_seq, valid,
                 torch.tensor([0.0, 1.0, 0.0]))


def test_td3_target_on_a_hand_made_batch():
    torch.manual_seed(0)  # the noise checks below fail for about 1 in 30 draws of the 6 smoothing samples
    agent = ActorCritic(AgentConfig(algorithm="td3", policy_noise=10.0, noise_clip=0.5, reward_scale=0.01,
                                    **SMALL))
    agent.critic_targets = nn.ModuleList([Constant(4.0), Constant(2.5)])
    agent.actor_target = Steady(0.9)
    batch = hand_batch()
    y = agent.td_target(batch)
    # y = 0.01 r + 0.99 (1 - terminated) min(4.0, 2.5)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.99 * 2.5, -2.0, 0.99 * 2.5]))
    for states in (agent.actor_target.states, agent.critic_targets[0].states, agent.critic_targets[1].states):
        torch.testing.assert_close(states[0], batch.next_seq)  # the target is built at s', not s
    smoothed = agent.critic_targets[0].seen[0]  # 0.9 + noise clipped to +-0.5, then the action clamped to [-1, 1]
    assert smoothed.max() <= 1.0 + 1e-6 and smoothed.min() >= 0.4 - 1e-6, "noise clipped, action clamped"
    assert (smoothed < 0.9).any() and (smoothed == 1.0).any(), "the noise is there, and the clamp acted on it"


def test_ddpg_target_uses_one_critic_and_no_smoothing():
    agent = ActorCritic(AgentConfig(algorithm="ddpg", reward_scale=1.0, **SMALL))
    assert len(agent.critics) == 1
    agent.critic_targets = nn.ModuleList([Constant(3.0)])
    y = agent.td_target(hand_batch())
    torch.testing.assert_close(y, torch.tensor([100.0 + 0.99 * 3.0, -200.0, 0.99 * 3.0]))
    torch.testing.assert_close(agent.critic_targets[0].seen[0], agent.actor_target(hand_batch().next_seq,
                                                                                   hand_batch().next_valid))


class Preference(nn.Module):
    """Q = -|a - target|^2: prefers actions near ``target``."""

    def __init__(self, target) -> None:
        super().__init__()
        self.target = torch.tensor(target)

    def forward(self, seq, valid, action):
        return -((action - self.target) ** 2).sum(-1)


def test_il_td3_executes_the_higher_q_proposal():
    torch.manual_seed(0)
    il = Actor(NetworkConfig(hidden=(32, 32)))
    agent = ActorCritic(AgentConfig(algorithm="il-td3", **SMALL), il_actor=il)
    seq, valid = torch.randn(64, 3, 38), torch.ones(64, 3, dtype=torch.bool)
    il_action = il(seq[:, -1:], valid[:, -1:]).detach()
    rl_action = agent.actor(seq, valid).detach()
    agent.critics[0] = Preference([0.0, 0.0])
    action, use_il = agent.propose(seq, valid)
    expect_il = (il_action ** 2).sum(-1) <= (rl_action ** 2).sum(-1)
    assert torch.equal(use_il, expect_il)
    assert 0 < int(use_il.sum()) < 64, "random networks: each proposer should win somewhere"
    torch.testing.assert_close(action, torch.where(expect_il[:, None], il_action, rl_action))


@pytest.mark.parametrize("algorithm", ["ddpg", "td3", "td3-lstm", "il-td3"])
def test_smoke_updates_keep_losses_finite_and_delay_the_actor(algorithm):
    torch.manual_seed(0)
    config = AgentConfig(algorithm=algorithm, batch_size=16, **SMALL)
    il = Actor(NetworkConfig(hidden=(32, 32))) if algorithm == "il-td3" else None
    agent = ActorCritic(config, il_actor=il)
    buffer = ReplayBuffer(2, 400, 38, 2, history=config.window, seed=0)
    rng = np.random.default_rng(0)
    window = HistoryWindow(2, config.window, 38)
    obs, step = rng.uniform(-1, 1, (2, 38)).astype(np.float32), np.zeros(2, np.int64)
    window.push(obs, np.ones(2, bool))
    stats = []
    for _ in range(300):
        action, *_ = agent.explore(*window.tensors(), rng)
        assert action.shape == (2, 2) and np.abs(action).max() <= 1
        next_obs = np.clip(obs + 0.1 * rng.standard_normal(obs.shape), -1, 1).astype(np.float32)
        done = rng.random(2) < 0.05
        buffer.add(obs, action, rng.normal(size=2), next_obs, done, step)
        step = np.where(done, 0, step + 1)
        obs = np.where(done[:, None], rng.uniform(-1, 1, obs.shape), next_obs).astype(np.float32)
        window.push(obs, done)
        stats.append(agent.update(buffer.sample(config.batch_size)))
    assert all(np.isfinite(s["critic_loss"]) and np.isfinite(s["q"]) for s in stats)
    actor_steps = sum(np.isfinite(s["actor_loss"]) for s in stats)
    assert actor_steps == (300 if algorithm == "ddpg" else 150)


def parameters(module: nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def test_td3_trains_both_critics_and_moves_the_targets_softly_every_policy_delay_steps():
    """Update 1: both critics learn, no target moves; update 2: the actor learns and every target becomes
    (1 - tau) target + tau online (Polyak), the actor's and both critics' alike."""
    torch.manual_seed(0)
    config = AgentConfig(algorithm="td3", batch_size=8, policy_delay=2, tau=0.25, **SMALL)
    agent = ActorCritic(config)
    buffer = ReplayBuffer(1, 50, 38, 2, history=config.window, seed=0)
    rng = np.random.default_rng(0)
    for step in range(40):
        obs = rng.uniform(-1, 1, (1, 38)).astype(np.float32)
        buffer.add(obs, rng.uniform(-1, 1, (1, 2)), rng.normal(size=1), obs, np.array([False]), np.array([step]))
    batch = buffer.sample(8)
    critics, targets = [parameters(q) for q in agent.critics], parameters(agent.critic_targets)
    actor, actor_target = parameters(agent.actor), parameters(agent.actor_target)
    agent.update(batch)
    for q, before in zip(agent.critics, critics, strict=True):
        assert any(not torch.equal(a, b) for a, b in zip(parameters(q), before, strict=True)), "each critic learns"
    assert all(torch.equal(a, b) for a, b in zip(parameters(agent.critic_targets), targets, strict=True))
    assert all(torch.equal(a, b) for a, b in zip(parameters(agent.actor), actor, strict=True)), "delayed"
    agent.update(batch)
    online_after = [p for q in agent.critics for p in parameters(q)]  # the critics' second step came first
    for new, old, source in zip(parameters(agent.critic_targets), targets, online_after, strict=True):
        torch.testing.assert_close(new, 0.75 * old + 0.25 * source)
    for new, old, source in zip(parameters(agent.actor_target), actor_target, parameters(agent.actor), strict=True):
        torch.testing.assert_close(new, 0.75 * old + 0.25 * source)
    assert any(not torch.equal(a, b) for a, b in zip(parameters(agent.actor), actor, strict=True)), "actor step"


def test_behaviour_cloning_fits_a_known_policy():
    rng = np.random.default_rng(0)
    states = rng.uniform(-1, 1, (2000, 38)).astype(np.float32)
    actions = np.tanh(states[:, :2] * 1.5 - states[:, 36:38]).astype(np.float32)
    actor, losses = train_bc(states, actions, AgentConfig(algorithm="il", bc_epochs=15, hidden=(64, 64)),
                             progress=False)
    assert losses[-1] < 0.1 * losses[0] and losses[-1] < 0.01
    held_out = rng.uniform(-1, 1, (500, 38)).astype(np.float32)
    predicted = actor(torch.as_tensor(held_out)[:, None], torch.ones(500, 1, dtype=torch.bool)).detach().numpy()
    truth = np.tanh(held_out[:, :2] * 1.5 - held_out[:, 36:38])
    assert np.abs(predicted - truth).mean() < 0.1


@pytest.mark.parametrize("mode_width", [0.0, 0.2])
def test_a_mode_seeking_clone_commits_to_a_side_where_mse_averages_left_and_right(mode_width):
    """A teacher that turns hard left or hard right, unobservably, in the same states: MSE learns "straight on"
    (the stall in front of an obstacle), the mode-seeking loss commits to a turn."""
    rng = np.random.default_rng(0)
    states = rng.uniform(-1, 1, (4000, 38)).astype(np.float32)
    actions = np.stack([np.zeros(4000), rng.choice([-1.0, 1.0], 4000)], axis=1).astype(np.float32)
    actor, _ = train_bc(states, actions, AgentConfig(algorithm="il", bc_epochs=15, hidden=(64, 64),
                                                     bc_mode_width=mode_width), progress=False)
    held_out = torch.as_tensor(rng.uniform(-1, 1, (500, 38)).astype(np.float32))[:, None]
    turn = actor(held_out, torch.ones(500, 1, dtype=torch.bool)).detach().numpy()[:, 1]
    if mode_width == 0:
        assert np.median(np.abs(turn)) < 0.3
    else:
        assert np.median(np.abs(turn)) > 0.8


def demonstrations(steps: int = 12, envs: int = 2, seed: int = 0) -> Demonstrations:
    """Random demonstrations whose episodes last 5 steps in env 0, 4 in env 1, ..."""
    rng = np.random.default_rng(seed)
    episode_length = 5 - np.arange(envs)
    episode_step = np.arange(steps)[:, None] % episode_length
    obs = rng.uniform(-1, 1, (steps, envs, 38)).astype(np.float32)
    action = rng.uniform(-1, 1, (steps, envs, 2)).astype(np.float32)
    return Demonstrations(obs=obs, action=action, executed=np.clip(action + 0.1, -1, 1), reward=rng.normal(
        size=(steps, envs)), next_obs=obs + 0.5, terminated=episode_step == episode_length - 1,
        episode_step=episode_step, outcomes=[])


def test_demonstration_windows_are_what_the_actor_sees_while_acting():
    demos = demonstrations()
    seq, valid = demos.windows(3)
    window = HistoryWindow(num_envs=2, history=3, obs_dim=38)
    for t in range(len(demos.obs)):
        window.push(demos.obs[t], demos.episode_step[t] == 0)
        rows = slice(2 * t, 2 * t + 2)  # labels() order: step-major, then env
        np.testing.assert_array_equal(valid[rows], window.valid)
        np.testing.assert_array_equal(seq[rows][valid[rows]], window.seq[window.valid])
    assert valid[:, -1].all() and not valid[:2, :2].any()


def test_offline_windows_of_recorded_rows_stop_at_episode_starts():
    """Bag datasets are rows in time order, episode after episode: windows never reach into the last one."""
    obs = np.arange(7, dtype=np.float32)[:, None].repeat(38, axis=1)
    seq, valid = episode_windows(obs, np.array([0, 1, 2, 3, 0, 1, 0]), history=3)
    assert valid.tolist() == [[False, False, True], [False, True, True], [True, True, True], [True, True, True],
                              [False, False, True], [False, True, True], [False, False, True]]
    assert seq[3, :, 0].tolist() == [1, 2, 3] and seq[5, valid[5], 0].tolist() == [4, 5]


def test_demonstrations_refuse_a_buffer_they_do_not_fit():
    demos = demonstrations()
    with pytest.raises(ValueError, match="cannot fill"):
        demos.fill(ReplayBuffer(1, 100, 38, 2, history=3))
    demos.episode_step[0, 1] = 2
    with pytest.raises(ValueError, match="cannot fill"):
        demos.fill(ReplayBuffer(2, 100, 38, 2, history=3))


def test_demonstrations_fill_the_replay_buffer_in_order():
    demos = demonstrations()
    buffer = ReplayBuffer(2, 100, 38, 2, history=3)
    demos.fill(buffer)
    assert len(buffer) == demos.obs.shape[0] * 2
    env, pos = np.repeat([0, 1], 12), np.tile(np.arange(12), 2)
    seq, valid, _ = buffer.windows(env, pos)
    expected_seq, expected_valid = demos.windows(3)
    order = pos * 2 + env
    np.testing.assert_array_equal(valid, expected_valid[order])
    np.testing.assert_array_equal(seq[valid], expected_seq[order][expected_valid[order]])
    np.testing.assert_array_equal(buffer.action[env, pos], demos.executed[pos, env])


def test_warm_start_copies_the_actor_and_holds_it_while_the_critics_warm_up():
    torch.manual_seed(0)
    config = AgentConfig(algorithm="il-td3", batch_size=8, critic_warmup=6, **SMALL)
    agent = ActorCritic(config, il_actor=Actor(NetworkConfig(hidden=(32, 32))))
    clone = Actor(agent.network_configs["actor"])
    agent.warm_start(clone)
    seq, valid = torch.rand(5, 3, 38), torch.ones(5, 3, dtype=torch.bool)
    torch.testing.assert_close(agent.actor(seq, valid), clone(seq, valid))
    torch.testing.assert_close(agent.actor_target(seq, valid), clone(seq, valid))
    buffer = ReplayBuffer(2, 100, 38, 2, history=3)
    demonstrations().fill(buffer)
    critic_before = [p.clone() for p in agent.critics.parameters()]
    stats = [agent.update(buffer.sample(8)) for _ in range(6)]
    assert all(np.isnan(s["actor_loss"]) for s in stats), "no actor step during the critic warm-up"
    torch.testing.assert_close(agent.actor(seq, valid), clone(seq, valid))
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, agent.critics.parameters(), strict=True))
    stats = [agent.update(buffer.sample(8)) for _ in range(2)]
    assert np.isfinite(stats[-1]["actor_loss"])
    assert not torch.allclose(agent.actor(seq, valid), clone(seq, valid))


def test_a_recurrent_actor_drives_dagger_from_its_own_window():
    torch.manual_seed(0)
    actor = Actor(NetworkConfig(hidden=(16,), lstm_hidden=8, history=3)).eval()
    drive = actor_driver(actor, num_envs=2)
    demos = demonstrations()
    seq, valid = demos.windows(3)
    for t in range(len(demos.obs)):
        action = drive(demos.obs[t], demos.episode_step[t] == 0)
        rows = slice(2 * t, 2 * t + 2)
        expected = actor(torch.as_tensor(seq[rows]), torch.as_tensor(valid[rows])).detach().numpy()
        np.testing.assert_allclose(action, expected, atol=1e-6)


def test_behaviour_cloning_fits_windows_for_a_recurrent_actor():
    rng = np.random.default_rng(1)
    seq = rng.uniform(-1, 1, (800, 3, 38)).astype(np.float32)
    valid = np.ones((800, 3), bool)
    actions = np.tanh(2 * (seq[:, -1, :2] - seq[:, 0, :2])).astype(np.float32)  # needs the history
    network = NetworkConfig(hidden=(32,), lstm_hidden=8, history=3)
    config = AgentConfig(algorithm="il-td3", bc_epochs=12, bc_lr=1e-2, bc_batch_size=64, hidden=(32,))
    _, losses = train_bc(seq, actions, config, network=network, valid=valid, progress=False)
    _, feed_forward = train_bc(seq[:, -1], actions, config, progress=False)
    assert losses[-1] < 0.3 * losses[0] and losses[-1] < 0.5 * feed_forward[-1]


def test_il_regularization_anchors_the_actor_loss_to_the_il_actor():
    torch.manual_seed(0)
    il = Actor(NetworkConfig(hidden=(32, 32)))
    plain = ActorCritic(AgentConfig(algorithm="il-td3", il_regularization=0.0, **SMALL), il_actor=il)
    anchored = ActorCritic(AgentConfig(algorithm="il-td3", il_regularization=2.5, **SMALL), il_actor=il)
    anchored.actor.load_state_dict(plain.actor.state_dict())
    anchored.critics.load_state_dict(plain.critics.state_dict())
    buffer = ReplayBuffer(2, 100, 38, 2, history=3)
    demonstrations().fill(buffer)
    batch = buffer.sample(16)
    action = plain.actor(batch.seq, batch.valid)
    q = plain.critics[0](batch.seq, batch.valid, action)
    torch.testing.assert_close(plain.actor_loss(batch), -q.mean())
    expected = -2.5 * q.mean() / q.abs().mean() + ((action - il(batch.seq, batch.valid)) ** 2).mean()
    torch.testing.assert_close(anchored.actor_loss(batch), expected)
    anchored.actor_loss(batch).backward()
    assert all(p.grad is None or not p.grad.abs().sum() for p in il.parameters()), "the IL actor stays frozen"


def test_the_il_regularised_actor_gradient_treats_the_q_scale_as_a_constant():
    """TD3+BC's lambda = alpha / mean|Q| is a number, not a gradient path: with it differentiated, a batch of
    same-sign Q would give the Q term no gradient at all."""
    torch.manual_seed(0)
    il = Actor(NetworkConfig(hidden=(32, 32)))
    agent = ActorCritic(AgentConfig(algorithm="il-td3", il_regularization=2.5, **SMALL), il_actor=il)
    buffer = ReplayBuffer(2, 100, 38, 2, history=3)
    demonstrations().fill(buffer)
    batch = buffer.sample(16)
    weights = list(agent.actor.parameters())
    action = agent.actor(batch.seq, batch.valid)
    q = agent.critics[0](batch.seq, batch.valid, action)
    expected = -2.5 * q.mean() / q.abs().mean().item() + ((action - il(batch.seq, batch.valid).detach()) ** 2).mean()
    for got, want in zip(torch.autograd.grad(agent.actor_loss(batch), weights),
                         torch.autograd.grad(expected, weights), strict=True):
        torch.testing.assert_close(got, want)


def test_a_recovery_rule_rides_along_while_recording_and_its_steps_are_not_cloned():
    from iltd3_nav.recovery import RotateRecovery
    from iltd3_nav.sim.dwa import teaching_dwa
    from iltd3_nav.sim.env import VecNavEnv

    env = VecNavEnv("train-1", 2, beams=72, seed=0)

    def stand(obs, new_episode):
        return np.tile([-1.0, 0.0], (len(obs), 1))

    demos = collect_demonstrations(teaching_dwa(recovery=False), env, 30, driver=stand, seed=0, progress=False,
                                   recovery=RotateRecovery(2))
    # a driver that always stands: the rule turns in place from the 10th step, for 15 steps
    assert demos.recovering[:, 0].tolist() == [False] * 9 + [True] * 15 + [False] * 6
    turning = demos.executed[demos.recovering]
    assert np.allclose(turning[:, 0], -1.0) and np.allclose(np.abs(turning[:, 1]), 1.0)
    assert np.allclose(demos.executed[~demos.recovering], [-1.0, 0.0])
    kept = demos.cloned()
    assert kept.sum() == 2 * 15 and np.array_equal(demos.labels()[kept], demos.action[~demos.recovering])
    plain = collect_demonstrations(teaching_dwa(), env, 3, seed=0, progress=False)
    assert plain.recovering is None and plain.cloned().all()


def test_exploration_noise_has_the_configured_std_and_is_clipped_to_the_action_box():
    action = np.zeros((4000, 2), np.float32)
    noisy = with_exploration_noise(action, 0.2, np.random.default_rng(0))
    assert noisy.dtype == np.float32 and abs(noisy.std() - 0.2) < 0.01 and abs(noisy.mean()) < 0.01
    edge = with_exploration_noise(np.full((4000, 2), 0.95, np.float32), 0.2, np.random.default_rng(0))
    assert edge.max() == 1.0 and (edge == 1.0).mean() > 0.3 and edge.min() >= -1.0


def test_explore_executes_the_proposal_plus_the_configured_noise():
    torch.manual_seed(0)
    agent = ActorCritic(AgentConfig(algorithm="td3", exploration_noise=0.3, **SMALL))
    seq, valid = torch.randn(5, 1, 38), torch.ones(5, 1, dtype=torch.bool)
    executed, use_il, proposal = agent.explore(seq, valid, np.random.default_rng(7))
    np.testing.assert_array_equal(proposal, agent.actor(seq, valid).detach().numpy())
    np.testing.assert_array_equal(executed, with_exploration_noise(proposal, 0.3, np.random.default_rng(7)))
    assert not use_il.any() and not np.allclose(executed, proposal)


def test_il_td3_gives_a_q_tie_to_the_il_actor():
    """As the exported policy does (argmax over [IL, TD3] picks the first)."""
    torch.manual_seed(0)
    agent = ActorCritic(AgentConfig(algorithm="il-td3", **SMALL), il_actor=Steady(0.5))
    agent.critics[0] = Constant(1.0)
    action, use_il = agent.propose(torch.randn(4, 3, 38), torch.ones(4, 3, dtype=torch.bool))
    assert use_il.all()
    torch.testing.assert_close(action, torch.full((4, 2), 0.5))


def huber(d: torch.Tensor) -> torch.Tensor:
    return torch.where(d.abs() < 1, 0.5 * d ** 2, d.abs() - 0.5)


def test_critic_loss_is_the_sum_over_both_critics_of_the_mean_smooth_l1_to_the_target():
    torch.manual_seed(0)
    agent = ActorCritic(AgentConfig(algorithm="td3", reward_scale=0.01, **SMALL))
    agent.critic_targets = nn.ModuleList([Constant(4.0), Constant(2.5)])
    seq, valid = torch.randn(4, 1, 38), torch.ones(4, 1, dtype=torch.bool)
    # y = [3.475, -2, 2.475, 0]: errors beyond 1 (linear part) and near 0 (quadratic part)
    batch = Batch(seq, valid, torch.rand(4, 2), torch.tensor([100.0, -200.0, 0.0, 0.0]), seq, valid,
                  torch.tensor([0.0, 1.0, 0.0, 1.0]))
    y = torch.tensor([1.0 + 0.99 * 2.5, -2.0, 0.99 * 2.5, 0.0])
    with torch.no_grad():
        q1, q2 = (q(seq, valid, batch.action) for q in agent.critics)
    stats = agent.update(batch)
    expected = huber(q1 - y).mean() + huber(q2 - y).mean()
    assert stats["critic_loss"] == pytest.approx(expected.item(), rel=1e-5)
    assert stats["q"] == pytest.approx(q1.mean().item(), rel=1e-5, abs=1e-6)


def test_targets_start_as_copies_of_the_online_networks():
    torch.manual_seed(0)
    agent = ActorCritic(AgentConfig(algorithm="td3", **SMALL))
    for target, online in ((agent.actor_target, agent.actor), (agent.critic_targets, agent.critics)):
        assert all(torch.equal(a, b) for a, b in zip(parameters(target), parameters(online), strict=True))
        assert all(not p.requires_grad for p in target.parameters())


def test_every_step_uses_only_its_own_gradients():
    """A copy of the agent with its leftover gradients cleared takes exactly the same next steps: neither the
    critic step (after the actor loss backpropagated into Q1) nor the actor step accumulates old gradients."""
    torch.manual_seed(0)
    agent = ActorCritic(AgentConfig(algorithm="td3", batch_size=8, **SMALL))
    buffer = ReplayBuffer(1, 50, 38, 2, history=1, seed=0)
    rng = np.random.default_rng(0)
    for step in range(20):
        obs = rng.uniform(-1, 1, (1, 38)).astype(np.float32)
        buffer.add(obs, rng.uniform(-1, 1, (1, 2)), rng.normal(size=1), obs, np.array([False]), np.array([step]))
    for _ in range(2):  # the second update steps the actor
        agent.update(buffer.sample(8))
    fresh = copy.deepcopy(agent)
    for p in [*fresh.actor.parameters(), *fresh.critics.parameters()]:
        p.grad = None
    for seed in (1, 2):  # a critic-only step, then one with the actor's
        batch = buffer.sample(8)
        for a in (agent, fresh):
            torch.manual_seed(seed)
            a.update(batch)
    for mine, theirs in ((agent.critics, fresh.critics), (agent.actor, fresh.actor)):
        for a, b in zip(parameters(mine), parameters(theirs), strict=True):
            torch.testing.assert_close(a, b)


def test_a_restored_agent_continues_exactly_as_the_original():
    torch.manual_seed(0)
    config = AgentConfig(algorithm="td3", batch_size=8, critic_warmup=4, **SMALL)
    agent = ActorCritic(config)
    buffer = ReplayBuffer(1, 50, 38, 2, history=1, seed=0)
    rng = np.random.default_rng(0)
    for step in range(20):
        obs = rng.uniform(-1, 1, (1, 38)).astype(np.float32)
        buffer.add(obs, rng.uniform(-1, 1, (1, 2)), rng.normal(size=1), obs, np.array([False]), np.array([step]))
    agent.update(buffer.sample(8))
    agent.warm_start(Actor(agent.network_configs["actor"]))  # held until update 5
    for _ in range(2):
        agent.update(buffer.sample(8))
    agent.critic_targets[0].head[0].bias.add_(1.0)  # targets that differ from the online critics
    restored = ActorCritic(config)
    restored.load_state_dict(copy.deepcopy(agent.state_dict()))  # a copy, as from a file: no shared Adam moments
    assert restored.updates == 3
    batches = [buffer.sample(8) for _ in range(4)]
    stats = []
    for a in (agent, restored):
        torch.manual_seed(1)
        stats.append([a.update(batch) for batch in batches])  # updates 4 (held), 5 (held), 6 (actor), 7
    np.testing.assert_array_equal(np.isnan([s["actor_loss"] for s in stats[1]]), [True, True, False, True])
    for mine, theirs in zip(*stats, strict=True):
        assert mine == pytest.approx(theirs, nan_ok=True)
    for net in ("actor", "critics", "actor_target", "critic_targets"):
        for a, b in zip(parameters(getattr(agent, net)), parameters(getattr(restored, net)), strict=True):
            torch.testing.assert_close(a, b)


def test_warm_start_holds_the_actor_for_the_warm_up_counted_from_then():
    torch.manual_seed(0)
    agent = ActorCritic(AgentConfig(algorithm="td3", batch_size=4, critic_warmup=4, **SMALL))
    buffer = ReplayBuffer(1, 20, 38, 2, history=1, seed=0)
    for step in range(8):
        buffer.add(np.full((1, 38), step / 8, np.float32), np.zeros((1, 2)), np.ones(1), np.zeros((1, 38)),
                   np.array([False]), np.array([step]))
    for _ in range(2):
        agent.update(buffer.sample(4))
    agent.warm_start(Actor(agent.network_configs["actor"]))
    actor_target, critic_targets = parameters(agent.actor_target), parameters(agent.critic_targets)
    held = [np.isnan(agent.update(buffer.sample(4))["actor_loss"]) for _ in range(4)]  # updates 3..6
    assert all(torch.equal(a, b) for a, b in zip(parameters(agent.actor_target), actor_target, strict=True))
    assert all(not torch.equal(a, b) for a, b in zip(parameters(agent.critic_targets), critic_targets, strict=True)
               ), "the critic targets follow the critics while the actor is held"
    held += [np.isnan(agent.update(buffer.sample(4))["actor_loss"]) for _ in range(2)]  # updates 7, 8
    assert held == [True, True, True, True, True, False]


def test_sampled_actions_rewards_and_flags_belong_to_the_sampled_transition():
    """Every field of a sampled row is read from the same env and slot, and sampling reaches every env and every
    slot still held (the newest included), no more: 3 envs x 5 slots (capacity 14 rounds up), serials 3..7 kept."""
    buffer = ReplayBuffer(num_envs=3, capacity=14, obs_dim=38, act_dim=2, history=2, seed=0)
    for serial in range(8):
        obs = np.zeros((3, 38), np.float32)
        obs[:, 0], obs[:, 1] = serial, np.arange(3)
        buffer.add(obs, np.stack([np.full(3, serial), np.arange(3)], 1), 10 * serial + np.arange(3), obs + 0.5,
                   (serial + np.arange(3)) % 3 == 0, np.full(3, serial))
    assert len(buffer) >= 14
    batch = buffer.sample(400)
    serial, env = batch.seq[:, -1, 0], batch.seq[:, -1, 1]
    torch.testing.assert_close(batch.action, torch.stack([serial, env], 1))
    torch.testing.assert_close(batch.reward, 10 * serial + env)
    torch.testing.assert_close(batch.terminated, ((serial + env) % 3 == 0).float())
    assert set(zip(serial.tolist(), env.tolist(), strict=True)) == {(s, e) for s in range(3, 8) for e in range(3)}


def test_imitation_loss_is_mse_or_a_correntropy_that_is_flat_far_from_the_prediction():
    predicted, target = torch.zeros(2, 2), torch.tensor([[0.1, 0.0], [2.0, 0.0]])
    assert imitation_loss(predicted, target).item() == pytest.approx((0.01 + 4.0) / 4)
    # 2 sigma^2 mean(1 - exp(-|e|^2 / 2 sigma^2)), sigma 0.5: the near pair as its squared error, the far one flat
    expected = 0.5 * ((1 - math.exp(-0.01 / 0.5)) + (1 - math.exp(-4.0 / 0.5))) / 2
    assert imitation_loss(predicted, target, 0.5).item() == pytest.approx(expected)
    farther = imitation_loss(predicted, torch.tensor([[0.1, 0.0], [4.0, 0.0]]), 0.5).item()
    assert farther == pytest.approx(expected, abs=2e-4)
    assert imitation_loss(torch.zeros(1, 2), torch.tensor([[0.03, -0.04]]), 0.5).item() == pytest.approx(
        0.0025, rel=1e-2)


def test_the_epoch_loss_is_the_mean_over_all_pairs():
    """10 pairs in batches of 4 (the last one of 2): a learning rate of 0 keeps the actor, so each epoch's loss is
    the loss of the whole set."""
    rng = np.random.default_rng(0)
    states, actions = rng.uniform(-1, 1, (10, 38)).astype(np.float32), rng.uniform(-1, 1, (10, 2)).astype(np.float32)
    config = AgentConfig(algorithm="il", bc_epochs=2, bc_lr=0.0, bc_batch_size=4, hidden=(16,))
    actor, losses = train_bc(states, actions, config, progress=False)
    whole = imitation_loss(actor(torch.as_tensor(states)[:, None], torch.ones(10, 1, dtype=torch.bool)),
                           torch.as_tensor(actions)).item()
    assert losses == pytest.approx([whole, whole], rel=1e-5)


def test_behaviour_cloning_of_windows_never_sees_the_padding():
    rng = np.random.default_rng(0)
    seq = rng.uniform(-1, 1, (64, 3, 38)).astype(np.float32)
    valid = np.arange(3)[None, :] >= rng.integers(0, 3, 64)[:, None]
    actions = rng.uniform(-1, 1, (64, 2)).astype(np.float32)
    noisy = seq.copy()
    noisy[~valid] = 50.0
    network = NetworkConfig(hidden=(16,), lstm_hidden=8, history=3)
    config = AgentConfig(algorithm="il-td3", bc_epochs=2, bc_batch_size=16)
    clean, clean_losses = train_bc(seq, actions, config, network=network, valid=valid, progress=False)
    padded, padded_losses = train_bc(noisy, actions, config, network=network, valid=valid, progress=False)
    assert padded_losses == clean_losses
    probe = torch.as_tensor(seq), torch.as_tensor(valid)
    torch.testing.assert_close(padded(*probe), clean(*probe))


class Countdown:
    """Stand-in vector env, 2 envs: obs[:, 0] counts vector steps, obs[:, 1] is the step in the episode and obs[:, 2]
    marks a terminal observation. Env 0 terminates after 3 steps, env 1 is truncated after 4; both autoreset."""

    num_envs = 2

    def reset(self, seed=None):
        self.t, self.step_in = 0, np.zeros(2, np.int64)
        return self.observe(), {}

    def observe(self):
        obs = np.zeros((2, 38), np.float32)
        obs[:, 0], obs[:, 1] = self.t, self.step_in
        return obs

    def step(self, action):
        self.t += 1
        self.step_in += 1
        terminated, truncated = np.array([self.step_in[0] == 3, False]), np.array([False, self.step_in[1] == 4])
        done = terminated | truncated
        final = self.observe()
        final[:, 2] = 1.0
        self.step_in[done] = 0
        info = {"outcome": np.array(["goal", "timeout"]), "final_obs": final, "_final_obs": done}
        return self.observe(), np.where(terminated, 1.0, 0.0), terminated, truncated, info


class Expert:
    """Stand-in teacher whose action is a function of the observation (``label``)."""

    @staticmethod
    def label(obs):
        return np.stack([np.cos(obs[..., 0]), obs[..., 1] / 10], -1)

    def reset(self, env):
        pass

    def act(self, obs, env):
        return self.label(obs)


def test_demonstrations_label_with_the_expert_and_end_each_episode_at_its_terminal_state():
    """Driven by another policy (DAgger), the label is still the expert's action; an episode's last transition
    keeps its terminal observation, and a truncation starts the next episode at step 0 like a termination."""
    def driver(obs, new_episode):
        return np.full((len(obs), 2), -0.5)

    demos = collect_demonstrations(Expert(), Countdown(), 8, driver=driver, progress=False)
    np.testing.assert_allclose(demos.action, Expert.label(demos.obs), rtol=1e-6)
    np.testing.assert_array_equal(demos.executed, np.full((8, 2, 2), -0.5))
    assert demos.episode_step[:, 0].tolist() == [0, 1, 2, 0, 1, 2, 0, 1]
    assert demos.episode_step[:, 1].tolist() == [0, 1, 2, 3, 0, 1, 2, 3]
    ends = demos.episode_step == [2, 3]  # env 0 terminates, env 1 is truncated
    np.testing.assert_array_equal(demos.terminated, ends & [True, False])
    np.testing.assert_array_equal(demos.next_obs[..., 2], ends)  # the terminal observation, not the next first one
    np.testing.assert_array_equal(demos.next_obs[..., 1], demos.episode_step + 1)
    assert demos.outcomes == ["goal", "timeout", "goal", "timeout"]


@pytest.mark.parametrize(("algorithm", "twin", "window", "recurrent"), [
    ("ddpg", False, 1, False), ("td3", True, 1, False), ("td3-lstm", True, 3, True), ("il-td3", True, 3, True),
])
def test_the_algorithm_switches_twin_critics_and_the_history_on(algorithm, twin, window, recurrent):
    config = AgentConfig(algorithm=algorithm, **SMALL)
    assert (config.twin, config.window, config.recurrent) == (twin, window, recurrent)
    nets = network_configs(algorithm, history=3, lstm_hidden=8)
    assert nets["actor"].recurrent == nets["critic"].recurrent == recurrent
    assert nets["actor"].history == nets["critic"].history == window
    assert ("il_actor" in nets) == (algorithm == "il-td3")


def test_the_il_actor_reads_a_window_only_with_il_lstm():
    assert not network_configs("il-td3")["il_actor"].recurrent and AgentConfig(algorithm="il", **SMALL).window == 1
    assert network_configs("il-td3", history=3, il_lstm=True)["il_actor"].history == 3
    assert AgentConfig(algorithm="il", il_lstm=True, **SMALL).window == 3
    with pytest.raises(ValueError, match="il_lstm"):
        AgentConfig(algorithm="td3-lstm", il_lstm=True)


def test_defaults_are_the_papers_table_1_and_td3s_usual_values():
    config = AgentConfig()
    assert (config.gamma, config.lr, config.buffer_size, config.batch_size, config.exploration_noise,
            config.tau) == (0.99, 5e-4, 50_000, 80, 0.2, 3e-3)
    assert (config.policy_noise, config.noise_clip, config.policy_delay) == (0.2, 0.5, 2)


def test_agent_config_round_trips_and_ignores_keys_it_does_not_know():
    config = AgentConfig(algorithm="td3-lstm", hidden=(16, 8), tau=0.01)
    assert AgentConfig.from_dict({**config.to_dict(), "retired_option": 1}) == config


def test_a_mode_seeking_width_is_annealed_geometrically_from_one():
    """With a learning rate of 0 each epoch's loss shows the width it used: 1, 0.5, 0.25 for a final 0.25."""
    rng = np.random.default_rng(0)
    states, actions = rng.uniform(-1, 1, (10, 38)).astype(np.float32), rng.uniform(-1, 1, (10, 2)).astype(np.float32)
    config = AgentConfig(algorithm="il", bc_epochs=3, bc_lr=0.0, bc_mode_width=0.25, hidden=(16,))
    actor, losses = train_bc(states, actions, config, progress=False)
    predicted = actor(torch.as_tensor(states)[:, None], torch.ones(10, 1, dtype=torch.bool))
    expected = [imitation_loss(predicted, torch.as_tensor(actions), width).item() for width in (1.0, 0.5, 0.25)]
    assert losses == pytest.approx(expected, rel=1e-5)


def test_the_replay_buffer_refuses_to_sample_empty_or_to_be_smaller_than_its_envs():
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(2, 10, 38, 2, history=1).sample(4)
    with pytest.raises(ValueError, match="capacity >= num_envs"):
        ReplayBuffer(4, 3, 38, 2, history=1)
    with pytest.raises(ValueError, match="history >= 1"):
        ReplayBuffer(1, 10, 38, 2, history=0)


def test_cloned_pairs_leave_out_exactly_the_steps_the_recovery_rule_drove():
    demos = demonstrations()
    demos.recovering = np.zeros((12, 2), bool)
    demos.recovering[3:6, 0] = demos.recovering[7, 1] = True
    seq, valid, labels = demos.cloned_pairs(3)
    all_seq, all_valid = demos.windows(3)
    keep = ~demos.recovering.reshape(-1)  # labels() order: step-major, then env
    assert len(seq) == len(valid) == len(labels) == 20
    np.testing.assert_array_equal(labels, demos.action[~demos.recovering])
    np.testing.assert_array_equal(seq, all_seq[keep])
    np.testing.assert_array_equal(valid, all_valid[keep])


def test_target_smoothing_noise_has_the_policy_noise_std_within_the_clip():
    torch.manual_seed(0)
    agent = ActorCritic(AgentConfig(algorithm="td3", policy_noise=0.2, noise_clip=0.3, **SMALL))
    agent.critic_targets = nn.ModuleList([Constant(0.0), Constant(0.0)])
    agent.actor_target = Steady(0.0)
    seq, valid = torch.zeros(4000, 1, 38), torch.ones(4000, 1, dtype=torch.bool)
    agent.td_target(Batch(seq, valid, torch.zeros(4000, 2), torch.zeros(4000), seq, valid, torch.zeros(4000)))
    noise = agent.critic_targets[0].seen[0]
    assert noise.abs().max() == pytest.approx(0.3) and (noise.abs() == 0.3).float().mean() < 0.2
    # a normal of std 0.2 clipped at 1.5 std has std 0.2 * 0.882
    assert noise.std().item() == pytest.approx(0.2 * 0.882, abs=0.005) and abs(noise.mean().item()) < 0.01


def test_dart_noise_perturbs_the_executed_action_and_never_the_label():
    demos = collect_demonstrations(Expert(), Countdown(), 200, execute_noise=0.2, progress=False)
    np.testing.assert_allclose(demos.action, Expert.label(demos.obs), rtol=1e-6)
    error = (demos.executed - demos.action)[np.abs(demos.action) < 0.5]  # away from the clip at +-1
    assert abs(error.std() - 0.2) < 0.02 and abs(error.mean()) < 0.02 and np.abs(demos.executed).max() <= 1


def test_each_cloning_epoch_visits_every_pair_once_in_a_new_random_order(monkeypatch):
    seen = []

    def recording(predicted, target, mode_width=0.0):
        seen.append(target[:, 0].clone())
        return imitation_loss(predicted, target, mode_width)

    monkeypatch.setattr("iltd3_nav.agents.bc.imitation_loss", recording)
    labels = np.stack([np.arange(10) / 10, np.zeros(10)], 1).astype(np.float32)
    states = np.random.default_rng(0).uniform(-1, 1, (10, 38)).astype(np.float32)
    train_bc(states, labels, AgentConfig(algorithm="il", bc_epochs=2, bc_batch_size=4, hidden=(8,)), progress=False)
    assert [len(batch) for batch in seen] == [4, 4, 2] * 2
    first, second = torch.cat(seen[:3]), torch.cat(seen[3:])
    in_order = torch.as_tensor(labels[:, 0])
    assert torch.equal(first.sort().values, in_order) and torch.equal(second.sort().values, in_order)
    assert not torch.equal(first, in_order) and not torch.equal(first, second)
