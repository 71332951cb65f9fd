"""``iltd3 train``: train il / ddpg / td3 / td3-lstm / il-td3 in the simulator on the paper's schedule.

Schedule (paper): three training worlds of rising difficulty, switched every 100 episodes (train-1, train-2,
train-3, train-1, ...), counted over all vectorised envs together (``--worlds`` changes the list). IL is cloned
from expert demonstrations recorded on the same worlds; IL-TD3 first does exactly that, then trains TD3-LSTM with
the frozen IL actor as the second proposer. A run folder holds ``episodes.csv`` (one row per finished episode),
``bc.csv``, ``demonstrations.json``, TensorBoard events (``tb/``), ``config.json`` and ``checkpoint.pt`` (latest;
``--resume`` continues from it, ``iltd3 export RUN -o model.pt`` exports it).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from iltd3_nav.agents.bc import Demonstrations, actor_driver, collect_demonstrations, train_bc
from iltd3_nav.agents.checkpoint import CHECKPOINT_NAME, load_checkpoint, save_checkpoint
from iltd3_nav.agents.config import ALGORITHMS, AgentConfig, agent_network_configs, il_network
from iltd3_nav.agents.replay import HistoryWindow, ReplayBuffer, episode_windows
from iltd3_nav.agents.td3 import ActorCritic, with_exploration_noise
from iltd3_nav.cli import HelpFormatter
from iltd3_nav.export import CONTROL_PERIOD
from iltd3_nav.models import Actor
from iltd3_nav.sim.env import terminal_observations

TRAIN_WORLDS = ("train-1", "train-2", "train-3")
EPISODE_FIELDS = ("episode", "world", "reward", "outcome", "success", "collision", "timeout", "length",
                  "time_s", "il_fraction", "env_steps", "updates", "wall_s")


@dataclass(frozen=True)
class RunConfig:
    """How a run is driven (the agent's hyper-parameters are ``AgentConfig``)."""

    algorithm: str = "il-td3"
    episodes: int = 1000
    seed: int = 0
    num_envs: int = 8
    beams: int = 360
    """Simulated beams when not randomised (the policy sees 36 sectors either way)."""
    randomize: bool = True
    """The simulator's training domain randomisation (noise, dropouts, 360-1800 beams, radius, latency...)."""
    worlds: tuple[str, ...] = TRAIN_WORLDS
    switch_every: int = 100
    demo_steps: int = 3000
    """Vector steps of expert demonstrations (x num_envs transitions), split evenly over the worlds."""
    execute_noise: float = 0.2
    """DART noise on the expert's executed actions while recording (labels stay clean)."""
    dagger_rounds: int = 2
    """Rounds in which the clone drives and the expert labels (0: plain behaviour cloning)."""
    teacher: str = "planner"
    """Who labels the demonstrations and DAgger rounds: one of ``TEACHERS`` (see ``make_teacher``)."""
    recovery: bool = False
    """The policy carries ``iltd3_nav.recovery.RotateRecovery`` (in training, DAgger and the exported file); the
    teacher labels without a recovery of its own and the pairs the rule acted in are not cloned."""
    bags: tuple[str, ...] = ()
    """Recorded demonstrations (rosbag2 MCAP/sqlite3, ROS 1, or an ``iltd3 dataset`` .npz): IL clones these
    instead of the simulator's expert, with no DAgger rounds (nobody can label the clone's own states)."""
    checkpoint_every: int = 100
    max_minutes: float = 0.0
    """Stop the actor-critic phase (with a checkpoint) after this much wall-clock per invocation; 0 = no limit."""

    def to_dict(self) -> dict:
        data = asdict(self)
        data["worlds"] = list(self.worlds)
        data["bags"] = list(self.bags)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> RunConfig:
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        values["worlds"] = tuple(values.get("worlds", TRAIN_WORLDS))
        values["bags"] = tuple(values.get("bags", ()))
        return cls(**values)


def make_env(world: str, run: RunConfig, seed: int | list[int]):
    """The vectorised training env for ``world`` (imported lazily: the simulator is heavier than this module)."""
    from iltd3_nav.sim.env import VecNavEnv, training_randomization

    return VecNavEnv(world, run.num_envs, beams=run.beams, seed=seed,
                     randomization=training_randomization() if run.randomize else None)


TEACHERS = {"planner": ("teacher", "teacher"), "dwa": ("dwa-teacher", "dwa-teacher-bare"),
            "dwa-blind": ("dwa-teacher-blind", "dwa-teacher-blind-bare")}
"""``--teacher`` choices and the evaluation baselines each one is, with its own recovery and without (for a policy
that carries one): the privileged planner configured to teach (``iltd3_nav.sim.expert.teaching_expert`` says why
not the default expert; it has no recovery), DWA told where the discs will be (``iltd3_nav.sim.dwa.teaching_dwa``
says why), or that DWA told nothing of the discs, whose labels depend only on what the clone sees."""


def make_teacher(name: str, own_recovery: bool = True):
    """The demonstrator and DAgger labeller ``name`` (a key of ``TEACHERS``), an evaluation Controller;
    ``own_recovery=False`` for a policy that carries its own (``RunConfig.recovery``)."""
    from iltd3_nav.evaluation import make_controller

    if name not in TEACHERS:
        raise ValueError(f"unknown teacher {name!r}: use one of {', '.join(TEACHERS)}")
    with_own, without = TEACHERS[name]
    return make_controller(with_own if own_recovery else without)


def make_recovery(run: RunConfig):
    """The rule the policy carries (``RunConfig.recovery``) for the run's envs, or None."""
    from iltd3_nav.recovery import RotateRecovery

    return RotateRecovery(run.num_envs) if run.recovery else None


def _forget_logged_after(path: Path, episodes: int) -> None:
    """Drop the rows of episodes past ``episodes`` from a run's episode log: a run stopped between checkpoints had
    logged them, and the resumed run trains (and logs) them again from the checkpoint."""
    if not path.is_file():
        return
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    kept = [row for row in rows if int(row["episode"]) <= episodes]
    if len(kept) < len(rows):
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=EPISODE_FIELDS)
            writer.writeheader()
            writer.writerows(kept)


@dataclass
class Logger:
    """Per-episode CSV + TensorBoard scalars in the run folder (appends on resume)."""

    out: Path
    tensorboard: bool = True
    _csv: object = field(init=False)
    _writer: csv.DictWriter = field(init=False)
    _tb: object = field(init=False, default=None)

    def __post_init__(self) -> None:
        path = self.out / "episodes.csv"
        new = not path.exists()
        self._csv = path.open("a", newline="")
        self._writer = csv.DictWriter(self._csv, fieldnames=EPISODE_FIELDS)
        if new:
            self._writer.writeheader()
        if self.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.out / "tb"))

    def episode(self, row: dict) -> None:
        self._writer.writerow(row)
        self._csv.flush()  # so `tail -f episodes.csv` follows a run
        if self._tb is not None:
            for key in ("reward", "success", "collision", "length", "il_fraction"):
                self._tb.add_scalar(f"episode/{key}", float(row[key]), row["episode"])

    def scalars(self, stats: dict[str, float], step: int) -> None:
        if self._tb is not None:
            for key, value in stats.items():
                if np.isfinite(value):
                    self._tb.add_scalar(f"train/{key}", value, step)

    def close(self) -> None:
        self._csv.close()
        if self._tb is not None:
            self._tb.close()


def env_metadata(run: RunConfig) -> dict:
    from iltd3_nav.perception import ObservationSpec
    from iltd3_nav.recovery import RecoveryConfig
    from iltd3_nav.sim.robot import ActionLimits

    return {"observation": ObservationSpec().to_dict(), "action_limits": ActionLimits().to_dict(),
            "control_period": CONTROL_PERIOD, "train_worlds": list(run.worlds), "randomized": run.randomize,
            "recovery": RecoveryConfig().to_dict() if run.recovery else None}


def bag_demonstrations(bags: tuple[str, ...], history: int,
                       progress: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Windows of ``history`` states (N, H, D), their mask (N, H) and the actions (N, 2) of recorded drives,
    sampled at the control period the runtime uses."""
    from iltd3_nav.dataset import ExtractOptions, load_dataset

    options = None if len(bags) == 1 and bags[0].endswith(".npz") else ExtractOptions(period=CONTROL_PERIOD)
    dataset = load_dataset(list(bags), options, progress=progress)
    expected = env_metadata(RunConfig())
    for key in ("observation", "action_limits"):  # the exported model states these: they must be the data's
        if dataset.metadata.get(key, expected[key]) != expected[key]:
            raise ValueError(f"{', '.join(bags)}: dataset {key} {dataset.metadata[key]} differ from the "
                             f"simulator's {expected[key]} used for training; extract with the defaults")
    period = dataset.metadata.get("options", {}).get("period", CONTROL_PERIOD)
    if abs(period - CONTROL_PERIOD) > 1e-9:  # 0: one pair per scan, at the lidar's rate
        rate = f"at the control period {CONTROL_PERIOD:g} s the model runs at, not {period or 'per scan'}"
        if history > 1:  # windows of H pairs must span H control periods, as in the simulator and on the robot
            raise ValueError(f"{', '.join(bags)}: pairs must be sampled {rate}; extract with "
                             f"`iltd3 dataset ... --period {CONTROL_PERIOD:g}`")
        print(f"iltd3 train: warning: {', '.join(bags)}: pairs are not sampled {rate} (`iltd3 dataset --period "
              f"{CONTROL_PERIOD:g}`); a feed-forward clone does not mind", file=sys.stderr)
    rows = np.arange(len(dataset.obs))
    episode_step = rows - np.maximum.accumulate(np.where(dataset.episode_starts, rows, 0))
    seq, valid = episode_windows(dataset.obs, episode_step, history)
    episodes = len(np.unique(dataset.episode_ids))
    return seq, valid, dataset.actions, {"round": 0, "driver": "bags", "bags": list(bags),
                                         "pairs": len(dataset.obs), "episodes": episodes}


def train_il(run: RunConfig, agent: AgentConfig, out: Path, progress: bool) -> tuple[Actor, list[Demonstrations]]:
    """Clone the demonstrations. From ``run.bags`` when given; else on every training world: round 0 the teacher
    drives (with DART noise), then ``dagger_rounds`` rounds in which the clone drives and the teacher labels;
    each round refits on all data. With ``run.recovery`` the rule rides along with every driver and the pairs it
    acted in are not cloned (every recorded pair of bags is). Returns the clone and the simulator demonstrations
    (none from bags). Writes bc.csv (epoch losses per round) and demonstrations.json (pairs, teacher/clone
    outcomes per round)."""
    rounds, losses = [], []
    recorded: list[Demonstrations] = []
    actor: Actor | None = None
    network = il_network(agent)
    pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per recorded part: its cloned pairs, computed once

    def fit(seq: np.ndarray, valid: np.ndarray, actions: np.ndarray) -> tuple[Actor, list[float]]:
        return train_bc(seq, actions, agent, seed=run.seed, progress=progress, network=network, valid=valid)

    if run.bags:
        seq, valid, a, summary = bag_demonstrations(run.bags, network.history, progress)
        actor, bag_losses = fit(seq, valid, a)
        rounds, losses = [summary], [(0, epoch, loss) for epoch, loss in enumerate(bag_losses)]
    for round_ in range(0 if run.bags else 1 + run.dagger_rounds):
        outcomes: list[str] = []
        for k, world in enumerate(run.worlds):
            seed = run.seed * 1000 + 100 * round_ + k
            demos = collect_demonstrations(
                make_teacher(run.teacher, own_recovery=not run.recovery), make_env(world, run, seed=seed),
                max(1, run.demo_steps // len(run.worlds)),
                driver=None if actor is None else actor_driver(actor, run.num_envs),
                execute_noise=run.execute_noise if actor is None else 0.0, seed=seed, progress=progress,
                recovery=make_recovery(run), label=f" (round {round_}, {Path(world).stem})")
            recorded.append(demos)
            pairs.append(demos.cloned_pairs(network.history))
            outcomes += demos.outcomes
        seq, valid, labels = (np.concatenate(part) for part in zip(*pairs, strict=True))
        actor, round_losses = fit(seq, valid, labels)
        losses += [(round_, epoch, loss) for epoch, loss in enumerate(round_losses)]
        rounds.append({"round": round_, "driver": "teacher" if round_ == 0 else "clone",
                       "pairs": len(seq), "recovery_pairs": int(sum((~d.cloned()).sum() for d in recorded)),
                       "outcomes": {o: outcomes.count(o) for o in sorted(set(outcomes))}})
    with (out / "bc.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["round", "epoch", "loss"])
        writer.writerows(losses)
    (out / "demonstrations.json").write_text(json.dumps(
        {"pairs": rounds[-1]["pairs"], "rounds": rounds}, indent=2))
    return actor, recorded


class Trainer:
    """One run: the IL phase (il, il-td3), then the actor-critic phase (all but il), checkpoints, logs."""

    def __init__(self, run: RunConfig, agent: AgentConfig, out: Path, *, progress: bool = True,
                 tensorboard: bool = True) -> None:
        self.run, self.agent, self.out = run, agent, out
        self.progress, self.tensorboard = progress, tensorboard
        self.nets = agent_network_configs(agent)
        self.il_actor: Actor | None = None
        self.learner: ActorCritic | None = None
        self.buffer: ReplayBuffer | None = None
        self.counters = {"episodes": 0, "env_steps": 0, "wall_s": 0.0, "il_done": False}
        self.resumed_in_block = 0
        """For a run resumed inside a world block: the episodes counted past the block's start (0: a fresh run, or
        one stopped at a block's end). That block's env is not in the checkpoint, so the resumed block is seeded
        with this too and draws other episodes than the ones it opened with; every other block keeps its seed."""
        self.rng = np.random.default_rng(run.seed)
        torch.manual_seed(run.seed)

    # ------------------------------------------------------------------ persistence
    def checkpoint(self) -> Path:
        networks = {}
        if self.il_actor is not None:
            networks["il_actor"] = {"config": self.nets["il_actor"].to_dict(),
                                    "state_dict": self.il_actor.state_dict()}
        trainer = {"rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state()}
        if self.learner is not None:
            networks["actor"] = {"config": self.nets["actor"].to_dict(),
                                 "state_dict": self.learner.actor.state_dict()}
            for i, critic in enumerate(self.learner.critics, start=1):
                networks[f"critic{i}"] = {"config": self.nets["critic"].to_dict(), "state_dict": critic.state_dict()}
            trainer["learner"] = self.learner.state_dict()
            trainer["buffer"] = self.buffer.__dict__ if self.buffer is not None else None
        return save_checkpoint(self.out / CHECKPOINT_NAME, {
            "algorithm": self.agent.algorithm, "agent_config": self.agent.to_dict(), "run": self.run.to_dict(),
            "networks": networks, "env": env_metadata(self.run), "progress": dict(self.counters),
            "seed": self.run.seed, "trainer": trainer,
        })

    @classmethod
    def resume(cls, out: Path, *, episodes: int | None, progress: bool, tensorboard: bool,
               max_minutes: float | None = None, checkpoint: dict | None = None) -> Trainer:
        """Continue the run in ``out`` from its checkpoint (``checkpoint``: that file, already loaded)."""
        ckpt = checkpoint if checkpoint is not None else load_checkpoint(out / CHECKPOINT_NAME)
        run = RunConfig.from_dict(ckpt["run"])
        overrides = {"episodes": episodes, "max_minutes": max_minutes}
        run = RunConfig.from_dict({**run.to_dict(), **{k: v for k, v in overrides.items() if v is not None}})
        trainer = cls(run, AgentConfig.from_dict(ckpt["agent_config"]), out, progress=progress,
                      tensorboard=tensorboard)
        trainer.counters.update(ckpt["progress"])
        state = ckpt["trainer"]
        trainer.rng.bit_generator.state = state["rng"]
        if "il_actor" in ckpt["networks"]:
            trainer.il_actor = Actor(trainer.nets["il_actor"])
            trainer.il_actor.load_state_dict(ckpt["networks"]["il_actor"]["state_dict"])
        if "learner" in state:
            trainer._make_learner()
            trainer.learner.load_state_dict(state["learner"])
            trainer.buffer.__dict__.update(state["buffer"])
        torch.set_rng_state(state["torch_rng"])  # last: building the networks above draws from it
        trainer.resumed_in_block = trainer.counters["episodes"] % run.switch_every
        _forget_logged_after(out / "episodes.csv", trainer.counters["episodes"])
        return trainer

    # ------------------------------------------------------------------ phases
    def train(self) -> Path:
        start = time.monotonic() - self.counters["wall_s"]
        if self.agent.algorithm in ("il", "il-td3") and not self.counters["il_done"]:
            self.il_actor, demonstrations = train_il(self.run, self.agent, self.out, self.progress)
            if self.agent.algorithm == "il-td3" and self.agent.warm_start and demonstrations:
                self._make_learner()
                self._warm_start(demonstrations)
            self.counters["il_done"] = True
            self.counters["wall_s"] = time.monotonic() - start
            self.checkpoint()
        # The cap bounds this invocation's actor-critic phase (IL is bounded by --demo-steps), so IL-TD3 always
        # gets its RL time and a capped run continues when resumed.
        self._deadline = time.monotonic() + self.run.max_minutes * 60 if self.run.max_minutes > 0 else float("inf")
        if self.agent.algorithm != "il":
            if self.learner is None:
                self._make_learner()
            self._train_actor_critic(start)
        self.counters["wall_s"] = time.monotonic() - start
        return self.checkpoint()

    def _make_learner(self) -> None:
        self.learner = ActorCritic(self.agent, il_actor=self.il_actor)
        self.buffer = ReplayBuffer(self.run.num_envs, self.agent.buffer_size, self.nets["actor"].obs_dim,
                                   self.nets["actor"].act_dim, self.agent.window, seed=self.run.seed)

    def _warm_start(self, demonstrations: list[Demonstrations]) -> None:
        """IL-TD3's warm start: clone the TD3-LSTM actor on the demonstrations' windows, fill the buffer."""
        seq, valid, labels = (np.concatenate(part) for part in zip(
            *(d.cloned_pairs(self.agent.window) for d in demonstrations), strict=True))
        actor, losses = train_bc(seq, labels, self.agent, seed=self.run.seed, progress=self.progress,
                                 network=self.nets["actor"], valid=valid)
        self.learner.warm_start(actor)
        for demos in demonstrations:
            demos.fill(self.buffer)
        with (self.out / "bc.csv").open("a", newline="") as f:
            csv.writer(f).writerows(("warm-start", epoch, loss) for epoch, loss in enumerate(losses))

    def _warmup_action(self, seq: torch.Tensor, valid: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """Before learning starts: IL-TD3 follows its IL actor (+ noise), the others act uniformly at random.
        Returns the executed actions and the proposals before the noise (``explore``'s first and last)."""
        if self.il_actor is None:
            action = self.rng.uniform(-1.0, 1.0, (len(seq), 2)).astype(np.float32)
            return action, action
        with torch.no_grad():
            action = self.il_actor(seq, valid).numpy()
        return with_exploration_noise(action, self.agent.exploration_noise, self.rng), action

    def _train_actor_critic(self, start: float) -> None:
        run, agent, learner, buffer = self.run, self.agent, self.learner, self.buffer
        logger = Logger(self.out, self.tensorboard)
        bar = tqdm(total=run.episodes, initial=self.counters["episodes"], desc=f"train {agent.algorithm}",
                   unit="ep", disable=not self.progress)
        update_credit = 0.0
        stats: dict[str, float] = {}
        try:
            while self.counters["episodes"] < run.episodes and time.monotonic() < self._deadline:
                block = self.counters["episodes"] // run.switch_every
                world = run.worlds[block % len(run.worlds)]
                seed = run.seed * 1000 + block
                if self.resumed_in_block:  # the block a resumed run stopped in; episodes in flight were dropped
                    seed, self.resumed_in_block = [seed, self.resumed_in_block], 0
                env = make_env(world, run, seed=seed)
                obs, _ = env.reset(seed=seed)
                window = HistoryWindow(run.num_envs, agent.window, obs.shape[1])
                window.push(obs, np.ones(run.num_envs, bool))
                recovery = make_recovery(run)
                step = np.zeros(run.num_envs, np.int64)
                il_steps = np.zeros(run.num_envs)
                while (self.counters["episodes"] // run.switch_every == block
                       and self.counters["episodes"] < run.episodes and time.monotonic() < self._deadline):
                    seq, valid = window.tensors()
                    if self.counters["env_steps"] < agent.learning_starts:
                        action, proposal = self._warmup_action(seq, valid)
                        use_il = np.full(run.num_envs, self.il_actor is not None)
                    else:
                        action, use_il, proposal = learner.explore(seq, valid, self.rng)
                    if recovery is not None:  # the policy's rule acts in training as on the robot
                        action, chosen = recovery(proposal, obs, env.elapsed, action)
                        use_il &= ~chosen
                    next_obs, reward, terminated, truncated, info = env.step(action)
                    done = terminated | truncated
                    final = terminal_observations(next_obs, info)
                    buffer.add(obs, action, reward, final, terminated, step)
                    il_steps += use_il
                    self.counters["env_steps"] += run.num_envs
                    for i in np.flatnonzero(done):
                        self.counters["episodes"] += 1
                        outcome = str(info["outcome"][i])
                        length = int(info["episode"]["l"][i])
                        logger.episode({
                            "episode": self.counters["episodes"], "world": world,
                            "reward": round(float(info["episode"]["r"][i]), 3), "outcome": outcome,
                            "success": int(outcome == "reached"), "collision": int(outcome == "collision"),
                            "timeout": int(outcome == "timeout"), "length": length,
                            "time_s": round(length * env.dt, 2), "il_fraction": round(il_steps[i] / max(length, 1), 3),
                            "env_steps": self.counters["env_steps"], "updates": learner.updates,
                            "wall_s": round(time.monotonic() - start, 1)})
                        bar.update(1)
                    step = np.where(done, 0, step + 1)
                    il_steps[done] = 0
                    if recovery is not None:
                        recovery.reset(done)
                    obs = next_obs
                    window.push(obs, done)
                    if self.counters["env_steps"] >= agent.learning_starts and len(buffer) >= agent.batch_size:
                        update_credit += run.num_envs * agent.updates_per_step
                        while update_credit >= 1.0:
                            stats = learner.update(buffer.sample(agent.batch_size))
                            update_credit -= 1.0
                            if learner.updates % 200 == 0:
                                logger.scalars(stats, learner.updates)
                    if done.any() and self.counters["episodes"] % run.checkpoint_every < done.sum():
                        self.counters["wall_s"] = time.monotonic() - start
                        self.checkpoint()
                bar.set_postfix(world=world, updates=learner.updates)
        finally:
            bar.close()
            logger.close()


def build_parser() -> argparse.ArgumentParser:
    defaults, run = AgentConfig(), RunConfig()
    parser = argparse.ArgumentParser(
        prog="iltd3 train", formatter_class=HelpFormatter,
        description="Train one algorithm on the paper's schedule (worlds train-1/2/3 switched every 100 "
                    "episodes; see --worlds) and write a run folder: episodes.csv, TensorBoard tb/, checkpoint.pt "
                    "(export it with `iltd3 export RUN -o model.pt`).")
    parser.add_argument("--algo", choices=ALGORITHMS, default=run.algorithm, help="algorithm to train")
    parser.add_argument("--episodes", type=int, default=run.episodes,
                        help="actor-critic training episodes over all envs (il ignores it: see --demo-steps)")
    parser.add_argument("--seed", type=int, default=run.seed, help="seed of envs, networks and noise")
    parser.add_argument("--out", type=Path, required=True, help="run folder, e.g. runs/iltd3")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its checkpoint with the settings it was started "
                             "with (only --episodes, --max-minutes, --no-progress, --no-tensorboard may be given)")
    parser.add_argument("--num-envs", type=int, default=run.num_envs, help="vectorised envs stepped together")
    parser.add_argument("--beams", type=int, default=run.beams, help="lidar beams when not randomised")
    parser.add_argument("--no-randomize", dest="randomize", action="store_false",
                        help="train without the simulator's domain randomisation")
    parser.add_argument("--worlds", nargs="+", default=list(run.worlds), metavar="WORLD",
                        help="training worlds (names or YAML paths), cycled in this order every --switch-every "
                             "episodes and split evenly for demonstrations; the default is the paper's three, "
                             "train-4 adds the test world's kinds of structure")
    parser.add_argument("--switch-every", type=int, default=run.switch_every,
                        help="episodes per training world before switching to the next")
    parser.add_argument("--demo-steps", type=int, default=run.demo_steps,
                        help="il / il-td3: vector steps of expert demonstrations (x --num-envs pairs)")
    parser.add_argument("--execute-noise", type=float, default=run.execute_noise,
                        help="il / il-td3: DART noise on the expert's executed actions while recording")
    parser.add_argument("--dagger-rounds", type=int, default=run.dagger_rounds,
                        help="il / il-td3: DAgger rounds after the expert's (clone drives, expert labels; 0: plain BC)")
    parser.add_argument("--teacher", choices=TEACHERS, default=run.teacher,
                        help="il / il-td3: who labels the demonstrations and DAgger rounds: planner (privileged "
                             "map and discs; turns by a global cost field), dwa (DWA on the scan, told where "
                             "the discs will be) or dwa-blind (that DWA told nothing of the discs: it labels from "
                             "what the clone sees)")
    parser.add_argument("--recovery", action="store_true",
                        help="the policy carries a rotate-in-place recovery (iltd3_nav/recovery.py) in training "
                             "and in the exported file; the teacher labels without its own, and the pairs the "
                             "rule acted in are not cloned")
    parser.add_argument("--bags", nargs="+", default=[], metavar="BAG",
                        help="IL from recorded demonstrations (bag folders/files or an `iltd3 dataset` .npz) "
                             "instead of the simulator's expert; see `iltd3 dataset --help`")
    parser.add_argument("--checkpoint-every", type=int, default=run.checkpoint_every, help="episodes")
    parser.add_argument("--max-minutes", type=float, default=run.max_minutes,
                        help="stop the actor-critic phase with a checkpoint after this wall-clock per "
                             "invocation (0: no limit; the IL phase is bounded by --demo-steps)")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no tqdm bars")
    parser.add_argument("--no-tensorboard", dest="tensorboard", action="store_false", help="CSV logs only")
    hyper = parser.add_argument_group("hyper-parameters (paper Table 1 and TD3 defaults)")
    for name, help_ in (("gamma", "discount"), ("lr", "Adam learning rate (actor and critics)"),
                        ("buffer_size", "replay capacity (transitions)"), ("batch_size", "minibatch"),
                        ("exploration_noise", "std of Gaussian action noise while training"),
                        ("tau", "soft target update rate"), ("policy_noise", "TD3 target smoothing std"),
                        ("noise_clip", "TD3 target smoothing clip"), ("policy_delay", "TD3 actor update period"),
                        ("history", "H: states the LSTMs see (td3-lstm, il-td3; the IL actor with --il-lstm)"),
                        ("lstm_hidden", "LSTM width"), ("reward_scale", "reward multiplier for the critics"),
                        ("learning_starts", "transitions before the first update"),
                        ("updates_per_step", "gradient updates per transition"),
                        ("critic_warmup", "il-td3 warm start: critic-only updates before the first actor update"),
                        ("il_regularization", "il-td3: TD3+BC alpha anchoring the TD3 actor to the IL actor (0: the "
                                              "paper's plain actor loss)"),
                        ("bc_epochs", "behaviour-cloning epochs"), ("bc_lr", "behaviour-cloning learning rate"),
                        ("bc_mode_width", "0: clone by MSE (the paper's); > 0: a mode-seeking loss of this width "
                                          "that commits to one of the teacher's choices instead of their mean")):
        value = getattr(defaults, name)
        hyper.add_argument(f"--{name.replace('_', '-')}", type=type(value), default=value, help=help_)
    hyper.add_argument("--hidden", type=int, nargs="+", default=list(defaults.hidden),
                       help="hidden layer widths of every MLP")
    hyper.add_argument("--il-lstm", action="store_true",
                       help="il / il-td3: the IL actor reads the last H states through an LSTM (off: the "
                            "paper's feed-forward clone of one state)")
    hyper.add_argument("--no-warm-start", dest="warm_start", action="store_false",
                       help="il-td3: start the TD3-LSTM actor untrained and the replay buffer empty (the paper's "
                            "plain IL-TD3) instead of from the demonstrations")
    return parser


def checked_worlds(worlds: list[str]) -> tuple[str, ...]:
    """``--worlds`` loaded once now (a typo must not surface hundreds of episodes in), YAML paths made absolute
    so that ``--resume`` works from any directory. Raises ``WorldError``."""
    from iltd3_nav.sim.world import WORLD_NAMES, load_world

    for world in worlds:
        load_world(world)
    return tuple(w if w in WORLD_NAMES else str(Path(w).resolve()) for w in worlds)


RESUME_FLAGS = {"resume", "out", "episodes", "max_minutes", "progress", "tensorboard"}
"""What ``--resume`` may be given: a resumed run keeps every other setting it was started with."""


def given_flags(argv: list[str]) -> set[str]:
    """The destinations of the flags ``argv`` gives explicitly (a default value typed out counts as given)."""
    probe = build_parser()
    for action in probe._actions:  # argparse's own way to leave an unseen flag out of the namespace
        action.default = argparse.SUPPRESS
    return set(vars(probe.parse_args(argv)))


def flags(names: list[str]) -> str:
    """Argument names as the flags a user typed: ``dagger_rounds`` -> ``--dagger-rounds``."""
    return ", ".join("--" + name.replace("_", "-") for name in names)


def main(argv: list[str]) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    given = given_flags(argv)
    if args.resume and (ignored := sorted(given - RESUME_FLAGS)):
        parser.error(f"--resume continues the run with the settings it was started with; "
                     f"drop {flags(ignored)}")
    minimums = {"episodes": 0 if args.algo == "il" else 1, "demo_steps": 1, "dagger_rounds": 0, "bc_epochs": 1}
    for name, least in minimums.items():  # before minutes of imitation learning, not after
        if getattr(args, name) < least:
            parser.error(f"--{name.replace('_', '-')} must be >= {least}, got {getattr(args, name)}")
    if args.tensorboard and importlib.util.find_spec("tensorboard") is None:
        parser.error("TensorBoard logs need the tensorboard package (pip install tensorboard); or pass "
                     "--no-tensorboard for the CSV logs only")
    if args.bags and (simulated := sorted(given & {"demo_steps", "execute_noise", "dagger_rounds", "teacher"})):
        parser.error(f"{flags(simulated)}: the simulator's "
                     "demonstrations, which --bags replaces (the bags are the demonstrations; no DAgger rounds)")
    if args.recovery and args.bags:
        parser.error("--recovery cannot be used with --bags: the rule must ride along while the demonstrations are "
                     "recorded, and a bag's pairs include its driver's own recoveries")
    if "critic_warmup" in given and (args.algo != "il-td3" or args.bags or not args.warm_start):
        parser.error("--critic-warmup holds IL-TD3's warm-started actor; this run has no warm start (it needs "
                     "--algo il-td3 with simulator demonstrations: no --bags, no --no-warm-start)")
    torch.set_num_threads(1)
    out: Path = args.out
    trainer: Trainer | None = None
    try:
        if args.resume:
            if not (out / CHECKPOINT_NAME).is_file():
                print(f"iltd3 train: --resume: {out / CHECKPOINT_NAME} does not exist", file=sys.stderr)
                return 2
            trainer = Trainer.resume(out, episodes=args.episodes if "episodes" in given else None,
                                     progress=args.progress, tensorboard=args.tensorboard,
                                     max_minutes=args.max_minutes if "max_minutes" in given else None)
            done, asked = trainer.counters["episodes"], trainer.run.episodes
            if trainer.run.algorithm == "il" and trainer.counters["il_done"]:
                print(f"iltd3 train: {out} is a finished IL run (IL has no episodes to add); nothing to train",
                      file=sys.stderr)
                return 0
            if trainer.run.algorithm != "il" and done >= asked:
                print(f"iltd3 train: {out} already has {done} episodes (its target: {asked}); nothing to train: "
                      "pass a larger --episodes to go on", file=sys.stderr)
                return 0
        else:
            if (out / CHECKPOINT_NAME).exists():
                print(f"iltd3 train: {out} already holds a run; use --resume or another --out", file=sys.stderr)
                return 2
            worlds = checked_worlds(args.worlds)
            agent_fields = {f.name for f in fields(AgentConfig)} - {"algorithm", "extra", "hidden"}
            agent = AgentConfig(algorithm=args.algo, **{k: getattr(args, k) for k in agent_fields
                                                        if hasattr(args, k)}, hidden=tuple(args.hidden))
            run = RunConfig(algorithm=args.algo, episodes=args.episodes, seed=args.seed, num_envs=args.num_envs,
                            beams=args.beams, randomize=args.randomize, worlds=worlds,
                            switch_every=args.switch_every,
                            demo_steps=args.demo_steps, execute_noise=args.execute_noise,
                            dagger_rounds=args.dagger_rounds, teacher=args.teacher, recovery=args.recovery,
                            bags=tuple(map(str, args.bags)), checkpoint_every=args.checkpoint_every,
                            max_minutes=args.max_minutes)
            out.mkdir(parents=True, exist_ok=True)
            (out / "config.json").write_text(json.dumps({"run": run.to_dict(), "agent": agent.to_dict()},
                                                        indent=2))
            trainer = Trainer(run, agent, out, progress=args.progress, tensorboard=args.tensorboard)
        path = trainer.train()
    except (ValueError, FileNotFoundError) as error:
        print(f"iltd3 train: {error}", file=sys.stderr)
        return 2 if trainer is None else 1  # a bad setting (as argparse's own errors) or a failure in training
    except KeyboardInterrupt:
        print(f"iltd3 train: interrupted; resume with `iltd3 train --resume --out {out}` "
              "from the last checkpoint", file=sys.stderr)
        return 130
    c = trainer.counters
    if trainer.run.algorithm == "il":
        pairs = json.loads((out / "demonstrations.json").read_text())["pairs"]
        print(f"wrote {path} (IL: {pairs} pairs cloned, {c['wall_s']:.0f} s)")
    else:
        print(f"wrote {path} ({c['episodes']} episodes, {c['env_steps']} env steps, {c['wall_s']:.0f} s)")
    return 0
