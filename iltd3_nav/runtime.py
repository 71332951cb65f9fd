"""Run an exported policy on a robot: raw scan + pose + goal -> (v, w) in SI units. ROS-free, no training code.

``NavigationPolicy`` owns the observation history and samples it at the model's control period whatever the
scan rate. Steps are opened at period boundaries (t0, t0 + T, t0 + 2T, ...): the scan that opens a step is the
history entry for that step, as in training, where the simulator observed every T seconds. Every ``act`` still
decides from the freshest scan: between boundaries it stands in for the open step's entry (tentatively, not
committed). A lidar slower than 1/T holds its last scan across the boundaries it skipped. A stamp that jumps
back by more than one period (a replayed bag, a reset sim clock) restarts the history.
"""

from __future__ import annotations

import json
import math
import warnings
import zipfile
from pathlib import Path

import numpy as np
import torch

from iltd3_nav.perception import (
    AboveMaxMeaning,
    ObservationSpec,
    ZeroMeaning,
    abstract_scan,
    goal_features,
    normalize_observation,
)
from iltd3_nav.sim.robot import ActionLimits

FORMAT_VERSIONS = (2,)
"""Exported-model format versions this runtime can run."""
METADATA_FILE = "metadata.json"
BOUNDARY_TOLERANCE = 0.1
"""A scan up to this fraction of a period early still opens the next step (stamps jitter)."""


class ModelError(ValueError):
    """A model file that cannot be used: missing, corrupt, not an exported policy, or an unknown format."""


def _read(path: Path) -> tuple[torch.jit.ScriptModule, dict]:
    if not path.is_file():
        raise ModelError(f"{path}: no such model file")
    if not zipfile.is_zipfile(path):
        raise ModelError(f"{path}: not an exported model (not a TorchScript archive; corrupt or wrong file?)")
    extra = {METADATA_FILE: ""}
    try:
        with warnings.catch_warnings():  # torch 2.13 flags TorchScript as deprecated; it is still the format
            warnings.simplefilter("ignore", DeprecationWarning)
            module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    except (RuntimeError, ValueError, zipfile.BadZipFile) as error:
        raise ModelError(f"{path}: corrupt or unreadable TorchScript archive ({error})") from error
    if not extra[METADATA_FILE]:
        raise ModelError(f"{path}: has no {METADATA_FILE}; not a model written by `iltd3 export`")
    try:
        metadata = json.loads(extra[METADATA_FILE])
    except json.JSONDecodeError as error:
        raise ModelError(f"{path}: {METADATA_FILE} is not valid JSON ({error})") from error
    version = metadata.get("format_version") if isinstance(metadata, dict) else None
    if version not in FORMAT_VERSIONS:
        raise ModelError(f"{path}: model format version {version!r} is not supported by this runtime "
                         f"(supported: {', '.join(map(str, FORMAT_VERSIONS))}); re-export it or update iltd3_nav")
    for key in ("observation", "history", "control_period", "action_limits", "algorithm"):
        if key not in metadata:
            raise ModelError(f"{path}: metadata lacks {key!r}")
    return module, metadata


class NavigationPolicy:
    """A loaded policy with its history; one instance per robot (``reset()`` between goals)."""

    def __init__(self, module: torch.jit.ScriptModule, metadata: dict, path: Path | None = None) -> None:
        self._module = module
        self.metadata = metadata
        self.path = path
        self.spec = ObservationSpec.from_dict(metadata["observation"])
        self.limits = ActionLimits.from_dict(metadata["action_limits"])
        self.period = float(metadata["control_period"])
        self.history = int(metadata["history"])
        self.last_q: np.ndarray = np.empty(0)
        """Q values of the proposals at the last decision (IL-TD3: [IL, TD3-LSTM]); empty without a critic."""
        self.reset()

    @classmethod
    def load(cls, path: str | Path) -> NavigationPolicy:
        """Load an exported model; raises ``ModelError`` naming the file and the problem."""
        path = Path(path)
        module, metadata = _read(path)
        try:
            policy = cls(module, metadata, path)
            policy.decide(np.zeros(policy.spec.size, dtype=np.float32), 0.0)
        except (KeyError, TypeError, ValueError, RuntimeError) as error:
            raise ModelError(f"{path}: model does not run with its metadata ({error})") from error
        policy.reset()
        return policy

    def reset(self) -> None:
        """Forget the history (new goal, new episode)."""
        self._base = self._module.initial_state()  # LSTM states before the open step
        self._committed: torch.Tensor | None = None  # states after the open step with its opening scan
        self._step = -1  # index of the open step; -1: nothing seen yet
        self._opened_at = 0.0
        self._last_obs: torch.Tensor | None = None
        self.last_q = np.empty(0)

    def _crossed(self, stamp: float) -> int:
        """How many period boundaries ``stamp`` crosses (0: still inside the open step); restarts if needed."""
        if self._step < 0 or stamp < self._opened_at - self.period:
            self.reset()
            self._step, self._opened_at = 0, stamp
            return 1
        return max(0, math.floor((stamp - self._opened_at) / self.period + BOUNDARY_TOLERANCE))

    def decide(self, obs: np.ndarray, stamp: float) -> np.ndarray:
        """Normalised action in [-1, 1]^2 for a normalised observation (spec.size,) taken at ``stamp`` (s)."""
        x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
        with torch.inference_mode():
            crossed = self._crossed(stamp)
            if crossed and self._committed is not None:
                # Close the open step with its opening scan, hold the last scan over skipped boundaries
                # (only the last H matter: every slot restarts within H steps), then open the new step.
                base, held = self._committed, self._last_obs
                for step in range(max(self._step + 1, self._step + crossed - self.history), self._step + crossed):
                    _, base, _ = self._module(held, base, step)
                self._base = base
                self._step += crossed
                self._opened_at = stamp if crossed > self.history else self._opened_at + crossed * self.period
            action, state, q = self._module(x, self._base, self._step)
            if crossed:
                self._committed = state
        self._last_obs = x
        self.last_q = q.numpy()
        return action.numpy()

    def act(
        self,
        ranges: np.ndarray,
        angle_min: float,
        angle_increment: float,
        range_min: float,
        range_max: float,
        pose: tuple[float, float, float],
        goal: tuple[float, float],
        stamp: float,
        *,
        yaw_offset: float = 0.0,
        zero_means: ZeroMeaning = "invalid",
        above_max_means: AboveMaxMeaning = "no_return",
    ) -> tuple[float, float]:
        """(v, w) in m/s and rad/s for one raw scan; ``pose`` = (x, y, yaw) and ``goal`` = (x, y) in one frame."""
        sectors = abstract_scan(ranges, angle_min, angle_increment, range_min, range_max,
                                sectors=self.spec.sectors, max_range=self.spec.max_range, yaw_offset=yaw_offset,
                                zero_means=zero_means, above_max_means=above_max_means)
        distance, angle = goal_features(pose[0], pose[1], pose[2], goal[0], goal[1])
        action = self.decide(normalize_observation(sectors, distance, angle, self.spec), float(stamp))
        v, w = self.limits.to_si(action)
        return float(v), float(w)
