"""Imitation learning: behaviour cloning of a teacher's (state, action) pairs (the IL actor, feed-forward unless
``AgentConfig.il_lstm``; IL-TD3's warm start clones its recurrent TD3-LSTM actor on the same pairs' windows).

By default this is the paper's L(theta) = mean ||pi_theta(s) - a_expert||^2 minimised by gradient descent (Adam
here); ``bc_mode_width > 0`` swaps in a mode-seeking loss (``imitation_loss``). Demonstrations come from a teacher
controller driving the vectorised env (``training.TEACHERS``: the privileged planner ``teaching_expert()`` by
default, or the DWA teacher).
While recording, the executed action may be perturbed by Gaussian noise (``execute_noise``) while the expert's
clean action is the label (DART, Laskey et al. 2017): the clone then also sees states slightly off the expert's
path and learns to recover from them, which plain cloning of perfect runs never shows it. With a ``driver``
(DAgger, Ross et al. 2011) the clone itself drives and the expert only labels the states the clone visits, which
fixes the compounding errors of cloning far better; the expert is privileged and can label any state, unlike a
human.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch.nn import functional
from tqdm import tqdm

from iltd3_nav.agents.config import AgentConfig, il_network
from iltd3_nav.agents.replay import HistoryWindow, ReplayBuffer, episode_windows
from iltd3_nav.models import Actor, NetworkConfig
from iltd3_nav.recovery import RotateRecovery
from iltd3_nav.sim.env import terminal_observations


@dataclass
class Demonstrations:
    """Rollouts labelled by the teacher (driven by it or, in DAgger rounds, by the clone) in vector-step layout
    (T, E, ...), so they can also seed a replay buffer in order. Every env starts an episode at t = 0."""

    obs: np.ndarray
    action: np.ndarray
    """The expert's (label) action; ``executed`` is what the env was stepped with."""
    executed: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    episode_step: np.ndarray
    outcomes: list[str]
    recovering: np.ndarray | None = None
    """(T, E) where a ``RotateRecovery`` chose the executed action (None: no rule ran): those pairs are not cloned,
    the rule acts there."""

    def _check_starts(self, doing: str) -> None:
        """Both the windows and the buffer rebuild episodes from ``episode_step``: every env must start one at t = 0."""
        if np.any(self.episode_step[0] != 0):
            raise ValueError(f"demonstrations starting at episode steps {self.episode_step[0].tolist()} (not 0 in "
                             f"every env) cannot {doing}")

    def labels(self) -> np.ndarray:
        """The expert's actions (N, 2) in pair order: step-major, then env (``windows`` uses the same order)."""
        return self.action.reshape(-1, self.action.shape[-1])

    def cloned(self) -> np.ndarray:
        """Which pairs (N,) to clone, in ``labels`` order: all but those the recovery rule acted in."""
        if self.recovering is None:
            return np.ones(self.action.shape[0] * self.action.shape[1], bool)
        return ~self.recovering.reshape(-1)

    def cloned_pairs(self, history: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The windows (N', H, D), their mask (N', H) and the labels (N', 2) of the pairs to clone."""
        keep = self.cloned()
        seq, valid = self.windows(history)
        return seq[keep], valid[keep], self.labels()[keep]

    def windows(self, history: int) -> tuple[np.ndarray, np.ndarray]:
        """Each pair's window of the last ``history`` states (N, H, D) and its mask (N, H), in ``labels`` order:
        the windows the replay buffer rebuilds (the runtime and ``HistoryWindow`` mask the same way), so an LSTM
        actor cloned on them sees at run time what it saw here."""
        steps, envs, dim = self.obs.shape
        self._check_starts(f"give windows of {history} states")  # a window must not reach into another env's rows
        seq, valid = episode_windows(self.obs.transpose(1, 0, 2).reshape(-1, dim),  # env by env, in time order
                                     self.episode_step.T.reshape(-1), history)
        pair_rows = (np.arange(envs)[None, :] * steps + np.arange(steps)[:, None]).reshape(-1)
        return seq[pair_rows], valid[pair_rows]

    def fill(self, buffer: ReplayBuffer) -> None:
        """Append the executed transitions, in order, to a replay buffer with one ring per env of this run."""
        doing = f"fill a buffer of {buffer.num_envs} rings"
        if buffer.num_envs != self.obs.shape[1]:
            raise ValueError(f"demonstrations of {self.obs.shape[1]} envs cannot {doing}")
        self._check_starts(doing)
        for t in range(len(self.obs)):
            buffer.add(self.obs[t], self.executed[t], self.reward[t], self.next_obs[t], self.terminated[t],
                       self.episode_step[t])


Driver = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(observations (E, D), new-episode mask (E,)) -> actions (E, 2)."""


def actor_driver(actor: Actor, num_envs: int) -> Driver:
    """An actor as a DAgger driver; it keeps each env's window of recent states, so a recurrent actor drives as
    it was trained."""
    window = HistoryWindow(num_envs, actor.config.history, actor.config.obs_dim)

    def drive(obs: np.ndarray, new_episode: np.ndarray) -> np.ndarray:
        window.push(obs, new_episode)
        with torch.no_grad():
            return actor(*window.tensors()).numpy()

    return drive


def collect_demonstrations(controller, env, steps: int, *, driver: Driver | None = None, execute_noise: float = 0.0,
                           seed: int = 0, progress: bool = True, recovery: RotateRecovery | None = None,
                           label: str = "") -> Demonstrations:
    """Label ``env`` (an autoresetting VecNavEnv) with ``controller`` (the evaluation Controller protocol).

    The env is stepped with the controller's action, or with ``driver``'s when given, plus ``execute_noise``,
    passed through ``recovery`` when given (the rule the policy will carry: it drives as the policy will).
    ``label`` goes into the progress bar (which round, which world).
    """
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    controller.reset(env)
    if recovery is not None:
        recovery.reset()
    episode_step = np.zeros(env.num_envs, np.int64)
    new_episode = np.ones(env.num_envs, bool)
    record: dict[str, list] = {k: [] for k in ("obs", "action", "executed", "reward", "next_obs", "terminated",
                                               "episode_step", "recovering")}
    outcomes: list[str] = []
    desc = ("expert demonstrations" if driver is None else "DAgger: the clone drives, the expert labels") + label
    for _ in tqdm(range(steps), desc=desc, unit="step", disable=not progress):
        action = np.asarray(controller.act(obs, env), dtype=np.float32)
        proposal = action if driver is None else np.asarray(driver(obs, new_episode), dtype=np.float32)
        executed = np.clip(proposal + rng.normal(0.0, execute_noise, action.shape), -1, 1).astype(np.float32)
        recovering = np.zeros(env.num_envs, bool)
        if recovery is not None:  # it judges the proposal, not the DART noise on it, as it will on the robot
            executed, recovering = recovery(proposal, obs, env.elapsed, executed)
        next_obs, reward, terminated, truncated, info = env.step(executed)
        done = terminated | truncated
        final = terminal_observations(next_obs, info)
        for key, value in (("obs", obs), ("action", action), ("executed", executed), ("reward", reward),
                           ("next_obs", final), ("terminated", terminated), ("episode_step", episode_step),
                           ("recovering", recovering)):
            record[key].append(np.array(value))
        outcomes += [str(o) for o in info["outcome"][done]]
        episode_step = np.where(done, 0, episode_step + 1)
        new_episode = done
        if recovery is not None:
            recovery.reset(done)
        obs = next_obs
    arrays = {k: np.stack(v) for k, v in record.items()}
    if recovery is None:
        arrays["recovering"] = None
    return Demonstrations(**arrays, outcomes=outcomes)


def imitation_loss(predicted: torch.Tensor, target: torch.Tensor, mode_width: float = 0.0) -> torch.Tensor:
    """MSE (``mode_width`` 0), or the mode-seeking correntropy loss mean(1 - exp(-|e|^2 / 2 sigma^2)) scaled by
    2 sigma^2, which is the squared error (summed over the action's dimensions: twice ``mse_loss``, a constant
    factor) for errors well inside sigma and flat beyond: labels far from the prediction (the other side of a
    two-way choice) stop pulling it, so the minimiser is a mode of the teacher's actions, not their mean."""
    if mode_width <= 0:
        return functional.mse_loss(predicted, target)
    scale = 2.0 * mode_width**2
    return scale * (1.0 - torch.exp(-(predicted - target).pow(2).sum(-1) / scale)).mean()


def train_bc(states: np.ndarray, actions: np.ndarray, config: AgentConfig | None = None, *, seed: int = 0,
             progress: bool = True, network: NetworkConfig | None = None,
             valid: np.ndarray | None = None) -> tuple[Actor, list[float]]:
    """Fit an actor to (state, action) pairs; returns it and the mean loss of each epoch.

    The loss is ``imitation_loss`` with ``config.bc_mode_width``; a mode-seeking width is reached by annealing
    geometrically from 1 (close to MSE for actions in [-1, 1]) over the epochs, so the fit first finds the mean
    and then settles on the nearest mode instead of stalling where every label is beyond the width.

    ``network`` defaults to ``config``'s IL actor. ``states`` (N, D) for a feed-forward one, or windows (N, H, D)
    with their mask ``valid`` (N, H) for a recurrent one (``AgentConfig.il_lstm``; IL-TD3's warm start of its
    TD3-LSTM actor).
    """
    config = config or AgentConfig(algorithm="il")
    torch.manual_seed(seed)
    actor = Actor(network or il_network(config))
    optimizer = torch.optim.Adam(actor.parameters(), lr=config.bc_lr)
    x = torch.as_tensor(states, dtype=torch.float32)
    x = x[:, None] if x.ndim == 2 else x
    mask = torch.ones(x.shape[:2], dtype=torch.bool) if valid is None else torch.as_tensor(valid)
    y = torch.as_tensor(actions, dtype=torch.float32)
    generator = torch.Generator().manual_seed(seed)
    losses = []
    desc = "behaviour cloning" + (" (with history)" if actor.encoder is not None else "")
    for epoch in tqdm(range(config.bc_epochs), desc=desc, unit="epoch", disable=not progress):
        width = config.bc_mode_width ** (epoch / max(1, config.bc_epochs - 1)) if config.bc_mode_width > 0 else 0.0
        order = torch.randperm(len(x), generator=generator)
        total = 0.0
        for start in range(0, len(x), config.bc_batch_size):
            idx = order[start:start + config.bc_batch_size]
            loss = imitation_loss(actor(x[idx], mask[idx]), y[idx], width)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += loss.item() * len(idx)
        losses.append(total / len(x))
    return actor.eval(), losses
