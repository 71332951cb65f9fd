"""Networks of every algorithm: feed-forward or LSTM-over-history actors and critics, and the exported policy.

All networks take a window of the last H normalised states, ``seq`` of shape (B, H, obs_dim) with the newest
state last, plus ``valid`` (B, H): False marks steps before the episode began (left padding). Feed-forward
networks (H = 1 or ``lstm_hidden = 0``) read only ``seq[:, -1]``.

Why the LSTM runs cell by cell from a zero state over exactly the window: the robot must decide in well under
100 us, so the exported policy cannot re-run an H-step LSTM per decision. It instead keeps H staggered LSTM
states, one restarted at every control step; advancing all H of them is one batched cell call per decision,
and the one restarted H-1 steps ago has seen exactly the window training used. Training with a zero state per
window (masked at episode starts) is therefore bit-for-bit what the runtime computes (``StreamingPolicy``).
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn


@dataclass(frozen=True)
class NetworkConfig:
    """Sizes shared by an algorithm's actors and critics (the paper gives none; these are our choices)."""

    obs_dim: int = 38
    act_dim: int = 2
    hidden: tuple[int, ...] = (128, 128)
    lstm_hidden: int = 0
    """0: feed-forward on the current state; > 0: an LSTM of this width over the last ``history`` states."""
    history: int = 1

    def __post_init__(self) -> None:
        if self.history < 1 or self.lstm_hidden < 0 or (self.history > 1 and self.lstm_hidden == 0):
            raise ValueError(f"bad network config {self}: history > 1 needs lstm_hidden > 0")

    @property
    def recurrent(self) -> bool:
        return self.lstm_hidden > 0

    def to_dict(self) -> dict:
        data = asdict(self)
        data["hidden"] = list(self.hidden)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> NetworkConfig:
        return cls(**{**data, "hidden": tuple(data["hidden"])})


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(fan_in, fan_out))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class HistoryEncoder(nn.Module):
    """LSTM cell run over a window from a zero state; padded (invalid) steps keep the state at zero."""

    def __init__(self, obs_dim: int, hidden: int) -> None:
        super().__init__()
        self.cell = nn.LSTMCell(obs_dim, hidden)

    def forward(self, seq: Tensor, valid: Tensor) -> Tensor:
        batch = seq.shape[0]
        h = seq.new_zeros(batch, self.cell.hidden_size)
        c = seq.new_zeros(batch, self.cell.hidden_size)
        for t in range(seq.shape[1]):
            h_next, c_next = self.cell(seq[:, t], (h, c))
            keep = valid[:, t].unsqueeze(-1).to(seq.dtype)
            h, c = h_next * keep, c_next * keep
        return h


class Actor(nn.Module):
    """pi(window) -> normalised action in [-1, 1]^act_dim; head sees [LSTM summary, current state]."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.encoder = HistoryEncoder(config.obs_dim, config.lstm_hidden) if config.recurrent else None
        self.head = mlp([config.obs_dim + config.lstm_hidden, *config.hidden, config.act_dim])

    def forward(self, seq: Tensor, valid: Tensor) -> Tensor:
        features = seq[:, -1]
        if self.encoder is not None:
            features = torch.cat([self.encoder(seq, valid), features], dim=-1)
        return torch.tanh(self.head(features))


class Critic(nn.Module):
    """Q(window, action); the action enters the head beside the LSTM summary and the current state."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.encoder = HistoryEncoder(config.obs_dim, config.lstm_hidden) if config.recurrent else None
        self.head = mlp([config.obs_dim + config.lstm_hidden + config.act_dim, *config.hidden, 1])

    def forward(self, seq: Tensor, valid: Tensor, action: Tensor) -> Tensor:
        features = seq[:, -1]
        if self.encoder is not None:
            features = torch.cat([self.encoder(seq, valid), features], dim=-1)
        return self.head(torch.cat([features, action], dim=-1)).squeeze(-1)


class StreamingPolicy(nn.Module):
    """The exported decision step: proposer actors, optionally a critic that executes the higher-Q proposal.

    ``forward(obs, state, out_slot)`` advances every recurrent network's H staggered LSTM states by ``obs``
    and decides from slot ``out_slot`` (the one that has now seen the whole window). ``state`` has shape
    (networks, 2, H, width): h and c per network (actors in order, then the critic); feed-forward networks
    carry an unused entry. The caller zeroes the restarting slot and picks ``out_slot``
    (``iltd3_nav.runtime``). Returns the action, the advanced state and the proposals' Q values (empty
    without a critic).
    """

    def __init__(self, actors: list[Actor], critic: Critic | None, history: int, width: int) -> None:
        super().__init__()
        self.actors = nn.ModuleList(actors)
        self.critic = critic
        self.history = history
        self.width = max(width, 1)

    @torch.jit.export
    def initial_state(self) -> Tensor:
        networks = len(self.actors) + (0 if self.critic is None else 1)
        return torch.zeros(networks, 2, self.history, self.width)

    def forward(self, obs: Tensor, state: Tensor, out_slot: int) -> tuple[Tensor, Tensor, Tensor]:
        slots = obs.unsqueeze(0).expand(self.history, obs.shape[0])
        advanced: list[Tensor] = []
        proposals: list[Tensor] = []
        index = 0
        for actor in self.actors:
            features = obs
            if actor.encoder is not None:
                h, c = actor.encoder.cell(slots, (state[index, 0], state[index, 1]))
                advanced.append(torch.stack([h, c]))
                features = torch.cat([h[out_slot], obs])
            else:
                advanced.append(state[index])
            proposals.append(torch.tanh(actor.head(features)))
            index += 1
        critic = self.critic
        if critic is None:
            return proposals[0], torch.stack(advanced), torch.empty(0)
        features = obs
        if critic.encoder is not None:
            h, c = critic.encoder.cell(slots, (state[index, 0], state[index, 1]))
            advanced.append(torch.stack([h, c]))
            features = torch.cat([h[out_slot], obs])
        else:
            advanced.append(state[index])
        actions = torch.stack(proposals)
        scored = torch.cat([features.unsqueeze(0).expand(actions.shape[0], features.shape[0]), actions], 1)
        q = critic.head(scored).squeeze(-1)
        return actions[int(torch.argmax(q))], torch.stack(advanced), q
