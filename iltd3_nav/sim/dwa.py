"""Classical mapless baseline: the dynamic window approach (Fox, Burgard and Thrun, 1997).

It sees exactly what a learned policy could see on a robot - the raw lidar scan and the goal relative to
odometry - and no map. Each step it rolls the commands reachable within one step of the previous one (the
dynamic window) out as arcs in the robot frame, keeps the admissible ones (the robot can brake at ``brake``
m/s^2 before the first lidar point within ``margin``), and maximises
``heading * alignment + clearance * gap + velocity * speed + progress * distance gained``.
Scan points are treated as static. Standing still too long (a local minimum) triggers a rotate recovery.

With foresight (``DWAController(foresight=True)``, the ``dwa-teacher``; privileged) it is also told where the
moving discs will be at each rollout time: an arc that passes within ``moving_margin`` of a disc at the matching
time is inadmissible, and when no arc is admissible it takes the one keeping the widest gap instead of stopping,
since standing in a disc's path is no refuge (the discs ignore the robot). Everything else it decides from the
scan and the goal alone, which is why it is a teacher the 36-sector policy can imitate (``teaching_dwa``).
"""

from __future__ import annotations

import math

import numpy as np

from iltd3_nav.perception import abstract_scan, sector_centers, wrap_angle
from iltd3_nav.sim.geometry import to_robot_frame
from iltd3_nav.sim.planning import arc_rollouts, command_fan, window_limits, within_window
from iltd3_nav.sim.robot import ActionLimits


class DWA:
    """Batched DWA over envs: ``command(points, goal_xy, radius[, discs, disc_radii])``, all in the robot frame."""

    def __init__(self, limits: ActionLimits | None = None, *, horizon: float = 2.0, rollout_steps: int = 10,
                 margin: float = 0.1, heading: float = 1.0, clearance: float = 0.4, velocity: float = 1.0,
                 heading_time: float = 0.4, stuck_steps: int = 10, recovery_steps: int = 15,
                 progress: float = 0.5, clearance_cap: float = 1.0, brake: float = 0.5, moving_margin: float = 0.15,
                 window: bool = True, recovery: bool = True, dt: float = 0.1) -> None:
        self.limits = limits or ActionLimits()
        self.commands = command_fan(self.limits)
        self.times = np.linspace(horizon / rollout_steps, horizon, rollout_steps)
        self.rollouts = arc_rollouts(np.zeros(3), self.commands[:, 0], self.commands[:, 1], self.times)  # (K, T, 3)
        self.margin, self.clearance_cap, self.brake = margin, clearance_cap, brake
        self.moving_margin = moving_margin
        self.weights = (heading, clearance, velocity, progress)
        # window=False: any command each step (a teacher's label is then a function of what it sees, not of its
        # own previous command, which a policy never observes)
        self.max_change = window_limits(self.limits, dt, window)
        self.horizon = horizon
        self.stuck_steps, self.recovery_steps = stuck_steps, recovery_steps
        self.recovery = recovery
        self.heading_step = int(np.argmin(np.abs(self.times - heading_time)))
        self.previous = np.zeros((0, 2))

    def reset(self, num_envs: int) -> None:
        self.previous = np.empty((num_envs, 2))
        self._standing = np.empty(num_envs, dtype=np.int64)
        self._recovering = np.empty(num_envs, dtype=np.int64)
        self._turn = np.empty(num_envs)
        self.forget(slice(None))

    def forget(self, envs: np.ndarray) -> None:
        """Start ``envs`` (mask or indices) afresh: a new episode, so no previous command and no recovery."""
        self.previous[envs] = 0.0
        self._standing[envs] = 0
        self._recovering[envs] = 0
        self._turn[envs] = 1.0

    def _squared_distances(self, others: np.ndarray) -> np.ndarray:
        """Squared distances (E, K, T, N) from every rollout step to points ``others`` (E, 1 or T, N, 2), per
        coordinate: a numpy reduction over a length-2 axis is several times slower."""
        xy = self.rollouts[None, :, :, None, :2]  # (1, K, T, 1, 2)
        dx = xy[..., 0] - others[:, None, ..., 0]
        dy = xy[..., 1] - others[:, None, ..., 1]
        return dx * dx + dy * dy

    def command(self, points: np.ndarray, goal: np.ndarray, radius: np.ndarray, discs: np.ndarray | None = None,
                disc_radii: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(v, w) per env from obstacle points (E, P, 2), goal (E, 2) and robot radius (E,), robot frame; with
        foresight also the discs' centres (E, T, M, 2) at ``self.times`` (robot frame) and radii (M,)."""
        gap = np.sqrt(self._squared_distances(points[:, None]).min(axis=-1)) - radius[:, None, None]  # (E, K, T)
        hit = gap < self.margin
        first_hit = np.where(hit.any(-1), hit.argmax(-1), len(self.times))
        # distance travelled before the first contact (the rollout's end if none)
        travelled = np.abs(self.commands[:, 0]) * np.concatenate([[0.0], self.times])[first_hit]
        # Fox et al.'s admissible velocities: the robot can still brake to a stop before the obstacle
        admissible = (self.commands[None, :, 0] ** 2 <= 2.0 * self.brake * travelled) | ~hit.any(-1)
        admissible &= first_hit > 0
        clearance = np.where(first_hit > 0, np.min(np.where(hit, np.inf, gap), axis=-1), 0.0)
        foresight = discs is not None  # a world without discs passes M = 0: the same rules, no disc to avoid
        if foresight:
            disc_gap = np.full_like(gap, np.inf)
            if discs.shape[2]:  # time-matched: each rollout step against where the discs will be then
                disc_gap = (np.sqrt(self._squared_distances(discs)) - disc_radii
                            - radius[:, None, None, None]).min(axis=-1)
            admissible &= ~np.any(disc_gap < self.moving_margin, axis=-1)
            clearance = np.minimum(clearance, np.maximum(disc_gap.min(axis=-1), 0.0))
        end = self.rollouts[:, -1]  # (K, 3)
        to_goal = goal[:, None, :] - end[None, :, :2]
        # heading is judged a short way into the arc, so a slow turn along an obstacle beats standing still
        near = self.rollouts[:, self.heading_step]
        to_goal_near = goal[:, None, :] - near[None, :, :2]
        alignment = 1.0 - np.abs(wrap_angle(np.arctan2(to_goal_near[..., 1], to_goal_near[..., 0])
                                            - near[None, :, 2])) / math.pi
        gained = (np.hypot(goal[:, 0], goal[:, 1])[:, None] - np.hypot(to_goal[..., 0], to_goal[..., 1])) / (
            self.limits.v_max * self.horizon)
        h, c, v, p = self.weights
        score = (h * alignment + c * np.minimum(clearance, self.clearance_cap) / self.clearance_cap
                 + v * self.commands[None, :, 0] / self.limits.v_max + p * gained)
        reachable = within_window(self.commands, self.previous, self.max_change)
        admissible &= reachable
        fallback = -np.inf
        if foresight:  # nothing admissible: the reachable arc keeping the widest gap to the map and the discs
            fallback = np.where(reachable, -1e3 + np.minimum(gap, disc_gap).min(axis=-1), -np.inf)
        best = np.argmax(np.where(admissible, score, fallback), axis=1)
        chosen = self.commands[best]
        if self.recovery:  # off: the command is a function of this step's inputs alone (``iltd3_nav.recovery``)
            # rotate recovery (as in ROS navigation): standing still for stuck_steps, or no admissible command,
            # starts recovery_steps of turning in place towards the more open side of the scan
            standing = (chosen[:, 0] <= self.limits.v_min + 1e-9) | ~admissible.any(axis=1)
            self._standing = np.where(standing, self._standing + 1, 0)
            start = (self._standing >= self.stuck_steps) & (self._recovering == 0)
            side = np.sign(np.sum(np.linalg.norm(points, axis=-1) * np.sign(points[..., 1]), axis=-1) + 1e-9)
            self._turn = np.where(start, side, self._turn)
            self._recovering = np.where(start, self.recovery_steps, np.maximum(self._recovering - 1, 0))
            recover = self._recovering > 0
            if foresight:  # a disc leaves no admissible arc: the widest-gap escape, not a turn on the spot
                recover &= admissible.any(axis=1)
            chosen[recover] = np.stack([np.full(recover.sum(), self.limits.v_min),
                                        self._turn[recover] * self.limits.w_max], axis=-1)
            self._standing[recover] = 0
        self.previous = chosen
        return chosen[:, 0].copy(), chosen[:, 1].copy()


class DWAController:
    """DWA as an evaluation Controller: raw scans (through perception) and odometry in, normalised actions out.

    ``foresight=True`` also hands it the discs' predicted positions (the env's ground truth, as the expert gets);
    ``sees_discs=False`` then hands it none, as in a world without discs: foresight's rules, told nothing."""

    def __init__(self, name: str = "dwa", bins: int = 120, view_range: float = 3.0, foresight: bool = False,
                 sees_discs: bool = True, **dwa_kwargs) -> None:
        self.name, self.bins, self.view_range, self.foresight = name, bins, view_range, foresight
        self.sees_discs = sees_discs
        self.dwa_kwargs = dwa_kwargs
        self.dwa: DWA | None = None

    def reset(self, env) -> None:
        self.dwa = DWA(env.robot.limits, dt=env.dt, **self.dwa_kwargs)
        self.dwa.reset(env.num_envs)

    def act(self, obs: np.ndarray, env) -> np.ndarray:
        if self.dwa is None:
            self.reset(env)
        self.dwa.forget(env.steps == 0)  # an autoresetting env (training's labelling) started a new episode
        ranges = np.empty((env.num_envs, self.bins))
        for beams in np.unique(env.beams):
            group = np.flatnonzero(env.beams == beams)
            scans = np.stack([env.scan(i) for i in group])
            ranges[group] = abstract_scan(scans, env.angle_min, 2 * math.pi / beams, env.range_min, env.range_max,
                                          sectors=self.bins, max_range=self.view_range)
        bearing = sector_centers(self.bins)
        points = np.stack([ranges * np.cos(bearing), ranges * np.sin(bearing)], axis=-1)
        goal = to_robot_frame(env.goal, env.odom_pose)  # as a robot knows its goal: through odometry
        discs, radii = None, env.obstacle_radii
        if self.foresight:  # relative to where the robot truly is, the frame its scan is taken in
            discs = to_robot_frame(env.predict_obstacles(self.dwa.times), env.pose)
            if not self.sees_discs:
                discs, radii = discs[:, :, :0], radii[:0]
        v, w = self.dwa.command(points, goal, env.radius, discs, radii)
        return env.robot.limits.to_normalized(v, w)


def teaching_dwa(recovery: bool = True, sees_discs: bool = True) -> DWAController:
    """DWA with foresight, configured to label imitation data (``iltd3 train --teacher dwa``).

    Why beside the planner teacher (``iltd3_nav.sim.expert.teaching_expert``): that one turns by its global
    cost-to-go field, which a policy that sees 36 sectors cannot know, so in states that look alike it turns
    left in some and right in others. This one decides from the scan and the goal, plus the discs' motion,
    which a policy with a history of scans can in principle infer. Like the planner teacher it may pick any
    command each step (``window=False``) and keeps a wider margin (0.2 m, clearance weighted 1.0) than the
    baseline, so a clone's small error is not a collision. ``recovery=False`` (``iltd3 train --recovery``):
    without its rotate recovery, whose timer a clone cannot see; the policy then carries one of its own.
    ``sees_discs=False``: the same rules told nothing of the discs, so it knows no more than its clone sees (a
    diagnostic: what imitation could reach without inferring the discs' motion).
    """
    name = "dwa-teacher" + ("" if sees_discs else "-blind") + ("" if recovery else "-bare")
    return DWAController(name=name, foresight=True, sees_discs=sees_discs, window=False, margin=0.2, clearance=1.0,
                         recovery=recovery)
