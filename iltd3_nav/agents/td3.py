"""DDPG, TD3, TD3-LSTM and IL-TD3 as one parametrised actor-critic (CleanRL-style: everything in one file).

``AgentConfig.algorithm`` switches the pieces on:
- ddpg: one critic, no target smoothing, actor and targets updated every step.
- td3: twin critics, clipped double-Q target, target policy smoothing, delayed actor and target updates.
- td3-lstm: td3 whose actor and both critics carry an LSTM over the last H states.
- il-td3: td3-lstm plus a frozen behaviour-cloned actor; both propose, critic Q1 scores both, the higher Q is
  executed (in training and in the exported policy). Executed transitions go to the replay buffer and TD3 trains
  on them; the TD target uses the TD3 target actor only (the IL actor is not trained here). Our addition
  (``warm_start``): the TD3-LSTM actor starts as a clone of the same demonstrations and is held for
  ``critic_warmup`` critic updates.
Losses (the issue's): critic smooth_l1(Q1, y) + smooth_l1(Q2, y), y = reward_scale * r + gamma (1 - terminated)
min(Q1', Q2'); actor -mean Q1(s, pi(s)), except IL-TD3 with ``il_regularization`` alpha > 0 (the default), whose
actor loss is -alpha Q1 / mean|Q1| + (pi - pi_IL)^2 (``actor_loss``).
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional

from iltd3_nav.agents.config import AgentConfig, agent_network_configs
from iltd3_nav.agents.replay import Batch
from iltd3_nav.models import Actor, Critic


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- tau * source + (1 - tau) * target (Polyak averaging)."""
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters(), strict=True):
            t.lerp_(s, tau)


def with_exploration_noise(action: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """``action`` plus Gaussian noise of ``std``, clipped to the action box [-1, 1] (float32, as executed)."""
    return np.clip(action + rng.normal(0.0, std, action.shape), -1.0, 1.0).astype(np.float32)


class ActorCritic:
    """The networks, optimisers and update rule of one of ddpg / td3 / td3-lstm / il-td3."""

    def __init__(self, config: AgentConfig, il_actor: Actor | None = None) -> None:
        if config.algorithm == "il":
            raise ValueError("il has no critic: train it with iltd3_nav.agents.bc")
        if (config.algorithm == "il-td3") != (il_actor is not None):
            raise ValueError("il-td3, and only il-td3, needs a trained IL actor")
        self.config = config
        nets = agent_network_configs(config)
        self.network_configs = nets
        self.actor = Actor(nets["actor"])
        self.critics = nn.ModuleList(Critic(nets["critic"]) for _ in range(2 if config.twin else 1))
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_targets = copy.deepcopy(self.critics).requires_grad_(False)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.lr)
        self.critic_optimizer = torch.optim.Adam(self.critics.parameters(), lr=config.lr)
        self.il_actor = None if il_actor is None else il_actor.eval().requires_grad_(False)
        self.updates = 0
        self.actor_frozen_until = 0
        """Update count before which the actor is held (``warm_start``)."""

    def warm_start(self, actor: Actor) -> None:
        """Start the actor (and its target) from ``actor``'s weights and hold it for ``critic_warmup`` updates."""
        self.actor.load_state_dict(actor.state_dict())
        self.actor_target.load_state_dict(actor.state_dict())
        self.actor_frozen_until = self.updates + self.config.critic_warmup

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def propose(self, seq: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
        """Actions to execute (B, A), and (B,) bool: True where IL-TD3's critic preferred the IL proposal.

        Ties go to the IL actor, as in the exported policy (argmax over [IL, TD3] picks the first).
        """
        action = self.actor(seq, valid)
        if self.il_actor is None:
            return action, torch.zeros(len(action), dtype=torch.bool)
        il_action = self.il_actor(seq, valid)
        q_il, q_rl = self.critics[0](seq.repeat(2, 1, 1), valid.repeat(2, 1),
                                     torch.cat([il_action, action])).chunk(2)
        use_il = q_il >= q_rl
        return torch.where(use_il[:, None], il_action, action), use_il

    def explore(self, seq: Tensor, valid: Tensor, rng: np.random.Generator
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Executed actions with Gaussian exploration noise (clipped to [-1, 1]), the IL-preferred mask, and the
        proposals before the noise."""
        action, use_il = self.propose(seq, valid)
        proposal = action.numpy()
        return with_exploration_noise(proposal, self.config.exploration_noise, rng), use_il.numpy(), proposal

    # ------------------------------------------------------------------ learning
    @torch.no_grad()
    def td_target(self, batch: Batch) -> Tensor:
        """y = scale * r + gamma (1 - terminated) min_k Q_k'(s', a'), a' = pi'(s') (+ clipped noise for TD3)."""
        c = self.config
        next_action = self.actor_target(batch.next_seq, batch.next_valid)
        if c.twin:
            noise = (torch.randn_like(next_action) * c.policy_noise).clamp(-c.noise_clip, c.noise_clip)
            next_action = (next_action + noise).clamp(-1.0, 1.0)
        next_q = torch.stack([q(batch.next_seq, batch.next_valid, next_action) for q in self.critic_targets])
        return c.reward_scale * batch.reward + c.gamma * (1.0 - batch.terminated) * next_q.min(dim=0).values

    def update(self, batch: Batch) -> dict[str, float]:
        """One critic step; every ``policy_delay`` (TD3) or every (DDPG) step also the actor and the targets."""
        c = self.config
        y = self.td_target(batch)
        qs = [q(batch.seq, batch.valid, batch.action) for q in self.critics]
        critic_loss = sum(functional.smooth_l1_loss(q, y) for q in qs)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optimizer.step()
        self.updates += 1
        stats = {"critic_loss": critic_loss.item(), "q": qs[0].detach().mean().item(), "actor_loss": float("nan")}
        if self.updates % (c.policy_delay if c.twin else 1) == 0:
            if self.updates > self.actor_frozen_until:
                actor_loss = self.actor_loss(batch)
                self.actor_optimizer.zero_grad(set_to_none=True)
                actor_loss.backward()
                self.actor_optimizer.step()
                soft_update(self.actor_target, self.actor, c.tau)
                stats["actor_loss"] = actor_loss.item()
            soft_update(self.critic_targets, self.critics, c.tau)
        return stats

    def actor_loss(self, batch: Batch) -> Tensor:
        """-mean Q1(s, pi(s)); with ``il_regularization`` alpha (il-td3) the TD3+BC form (Fujimoto and Gu 2021)
        with the IL actor's action as the anchor: -alpha Q / mean|Q| + mean (pi(s) - pi_IL(s))^2."""
        action = self.actor(batch.seq, batch.valid)
        q = self.critics[0](batch.seq, batch.valid, action)
        alpha = self.config.il_regularization
        if self.il_actor is None or alpha <= 0:
            return -q.mean()
        with torch.no_grad():
            anchor = self.il_actor(batch.seq, batch.valid)
        return -alpha * q.mean() / q.abs().mean().detach().clamp_min(1e-6) + functional.mse_loss(action, anchor)

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(), "critics": self.critics.state_dict(),
            "actor_target": self.actor_target.state_dict(), "critic_targets": self.critic_targets.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(), "updates": self.updates,
            "actor_frozen_until": self.actor_frozen_until,
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "critics", "actor_target", "critic_targets", "actor_optimizer", "critic_optimizer"):
            getattr(self, name).load_state_dict(state[name])
        self.updates = int(state["updates"])
        self.actor_frozen_until = int(state.get("actor_frozen_until", 0))
