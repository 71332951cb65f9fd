"""Replay buffer that stores single transitions of a vector of envs and rebuilds H-step histories on sampling.

Each env has its own ring (all envs add one transition per vector step, so they share the write position).
A sampled transition i comes with the window of the H states ending at its state; a step k back is valid only
if it lies in the same episode (k <= steps since episode start) and has not been overwritten (its serial number
is exactly k less). Invalid steps are left padding, which the networks mask (``iltd3_nav.models``). The next
state's window is the same window shifted by one, ending at the stored next state (the terminal observation
when the episode ended), so targets never see the following episode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class Batch:
    """Tensors for one gradient step: windows (B, H, D) + masks (B, H), actions (B, A), rewards, terminal flags."""

    seq: torch.Tensor
    valid: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_seq: torch.Tensor
    next_valid: torch.Tensor
    terminated: torch.Tensor


class ReplayBuffer:
    """``capacity`` transitions in total across ``num_envs`` rings; windows of ``history`` states."""

    def __init__(self, num_envs: int, capacity: int, obs_dim: int, act_dim: int, history: int,
                 seed: int = 0) -> None:
        if history < 1 or capacity < num_envs:
            raise ValueError(f"need history >= 1 and capacity >= num_envs, got {history}, {capacity}")
        self.num_envs, self.history = num_envs, history
        self.slots = -(-capacity // num_envs)  # per env
        shape = (num_envs, self.slots)
        self.obs = np.zeros((*shape, obs_dim), np.float32)
        self.next_obs = np.zeros((*shape, obs_dim), np.float32)
        self.action = np.zeros((*shape, act_dim), np.float32)
        self.reward = np.zeros(shape, np.float32)
        self.terminated = np.zeros(shape, bool)
        self.episode_step = np.zeros(shape, np.int64)
        self.serial = np.full(self.slots, -self.slots - history, np.int64)  # matches no window: never written
        self.added = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return min(self.added, self.slots) * self.num_envs

    def add(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray, next_obs: np.ndarray,
            terminated: np.ndarray, episode_step: np.ndarray) -> None:
        """One vector step: arrays over envs. ``episode_step``: steps taken in each episode before this one."""
        pos = self.added % self.slots
        self.obs[:, pos] = obs
        self.action[:, pos] = action
        self.reward[:, pos] = reward
        self.next_obs[:, pos] = next_obs
        self.terminated[:, pos] = terminated
        self.episode_step[:, pos] = episode_step
        self.serial[pos] = self.added
        self.added += 1

    def windows(self, env: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """States (B, H, D), validity (B, H) and next states (B, H, D) of the transitions at (env, pos)."""
        back = np.arange(self.history - 1, -1, -1)  # H-1 ... 0 steps back
        idx = (pos[:, None] - back[None, :]) % self.slots
        valid = (back[None, :] <= self.episode_step[env, pos][:, None]) & (
            self.serial[idx] == self.serial[pos][:, None] - back[None, :])
        seq = self.obs[env[:, None], idx]
        next_seq = np.concatenate([seq[:, 1:], self.next_obs[env, pos][:, None]], axis=1)
        return seq, valid, next_seq

    def sample(self, batch_size: int) -> Batch:
        if self.added == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        env = self.rng.integers(self.num_envs, size=batch_size)
        pos = self.rng.integers(min(self.added, self.slots), size=batch_size)
        seq, valid, next_seq = self.windows(env, pos)
        next_valid = np.concatenate([valid[:, 1:], np.ones((batch_size, 1), bool)], axis=1)
        return Batch(
            seq=torch.from_numpy(seq), valid=torch.from_numpy(valid),
            action=torch.from_numpy(self.action[env, pos]), reward=torch.from_numpy(self.reward[env, pos]),
            next_seq=torch.from_numpy(next_seq), next_valid=torch.from_numpy(next_valid),
            terminated=torch.from_numpy(self.terminated[env, pos].astype(np.float32)),
        )


def episode_windows(obs: np.ndarray, episode_step: np.ndarray, history: int) -> tuple[np.ndarray, np.ndarray]:
    """Offline windows, the buffer's rule: rows (N, D) in time order, ``episode_step`` (N,) the steps each row's
    episode had taken before it (those earlier rows of its episode must be in ``obs``, right before it).
    Returns each row's last ``history`` states (N, H, D) and their validity (N, H): a step k back is valid if
    k <= its episode step (left padding otherwise, like ``ReplayBuffer.windows``)."""
    back = np.arange(history - 1, -1, -1)
    idx = np.maximum(np.arange(len(obs))[:, None] - back[None, :], 0)
    return obs[idx], back[None, :] <= np.asarray(episode_step)[:, None]


class HistoryWindow:
    """The last H observations of each env while acting, with the same left-padding mask the buffer rebuilds."""

    def __init__(self, num_envs: int, history: int, obs_dim: int) -> None:
        self.seq = np.zeros((num_envs, history, obs_dim), np.float32)
        self.valid = np.zeros((num_envs, history), bool)

    def push(self, obs: np.ndarray, new_episode: np.ndarray | None = None) -> None:
        """Append each env's newest observation; ``new_episode`` (E,) bool clears those envs' history first."""
        if new_episode is not None and new_episode.any():
            self.valid[new_episode] = False
        self.seq = np.roll(self.seq, -1, axis=1)
        self.valid = np.roll(self.valid, -1, axis=1)
        self.seq[:, -1] = obs
        self.valid[:, -1] = True

    def tensors(self) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.from_numpy(self.seq.copy()), torch.from_numpy(self.valid.copy())
