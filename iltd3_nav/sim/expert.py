"""The privileged expert: stands in for the paper's human demonstrations in simulation.

It knows what no policy knows - the static map, the goal in world coordinates and every moving obstacle's
position and velocity - and drives like a careful teleoperator: smooth commands, never faster than the robot's
limits. Two layers:

1. A geodesic cost-to-go field to the goal over a 0.1 m grid of the static map (wavefront relaxation; cells
   where the robot would come within ``plan_margin`` of a wall are blocked, cells within ``CostField``'s ``comfort`` of
   them cost more, so paths keep off walls and the default expert's still fit the 0.8 m gap). ``plan_margin`` must be at
   least the local planner's ``static_margin`` wherever that margin closes a gap: a path the planner refuses to
   follow stalls the robot in front of it.
2. A local planner that rolls the commands reachable from the previous one (a dynamic window over a fan of
   constant (v, w)) out as arcs for ``horizon`` s, drops those that come within a margin of static obstacles or
   of the moving discs' predicted positions (the simulator's ground truth: loops followed ahead), penalises
   time spent in the stretch a disc will sweep (discs ignore the robot), and picks the one ending lowest on the
   field. When every command is unsafe it takes the one that stays safe longest, then keeps the widest gap.

Two configurations: the default drives like a careful teleoperator (smooth, close to obstacles; the baseline
of the results table); ``teaching_expert()`` labels demonstrations for imitation learning (see there).
"""

from __future__ import annotations

import math

import numpy as np

from iltd3_nav.sim.geometry import point_segment_distance
from iltd3_nav.sim.planning import arc_rollouts, command_fan, window_limits, within_window
from iltd3_nav.sim.robot import ActionLimits
from iltd3_nav.sim.world import World

BLOCKED = 1e6
"""Field cost of a cell the robot cannot occupy (finite, so the sweeps' arithmetic stays exact)."""


_AHEAD_SAMPLES = np.array([0.25, 0.5, 0.75, 1.0])
"""Fractions of ``lookahead`` at which the straight way ahead of an arc's end is checked for static clearance
(evenly spaced: the way counts up to the last clear one before the first that is not)."""


class CostField:
    """Cost-to-go fields of several goals over one world's static map, computed as one batched relaxation.

    Cells where the robot (``radius``) would be within ``margin`` of the static map are blocked."""

    def __init__(self, world: World, radius: float, resolution: float = 0.1, comfort: float = 0.35,
                 comfort_cost: float = 2.0, margin: float = 0.02) -> None:
        x0, y0, x1, y1 = world.bounds
        self.origin = np.array([x0, y0])
        self.resolution = resolution
        self.shape = (math.ceil((y1 - y0) / resolution) + 1, math.ceil((x1 - x0) / resolution) + 1)
        rows, cols = np.indices(self.shape)
        centres = self.origin + np.stack([cols, rows], axis=-1) * resolution
        self.clearance = world.static_clearance(centres)
        gap = self.clearance - radius
        self.cell_cost = np.where(gap > margin, 1.0 + comfort_cost * np.clip(1.0 - gap / comfort, 0.0, 1.0), BLOCKED)

    def cell(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest grid (row, col) of points (..., 2), clipped to the grid."""
        ij = np.rint((np.asarray(points) - self.origin) / self.resolution).astype(np.int64)
        return np.clip(ij[..., 1], 0, self.shape[0] - 1), np.clip(ij[..., 0], 0, self.shape[1] - 1)

    def compute(self, goals: np.ndarray, max_iterations: int = 2000) -> np.ndarray:
        """Fields (G, H, W) of metres-to-goal (comfort-weighted). Blocked cells stay finite: each one a path
        crosses adds about ``resolution * BLOCKED``, so any cell reached only through them costs far more than
        any free path."""
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        field = np.full((len(goals), *self.shape), np.inf)
        r, c = self.cell(goals)
        field[np.arange(len(goals)), r, c] = 0.0
        cost = self.cell_cost
        moves = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]
        for _ in range(max_iterations):
            before = field.copy()
            for dr, dc in moves:
                step = self.resolution * math.hypot(dr, dc)
                src = field[:, max(dr, 0):self.shape[0] + min(dr, 0), max(dc, 0):self.shape[1] + min(dc, 0)]
                dst = (slice(None), slice(max(-dr, 0), self.shape[0] + min(-dr, 0)),
                       slice(max(-dc, 0), self.shape[1] + min(-dc, 0)))
                edge = 0.5 * (cost[dst[1:]] + cost[max(dr, 0):self.shape[0] + min(dr, 0),
                                                    max(dc, 0):self.shape[1] + min(dc, 0)])
                np.minimum(field[dst], src + step * edge, out=field[dst])
            if np.array_equal(before, field):
                break
        return field

    def lookup(self, fields: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Field value at points (E, ..., 2) for per-env fields (E, H, W)."""
        r, c = self.cell(points)
        env = np.arange(fields.shape[0]).reshape((-1,) + (1,) * (r.ndim - 1))
        return fields[env, r, c]

    def clearance_at(self, points: np.ndarray) -> np.ndarray:
        """Static clearance at points (..., 2), bilinear between grid nodes."""
        g = (np.asarray(points) - self.origin) / self.resolution
        c0 = np.clip(np.floor(g[..., 0]).astype(np.int64), 0, self.shape[1] - 2)
        r0 = np.clip(np.floor(g[..., 1]).astype(np.int64), 0, self.shape[0] - 2)
        fx, fy = np.clip(g[..., 0] - c0, 0, 1), np.clip(g[..., 1] - r0, 0, 1)
        q = self.clearance
        top = q[r0, c0] * (1 - fx) + q[r0, c0 + 1] * fx
        bottom = q[r0 + 1, c0] * (1 - fx) + q[r0 + 1, c0 + 1] * fx
        return top * (1 - fy) + bottom * fy


class Expert:
    """Batched privileged planner: ``command(...)`` maps ground truth to (v, w) per env."""

    def __init__(self, world: World, radius: float = 0.2, limits: ActionLimits | None = None, *,
                 horizon: float = 3.0, rollout_steps: int = 20, static_margin: float = 0.06,
                 moving_margin: float = 0.15, comfort: float = 0.6, lookahead: float = 0.5,
                 dt: float = 0.1, smooth: bool = True, plan_margin: float = 0.02) -> None:
        self.world = world
        self.limits = limits or ActionLimits()
        self.field = CostField(world, radius, margin=plan_margin)
        self.times = np.linspace(horizon / rollout_steps, horizon, rollout_steps)
        self.commands = command_fan(self.limits)
        self.static_margin, self.moving_margin = static_margin, moving_margin
        self.comfort, self.lookahead = comfort, lookahead
        # not smooth: any command each step, and no memory of the previous one
        self.smooth = smooth
        self.max_change = window_limits(self.limits, dt, smooth)
        self._fields = np.zeros((0, *self.field.shape))
        self._goals = np.zeros((0, 2))
        self._previous = np.zeros((0, 2))

    def reset(self, goals: np.ndarray) -> None:
        """Plan fields for new goals (E, 2) and forget previous commands."""
        self._goals = np.asarray(goals, dtype=np.float64).copy()
        self._fields = self.field.compute(self._goals)
        self._previous = np.zeros((len(self._goals), 2))

    def _refresh(self, goals: np.ndarray) -> None:
        """Recompute fields only for envs whose goal changed (autoreset in a VecNavEnv)."""
        goals = np.asarray(goals, dtype=np.float64)
        if goals.shape != self._goals.shape:
            self.reset(goals)
            return
        changed = np.flatnonzero(np.any(np.abs(goals - self._goals) > 1e-9, axis=-1))
        if changed.size:
            self._fields[changed] = self.field.compute(goals[changed])
            self._goals[changed] = goals[changed]
            self._previous[changed] = 0.0

    @property
    def track_times(self) -> np.ndarray:
        """Times (s) at which ``command`` wants the discs' predicted positions: now and every rollout time."""
        return np.concatenate([[0.0], self.times])

    def command(self, pose: np.ndarray, goal: np.ndarray, radius: np.ndarray, tracks: np.ndarray,
                obstacle_radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v, w) in SI per env from true pose (E, 3), goal (E, 2), robot radius (E,) and the moving discs'
        predicted positions ``tracks`` (E, T + 1, M, 2) at ``track_times``."""
        self._refresh(goal)
        if not self.smooth:
            self._previous[:] = 0.0
        pose = np.asarray(pose, dtype=np.float64)
        e = len(pose)
        k = len(self.commands)
        traj = arc_rollouts(pose, np.broadcast_to(self.commands[:, 0], (e, k)),
                            np.broadcast_to(self.commands[:, 1], (e, k)), self.times)  # (E, K, T, 3)
        xy = traj[..., :2]
        radius = np.asarray(radius, dtype=np.float64).reshape(e, 1, 1)
        static_gap = self.field.clearance_at(xy) - radius  # (E, K, T)
        moving_gap = np.full_like(static_gap, np.inf)
        in_tube = np.zeros(traj.shape[:2])
        if obstacle_radii.size:
            # time-matched: where each disc will be at each rollout time
            gap = np.linalg.norm(xy[..., None, :] - tracks[:, None, 1:], axis=-1) - obstacle_radii - radius[..., None]
            moving_gap = gap.min(axis=-1)
            # the stretch each disc covers over the horizon (coarse polyline): waiting in it is risky
            knots = tracks[:, :: max(1, len(self.times) // 4)]  # (E, N, M, 2)
            swept = np.concatenate([knots[:, :-1], knots[:, 1:]], axis=-1).reshape(e, -1, 4)
            tube = point_segment_distance(xy, swept) - np.tile(obstacle_radii, knots.shape[1] - 1) - radius[..., None]
            in_tube = np.mean(np.any(tube < self.moving_margin, axis=-1), axis=-1)
        unsafe = (static_gap < self.static_margin) | (moving_gap < self.moving_margin + 0.03 * self.times)
        safe_steps = np.where(unsafe.any(-1), unsafe.argmax(-1), len(self.times))

        end = traj[:, :, -1]
        to_go = self.field.lookup(self._fields, end[..., :2])
        heading = np.stack([np.cos(end[..., 2]), np.sin(end[..., 2])], axis=-1)
        # half the cost-to-go a little ahead of where the arc ends: turning towards the way down counts, as far as
        # that way is open (through a wall it would credit a robot facing a corner it cannot pass, and it stood)
        along = end[..., None, :2] + self.lookahead * _AHEAD_SAMPLES[:, None] * heading[..., None, :]
        open_ahead = self.field.clearance_at(along) - radius >= self.static_margin  # (E, K, S)
        reach = np.concatenate([[0.0], _AHEAD_SAMPLES])[np.cumprod(open_ahead, axis=-1).sum(axis=-1)]
        ahead = end[..., :2] + self.lookahead * reach[..., None] * heading
        to_go = 0.5 * to_go + 0.5 * np.minimum(self.field.lookup(self._fields, ahead), to_go + 2 * self.lookahead)
        reached = np.hypot(*(xy - goal[:, None, None, :]).transpose(3, 0, 1, 2)) < self.world.goal_tolerance
        hits_goal = reached.any(-1)
        reach_steps = np.where(hits_goal, reached.argmax(-1), len(self.times))
        crowding = np.clip(self.comfort - moving_gap.min(axis=-1), 0.0, None)
        change = np.abs(self.commands[None, :, 0] - self._previous[:, None, 0])
        score = (np.where(hits_goal, -1.0, to_go) + 2.0 * crowding + 4.0 * in_tube
                 + 0.1 * np.abs(self.commands[:, 1]) + 0.2 * change)
        # a safe command (or one reaching the goal before trouble) wins; else the one that stays safe longest, then
        # keeps the widest gap (by the widest gap alone it drove at speed into the map, squeezed by a disc)
        safe = (safe_steps == len(self.times)) | (reach_steps < safe_steps)
        widest = np.minimum(static_gap - self.static_margin, moving_gap - self.moving_margin).min(axis=-1)
        score = np.where(safe, score, 10 * BLOCKED - 1e4 * safe_steps - 1e3 * np.clip(widest, -1.0, 1.0))
        score = np.where(within_window(self.commands, self._previous, self.max_change), score, np.inf)
        self._previous = self.commands[np.argmin(score, axis=1)]
        return self._previous[:, 0].copy(), self._previous[:, 1].copy()


class ExpertController:
    """The expert as an evaluation Controller: reads the env's ground truth, returns normalised actions."""

    def __init__(self, name: str = "expert", **expert_kwargs) -> None:
        self.name = name
        self.expert_kwargs = expert_kwargs
        self.expert: Expert | None = None

    def reset(self, env) -> None:
        limits = env.robot.limits
        self.expert = Expert(env.world, float(np.max(env.radius)), limits, dt=env.dt, **self.expert_kwargs)
        self.expert.reset(env.goal)

    def act(self, obs: np.ndarray, env) -> np.ndarray:
        if self.expert is None:
            self.reset(env)
        tracks = env.predict_obstacles(self.expert.track_times)
        v, w = self.expert.command(env.pose, env.goal, env.radius, tracks, env.obstacle_radii)
        return env.robot.limits.to_normalized(v, w)


def teaching_expert() -> ExpertController:
    """The expert configured to label demonstrations for behaviour cloning (IL, IL-TD3, DAgger rounds).

    Why not the default expert: a clone of it collided in most episodes even on the sparse static world it was
    cloned on. Two reasons, both measured: (1) its command is chosen within a window around its *previous*
    command, which the policy never observes (and during DAgger the clone, not the expert, drove that previous
    step), so the label is not a function of the state; (2) it passes obstacles 0.06 m apart, so a clone's small
    error is a collision. The teacher therefore chooses freely each step (``smooth=False``: the label is a
    function of the state and ground truth alone; the change penalty then reads 0.2 |v|, a mild preference
    for slower commands) and keeps 0.25 m from static obstacles (and ``comfort`` 1 m from moving discs); its
    field plans with the same margin, so it goes round by a doorway where a gap is too narrow for it.
    """
    return ExpertController(name="teacher", static_margin=0.25, plan_margin=0.25, comfort=1.0, smooth=False)
