"""Networks: shapes, bounds, and the masked window LSTM the streaming runtime depends on."""

import pytest
import torch
from torch import nn

from iltd3_nav.models import Actor, Critic, HistoryEncoder, NetworkConfig, mlp

RECURRENT = NetworkConfig(hidden=(32, 32), lstm_hidden=16, history=5)
FEED_FORWARD = NetworkConfig(hidden=(32, 32))


def test_left_padding_equals_running_only_the_valid_steps():
    torch.manual_seed(0)
    encoder = HistoryEncoder(38, 16)
    seq = torch.randn(3, 5, 38)
    valid = torch.tensor([[True] * 5, [False, False, True, True, True], [False] * 4 + [True]])
    out = encoder(seq, valid)
    for row, first in enumerate([0, 2, 4]):
        alone = encoder(seq[row:row + 1, first:], torch.ones(1, 5 - first, dtype=torch.bool))
        torch.testing.assert_close(out[row], alone[0])
    # Padding content must not leak into the summary.
    noisy = seq.clone()
    noisy[1, :2] = 100.0
    torch.testing.assert_close(encoder(noisy, valid)[1], out[1])


@pytest.mark.parametrize("config", [RECURRENT, FEED_FORWARD], ids=["lstm", "mlp"])
def test_actor_and_critic_shapes_and_bounds(config):
    torch.manual_seed(1)
    seq = torch.randn(7, config.history, 38) * 10
    valid = torch.ones(7, config.history, dtype=torch.bool)
    action = Actor(config)(seq, valid)
    assert action.shape == (7, 2) and action.abs().max() <= 1.0
    q = Critic(config)(seq, valid, action)
    assert q.shape == (7,) and torch.isfinite(q).all()


def test_feed_forward_networks_read_only_the_newest_state():
    torch.manual_seed(2)
    actor = Actor(FEED_FORWARD)
    seq = torch.randn(4, 1, 38)
    torch.testing.assert_close(actor(seq, torch.ones(4, 1, dtype=torch.bool)),
                               torch.tanh(actor.head(seq[:, -1])))


def test_config_round_trip_and_rejects_history_without_lstm():
    assert NetworkConfig.from_dict(RECURRENT.to_dict()) == RECURRENT
    with pytest.raises(ValueError, match="history > 1"):
        NetworkConfig(history=4, lstm_hidden=0)


def test_fused_cells_compute_each_cell_side_by_side():
    from iltd3_nav.models import fuse_cells

    torch.manual_seed(3)
    cells = [torch.nn.LSTMCell(38, 16), torch.nn.LSTMCell(38, 8)]
    fused = fuse_cells(cells)
    x, h, c = torch.randn(4, 38), torch.randn(4, 24), torch.randn(4, 24)
    fh, fc = fused(x, (h, c))
    for cell, part in zip(cells, (slice(0, 16), slice(16, 24)), strict=True):
        eh, ec = cell(x, (h[:, part], c[:, part]))
        torch.testing.assert_close(fh[:, part], eh)
        torch.testing.assert_close(fc[:, part], ec)


def test_history_encoder_is_an_lstm_from_a_zero_state_returning_its_last_hidden_state():
    torch.manual_seed(4)
    encoder = HistoryEncoder(38, 16)
    lstm = nn.LSTM(38, 16, batch_first=True)
    with torch.no_grad():
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
            getattr(lstm, f"{name}_l0").copy_(getattr(encoder.cell, name))
    seq = torch.randn(3, 5, 38)
    _, (h, _) = lstm(seq)
    torch.testing.assert_close(encoder(seq, torch.ones(3, 5, dtype=torch.bool)), h[0])


def test_recurrent_heads_see_the_lstm_summary_then_the_newest_state():
    torch.manual_seed(5)
    actor, critic = Actor(RECURRENT), Critic(RECURRENT)
    seq, action = torch.randn(4, 5, 38), torch.rand(4, 2) * 2 - 1
    valid = torch.tensor([[True] * 5, [False, True, True, True, True], [False] * 4 + [True], [True] * 5])
    torch.testing.assert_close(actor(seq, valid),
                               torch.tanh(actor.head(torch.cat([actor.encoder(seq, valid), seq[:, -1]], -1))))
    features = torch.cat([critic.encoder(seq, valid), seq[:, -1], action], -1)
    torch.testing.assert_close(critic(seq, valid, action), critic.head(features).squeeze(-1))


def test_mlp_puts_a_relu_between_layers_and_none_after_the_last():
    net = mlp([5, 4, 3, 2])
    assert [type(layer) for layer in net] == [nn.Linear, nn.ReLU, nn.Linear, nn.ReLU, nn.Linear]
    assert [(layer.in_features, layer.out_features) for layer in net[::2]] == [(5, 4), (4, 3), (3, 2)]
