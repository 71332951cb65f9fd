"""Shared pieces of the sampling-based local planners (the privileged expert and the DWA baseline).

Both score a fan of constant (v, w) commands by rolling each out as an exact arc over a short horizon; they
differ only in what they know about obstacles and the goal.
"""

from __future__ import annotations

import numpy as np

from iltd3_nav.sim.robot import ActionLimits, integrate_pose


def command_fan(limits: ActionLimits, v_samples: int = 6, w_samples: int = 11) -> np.ndarray:
    """Candidate (v, w) commands (K, 2): a v_samples x w_samples grid over [v_min, v_max] x [-w_max, w_max]."""
    v, w = np.meshgrid(np.linspace(limits.v_min, limits.v_max, v_samples),
                       np.linspace(-limits.w_max, limits.w_max, w_samples), indexing="ij")
    return np.stack([v.ravel(), w.ravel()], axis=-1)


def window_limits(limits: ActionLimits, dt: float, enabled: bool = True) -> np.ndarray:
    """The largest command change (v, w) per step of ``dt`` s that ``within_window`` allows: what a careful
    teleoperator makes, 0.4 v_max and 0.8 w_max per 0.1 s (0.2 m/s and 0.8 rad/s by default); inf when off."""
    if not enabled:
        return np.array([np.inf, np.inf])
    return np.array([0.4 * limits.v_max, 0.8 * limits.w_max]) * (dt / 0.1)


def arc_rollouts(pose: np.ndarray, v: np.ndarray, w: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Poses after ``times`` (T,) s of constant (v, w) from ``pose`` (..., 3): (..., K, T, 3) for v, w (..., K)."""
    start = np.asarray(pose, dtype=np.float64)[..., None, None, :]
    vv = np.asarray(v)[..., :, None]
    ww = np.asarray(w)[..., :, None]
    shape = np.broadcast_shapes(start.shape[:-1], vv.shape, times.shape)
    return integrate_pose(np.broadcast_to(start, (*shape, 3)), np.broadcast_to(vv, shape),
                          np.broadcast_to(ww, shape), np.broadcast_to(times, shape))


def within_window(commands: np.ndarray, previous: np.ndarray, max_change: np.ndarray) -> np.ndarray:
    """Which commands (K, 2) each env can reach from its previous command (E, 2) in one step: (E, K).

    Restricting the choice to this dynamic window makes the executed command the one that was rolled out,
    and keeps the command stream smooth the way a human's joystick input is.
    """
    return np.all(np.abs(commands[None] - previous[:, None]) <= np.asarray(max_change) + 1e-9, axis=-1)
