"""Evaluation harness: every method (policy, expert, DWA) drives the same fixed test runs in the same simulator.

A ``Controller`` sees a ``VecNavEnv`` batch: ``reset(env)`` before the episodes start, then
``act(obs, env) -> (num_envs, 2)`` normalised actions each control step. Learned policies use only ``obs`` (or,
through ``PolicyController``, the raw scans and odometry exactly as on a robot); the expert reads the env's
ground truth; DWA reads the raw scans and odometry.

``iltd3 evaluate --model models/iltd3.pt`` (or ``--baseline NAME``, one of ``BASELINES``) runs the test
world's 50 fixed runs; ``--safety`` puts the model behind the navigator's safety layer (``SupervisedController``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from iltd3_nav.cli import HelpFormatter
from iltd3_nav.recovery import RotateRecovery
from iltd3_nav.safety import SafetyConfig, State, Supervisor
from iltd3_nav.sim.dwa import DWAController, teaching_dwa
from iltd3_nav.sim.env import DROPOUT_CODES, Randomization, VecNavEnv
from iltd3_nav.sim.expert import ExpertController, teaching_expert
from iltd3_nav.sim.world import World, WorldError, load_world

if TYPE_CHECKING:
    from iltd3_nav.runtime import NavigationPolicy  # torch: imported lazily where a model is loaded


class EvaluationError(ValueError):
    """A user mistake in what to evaluate (bad model file, unknown baseline); the message says which."""


STANDING_SPEED = 0.1
"""m/s over its last second below which a robot hit by a disc counts as standing (discs ignore the robot)."""


@runtime_checkable
class Controller(Protocol):
    def reset(self, env: VecNavEnv) -> None: ...

    def act(self, obs: np.ndarray, env: VecNavEnv) -> np.ndarray: ...


@dataclass
class Trajectory:
    """One evaluated episode: true poses (T, 3), moving obstacles (T, M, 2), and how it ended."""

    run: int
    poses: np.ndarray
    obstacles: np.ndarray
    goal: np.ndarray
    outcome: str
    time_s: float
    reward: float
    path_length: float
    min_clearance: float
    hit: str = ""
    """What a collision was with: "static" (the map) or "moving" (a disc); "" for other outcomes."""
    speed_before: float = 0.0
    """Mean speed (m/s) over the episode's last second: a moving disc ran into a robot that stood if ~0."""


@dataclass
class EvalResult:
    success_rate: float
    avg_time_s: float | None
    avg_reward: float
    collisions: int
    timeouts: int
    episodes: int
    trajectories: list[Trajectory] = field(default_factory=list, repr=False)

    def summary(self) -> dict:
        """The JSON object ``iltd3 evaluate --json`` prints."""
        return {"success_rate": self.success_rate, "avg_time_s": self.avg_time_s, "avg_reward": self.avg_reward,
                "collisions": self.collisions, "timeouts": self.timeouts, "episodes": self.episodes}


PROPOSALS = ("il", "td3")
"""An IL-TD3 model's proposals, in the exported order (``export.PROPOSERS``, ``NavigationPolicy.last_q``): the IL
actor's, the TD3-LSTM actor's."""


def proposal_label(proposal: str | None) -> str:
    """What a report appends to a model's name when it executes one proposal only."""
    return "" if proposal is None else f" ({proposal} proposal only)"


class PolicyController:
    """Drives one ``iltd3_nav.runtime.NavigationPolicy`` per env from raw scans and odometry, as a robot would.
    ``proposal`` (one of ``PROPOSALS``): an IL-TD3 model executes only that actor's proposal."""

    def __init__(self, path: str | Path, proposal: str | None = None) -> None:
        from iltd3_nav.runtime import ModelError, NavigationPolicy  # lazy: torch is heavy and optional here

        self.path = Path(path)
        if proposal is not None and proposal not in PROPOSALS:
            raise EvaluationError(f"unknown proposal {proposal!r}: use one of {', '.join(PROPOSALS)}")
        try:
            self.policy = NavigationPolicy.load(self.path,
                                                proposal=None if proposal is None else PROPOSALS.index(proposal))
        except ModelError as exc:
            raise EvaluationError(str(exc)) from None
        self.name = self.path.name + proposal_label(proposal)
        self.policies: list = []

    def reset(self, env: VecNavEnv) -> None:
        self.policies = [self.policy.copy() for _ in range(env.num_envs)]

    def act(self, obs: np.ndarray, env: VecNavEnv) -> np.ndarray:
        actions = np.zeros((env.num_envs, 2))
        for i, policy in enumerate(self.policies):
            if not env.outcome[i]:
                actions[i] = env.robot.limits.to_normalized(*self.command(i, policy, env))
        return actions

    def command(self, i: int, policy: NavigationPolicy, env: VecNavEnv) -> tuple[float, float]:
        """(v, w) for env ``i``: the policy's own."""
        return policy.act(env.scan(i), *scan_geometry(env, i), pose=tuple(env.odom_pose[i]), goal=tuple(env.goal[i]),
                          stamp=float(env.elapsed[i]))


class SupervisedController(PolicyController):
    """A model behind the navigator's safety layer (``iltd3_nav.safety``, its default parameters): the e-stop
    stops forward motion into a return within 0.3 m of travel, and the model's rotate recovery is told when
    it did (``NavigationPolicy.act(held=)``), as ``ros2 run iltd3_nav navigator`` does. The paper's table
    evaluates the policy alone; this is what the deployed stack does in the same runs."""

    def __init__(self, path: str | Path, stop_distance: float = SafetyConfig.stop_distance,
                 stop_half_width: float = SafetyConfig.stop_half_width, proposal: str | None = None) -> None:
        super().__init__(path, proposal)
        self.name = f"{self.name} + safety"
        try:  # refused here, with the navigator's own message, rather than when the first episode starts
            self.config = SafetyConfig(stop_distance=stop_distance, stop_half_width=stop_half_width)
        except ValueError as error:
            raise EvaluationError(str(error)) from None
        self.decisions = self.held_decisions = 0  # over every episode driven: how often the e-stop stepped in

    def reset(self, env: VecNavEnv) -> None:
        super().reset(env)
        # as the node: the model's limits, and the goal counts as reached where the world says so
        self.config = replace(self.config, limits=self.policy.limits, goal_tolerance=env.world.goal_tolerance)
        self.supervisors = [Supervisor(self.config) for _ in range(env.num_envs)]
        for supervisor, goal in zip(self.supervisors, env.goal, strict=True):
            supervisor.set_goal(float(goal[0]), float(goal[1]))

    def command(self, i: int, policy: NavigationPolicy, env: VecNavEnv) -> tuple[float, float]:
        now, supervisor = float(env.elapsed[i]), self.supervisors[i]
        supervisor.on_odometry(now, *(float(value) for value in env.odom_pose[i]))
        supervisor.on_scan(now)
        decision = supervisor.drive(now, env.scan(i), scan_geometry(env, i), policy, stamp=now)
        if decision.state == State.ERROR:  # the node would stop and say so; in the simulator it is a bug, not a run
            raise RuntimeError(f"{self.name}, env {i} at {now:.1f} s: {decision.detail}")
        self.decisions += 1
        self.held_decisions += decision.held is True
        return decision.v, decision.w


def scan_geometry(env: VecNavEnv, i: int) -> tuple[float, float, float, float]:
    """LaserScan's angle_min, angle_increment, range_min, range_max of env ``i``'s lidar."""
    return env.angle_min, float(env.angle_increments[i]), env.range_min, env.range_max


class RuleController:
    """``inner`` with the rotate recovery a ``--recovery`` policy carries (``iltd3_nav.recovery``) on its commands."""

    def __init__(self, inner: Controller, name: str) -> None:
        self.inner, self.name = inner, name

    def reset(self, env: VecNavEnv) -> None:
        self.inner.reset(env)
        self.rule = RotateRecovery(env.num_envs, limits=env.robot.limits, spec=env.spec)

    def act(self, obs: np.ndarray, env: VecNavEnv) -> np.ndarray:
        return self.rule(np.asarray(self.inner.act(obs, env), dtype=np.float32), obs, env.elapsed)[0]


def teaching_dwa_with_rule(sees_discs: bool = True) -> RuleController:
    """What an ``iltd3 train --teacher dwa --recovery`` clone imitates: the teacher's labels, the policy's rule;
    ``sees_discs=False``: the same teacher told nothing of the discs, so it sees what the clone sees."""
    labeller = teaching_dwa(recovery=False, sees_discs=sees_discs)
    return RuleController(labeller, labeller.name.removesuffix("-bare") + "-rule")


BASELINES = {"dwa": DWAController, "expert": ExpertController, "teacher": teaching_expert,
             "dwa-teacher": teaching_dwa, "dwa-teacher-bare": partial(teaching_dwa, recovery=False),
             "dwa-teacher-rule": teaching_dwa_with_rule,
             "dwa-teacher-blind": partial(teaching_dwa, sees_discs=False),
             "dwa-teacher-blind-bare": partial(teaching_dwa, recovery=False, sees_discs=False),
             "dwa-teacher-blind-rule": partial(teaching_dwa_with_rule, sees_discs=False)}
"""Built-in controllers by name: classical DWA, the privileged expert, it configured to teach (the planner
teacher), DWA told where the discs will be (the DWA teacher, ``iltd3 train --teacher dwa``), that teacher without
its rotate recovery (what it labels with ``--recovery``), with the policy's rule in its place, and the same three
told nothing of the discs (``--teacher dwa-blind``: labels a clone can explain from its own inputs)."""


def make_controller(baseline: str | None = None, model: str | Path | None = None, safety: bool = False,
                    proposal: str | None = None, **safety_params: float) -> Controller:
    """The controller a CLI asked for: an exported model file (``safety``: behind the navigator's safety layer,
    with ``safety_params`` such as ``stop_distance``; ``proposal``: ``PolicyController``'s), or one of
    ``BASELINES``."""
    if model is not None:
        return (SupervisedController(model, proposal=proposal, **safety_params) if safety
                else PolicyController(model, proposal))
    if baseline not in BASELINES:
        raise EvaluationError(f"unknown baseline {baseline!r}: use one of {', '.join(BASELINES)}, or --model PATH")
    return BASELINES[baseline]()


def run_episodes(controller: Controller, world: World | str, runs: list[int], *, beams: int = 1800,
                 seed: int = 0, batch: int = 50, progress: bool = False, **randomisation) -> list[Trajectory]:
    """Drive ``runs`` (indices into the world's fixed runs; sampled episodes if it has none) in batches."""
    world = load_world(world) if isinstance(world, str) else world
    out: list[Trajectory] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(runs), unit="episode", desc=f"evaluate {world.name}", file=sys.stderr)
    for start in range(0, len(runs), batch):
        chunk = runs[start:start + batch]
        env = VecNavEnv(world, len(chunk), beams, seed + start, randomization=Randomization(**randomisation),
                        autoreset=False)
        obs, _ = env.reset(options={"runs": chunk} if world.runs else None)
        controller.reset(env)
        poses, obstacles, clearance = [env.pose.copy()], [env.obstacle_positions.copy()], [env.clearance()]
        while np.any(env.outcome == ""):
            before = env.outcome == ""
            obs, *_ = env.step(controller.act(obs, env))
            poses.append(env.pose.copy())
            obstacles.append(env.obstacle_positions.copy())
            clearance.append(np.where(before, env.step_clearance(), np.inf))
            if bar is not None:
                bar.update(int(np.sum(before & (env.outcome != ""))))
        poses_a, obstacles_a, clearance_a = np.stack(poses), np.stack(obstacles), np.stack(clearance)
        for i, run in enumerate(chunk):
            steps = int(env.steps[i]) + 1
            last = poses_a[max(0, steps - 1 - round(1.0 / env.dt)):steps, i, :2]
            out.append(Trajectory(run=run, poses=poses_a[:steps, i], obstacles=obstacles_a[:steps, i],
                                  goal=env.goal[i].copy(), outcome=str(env.outcome[i]),
                                  time_s=float(env.elapsed[i]), reward=float(env.episode_return[i]),
                                  path_length=float(env.path_length[i]),
                                  min_clearance=float(clearance_a[:steps, i].min()),
                                  hit=("moving" if env.contact_moving[i] else "static")
                                  if env.outcome[i] == "collision" else "",
                                  speed_before=float(np.sum(np.hypot(*np.diff(last, axis=0).T))
                                                     / max((len(last) - 1) * env.dt, env.dt))))
    if bar is not None:
        bar.close()
    return out


def evaluate(controller: Controller, world: World | str = "test", episodes: int = 50, beams: int = 1800,
             seed: int = 0, *, progress: bool = False, **randomisation) -> EvalResult:
    """Success rate, average time of successful runs, average reward, collisions and timeouts over
    ``episodes`` runs (the world's fixed runs in order, repeating if more are asked for)."""
    world = load_world(world) if isinstance(world, str) else world
    runs = [i % len(world.runs) for i in range(episodes)] if world.runs else list(range(episodes))
    trajectories = run_episodes(controller, world, runs, beams=beams, seed=seed, progress=progress,
                                **randomisation)
    outcomes = [t.outcome for t in trajectories]
    times = [t.time_s for t in trajectories if t.outcome == "reached"]
    return EvalResult(
        success_rate=outcomes.count("reached") / max(len(outcomes), 1),
        avg_time_s=float(np.mean(times)) if times else None,
        avg_reward=float(np.mean([t.reward for t in trajectories])) if trajectories else 0.0,
        collisions=outcomes.count("collision"),
        timeouts=outcomes.count("timeout"),
        episodes=len(outcomes),
        trajectories=trajectories,
    )


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="iltd3 evaluate", description="Drive an exported model (--model) or a built-in controller "
        "(--baseline) through a world's fixed runs (the test world's 50 by default) and print success rate, "
        "average time of the successful runs, average reward, collisions (with the static map or a moving disc, "
        "and how many of those hit a standing robot) and timeouts; --json prints one JSON object instead.\n\n"
        "--safety puts the model behind the navigator's safety layer, as `ros2 run iltd3_nav navigator` runs it. "
        "--beams, --noise, --dropout and --no-moving change the lidar or the world for the same runs.",
        formatter_class=HelpFormatter)
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--model", type=Path, help="exported policy file (iltd3 export), e.g. models/iltd3.pt")
    who.add_argument("--baseline", choices=BASELINES,
                     help="built-in controller instead of a model (teacher: the planner that labels IL data by "
                          "default; dwa-teacher: the one `iltd3 train --teacher dwa` uses; -bare: without its "
                          "rotate recovery, as it labels with --recovery; -rule: that plus the policy's rule)")
    parser.add_argument("--world", default="test", help="world name or YAML path (default: test)")
    parser.add_argument("--episodes", type=int, default=50, help="episodes; fixed runs in order (default: 50)")
    parser.add_argument("--beams", type=int, default=1800, help="lidar beams over 360 deg (default: 1800)")
    parser.add_argument("--seed", type=int, default=0, help="seed for noise, dropouts, random walks (default: 0)")
    parser.add_argument("--noise", type=float, default=0.0, help="Gaussian range noise std in m (default: 0)")
    parser.add_argument("--dropout", type=float, default=0.0, help="fraction of beams dropped (default: 0)")
    parser.add_argument("--dropout-value", choices=sorted(DROPOUT_CODES), default="inf",
                        help="how dropped beams read, like real drivers: inf, zero or nan (default: inf)")
    parser.add_argument("--no-moving", action="store_true",
                        help="remove the world's moving obstacles (same runs): separates getting round the static "
                             "map from avoiding the discs")
    parser.add_argument("--safety", action="store_true",
                        help="with --model: drive through the navigator's safety layer at its default parameters "
                             "(e-stop at 0.3 m of travel; the model's rotate recovery told when it holds the robot), "
                             "as `ros2 run iltd3_nav navigator` does")
    parser.add_argument("--stop-distance", type=float,
                        help=f"with --safety: the navigator's stop_distance, m (default {SafetyConfig.stop_distance})")
    parser.add_argument("--stop-half-width", type=float,
                        help=f"with --safety: the navigator's stop_half_width, m (default "
                             f"{SafetyConfig.stop_half_width})")
    parser.add_argument("--proposal", choices=PROPOSALS,
                        help="with an IL-TD3 --model: execute only the IL actor's or the TD3-LSTM actor's proposal "
                             "instead of the one the critic scores higher (what the selection is worth)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.beams < 8 or args.noise < 0 or not 0 <= args.dropout <= 1:
        parser.error("need --episodes >= 1, --beams >= 8, --noise >= 0, 0 <= --dropout <= 1")
    if args.safety and args.model is None:
        parser.error("--safety needs --model (the baselines have no navigator in front of them)")
    safety_params = {name: value for name, value in (("stop_distance", args.stop_distance),
                                                     ("stop_half_width", args.stop_half_width)) if value is not None}
    if safety_params and not args.safety:
        parser.error("--stop-distance and --stop-half-width set the safety layer: add --safety")
    if args.proposal and args.model is None:
        parser.error("--proposal needs an IL-TD3 --model")
    try:
        controller = make_controller(args.baseline, args.model, args.safety, args.proposal, **safety_params)
        world = load_world(args.world)
        if args.no_moving:
            world = replace(world, moving=())
        result = evaluate(controller, world, args.episodes, args.beams, args.seed,
                          progress=not (args.json or args.no_progress), noise_std=args.noise,
                          dropout=args.dropout, dropout_values=(args.dropout_value,))
    except (EvaluationError, WorldError) as exc:
        print(f"iltd3 evaluate: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result.summary()))
        return 0
    avg_time = "n/a" if result.avg_time_s is None else f"{result.avg_time_s:.1f} s"
    conditions = [f"{args.beams} beams", f"noise {args.noise:g} m" if args.noise else "",
             f"{args.dropout:g} dropped as {args.dropout_value}" if args.dropout else "",
             f"seed {args.seed}" if args.seed else "",
             ", ".join(f"{k} {v:g} m" for k, v in safety_params.items())]
    print(f"{args.model or args.baseline}{proposal_label(args.proposal)}"
          f"{' behind the safety layer' if args.safety else ''} on {args.world}"
          f"{' without its moving obstacles' if args.no_moving else ''}"
          f" ({result.episodes} episodes, {', '.join(filter(None, conditions))})")
    print(f"  success rate     {100 * result.success_rate:.1f} %")
    print(f"  avg time (succ.) {avg_time}")
    print(f"  avg reward       {result.avg_reward:.1f}")
    rammed = [t for t in result.trajectories if t.hit == "moving"]
    stood = sum(t.speed_before < STANDING_SPEED for t in rammed)
    print(f"  collisions       {result.collisions} ({result.collisions - len(rammed)} with the static map, "
          f"{len(rammed)} with a moving disc, {stood} of those while the robot stood)")
    print(f"  timeouts         {result.timeouts}")
    if isinstance(controller, SupervisedController):
        print(f"  safety layer     the e-stop held {controller.held_decisions} of {controller.decisions} decisions "
              f"({100 * controller.held_decisions / max(controller.decisions, 1):.1f} %)")
    return 0
