"""The robot: action limits (normalised <-> SI), its physical parameters, and differential-drive kinematics.

Networks and environments speak normalised actions a in [-1, 1]^2; ``ActionLimits`` is the ONE mapping to
SI units (v = v_min + (a0 + 1) / 2 * (v_max - v_min), w = a1 * w_max), so training, evaluation and the
navigator on a real robot all scale commands the same way. Exported models record ``ActionLimits.to_dict()``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from iltd3_nav.perception import wrap_angle


@dataclass(frozen=True)
class ActionLimits:
    """Velocity limits: linear v in [v_min, v_max] m/s, angular w in [-w_max, w_max] rad/s."""

    v_min: float = 0.0
    v_max: float = 0.5
    w_max: float = 1.0

    def __post_init__(self) -> None:
        if not (self.v_max > self.v_min and self.w_max > 0.0):
            raise ValueError(f"bad action limits: {self}")

    def to_si(self, action: np.ndarray) -> tuple[np.ndarray | float, np.ndarray | float]:
        """(v, w) in m/s and rad/s from normalised actions of shape (..., 2); clips to [-1, 1] first. One action
        (shape (2,)) gives floats, by scalar arithmetic (the robot's path: numpy's 0-d operations cost ~1 us each)."""
        if isinstance(action, np.ndarray) and action.shape == (2,):  # min/max pass NaN on as np.clip does
            a0, a1 = (min(max(value, -1.0), 1.0) for value in action.tolist())
        else:
            a = np.asarray(action, dtype=np.float64).clip(-1.0, 1.0)  # the method: np.clip minus its Python wrapper
            a0, a1 = a[..., 0], a[..., 1]
        v = self.v_min + (a0 + 1.0) * 0.5 * (self.v_max - self.v_min)
        w = a1 * self.w_max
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


@dataclass(frozen=True)
class RobotConfig:
    """A TurtleBot-like differential-drive disc with a 360 deg lidar at its centre.

    ``accel_v`` / ``accel_w`` (m/s^2, rad/s^2) limit how fast the twist follows the command; None = instant.
    """

    radius: float = 0.2
    limits: ActionLimits = ActionLimits()
    dt: float = 0.1
    accel_v: float | None = None
    accel_w: float | None = None
    range_min: float = 0.12
    range_max: float = 10.0


def integrate_pose(pose: np.ndarray, v: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    """Exact unicycle integration over ``dt`` at constant (v, w): a straight line or a circular arc.

    pose (..., 3) as (x, y, yaw); returns the new pose with yaw wrapped to [-pi, pi).
    """
    x, y, yaw = pose[..., 0], pose[..., 1], pose[..., 2]
    dyaw = w * dt
    straight = np.abs(dyaw) < 1e-9
    safe_w = np.where(straight, 1.0, w)
    new_yaw = yaw + dyaw
    dx = np.where(straight, v * dt * np.cos(yaw), v / safe_w * (np.sin(new_yaw) - np.sin(yaw)))
    dy = np.where(straight, v * dt * np.sin(yaw), -v / safe_w * (np.cos(new_yaw) - np.cos(yaw)))
    return np.stack([x + dx, y + dy, wrap_angle(new_yaw)], axis=-1)
