"""``iltd3 reproduce``: the paper's Table 2 and Figure 1 from one command.

Trains every algorithm for every seed (run folders under ``--runs``; a folder that already holds a finished run
is reused, an unfinished one is resumed, one trained with other settings is refused), exports each run, evaluates
it on the test world's fixed runs, evaluates the DWA, expert and both teachers' baselines on the same runs, and
writes to ``--out``: ``table2.md`` / ``table2.json`` (mean and spread over seeds, which the paper does not give,
plus every per-seed figure), ``reward_curves.png`` (training reward per episode, like the paper's Figure 1) and
``trajectories_<method>.png`` (the first seed's test runs). ``--safety`` also evaluates each learned model behind
the navigator's safety layer (a last column). Flags scale episodes and seeds down to fit a budget; the JSON records
the exact settings and the wall-clock.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import shlex
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

from iltd3_nav.agents.checkpoint import CHECKPOINT_NAME, load_checkpoint
from iltd3_nav.agents.config import ALGORITHMS, AgentConfig
from iltd3_nav.cli import HelpFormatter
from iltd3_nav.export import export_checkpoint, git_revision
from iltd3_nav.training import TEACHERS, RunConfig, Trainer

LABELS = {"il": "IL", "ddpg": "DDPG", "td3": "TD3", "td3-lstm": "TD3-LSTM", "il-td3": "IL-TD3",
          "dwa": "DWA (classical)", "expert": "Expert (privileged)",
          "teacher": "Planner teacher (privileged, labels IL by default)",
          "dwa-teacher": "DWA teacher (foresees the discs, labels IL with --teacher dwa)",
          "dwa-teacher-bare": "DWA teacher without its recovery (labels IL with --teacher dwa --recovery)",
          "dwa-teacher-rule": "DWA teacher without its recovery, plus the policy's rule",
          "dwa-teacher-blind": "DWA teacher told nothing of the discs (labels IL with --teacher dwa-blind)",
          "dwa-teacher-blind-bare": "DWA teacher told nothing of the discs, without its recovery",
          "dwa-teacher-blind-rule": "DWA teacher without its recovery or the discs' future, plus the policy's rule"}
TABLE_BASELINES = ("dwa", "expert", "teacher", "dwa-teacher")
"""The baselines Table 2 shows by default (``--baselines`` picks among all of ``evaluation.BASELINES``)."""
METRICS = ("success_rate", "avg_time_s", "avg_reward", "collisions", "timeouts")


RESUMABLE = ("episodes", "max_minutes", "checkpoint_every")
"""Run settings that do not make another experiment: the budget, which a resumed run may change (it trains on,
under another cap; more episodes, never fewer), and how often checkpoints were written. Any other difference means
the run folder holds a different experiment."""
IMITATION = ("demo_steps", "execute_noise", "dagger_rounds", "teacher", "bags", "bc_lr", "bc_epochs", "bc_batch_size",
             "il_lstm", "bc_mode_width", "warm_start", "critic_warmup", "il_regularization")
"""Settings only il and il-td3 use: ddpg, td3 and td3-lstm runs are reused whatever they say."""


def check_reusable(checkpoint: Path, stored: dict, run: RunConfig, agent: AgentConfig) -> None:
    """Raise ValueError naming every setting in which the run ``stored`` (loaded from ``checkpoint``) differs from
    the one asked for, so a table never reports a run trained by other settings (another teacher, loss, or more
    episodes)."""
    had = {**RunConfig.from_dict(stored["run"]).to_dict(), **AgentConfig.from_dict(stored["agent_config"]).to_dict()}
    wanted = {**run.to_dict(), **agent.to_dict()}
    ignored = RESUMABLE + (IMITATION if run.algorithm not in ("il", "il-td3") else ())
    differ = [f"{key} {had[key]!r} (asked: {wanted[key]!r})" for key in wanted
              if key not in ignored and had[key] != wanted[key]]
    # more episodes than asked, unless the run's own target was this one: its last vector step may end several
    # episodes at once, so a finished run can hold a few more than its target
    trained, target = stored["progress"]["episodes"], stored["run"]["episodes"]
    if run.algorithm != "il" and trained > run.episodes and target > run.episodes:
        differ.append(f"{trained} episodes trained (asked: {run.episodes})")
    if differ:
        raise ValueError(f"{checkpoint} was trained with other settings: {'; '.join(differ)}. Pass another --runs "
                         "folder (or delete this run) to train with these")


def train_run(algorithm: str, seed: int, run_dir: Path, run: RunConfig, agent: AgentConfig,
              progress: bool) -> tuple[Path, int]:
    """Train (or finish, or reuse) one run with ``agent``'s hyper-parameters for ``algorithm``; export it next to
    its checkpoint as model.pt; returns that and the RL episodes it has trained (fewer than asked where
    ``max_minutes`` stopped it). A run folder trained with other settings is refused (``check_reusable``)."""
    config = RunConfig.from_dict({**run.to_dict(), "algorithm": algorithm, "seed": seed})
    agent = AgentConfig.from_dict({**agent.to_dict(), "algorithm": algorithm})
    if (checkpoint := run_dir / CHECKPOINT_NAME).is_file():
        stored = load_checkpoint(checkpoint)  # once: it holds the replay buffer
        check_reusable(checkpoint, stored, config, agent)
        trainer = Trainer.resume(run_dir, episodes=run.episodes, progress=progress, tensorboard=False,
                                 max_minutes=run.max_minutes, checkpoint=stored)  # 0: no cap, whatever it had
    else:
        run_dir.mkdir(parents=True, exist_ok=True)
        trainer = Trainer(config, agent, run_dir, progress=progress, tensorboard=False)
    finished = trainer.counters["il_done"] if algorithm == "il" else trainer.counters["episodes"] >= run.episodes
    if not finished:
        trainer.train()
    return export_checkpoint(run_dir, run_dir / "model.pt"), trainer.counters["episodes"]


def summarize(results: list[dict]) -> dict:
    """Mean, sample std (0 for one seed), min and max of each metric over seeds; None where undefined."""
    out = {}
    for metric in METRICS:
        values = [r[metric] for r in results if r[metric] is not None]
        if not values:
            out[metric] = None
            continue
        array = np.asarray(values, dtype=float)
        out[metric] = {"mean": float(array.mean()), "std": float(array.std(ddof=1)) if len(array) > 1 else 0.0,
                       "min": float(array.min()), "max": float(array.max()), "n": len(array)}
    return out


def _cell(stat: dict | None, scale: float = 1.0, digits: int = 1) -> str:
    if stat is None:
        return "-"
    if stat["n"] == 1:
        return f"{stat['mean'] * scale:.{digits}f}"
    return f"{stat['mean'] * scale:.{digits}f} ± {stat['std'] * scale:.{digits}f}"


def markdown_table(rows: list[dict], settings: dict) -> str:
    safety = settings.get("safety", False)  # a last column: the learned models behind the navigator's safety layer
    lines = [
        "| Method | Seeds | Success (%) | Avg time (s, successful) | Avg reward | Collisions | Timeouts |"
        + (" Success behind the safety layer (%) |" if safety else ""),
        "|---|---|---|---|---|---|---|" + ("---|" if safety else ""),
    ]
    for row in rows:
        s = row["summary"]
        behind = row.get("safety_summary")
        lines.append(f"| {LABELS[row['method']]} | {len(row['per_seed'])} | {_cell(s['success_rate'], 100)} | "
                     f"{_cell(s['avg_time_s'])} | {_cell(s['avg_reward'], digits=0)} | "
                     f"{_cell(s['collisions'])} | {_cell(s['timeouts'])} |"
                     + (f" {_cell(behind['success_rate'], 100) if behind else '-'} |" if safety else ""))
    lines += ["", f"Mean ± sample std over seeds; {settings['eval_episodes']} test runs each "
                  f"({settings['beams']} beams). Command: `{settings['command']}`; wall-clock "
                  f"{settings['wall_clock_s'] / 60:.1f} min on {settings['machine']}; git {settings['git_revision']}."]
    short = [f"{LABELS[row['method']]} seed {r['seed']} ({r['trained_episodes']})" for row in rows
             for r in row["per_seed"] if r.get("trained_episodes", settings["episodes"]) < settings["episodes"]]
    if short:
        lines.append(f"Stopped before {settings['episodes']} RL episodes by `--max-minutes "
                     f"{settings['max_minutes_per_run']:g}` (episodes trained): {', '.join(short)}.")
    return "\n".join(lines) + "\n"


def reward_curves(runs_root: Path, algorithms: list[str], seeds: list[int], path: Path, window: int = 20) -> None:
    """Training reward per episode, moving average over ``window`` episodes, mean over seeds with min-max band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for algorithm in algorithms:
        curves = []
        for seed in seeds:
            log = runs_root / f"{algorithm}-s{seed}" / "episodes.csv"
            if not log.is_file():
                continue
            with log.open() as f:
                rewards = np.array([float(r["reward"]) for r in csv.DictReader(f)])
            if len(rewards) >= window:
                curves.append(np.convolve(rewards, np.ones(window) / window, mode="valid"))
        if not curves:
            continue
        n = min(map(len, curves))
        stack = np.stack([c[:n] for c in curves])
        x = np.arange(window, window + n)
        ax.plot(x, stack.mean(0), label=f"{LABELS[algorithm]} ({len(curves)} seeds)")
        ax.fill_between(x, stack.min(0), stack.max(0), alpha=0.2)
    ax.set_xlabel("training episode")
    ax.set_ylabel(f"episode reward ({window}-episode moving average)")
    ax.set_title("Training reward (paper's Figure 1); IL has no RL episodes")
    ax.grid(alpha=0.3)
    if ax.lines:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def evaluate_controller(controller, args) -> tuple[dict, list]:
    from iltd3_nav.evaluation import evaluate

    result = evaluate(controller, "test", args.eval_episodes, args.beams, seed=0, progress=args.progress)
    return result.summary(), result.trajectories


def build_parser() -> argparse.ArgumentParser:
    from iltd3_nav.evaluation import BASELINES

    parser = argparse.ArgumentParser(
        prog="iltd3 reproduce", formatter_class=HelpFormatter,
        description="Train and evaluate every method (Table 2 of the paper) with several seeds; writes "
                    "table2.md, table2.json, reward_curves.png and trajectory plots. Scale it down with "
                    "--episodes / --seeds / --eval-episodes to fit a budget.")
    parser.add_argument("--algos", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS),
                        help="methods to train and evaluate")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="one training run per method and seed; the table gives mean and spread")
    parser.add_argument("--episodes", type=int, default=1000, help="actor-critic training episodes per run")
    parser.add_argument("--demo-steps", type=int, default=RunConfig.demo_steps, help="IL demonstration steps")
    parser.add_argument("--dagger-rounds", type=int, default=RunConfig.dagger_rounds, help="IL DAgger rounds")
    parser.add_argument("--num-envs", type=int, default=RunConfig.num_envs, help="vectorised envs per training run")
    parser.add_argument("--teacher", choices=TEACHERS, default=RunConfig.teacher,
                        help="who labels IL's demonstrations (see `iltd3 train --help`)")
    parser.add_argument("--recovery", action="store_true",
                        help="policies carry the rotate recovery (see `iltd3 train --help`)")
    parser.add_argument("--bc-mode-width", type=float, default=AgentConfig.bc_mode_width,
                        help="IL and IL-TD3's cloning loss: 0 the paper's MSE, > 0 mode-seeking "
                             "(see `iltd3 train --help`)")
    parser.add_argument("--max-minutes", type=float, default=0.0,
                        help="wall-clock cap per training run (0: none); a capped run is resumed next time")
    parser.add_argument("--eval-episodes", type=int, default=50, help="test runs per evaluation")
    parser.add_argument("--beams", type=int, default=1800, help="evaluation lidar beams")
    parser.add_argument("--baselines", nargs="*", choices=BASELINES, default=list(TABLE_BASELINES),
                        help="built-in controllers evaluated as extra rows (none: no baseline rows)")
    parser.add_argument("--safety", action="store_true",
                        help="also evaluate each learned model behind the navigator's safety layer (as `iltd3 "
                             "evaluate --safety`): a last column, the paper's columns unchanged")
    parser.add_argument("--runs", type=Path, default=Path("runs/reproduce"), help="run folders")
    parser.add_argument("--out", type=Path, default=Path("results"), help="where the tables and figures go")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no tqdm progress bars")
    return parser


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    torch.set_num_threads(1)
    from iltd3_nav.evaluation import EvaluationError, PolicyController, make_controller
    from iltd3_nav.sim.render import save_png
    from iltd3_nav.sim.world import load_world

    started, revision = time.monotonic(), git_revision()  # the code that runs, not what HEAD is at the end
    run = RunConfig(episodes=args.episodes, num_envs=args.num_envs, demo_steps=args.demo_steps,
                    dagger_rounds=args.dagger_rounds, teacher=args.teacher, recovery=args.recovery,
                    max_minutes=args.max_minutes)
    agent = AgentConfig(bc_mode_width=args.bc_mode_width)
    args.out.mkdir(parents=True, exist_ok=True)
    world = load_world("test")
    rows = []
    try:
        for algorithm in args.algos:
            per_seed = []
            for seed in args.seeds:
                t0 = time.monotonic()
                model, trained = train_run(algorithm, seed, args.runs / f"{algorithm}-s{seed}", run, agent,
                                           args.progress)
                train_s = time.monotonic() - t0
                summary, trajectories = evaluate_controller(PolicyController(model), args)
                behind = (evaluate_controller(make_controller(model=model, safety=True), args)[0]
                          if args.safety else None)
                per_seed.append({"seed": seed, "train_eval_wall_s": round(time.monotonic() - t0, 1),
                                 "train_wall_s": round(train_s, 1), "model": str(model),
                                 **({"trained_episodes": trained} if algorithm != "il" else {}), **summary,
                                 **({"safety": behind} if behind else {})})
                print(f"{LABELS[algorithm]} seed {seed}: {json.dumps(summary)}"
                      + (f"; behind the safety layer {json.dumps(behind)}" if behind else ""), file=sys.stderr)
                if seed == args.seeds[0]:
                    save_png(world, trajectories, args.out / f"trajectories_{algorithm}.png")
            rows.append({"method": algorithm, "per_seed": per_seed, "summary": summarize(per_seed),
                         **({"safety_summary": summarize([s["safety"] for s in per_seed])} if args.safety else {})})
        for baseline in args.baselines:
            summary, trajectories = evaluate_controller(make_controller(baseline), args)
            rows.append({"method": baseline, "per_seed": [summary], "summary": summarize([summary])})
            save_png(world, trajectories, args.out / f"trajectories_{baseline}.png")
    except (EvaluationError, ValueError, FileNotFoundError) as error:
        print(f"iltd3 reproduce: {error}", file=sys.stderr)
        return 1
    reward_curves(args.runs, [a for a in args.algos if a != "il"], args.seeds, args.out / "reward_curves.png")
    settings = {"command": "iltd3 reproduce " + shlex.join(argv), "seeds": args.seeds, "episodes": args.episodes,
                "demo_steps": args.demo_steps, "dagger_rounds": args.dagger_rounds, "num_envs": args.num_envs,
                "teacher": args.teacher, "recovery": args.recovery, "bc_mode_width": args.bc_mode_width,
                "max_minutes_per_run": args.max_minutes, "eval_episodes": args.eval_episodes, "beams": args.beams,
                "safety": args.safety,
                "wall_clock_s": round(time.monotonic() - started, 1), "git_revision": revision,
                "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores, 1 torch thread",
                "finished_at": datetime.now(UTC).isoformat(timespec="seconds")}
    (args.out / "table2.json").write_text(json.dumps({"settings": settings, "rows": rows}, indent=2))
    (args.out / "table2.md").write_text(markdown_table(rows, settings))
    print((args.out / "table2.md").read_text())
    return 0
