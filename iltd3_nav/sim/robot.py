"""The robot: action limits (normalised <-> SI), its physical parameters, and differential-drive kinematics.

Networks and environments speak normalised actions a in [-1, 1]^2; ``ActionLimits`` is the ONE mapping to
SI units (v = v_min + (a0 + 1) / 2 * (v_max - v_min), w = a1 * w_max), so training, evaluation and the
navigator on a real robot all scale commands the same way. Exported models record ``ActionLimits.to_dict()``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class ActionLimits:
    """Velocity limits: linear v in [v_min, v_max] m/s, angular w in [-w_max, w_max] rad/s."""

    v_min: float = 0.0
    v_max: float = 0.5
    w_max: float = 1.0

    def __post_init__(self) -> None:
        if not (self.v_max > self.v_min and self.w_max > 0.0):
            raise ValueError(f"bad action limits: {self}")

    def to_si(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v, w) in m/s and rad/s from normalised actions of shape (..., 2); clips to [-1, 1] first."""
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        v = self.v_min + (a[..., 0] + 1.0) * 0.5 * (self.v_max - self.v_min)
        w = a[..., 1] * self.w_max
        return v, w

    def to_normalized(self, v: np.ndarray | float, w: np.ndarray | float) -> np.ndarray:
        """Normalised actions (..., 2) in [-1, 1] for SI velocities; out-of-range velocities are clipped."""
        a0 = 2.0 * (np.asarray(v, dtype=np.float64) - self.v_min) / (self.v_max - self.v_min) - 1.0
        a1 = np.asarray(w, dtype=np.float64) / self.w_max
        a0, a1 = np.broadcast_arrays(a0, a1)
        return np.clip(np.stack([a0, a1], axis=-1), -1.0, 1.0)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ActionLimits:
        return cls(**{k: float(data[k]) for k in ("v_min", "v_max", "w_max")})
