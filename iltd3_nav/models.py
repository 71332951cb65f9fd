"""Networks of every algorithm: feed-forward or LSTM-over-history actors and critics, and the exported policy.

All networks take a window of the last H normalised states, ``seq`` of shape (B, H, obs_dim) with the newest
state last, plus ``valid`` (B, H): False marks steps before the episode began (left padding). Feed-forward
networks (``lstm_hidden = 0``) read only ``seq[:, -1]``.

Why the LSTM runs cell by cell from a zero state over exactly the window: the robot must decide in well under
100 us, so the exported policy cannot re-run an H-step LSTM per decision. It instead keeps H staggered LSTM
states, one restarted at every control step; advancing all H of them is one batched cell call per decision
(the actor's and the critic's cells fused into one), and the one restarted H-1 steps ago has seen exactly the
window training used. Training with a zero state per
window (masked at episode starts) is therefore bit-for-bit what the runtime computes (``StreamingPolicy``).
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from iltd3_nav.perception import ObservationSpec


@dataclass(frozen=True)
class NetworkConfig:
    """Sizes shared by an algorithm's actors and critics (the paper gives none; these are our choices)."""

    obs_dim: int = ObservationSpec().size  # 36 sectors + goal distance and angle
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
        self.config = config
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


def fuse_cells(cells: list[nn.LSTMCell]) -> nn.LSTMCell:
    """One LSTM cell computing several same-input cells at once: their hidden states side by side.

    Gate rows are interleaved per gate (PyTorch orders them i, f, g, o) and the recurrent weights are block
    diagonal, so each part of the fused state is exactly its own cell's; one cell call instead of several.
    """
    inputs, widths = cells[0].input_size, [c.hidden_size for c in cells]
    fused = nn.LSTMCell(inputs, sum(widths))
    total = sum(widths)
    with torch.no_grad():
        for tensor in (fused.weight_ih, fused.weight_hh, fused.bias_ih, fused.bias_hh):
            tensor.zero_()
        offset = 0
        for cell, width in zip(cells, widths, strict=True):
            for gate in range(4):
                src = slice(gate * width, (gate + 1) * width)
                dst = slice(gate * total + offset, gate * total + offset + width)
                fused.weight_ih[dst] = cell.weight_ih[src]
                fused.weight_hh[dst, offset:offset + width] = cell.weight_hh[src]
                fused.bias_ih[dst] = cell.bias_ih[src]
                fused.bias_hh[dst] = cell.bias_hh[src]
            offset += width
    return fused


class StreamingPolicy(nn.Module):
    """The exported decision step: proposer actors, optionally a critic that executes the higher-Q proposal.

    ``forward(obs, state, step)`` applies ``obs`` as control step ``step`` (0 at the episode start) to the
    H staggered LSTM states ``state`` (2, H, width): it restarts slot ``step % H`` from zero, advances all
    slots by one fused cell call (every recurrent network's cell side by side, ``fuse_cells``) and decides
    from slot ``max(0, step - H + 1) % H``, the one that has seen exactly the window training used. Returns
    the action, the advanced state and the proposals' Q values (empty without a critic). The caller
    (``iltd3_nav.runtime``) keeps the states of the last closed step and decides when steps advance.
    """

    def __init__(self, actors: list[Actor], critic: Critic | None, history: int) -> None:
        super().__init__()
        networks = [*actors, *([critic] if critic is not None else [])]
        cells = [n.encoder.cell for n in networks if n.encoder is not None]
        self.cell = fuse_cells(cells) if cells else None
        offsets, widths, offset = [], [], 0
        for network in networks:
            width = 0 if network.encoder is None else network.encoder.cell.hidden_size
            offsets.append(offset)
            widths.append(width)
            offset += width
        self.offsets, self.widths = offsets, widths
        self.heads = nn.ModuleList([actor.head for actor in actors])
        self.critic_head = None if critic is None else critic.head
        self.history = history
        self.width = max(offset, 1)

    @torch.jit.export
    def initial_state(self) -> Tensor:
        return torch.zeros(2, self.history, self.width)

    def forward(self, obs: Tensor, state: Tensor, step: int) -> tuple[Tensor, Tensor, Tensor]:
        summary = obs.new_zeros(0)
        cell = self.cell
        if cell is not None:
            keep = (torch.arange(self.history) != step % self.history).to(obs.dtype).unsqueeze(1)
            h, c = cell(obs.unsqueeze(0).expand(self.history, obs.shape[0]), (state[0] * keep, state[1] * keep))
            state = torch.stack([h, c])
            summary = h[max(0, step - self.history + 1) % self.history]
        proposals: list[Tensor] = []
        for i, head in enumerate(self.heads):
            features = torch.cat([summary[self.offsets[i]:self.offsets[i] + self.widths[i]], obs])
            proposals.append(torch.tanh(head(features)))
        critic_head = self.critic_head
        if critic_head is None:
            return proposals[0], state, obs.new_zeros(0)
        k = len(self.heads)
        features = torch.cat([summary[self.offsets[k]:self.offsets[k] + self.widths[k]], obs])
        actions = torch.stack(proposals)
        scored = torch.cat([features.unsqueeze(0).expand(actions.shape[0], features.shape[0]), actions], 1)
        q = critic_head(scored).squeeze(-1)
        return actions[int(torch.argmax(q))], state, q
