"""Vectorised navigation environments: ``VecNavEnv`` (a batch stepped in one call) and ``NavEnv`` (Gymnasium).

Each control step (``dt``, 0.1 s by default) is split into substeps so that robot and obstacles together move
at most ``MAX_SUBSTEP_MOTION`` per substep: a contact deeper than that is never stepped over, and the episode
ends at the first substep whose robot disc touches anything (collision) or whose centre is within
``goal_tolerance`` of the goal (reached). Then the lidar casts its beams (exact intersections, see geometry),
the raw ranges get noise and dropouts the way real drivers encode them, and ``perception.abstract_scan`` turns
them into the 36 sectors the policy sees - the same code path as on the robot.

Vector semantics follow Gymnasium's ``AutoresetMode.SAME_STEP``: when an env's episode ends, ``step`` returns
the first observation of its next episode, and the terminal observation is in ``info["final_obs"]`` (mask
``info["_final_obs"]``). With ``autoreset=False`` a finished env holds still until ``reset_envs`` is called
(what evaluation and a ROS node stepping one robot want).

The robot's goal features come from odometry (which drifts if ``odom_drift`` > 0); the reward, reaching the goal
and collisions use the true pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import gymnasium as gym
import numpy as np

from iltd3_nav.perception import ObservationSpec, abstract_scan, goal_features, normalize_observation
from iltd3_nav.sim.geometry import cast_rays, point_circle_distance
from iltd3_nav.sim.reward import RewardConfig, compute_reward
from iltd3_nav.sim.robot import RobotConfig, integrate_pose
from iltd3_nav.sim.world import Run, World, load_world

MAX_SUBSTEP_MOTION = 0.02
"""Largest combined robot + obstacle displacement (m) within one collision-checked substep."""

DROPOUT_CODES = {"inf": np.inf, "zero": 0.0, "nan": np.nan}
_BOUND_MARGIN = 1e-9
"""Slack (m) taken off clearance lower bounds per substep, far above their floating-point error."""
RANDOM_WALK_TURN = 0.8
"""Heading diffusion (rad / sqrt(s)) of random-walking obstacles."""

Interval = float | tuple[float, float]


@dataclass(frozen=True)
class Randomization:
    """Domain randomisation, drawn per env at every episode start. A pair (lo, hi) is sampled uniformly.

    noise_std: Gaussian range noise (m). dropout: fraction of beams dropped per scan, each episode encoding
    drops one of ``dropout_values`` ways ("inf", "zero", "nan"), like different drivers. beams: beam-count
    choices per episode (e.g. (360, 720, 1080, 1440, 1800)); None keeps the env's ``beams``. radius: robot
    radius (m). velocity_scale: multiplies v and w limits. latency_steps: the sectors the policy sees are up to
    this many control steps old. obstacle_speed_scale: multiplies moving obstacles' speeds. odom_drift: std of
    a per-episode multiplicative error on odometry's v and w.
    """

    noise_std: Interval = 0.0
    dropout: Interval = 0.0
    dropout_values: tuple[str, ...] = ("inf",)
    beams: tuple[int, ...] | None = None
    radius: Interval | None = None
    velocity_scale: Interval = 1.0
    latency_steps: int = 0
    obstacle_speed_scale: Interval = 1.0
    odom_drift: float = 0.0

    def __post_init__(self) -> None:
        bad = set(self.dropout_values) - set(DROPOUT_CODES)
        if bad or not self.dropout_values:
            raise ValueError(f"dropout_values must be among {sorted(DROPOUT_CODES)}, got {self.dropout_values}")
        if self.beams is not None and min(self.beams) < 8:
            raise ValueError(f"beam counts must be >= 8, got {self.beams}")
        if self.latency_steps < 0:
            raise ValueError("latency_steps must be >= 0")


def training_randomization() -> Randomization:
    """A sensible domain-randomisation preset for training a policy meant for real lidars."""
    return Randomization(noise_std=(0.0, 0.02), dropout=(0.0, 0.05), dropout_values=("inf", "zero", "nan"),
                         beams=(360, 720, 1080, 1440, 1800), radius=(0.18, 0.24), velocity_scale=(0.8, 1.0),
                         latency_steps=1, obstacle_speed_scale=(0.7, 1.3), odom_drift=0.01)


def _draw(rng: np.random.Generator, spec: Interval, n: int) -> np.ndarray:
    if isinstance(spec, tuple | list):
        return rng.uniform(float(spec[0]), float(spec[1]), n)
    return np.full(n, float(spec))


def _interval_max(spec: Interval) -> float:
    return float(max(spec)) if isinstance(spec, tuple | list) else float(spec)


def terminal_observations(next_obs: np.ndarray, info: dict) -> np.ndarray:
    """``next_obs`` with each finished env's terminal observation in place of its next episode's first one (an
    autoreset env reports it in ``info["final_obs"]``): what a transition's next state must be."""
    final = next_obs.copy()
    if "final_obs" in info:
        final[info["_final_obs"]] = info["final_obs"][info["_final_obs"]]
    return final


def _squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances between every point of a (E, M, 2) and every point of b (E, M, 2), (E, M, M)."""
    dx = a[:, :, None, 0] - b[:, None, :, 0]
    dy = a[:, :, None, 1] - b[:, None, :, 1]
    return dx * dx + dy * dy


class _Loops:
    """Closed waypoint loops of all moving obstacles, padded to one array for vectorised lookup."""

    def __init__(self, world: World) -> None:
        loops = [m.waypoints if m.waypoints is not None else np.zeros((1, 2)) for m in world.moving]
        k = max((len(p) for p in loops), default=1) + 1
        self.points = np.zeros((len(loops), k, 2))
        self.cum = np.full((len(loops), k), np.inf)
        self.length = np.ones(len(loops))
        for i, p in enumerate(loops):
            closed = np.concatenate([p, p[:1]])
            seg = np.hypot(*np.diff(closed, axis=0).T)
            self.points[i, : len(closed)] = closed
            self.cum[i, : len(closed)] = np.concatenate([[0.0], np.cumsum(seg)])
            self.length[i] = max(seg.sum(), 1e-9)

    def clear_of(self, world: World, radii: np.ndarray, spacing: float = 0.005) -> np.ndarray:
        """Per loop: whether a disc of its radius stays clear of the static map all along it.

        Checked on points ``spacing`` apart with that much extra margin, so a True is safe everywhere.
        """
        clear = np.zeros(self.length.size, dtype=bool)
        for m in range(self.length.size):
            s = np.arange(0.0, self.length[m], spacing)[None]
            points = self.position(np.repeat(s[..., None], self.length.size, axis=-1))[0, :, m]
            clear[m] = bool(np.all(world.static_clearance(points) >= radii[m] + spacing))
        return clear

    def position(self, s: np.ndarray, loops: np.ndarray | None = None) -> np.ndarray:
        """Point at arc length s (E, M) along each loop -> (E, M, 2); or s (E, L) along ``loops`` (L,) only."""
        m = np.arange(self.length.size) if loops is None else loops
        s = np.mod(s, self.length[m])
        idx = np.clip(np.sum(self.cum[m] <= s[..., None], axis=-1) - 1, 0, self.cum.shape[1] - 2)
        s0, s1 = self.cum[m, idx], self.cum[m, idx + 1]
        frac = np.clip((s - s0) / np.maximum(s1 - s0, 1e-9), 0.0, 1.0)[..., None]
        return self.points[m, idx] * (1.0 - frac) + self.points[m, idx + 1] * frac


class VecNavEnv:
    """A batch of navigation episodes in one world, stepped together (see the module docstring).

    Public state (arrays over envs, read them, do not write them): ``pose`` / ``odom_pose`` (E, 3),
    ``twist`` (E, 2) actual (v, w), ``goal`` (E, 2), ``obstacle_positions`` / ``obstacle_velocities``
    (E, M, 2) and ``obstacle_radii`` (M,), ``radius`` (E,), ``beams`` (E,), ``outcome`` (E,) str,
    ``steps`` (E,), ``elapsed`` (E,) s. Raw scans: ``scan(i)``; lidar geometry: ``angle_min``,
    ``angle_increments`` (E,), ``range_min``, ``range_max``.
    """

    metadata: ClassVar[dict] = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(
        self,
        world: World | str,
        num_envs: int = 1,
        beams: int = 1800,
        seed: int = 0,
        *,
        randomization: Randomization | dict | None = None,
        robot: RobotConfig | None = None,
        reward: RewardConfig | None = None,
        spec: ObservationSpec | None = None,
        autoreset: bool = True,
        time_limit: float | None = None,
    ) -> None:
        self.world = load_world(world) if isinstance(world, str) else world
        if num_envs < 1 or beams < 8:
            raise ValueError(f"need num_envs >= 1 and beams >= 8, got {num_envs}, {beams}")
        if isinstance(randomization, dict):
            randomization = Randomization(**randomization)
        self.randomization = randomization or Randomization()
        self.robot = robot or RobotConfig()
        self.reward_config = reward or RewardConfig()
        self.spec = spec or ObservationSpec()
        self.num_envs = num_envs
        self.default_beams = beams
        self.autoreset = autoreset
        self.dt = self.robot.dt
        self.max_steps = round((time_limit or self.world.time_limit) / self.dt)
        self.angle_min = -math.pi
        self.range_min, self.range_max = self.robot.range_min, self.robot.range_max
        self.single_observation_space = gym.spaces.Box(-1.0, 1.0, (self.spec.size,), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)

        self._loops = _Loops(self.world)
        m = len(self.world.moving)
        self.obstacle_radii = np.array([o.radius for o in self.world.moving], dtype=np.float64)
        self._base_speed = np.array([o.speed for o in self.world.moving], dtype=np.float64)
        self._phase = np.array([o.phase for o in self.world.moving], dtype=np.float64)
        self._is_walker = np.array([o.area is not None for o in self.world.moving], dtype=bool)
        self._walkers, self._loop_discs = np.flatnonzero(self._is_walker), np.flatnonzero(~self._is_walker)
        self._static_check = self._is_walker | ~self._loops.clear_of(self.world, self.obstacle_radii)
        self._areas = np.array([o.area or self.world.bounds for o in self.world.moving]).reshape(m, 4)
        fastest = self.robot.limits.v_max * _interval_max(self.randomization.velocity_scale) + (
            self._base_speed.max(initial=0.0) * _interval_max(self.randomization.obstacle_speed_scale))
        self.substeps = max(1, math.ceil(fastest * self.dt / MAX_SUBSTEP_MOTION))
        self._next_run = 0
        self._allocate(m)
        self._rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ state
    def _allocate(self, m: int) -> None:
        n = self.num_envs
        self.pose = np.zeros((n, 3))
        self.odom_pose = np.zeros((n, 3))
        self.twist = np.zeros((n, 2))
        self.goal = np.zeros((n, 2))
        self.radius = np.full(n, self.robot.radius)
        self.beams = np.full(n, self.default_beams, dtype=np.int64)
        self.outcome = np.full(n, "", dtype=object)
        self.steps = np.zeros(n, dtype=np.int64)
        self.episode_return = np.zeros(n)
        self.path_length = np.zeros(n)
        self.contact_gap = np.full(n, np.inf)
        """Clearance (m, < 0) at the substep the episode's collision was found, inf before one: the end of the step
        is later, when the discs have moved on (deeper into the robot, or away from a graze)."""
        self.contact_moving = np.zeros(n, dtype=bool)
        """Whether that collision was with a moving disc (it was nearer than the static map then)."""
        self.obstacle_positions = np.zeros((n, m, 2))
        self.obstacle_velocities = np.zeros((n, m, 2))
        self._arc = np.zeros((n, m))
        self._static_bound = np.full((n, m), -np.inf)
        self._clear_bound = np.full(n, -np.inf)
        self._direction = np.ones((n, m))
        self._heading = np.zeros((n, m))
        self._speed = np.zeros((n, m))
        self._noise = np.zeros(n)
        self._dropout = np.zeros(n)
        self._dropout_value = np.full(n, np.inf)
        self._vscale = np.ones(n)
        self._latency = np.zeros(n, dtype=np.int64)
        self._odom_error = np.ones((n, 2))
        self._history = np.zeros((n, self.randomization.latency_steps + 1, self.spec.sectors))
        self._ranges = np.zeros(0, dtype=np.float32)
        self._offsets = np.zeros(n + 1, dtype=np.int64)
        self._sectors = np.zeros((n, self.spec.sectors))

    @property
    def elapsed(self) -> np.ndarray:
        return self.steps * self.dt

    @property
    def angle_increments(self) -> np.ndarray:
        return 2.0 * math.pi / self.beams

    @property
    def angle_increment(self) -> float:
        """The one beam spacing of all envs (raises when beam counts are randomised per env)."""
        if np.any(self.beams != self.beams[0]):
            raise ValueError("envs have different beam counts: use angle_increments[i]")
        return float(2.0 * math.pi / self.beams[0])

    def scan(self, i: int) -> np.ndarray:
        """Env i's latest raw ranges (float32, like LaserScan.ranges): +inf no return, -inf too close, drops."""
        return self._ranges[self._offsets[i]:self._offsets[i + 1]]

    @property
    def scans(self) -> np.ndarray | list[np.ndarray]:
        """All raw scans: an (E, beams) array when beam counts agree, else a list."""
        if np.all(self.beams == self.beams[0]):
            return self._ranges.reshape(self.num_envs, -1)
        return [self.scan(i) for i in range(self.num_envs)]

    @property
    def odom_twist(self) -> np.ndarray:
        """(E, 2) v, w as the wheel odometry measures them: the true twist times this episode's drift error, the
        rates ``odom_pose`` is integrated with."""
        return self.twist * self._odom_error

    @property
    def lidar_ground_truth(self) -> np.ndarray:
        """Sector minima (m) of each env's latest scan (E, sectors): its noise and dropouts, but no latency."""
        return self._sectors

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Reset every env. ``options={"runs": [...]}`` sets episodes explicitly: Run objects or indices
        into ``world.runs``, one per env. Without it, worlds with fixed runs cycle through them in order and
        other worlds sample free start/goal pairs."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self._next_run = 0
        obs = self.reset_envs(np.arange(self.num_envs), (options or {}).get("runs"))
        return obs, {"outcome": self.outcome.copy()}

    def reset_envs(self, env_ids, runs=None) -> np.ndarray:
        """Start new episodes in ``env_ids`` (runs as in ``reset``) and return their observations."""
        ids = np.atleast_1d(np.asarray(env_ids, dtype=np.int64))
        episodes = [self._resolve_run(r) for r in runs] if runs is not None else [None] * len(ids)
        if len(episodes) != len(ids):
            raise ValueError(f"got {len(episodes)} runs for {len(ids)} envs")
        self._randomize(ids)
        for i, run in zip(ids, episodes, strict=True):
            self._place(int(i), run)
        self.twist[ids] = 0.0
        self._clear_bound[ids] = -np.inf
        self._static_bound[ids] = self.world.static_clearance(self.obstacle_positions[ids])
        self.outcome[ids] = ""
        self.steps[ids] = 0
        self.episode_return[ids] = 0.0
        self.path_length[ids] = 0.0
        self.contact_gap[ids] = np.inf
        self.contact_moving[ids] = False
        self._observe_lidar(ids)
        self._history[ids] = self._sectors[ids, None, :]
        return self._observation(ids)

    def _resolve_run(self, run) -> Run:
        if isinstance(run, Run):
            return run
        if isinstance(run, int | np.integer):
            if not 0 <= run < len(self.world.runs):
                raise ValueError(f"world {self.world.name!r} has {len(self.world.runs)} runs, no index {run}")
            return self.world.runs[int(run)]
        start, goal = run
        return Run(tuple(map(float, start)), tuple(map(float, goal)))

    def _randomize(self, ids: np.ndarray) -> None:
        r, rng, n = self.randomization, self._rng, len(ids)
        self._noise[ids] = _draw(rng, r.noise_std, n)
        self._dropout[ids] = _draw(rng, r.dropout, n)
        values = np.array([DROPOUT_CODES[v] for v in r.dropout_values])
        self._dropout_value[ids] = values[rng.integers(len(values), size=n)]
        if r.beams is not None:
            self.beams[ids] = np.asarray(r.beams)[rng.integers(len(r.beams), size=n)]
        if r.radius is not None:
            self.radius[ids] = _draw(rng, r.radius, n)
        self._vscale[ids] = _draw(rng, r.velocity_scale, n)
        self._latency[ids] = rng.integers(r.latency_steps + 1, size=n)
        self._odom_error[ids] = 1.0 + r.odom_drift * rng.standard_normal((n, 2))
        self._speed[ids] = self._base_speed * _draw(rng, r.obstacle_speed_scale, n)[:, None]

    def _place(self, i: int, run: Run | None) -> None:
        """Put env i's obstacles and robot at an episode start (sampled ones clear of the obstacles)."""
        sampled = run is None and not self.world.runs
        if run is None and self.world.runs:
            run = self.world.runs[self._next_run % len(self.world.runs)]
            self._next_run += 1
        for _ in range(50):
            if sampled:
                run = self.world.sample_episode(self._rng)
            self._place_obstacles(i, run.t0, np.asarray(run.start[:2]))
            gap = np.hypot(*(self.obstacle_positions[i] - run.start[:2]).T) - self.obstacle_radii
            if not sampled or gap.size == 0 or gap.min() > self.radius[i] + 0.5:
                break
        self.pose[i] = run.start
        self.odom_pose[i] = run.start
        self.goal[i] = run.goal

    def _place_obstacles(self, i: int, t0: float, start: np.ndarray) -> None:
        """Loop followers at their phase advanced by t0; then random walkers at free points of their area inset by
        their radius (where their moves are allowed), clear of every disc placed before them and >= 1 m from the
        start (the last of 100 candidates if none is)."""
        self._direction[i] = 1.0
        self._heading[i] = self._rng.uniform(-math.pi, math.pi, len(self.world.moving))
        self._arc[i] = self._phase * self._loops.length + self._speed[i] * t0
        self.obstacle_positions[i] = self._loops.position(self._arc[i][None])[0]
        self.obstacle_velocities[i] = 0.0
        placed = ~self._is_walker
        for k in self._walkers:
            radius = self.obstacle_radii[k]
            low, high = self._areas[k, :2] + radius, self._areas[k, 2:] - radius
            for _ in range(100):
                p = self._rng.uniform(low, high)
                others = np.hypot(*(self.obstacle_positions[i, placed] - p).T) - self.obstacle_radii[placed]
                if (self.world.static_clearance(p) > radius and np.all(others > radius)
                        and np.hypot(*(p - start)) > radius + 1.0):
                    break
            self.obstacle_positions[i, k] = p
            placed[k] = True

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray):
        """Advance every env one control period with normalised actions (E, 2) in [-1, 1]."""
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2)
        v, w = self.robot.limits.to_si(a)
        return self.step_velocities(v, w)

    def step_velocities(self, v: np.ndarray, w: np.ndarray):
        """``step`` with SI commands (m/s, rad/s), clipped to each env's (randomised) limits."""
        lim = self.robot.limits
        v = np.clip(np.broadcast_to(np.asarray(v, dtype=np.float64), (self.num_envs,)),
                    lim.v_min * self._vscale, lim.v_max * self._vscale)
        w = np.clip(np.broadcast_to(np.asarray(w, dtype=np.float64), (self.num_envs,)),
                    -lim.w_max * self._vscale, lim.w_max * self._vscale)
        active = self.outcome == ""
        reached, collided = self._advance(v, w, active)
        self.steps[active] += 1
        timeout = active & ~reached & ~collided & (self.steps >= self.max_steps)
        self.outcome[reached] = "reached"
        self.outcome[collided] = "collision"
        self.outcome[timeout] = "timeout"

        all_ids = np.arange(self.num_envs)
        self._observe_lidar(all_ids)
        self._history = np.roll(self._history, 1, axis=1)
        self._history[:, 0] = self._sectors
        obs = self._observation(all_ids)
        distance, angle = goal_features(self.pose[:, 0], self.pose[:, 1], self.pose[:, 2],
                                        self.goal[:, 0], self.goal[:, 1])
        reward = compute_reward(self._sectors / self.spec.max_range, distance, angle, self.twist[:, 0],
                                self.twist[:, 1], reached, collided, self.reward_config)
        reward = np.where(active, reward, 0.0)
        self.episode_return += reward
        terminated = reached | collided
        truncated = timeout
        done = terminated | truncated
        info = {
            "outcome": np.where(done, self.outcome, ""),
            "episode": {"r": self.episode_return.copy(), "l": self.steps.copy(), "t": self.elapsed.copy(),
                        "path_length": self.path_length.copy()},
            "_episode": done.copy(),
        }
        if self.autoreset and done.any():
            info["final_obs"] = obs.copy()
            info["_final_obs"] = done.copy()
            ids = np.flatnonzero(done)
            obs[ids] = self.reset_envs(ids)
        return obs, reward.astype(np.float32), terminated, truncated, info

    def _advance(self, v: np.ndarray, w: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integrate robot and obstacles over one control period in substeps; first event per env wins.

        Conservative advancement: ``_clear_bound`` is a lower bound on each env's clearance. A substep moves
        the robot by at most |v| h and every disc by at most its speed h, so the bound shrinks by that much;
        only envs whose bound could reach zero get their exact clearance computed (a contact is still found
        at the same substep, the others cannot touch anything).
        """
        h = self.dt / self.substeps
        robot = self.robot
        reached = np.zeros(self.num_envs, dtype=bool)
        collided = np.zeros(self.num_envs, dtype=bool)
        moving = active.copy()
        disc_motion = self._speed.max(axis=1, initial=0.0) * h
        for _ in range(self.substeps):
            self._move_obstacles(h)
            twist = self.twist
            dv = v - twist[:, 0] if robot.accel_v is None else np.clip(v - twist[:, 0], -robot.accel_v * h,
                                                                         robot.accel_v * h)
            dw = w - twist[:, 1] if robot.accel_w is None else np.clip(w - twist[:, 1], -robot.accel_w * h,
                                                                         robot.accel_w * h)
            twist[moving] += np.stack([dv, dw], axis=-1)[moving]
            new_pose = integrate_pose(self.pose, twist[:, 0], twist[:, 1], h)
            odom_twist = self.odom_twist
            new_odom = integrate_pose(self.odom_pose, odom_twist[:, 0], odom_twist[:, 1], h)
            robot_motion = np.abs(twist[:, 0]) * h
            self.path_length[moving] += robot_motion[moving]
            self.pose[moving] = new_pose[moving]
            self.odom_pose[moving] = new_odom[moving]
            self._clear_bound -= np.where(moving, robot_motion, 0.0) + disc_motion + _BOUND_MARGIN
            check = np.flatnonzero(moving & (self._clear_bound <= 0.0))
            self._clear_bound[check] = self._clearance(check)
            hit = moving & (self._clear_bound < 0.0)
            if hit.any():  # the bound of a hit env is its exact clearance, just computed
                contact = np.flatnonzero(hit)
                self.contact_gap[contact] = self._clear_bound[contact]
                static = self.world.static_clearance(self.pose[contact, :2]) - self.radius[contact]
                self.contact_moving[contact] = static > self._clear_bound[contact]
            goal = moving & ~hit & (np.hypot(*(self.pose[:, :2] - self.goal).T) <= self.world.goal_tolerance)
            collided |= hit
            reached |= goal
            moving &= ~(hit | goal)
        self.twist[~active] = 0.0
        self.twist[collided | reached] = 0.0
        return reached, collided

    def step_clearance(self) -> np.ndarray:
        """Each env's clearance after the last step: at a collision the gap at its contact (the discs move on until
        the step ends), else the gap at the pose."""
        return np.where(self.outcome == "collision", self.contact_gap, self.clearance())

    def clearance(self, positions: np.ndarray | None = None) -> np.ndarray:
        """Gap (m) between each env's robot disc (at ``positions`` (E, 2), default the pose) and anything."""
        return self._clearance(np.arange(self.num_envs), positions)

    def _clearance(self, ids: np.ndarray, positions: np.ndarray | None = None) -> np.ndarray:
        """``clearance`` of envs ``ids`` only (positions (len(ids), 2), default their poses)."""
        p = self.pose[ids, :2] if positions is None else positions
        gap = self.world.static_clearance(p)
        if self.obstacle_radii.size:
            gap = np.minimum(gap, point_circle_distance(p, self._moving_discs(ids)).min(axis=-1))
        return gap - self.radius[ids]

    def _move_obstacles(self, h: float) -> None:
        """One substep of the moving discs; a disc whose next position is blocked waits and turns around.

        Blocked means: deeper inside a static obstacle or another disc, or leaving a random walk's area. A disc
        placed in contact at an episode start (a loop follower whose loop grazes an obstacle, at its phase) may move
        out of it; it cannot move deeper, which would otherwise pin it there all episode.
        Discs ignore the robot (like the paper's moving obstacles): they cross its path and can run into it.
        """
        if not self.obstacle_radii.size:
            return
        walker = self._is_walker[None, :]
        self._heading += RANDOM_WALK_TURN * math.sqrt(h) * self._rng.standard_normal(self._heading.shape)
        step = self._speed * h
        arc = self._arc + self._direction * step
        proposal = np.empty_like(self.obstacle_positions)
        walkers, loops = self._walkers, self._loop_discs
        heading = self._heading[:, walkers]
        proposal[:, walkers] = self.obstacle_positions[:, walkers] + step[:, walkers, None] * np.stack(
            [np.cos(heading), np.sin(heading)], axis=-1)
        proposal[:, loops] = self._loops.position(arc[:, loops], loops)
        r = self.obstacle_radii
        blocked = np.zeros(proposal.shape[:2], dtype=bool)
        # loops verified clear of the static map need no check; the others only where a disc's lower bound on
        # its static clearance (less this substep's motion) could fall below its radius
        bound = self._static_bound - step - _BOUND_MARGIN
        check = self._static_check & (bound < r)
        if check.any():
            exact = self.world.static_clearance(proposal[check])
            blocked[check] = (exact < r[np.nonzero(check)[1]]) & (exact < self._static_bound[check])
            bound[check] = exact
        area = self._areas[None]
        blocked |= walker & ((proposal[..., 0] < area[..., 0] + r) | (proposal[..., 1] < area[..., 1] + r)
                             | (proposal[..., 0] > area[..., 2] - r) | (proposal[..., 1] > area[..., 3] - r))
        both = (r[:, None] + r[None, :]) ** 2
        now = _squared_distances(self.obstacle_positions, self.obstacle_positions)  # 0 to itself: never blocks
        for others in (self.obstacle_positions, proposal):
            apart = _squared_distances(proposal, others)
            blocked |= np.any((apart < both) & (apart < now), axis=-1)
        new = np.where(blocked[..., None], self.obstacle_positions, proposal)
        self._static_bound = np.where(blocked, self._static_bound, bound)
        self.obstacle_velocities = (new - self.obstacle_positions) / h
        self.obstacle_positions = new
        self._arc = np.where(blocked, self._arc, arc)
        self._direction = np.where(blocked & ~walker, -self._direction, self._direction)
        turn = blocked & walker
        self._heading = np.where(turn, self._rng.uniform(-math.pi, math.pi, turn.shape), self._heading)

    def predict_obstacles(self, times: np.ndarray) -> np.ndarray:
        """Ground truth for the expert: where the discs will be after ``times`` (T,) s, (E, T, M, 2).

        Loop followers advance along their loops, random walkers keep their current velocity; blocking
        (a disc waiting for another) is not foreseen.
        """
        t = np.asarray(times, dtype=np.float64)[None, :, None]
        loops = self._loops.position(self._arc[:, None] + (self._direction * self._speed)[:, None] * t)
        walks = self.obstacle_positions[:, None] + self.obstacle_velocities[:, None] * t[..., None]
        return np.where(self._is_walker[None, None, :, None], walks, loops)

    # ------------------------------------------------------------------ sensing
    def _observe_lidar(self, ids: np.ndarray) -> None:
        """Cast env ``ids``' beams, store their raw ranges, and abstract them into sectors."""
        circles = self._circles(ids)
        dist, offsets = cast_rays(self.pose[ids, :2], self.pose[ids, 2], self.beams[ids],
                                  self.world.segments, circles, self.range_max)
        ranges = self._corrupt(dist, offsets, ids)
        self._store_ranges(ids, ranges, offsets)
        counts = np.unique(self.beams[ids])
        for beams in counts:
            group = ids[self.beams[ids] == beams]
            # one beam count: ``ranges`` already is the (ids, beams) block, in ids' order
            scans = ranges.reshape(len(ids), -1) if len(counts) == 1 else np.stack([self.scan(i) for i in group])
            self._sectors[group] = abstract_scan(scans, self.angle_min, 2.0 * math.pi / beams, self.range_min,
                                                 self.range_max, sectors=self.spec.sectors,
                                                 max_range=self.spec.max_range)

    def _circles(self, ids: np.ndarray) -> np.ndarray:
        static = np.broadcast_to(self.world.circles[None], (len(ids), *self.world.circles.shape))
        if not self.obstacle_radii.size:
            return np.ascontiguousarray(static)
        return np.concatenate([static, self._moving_discs(ids)], axis=1)

    def _moving_discs(self, ids: np.ndarray) -> np.ndarray:
        """Envs ``ids``' moving discs as circles (len(ids), M, 3): x, y, radius."""
        radii = np.broadcast_to(self.obstacle_radii[None, :, None], (len(ids), self.obstacle_radii.size, 1))
        return np.concatenate([self.obstacle_positions[ids], radii], axis=-1)

    def _corrupt(self, dist: np.ndarray, offsets: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """Exact distances -> raw driver ranges: noise, +inf beyond range_max, -inf too close, dropouts."""
        counts = np.diff(offsets)
        ranges = dist.copy()
        if np.any(self._noise[ids] > 0.0):
            ranges += np.repeat(self._noise[ids], counts) * self._rng.standard_normal(ranges.size)
        ranges = np.where(np.isfinite(dist), np.maximum(ranges, 0.0), dist)
        ranges[dist < self.range_min] = -np.inf
        ranges[ranges > self.range_max] = np.inf
        if np.any(self._dropout[ids] > 0.0):
            drop = self._rng.random(ranges.size) < np.repeat(self._dropout[ids], counts)
            ranges[drop] = np.repeat(self._dropout_value[ids], counts)[drop]
        return ranges.astype(np.float32)

    def _store_ranges(self, ids: np.ndarray, ranges: np.ndarray, offsets: np.ndarray) -> None:
        if len(ids) == self.num_envs:
            self._ranges, self._offsets = ranges, offsets
            return
        beams = self.beams[0]
        if np.array_equal(self._offsets, np.arange(self.num_envs + 1) * beams) and np.all(self.beams[ids] == beams):
            # every scan keeps its length: overwrite the reset envs' rows of a copy (earlier scans stay intact)
            rows = self._ranges.reshape(self.num_envs, beams).copy()
            rows[ids] = ranges.reshape(len(ids), beams)
            self._ranges = rows.reshape(-1)
            return
        parts = [self.scan(i) for i in range(self.num_envs)]
        for k, i in enumerate(ids):
            parts[i] = ranges[offsets[k]:offsets[k + 1]]
        self._offsets = np.concatenate([[0], np.cumsum([len(p) for p in parts])])
        self._ranges = np.concatenate(parts)

    def _observation(self, ids: np.ndarray) -> np.ndarray:
        delayed = self._history[ids, self._latency[ids]]
        distance, angle = goal_features(self.odom_pose[ids, 0], self.odom_pose[ids, 1], self.odom_pose[ids, 2],
                                        self.goal[ids, 0], self.goal[ids, 1])
        return normalize_observation(delayed, distance, angle, self.spec)

    def close(self) -> None:
        """Nothing to release; present for Gymnasium compatibility."""


class NavEnv(gym.Env):
    """One navigation episode as a Gymnasium env (``iltd3_nav/Nav-v0``); ``info`` carries raw scan and pose."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, world: World | str = "train-1", beams: int = 1800, **kwargs) -> None:
        kwargs.setdefault("autoreset", False)
        self.vec = VecNavEnv(world, 1, beams, **kwargs)
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        run = (options or {}).get("run")
        obs, _ = self.vec.reset(seed=seed, options=None if run is None else {"runs": [run]})
        return obs[0], self._info()

    def step(self, action):
        obs, reward, terminated, truncated, _ = self.vec.step(np.asarray(action)[None])
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), self._info()

    def _info(self) -> dict:
        v = self.vec
        return {"scan": v.scan(0).copy(), "pose": v.pose[0].copy(), "odom_pose": v.odom_pose[0].copy(),
                "twist": v.twist[0].copy(), "goal": v.goal[0].copy(), "outcome": v.outcome[0]}

