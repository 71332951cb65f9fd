"""Classical mapless baseline: the dynamic window approach (Fox, Burgard and Thrun, 1997).

It sees exactly what a learned policy could see on a robot - the raw lidar scan and the goal relative to
odometry - and no map. Each step it rolls the commands reachable within one step of the previous one (the
dynamic window) out as arcs in the robot frame, keeps the admissible ones (the robot can brake at ``brake``
m/s^2 before the first lidar point within ``margin``), and maximises
``heading * alignment + clearance * gap + velocity * speed + progress * distance gained``.
Scan points are treated as static. Standing still too long (a local minimum) triggers a rotate recovery.
"""

from __future__ import annotations

import math

import numpy as np

from iltd3_nav.perception import abstract_scan, sector_centers
from iltd3_nav.sim.planning import arc_rollouts, command_fan, within_window
from iltd3_nav.sim.robot import ActionLimits


class DWA:
    """Batched DWA over envs: ``command(points, goal_xy, radius)`` with everything in the robot frame."""

    def __init__(self, limits: ActionLimits | None = None, *, horizon: float = 2.0, rollout_steps: int = 10,
                 margin: float = 0.1, heading: float = 1.0, clearance: float = 0.4, velocity: float = 1.0,
                 heading_time: float = 0.4, stuck_steps: int = 10, recovery_steps: int = 15,
                 progress: float = 0.5, clearance_cap: float = 1.0, brake: float = 0.5, dt: float = 0.1) -> None:
        self.limits = limits or ActionLimits()
        self.commands = command_fan(self.limits.v_max, self.limits.w_max, 6, 11, self.limits.v_min)
        self.times = np.linspace(horizon / rollout_steps, horizon, rollout_steps)
        self.rollouts = arc_rollouts(np.zeros(3), self.commands[:, 0], self.commands[:, 1], self.times)  # (K, T, 3)
        self.margin, self.clearance_cap, self.brake = margin, clearance_cap, brake
        self.weights = (heading, clearance, velocity, progress)
        self.max_change = np.array([0.4 * self.limits.v_max, 0.8 * self.limits.w_max]) * (dt / 0.1)
        self.horizon = horizon
        self.stuck_steps, self.recovery_steps = stuck_steps, recovery_steps
        self.heading_step = int(np.argmin(np.abs(self.times - heading_time)))
        self.previous = np.zeros((0, 2))

    def reset(self, num_envs: int) -> None:
        self.previous = np.zeros((num_envs, 2))
        self._standing = np.zeros(num_envs, dtype=np.int64)
        self._recovering = np.zeros(num_envs, dtype=np.int64)
        self._turn = np.ones(num_envs)

    def command(self, points: np.ndarray, goal: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v, w) per env from obstacle points (E, P, 2), goal (E, 2) and robot radius (E,), robot frame."""
        xy = self.rollouts[..., :2]  # (K, T, 2)
        diff = xy[None, :, :, None, :] - points[:, None, None, :, :]  # (E, K, T, P, 2)
        gap = np.sqrt(np.min(np.sum(diff * diff, axis=-1), axis=-1)) - radius[:, None, None]  # (E, K, T)
        hit = gap < self.margin
        first_hit = np.where(hit.any(-1), hit.argmax(-1), len(self.times))
        # distance travelled before the first contact (the rollout's end if none)
        travelled = np.abs(self.commands[:, 0]) * np.concatenate([[0.0], self.times])[first_hit]
        # Fox et al.'s admissible velocities: the robot can still brake to a stop before the obstacle
        admissible = (self.commands[None, :, 0] ** 2 <= 2.0 * self.brake * travelled) | ~hit.any(-1)
        admissible &= first_hit > 0
        clearance = np.where(first_hit > 0, np.min(np.where(hit, np.inf, gap), axis=-1), 0.0)
        end = self.rollouts[:, -1]  # (K, 3)
        to_goal = goal[:, None, :] - end[None, :, :2]
        # heading is judged a short way into the arc, so a slow turn along an obstacle beats standing still
        near = self.rollouts[:, self.heading_step]
        to_goal_near = goal[:, None, :] - near[None, :, :2]
        alignment = 1.0 - np.abs(np.mod(np.arctan2(to_goal_near[..., 1], to_goal_near[..., 0]) - near[None, :, 2]
                                        + math.pi, 2 * math.pi) - math.pi) / math.pi
        gained = (np.hypot(goal[:, 0], goal[:, 1])[:, None] - np.hypot(to_goal[..., 0], to_goal[..., 1])) / (
            self.limits.v_max * self.horizon)
        h, c, v, p = self.weights
        score = (h * alignment + c * np.minimum(clearance, self.clearance_cap) / self.clearance_cap
                 + v * self.commands[None, :, 0] / self.limits.v_max + p * gained)
        admissible &= within_window(self.commands, self.previous, self.max_change)
        best = np.argmax(np.where(admissible, score, -np.inf), axis=1)
        chosen = self.commands[best]
        # rotate recovery (as in ROS navigation): standing still for stuck_steps, or no admissible command,
        # starts recovery_steps of turning in place towards the more open side of the scan
        standing = (chosen[:, 0] <= self.limits.v_min + 1e-9) | ~admissible.any(axis=1)
        self._standing = np.where(standing, self._standing + 1, 0)
        start = (self._standing >= self.stuck_steps) & (self._recovering == 0)
        side = np.sign(np.sum(np.linalg.norm(points, axis=-1) * np.sign(points[..., 1]), axis=-1) + 1e-9)
        self._turn = np.where(start, side, self._turn)
        self._recovering = np.where(start, self.recovery_steps, np.maximum(self._recovering - 1, 0))
        recover = self._recovering > 0
        chosen[recover] = np.stack([np.full(recover.sum(), self.limits.v_min),
                                    self._turn[recover] * self.limits.w_max], axis=-1)
        self._standing[recover] = 0
        self.previous = chosen
        return chosen[:, 0].copy(), chosen[:, 1].copy()


class DWAController:
    """DWA as an evaluation Controller: raw scans (through perception) and odometry in, normalised actions out."""

    name = "dwa"

    def __init__(self, bins: int = 120, view_range: float = 3.0, **dwa_kwargs) -> None:
        self.bins, self.view_range = bins, view_range
        self.dwa_kwargs = dwa_kwargs
        self.dwa: DWA | None = None

    def reset(self, env) -> None:
        self.dwa = DWA(env.robot.limits, dt=env.dt, **self.dwa_kwargs)
        self.dwa.reset(env.num_envs)

    def act(self, obs: np.ndarray, env) -> np.ndarray:
        if self.dwa is None:
            self.reset(env)
        ranges = np.empty((env.num_envs, self.bins))
        for beams in np.unique(env.beams):
            group = np.flatnonzero(env.beams == beams)
            scans = np.stack([env.scan(i) for i in group])
            ranges[group] = abstract_scan(scans, env.angle_min, 2 * math.pi / beams, env.range_min, env.range_max,
                                          sectors=self.bins, max_range=self.view_range)
        bearing = sector_centers(self.bins)
        points = np.stack([ranges * np.cos(bearing), ranges * np.sin(bearing)], axis=-1)
        x, y, yaw = env.odom_pose[:, 0], env.odom_pose[:, 1], env.odom_pose[:, 2]
        dx, dy = env.goal[:, 0] - x, env.goal[:, 1] - y
        goal = np.stack([np.cos(yaw) * dx + np.sin(yaw) * dy, -np.sin(yaw) * dx + np.cos(yaw) * dy], axis=-1)
        v, w = self.dwa.command(points, goal, env.radius)
        return env.robot.limits.to_normalized(v, w)
