"""Hyper-parameters in one place: the paper's Table 1 defaults, plus the choices the paper leaves open."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from iltd3_nav.models import NetworkConfig

ALGORITHMS = ("il", "ddpg", "td3", "td3-lstm", "il-td3")


def check_algorithm(algorithm: str) -> None:
    """Raise ValueError for a name that is not one of ``ALGORITHMS``."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; expected one of {', '.join(ALGORITHMS)}")


@dataclass(frozen=True)
class AgentConfig:
    """Everything an agent needs; ``algorithm`` switches the TD3 tricks and the history on or off."""

    algorithm: str = "il-td3"
    # Paper, Table 1.
    gamma: float = 0.99
    lr: float = 5e-4
    buffer_size: int = 50_000
    batch_size: int = 80
    exploration_noise: float = 0.2
    tau: float = 3e-3
    # TD3's usual values (Fujimoto et al. 2018), as the issue asks.
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    # Left open by the paper: our choices.
    reward_scale: float = 0.01
    """Rewards (+2500 / -2000 at episode ends) are scaled for the critics so Q stays O(10) under smooth L1."""
    learning_starts: int = 2000
    """Transitions collected before the first update: uniform random actions, or IL-TD3's IL actor + noise."""
    updates_per_step: float = 0.25
    """Gradient updates per collected transition (a 2-core budget; CleanRL uses 1)."""
    history: int = 4
    hidden: tuple[int, ...] = (128, 128)
    lstm_hidden: int = 64
    warm_start: bool = True
    """il-td3: the TD3-LSTM actor starts as a behaviour clone (with history) of the IL demonstrations, and the
    replay buffer starts with their transitions, so both proposals are sensible from the first episode."""
    critic_warmup: int = 2000
    """il-td3 with warm_start: critic-only updates before the actor's first (a fresh critic's gradient would
    undo the warm start)."""
    il_regularization: float = 2.5
    """il-td3: alpha of a TD3+BC-style actor loss, -alpha Q / mean|Q| + (pi - pi_IL)^2, which keeps the TD3-LSTM
    actor near the IL actor unless the critic clearly prefers otherwise (0: the paper's plain actor loss). 2.5 is
    TD3+BC's alpha; without the anchor the warm-started actor collapsed within ~30 episodes of its first update."""
    bc_lr: float = 1e-3
    bc_epochs: int = 30
    bc_batch_size: int = 256
    il_lstm: bool = False
    """il, il-td3: the IL actor also reads the last ``history`` states through an LSTM (False: the paper's
    feed-forward clone of one state). One state cannot tell a disc coming at the robot from one moving away;
    a window of them can, and the runtime already keeps it for the TD3-LSTM actor."""
    bc_mode_width: float = 0.0
    """0: clone by MSE (the paper's L(theta)), which learns the mean of the teacher's actions in a state. > 0:
    a mode-seeking loss of this width (``bc.imitation_loss``): where the teacher turns hard left in some
    visits of a state and hard right in others, MSE learns "do not turn"; this commits to one of them."""
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_algorithm(self.algorithm)
        if self.il_lstm and self.algorithm not in ("il", "il-td3"):
            raise ValueError(f"il_lstm is an option of the IL actor: {self.algorithm} has none")

    @property
    def twin(self) -> bool:
        """TD3 and its descendants use twin critics, target smoothing and delayed actor updates; DDPG does not."""
        return self.algorithm != "ddpg"

    @property
    def recurrent(self) -> bool:
        return self.algorithm in ("td3-lstm", "il-td3")

    @property
    def window(self) -> int:
        """States per sample the networks see: H for the LSTM variants (and an LSTM IL actor), 1 otherwise."""
        return self.history if self.recurrent or (self.il_lstm and self.algorithm == "il") else 1

    def to_dict(self) -> dict:
        data = asdict(self)
        data["hidden"] = list(self.hidden)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> AgentConfig:
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        if "hidden" in values:
            values["hidden"] = tuple(values["hidden"])
        return cls(**values)


def network_configs(algorithm: str, *, history: int = 4, hidden: tuple[int, ...] = (128, 128),
                    lstm_hidden: int = 64, obs_dim: int = NetworkConfig.obs_dim, act_dim: int = 2,
                    il_lstm: bool = False) -> dict[str, NetworkConfig]:
    """The networks ``algorithm`` trains, by name: ``il_actor`` (BC; feed-forward unless ``il_lstm``), ``actor``
    and ``critic``."""
    check_algorithm(algorithm)
    feed_forward = NetworkConfig(obs_dim, act_dim, tuple(hidden), 0, 1)
    recurrent = NetworkConfig(obs_dim, act_dim, tuple(hidden), lstm_hidden, history)
    rl = recurrent if algorithm in ("td3-lstm", "il-td3") else feed_forward
    configs: dict[str, NetworkConfig] = {}
    if algorithm in ("il", "il-td3"):
        configs["il_actor"] = recurrent if il_lstm else feed_forward
    if algorithm != "il":
        configs["actor"] = rl
        configs["critic"] = rl
    return configs


def il_network(config: AgentConfig) -> NetworkConfig:
    """The IL actor ``config`` clones (whatever its algorithm: BC itself needs no critic)."""
    return network_configs("il", history=config.history, hidden=config.hidden, lstm_hidden=config.lstm_hidden,
                           il_lstm=config.il_lstm)["il_actor"]


def agent_network_configs(config: AgentConfig) -> dict[str, NetworkConfig]:
    return network_configs(config.algorithm, history=config.history, hidden=config.hidden,
                           lstm_hidden=config.lstm_hidden, il_lstm=config.il_lstm)
