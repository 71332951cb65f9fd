"""A rotate-in-place recovery that a policy carries with it (``iltd3 train --recovery``), ROS-free and vectorised.

Why: the DWA teacher gets out of dead ends (a wall between the robot and its goal) by a rotate recovery driven by
how long it has stood, state that no single observation shows, so a clone of its labels parks where the teacher
would have turned. With ``--recovery`` the teacher labels without its own recovery, this rule runs beside the
clone in training and in the exported policy (the runtime applies it after every decision), and the pairs in
which it acted are left out of the cloning: the clone learns what is a function of what it sees, and the rule
keeps the memory.

The rule, in time rather than control steps so that it works at any scan rate: a proposal slower than
``stand_speed`` for ``stuck_time`` seconds starts ``recovery_time`` seconds of turning in place at full rate
towards the more open side of the sectors (ranges capped at ``side_range``; about the side DWA would pick), after
which the proposals drive again. It judges the policy's intent: in training, where noise is added to what is
executed, it reads the proposal before the noise, as it will on the robot. On the robot a safety layer may
also hold a proposal that drives (the navigator's emergency stop in front of an obstacle): a held step counts
as standing (``held``), so the robot turns away after ``stuck_time`` instead of proposing into the obstacle for
ever. DWA keeps its own step-counted recovery (``iltd3_nav.sim.dwa``): that baseline's figures depend on it bit
for bit.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from iltd3_nav.perception import ObservationSpec, sector_centers
from iltd3_nav.sim.robot import ActionLimits

TIME_TOLERANCE = 1e-6
"""Stamps are sums of periods; a threshold reached up to this many seconds early counts as reached."""


@dataclass(frozen=True)
class RecoveryConfig:
    """The rule's settings (exported models record them; defaults match DWA's 10 standing steps, 15 turning)."""

    stand_speed: float = 0.05
    """m/s: a proposal slower than this counts as standing."""
    stuck_time: float = 0.9
    """s standing (10 control steps of 0.1 s, the first at 0) before a recovery starts."""
    recovery_time: float = 1.5
    """s of turning in place (15 control steps)."""
    side_range: float = 3.0
    """m: ranges are capped here when choosing the more open side."""

    def __post_init__(self) -> None:
        if not (self.stand_speed >= 0 and self.stuck_time >= 0 and self.recovery_time > 0 and self.side_range > 0):
            raise ValueError(f"invalid recovery settings {self}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> RecoveryConfig:
        return cls(**{k: float(data[k]) for k in ("stand_speed", "stuck_time", "recovery_time", "side_range")})


class RotateRecovery:
    """The rule for ``num_envs`` robots at once (the runtime uses one): ``__call__`` takes their proposals and
    observations at ``stamp`` and returns the actions to execute and where the rule overrode the proposal."""

    def __init__(self, num_envs: int, config: RecoveryConfig | None = None, limits: ActionLimits | None = None,
                 spec: ObservationSpec | None = None) -> None:
        self.config = config or RecoveryConfig()
        self.limits = limits or ActionLimits()
        self.spec = spec or ObservationSpec()
        self._side_sign = np.sign(np.sin(sector_centers(self.spec.sectors)))  # +1 left of the heading, -1 right
        # thresholds in normalised action units, so a call compares instead of converting (the robot's budget
        # for a whole decision is 100 us)
        # (to_normalized clips to the limits: without reverse the band starts at v_min, and v = 0 turns in place
        # at the slowest v the limits allow)
        self._standing_band = tuple(float(a) for a in self.limits.to_normalized(
            np.array([-self.config.stand_speed, self.config.stand_speed]), 0.0)[:, 0])
        self._turning_v = float(self.limits.to_normalized(0.0, 0.0)[0])
        self._standing_since = np.full(num_envs, np.nan)
        self._recover_until = np.full(num_envs, -np.inf)
        self._turn = np.ones(num_envs)

    def reset(self, envs: np.ndarray | None = None) -> None:
        """Forget the state of ``envs`` (a mask or indices; all when None): a new episode or goal."""
        envs = slice(None) if envs is None else envs
        self._standing_since[envs] = np.nan
        self._recover_until[envs] = -np.inf
        self._turn[envs] = 1.0

    def __call__(self, proposals: np.ndarray, obs: np.ndarray, stamp: np.ndarray | float,
                 executed: np.ndarray | None = None, held: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Normalised actions (E, 2) to execute and the mask (E,) of those the rule chose, for the policy's
        ``proposals`` (E, 2), normalised observations ``obs`` (E, spec.size) and their times ``stamp`` (s).
        ``executed``: what would be executed instead of the proposals where the rule does not act (training's
        noisy actions); default the proposals. ``held`` (E,): where a safety layer stopped the last command's
        motion, which counts as standing; default none."""
        c = self.config
        stamp = np.asarray(stamp, dtype=np.float64)
        lowest, below = self._standing_band
        standing = (proposals[:, 0] >= lowest) & (proposals[:, 0] < below)  # |v| < stand_speed
        if held is not None:
            standing |= held
        since = self._standing_since
        self._standing_since = np.where(standing, np.fmin(since, stamp), np.nan)  # fmin: NaN (not standing) -> now
        start = standing & (stamp >= self._recover_until - TIME_TOLERANCE) & (
            stamp - self._standing_since >= c.stuck_time - TIME_TOLERANCE)
        if start.any():
            ranges = np.minimum(obs[start, :self.spec.sectors] * self.spec.max_range, c.side_range)
            self._turn[start] = np.sign(ranges @ self._side_sign + 1e-9)
            self._recover_until[start] = (np.broadcast_to(stamp, start.shape)[start] + c.recovery_time)
        active = stamp < self._recover_until - TIME_TOLERANCE
        executed = np.array(proposals if executed is None else executed, dtype=np.float32, copy=True)
        if active.any():
            self._standing_since[active] = np.nan
            executed[active, 0] = self._turning_v
            executed[active, 1] = self._turn[active]  # w = turn * w_max, normalised
        return executed, active
