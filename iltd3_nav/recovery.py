"""A rotate-in-place recovery that a policy carries with it (``iltd3 train --recovery``), ROS-free.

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

import math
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
    observations at ``stamp`` and returns the actions to execute and where the rule overrode the proposal.

    Each robot's timers are Python floats and a call steps them one robot at a time: the robot runs it once per
    decision with one env, where numpy's per-call cost on 1-element arrays (~1-2 us a call, ~20 calls) was a
    sixth of the whole decision, and a Python loop over training's 8-50 envs costs microseconds beside a
    simulator step. The arithmetic is numpy's float64 (the same IEEE operations), and the standing band is
    compared in the proposals' precision, as numpy compares an array with a Python float (float32 proposals: a
    float32-rounded band)."""

    def __init__(self, num_envs: int, config: RecoveryConfig | None = None, limits: ActionLimits | None = None,
                 spec: ObservationSpec | None = None) -> None:
        self.config = config or RecoveryConfig()
        self.limits = limits or ActionLimits()
        self.spec = spec or ObservationSpec()
        self._side_sign = np.sign(np.sin(sector_centers(self.spec.sectors)))  # +1 left of the heading, -1 right
        # thresholds in normalised action units, so a call compares instead of converting (to_normalized clips
        # to the limits: without reverse the band starts at v_min, and v = 0 turns in place at the slowest v
        # the limits allow)
        band = self.limits.to_normalized(np.array([-self.config.stand_speed, self.config.stand_speed]), 0.0)[:, 0]
        self._standing_bands = {np.dtype(dtype): tuple(band.astype(dtype).tolist())
                                for dtype in (np.float32, np.float64)}
        self._turning_v = float(self.limits.to_normalized(0.0, 0.0)[0])
        self._standing_since = [math.nan] * num_envs  # NaN: not standing
        self._recover_until = [-math.inf] * num_envs
        self._turn = [1.0] * num_envs

    def reset(self, envs: np.ndarray | None = None) -> None:
        """Forget the state of ``envs`` (a mask or indices; all when None): a new episode or goal."""
        for k in np.arange(len(self._turn))[slice(None) if envs is None else envs].ravel().tolist():
            self._standing_since[k], self._recover_until[k], self._turn[k] = math.nan, -math.inf, 1.0

    def __call__(self, proposals: np.ndarray, obs: np.ndarray, stamp: np.ndarray | float,
                 executed: np.ndarray | None = None, held: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Normalised actions (E, 2) to execute and the mask (E,) of those the rule chose, for the policy's
        ``proposals`` (E, 2), normalised observations ``obs`` (E, spec.size) and their times ``stamp`` (s).
        ``executed``: what would be executed instead of the proposals where the rule does not act (training's
        noisy actions); default the proposals. ``held`` (E,): where a safety layer stopped the last command's
        motion, which counts as standing; default none."""
        c, count = self.config, len(proposals)
        if count != len(self._turn):
            raise ValueError(f"{count} proposals for a rule of {len(self._turn)} robots")
        stamps = ([float(stamp)] * count if isinstance(stamp, float | int)  # the robot's call: skip numpy's broadcast
                  else np.broadcast_to(np.asarray(stamp, np.float64), (count,)).tolist())
        speeds = proposals[:, 0].tolist()
        holds = [False] * count if held is None else np.broadcast_to(held, (count,)).tolist()
        lowest, below = self._standing_bands.get(proposals.dtype, self._standing_bands[np.dtype(np.float64)])
        executed = np.array(proposals if executed is None else executed, dtype=np.float32, copy=True)
        active = np.zeros(count, dtype=bool)
        for k, (now, speed, stopped) in enumerate(zip(stamps, speeds, holds, strict=True)):
            if lowest <= speed < below or stopped:  # |v| < stand_speed, or a safety layer held it
                since = self._standing_since[k]
                since = self._standing_since[k] = now if math.isnan(since) else min(since, now)
                if now >= self._recover_until[k] - TIME_TOLERANCE and now - since >= c.stuck_time - TIME_TOLERANCE:
                    ranges = np.minimum(obs[k, :self.spec.sectors] * self.spec.max_range, c.side_range)
                    self._turn[k] = float(np.sign(ranges @ self._side_sign + 1e-9))
                    self._recover_until[k] = now + c.recovery_time
            else:
                self._standing_since[k] = math.nan
            if now < self._recover_until[k] - TIME_TOLERANCE:
                self._standing_since[k] = math.nan
                executed[k, 0], executed[k, 1] = self._turning_v, self._turn[k]  # w = turn * w_max, normalised
                active[k] = True
        return executed, active
