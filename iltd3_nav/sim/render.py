"""Pictures of worlds and episodes: static map, moving obstacles' tracks, robot path and goal (PNG, optional GIF).

``iltd3 render --world test`` draws a world with its fixed runs; ``--controller NAME`` (a built-in baseline) or
``--model PATH`` also drives runs and draws what happened; ``--no-moving`` and ``--failures`` show where a
controller fails on the static map alone (what ``iltd3 evaluate --no-moving`` counts).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from iltd3_nav.cli import HelpFormatter
from iltd3_nav.sim.world import World, WorldError, load_world

OUTCOME_COLOURS = {"reached": "tab:green", "collision": "tab:red", "timeout": "tab:orange", "": "tab:gray"}


def draw_world(ax, world: World, *, runs: bool = False) -> None:
    """Static geometry in black, moving obstacles' loops/areas dashed, and optionally the fixed runs."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    x0, y0, x1, y1 = world.bounds
    for seg in world.segments:
        ax.plot(seg[[0, 2]], seg[[1, 3]], color="black", lw=1.5)
    for poly in world.polygons:
        ax.add_patch(Polygon(poly, closed=True, color="0.35"))
    for cx, cy, r in world.circles:
        ax.add_patch(Circle((cx, cy), r, color="0.35"))
    for m in world.moving:
        if m.waypoints is not None:
            loop = np.concatenate([m.waypoints, m.waypoints[:1]])
            ax.plot(loop[:, 0], loop[:, 1], ls="--", lw=0.8, color="tab:purple", alpha=0.6)
        else:
            ax0, ay0, ax1, ay1 = m.area
            ax.add_patch(Rectangle((ax0, ay0), ax1 - ax0, ay1 - ay0, fill=False, ls=":", ec="tab:purple"))
    if runs:
        for run in world.runs:
            ax.plot([run.start[0], run.goal[0]], [run.start[1], run.goal[1]], lw=0.4, color="tab:blue", alpha=0.4)
            ax.plot(*run.start[:2], "o", ms=3, color="tab:blue")
            ax.plot(*run.goal, "*", ms=6, color="tab:green")
    ax.set_xlim(x0 - 0.2, x1 + 0.2)
    ax.set_ylim(y0 - 0.2, y1 + 0.2)
    ax.set_aspect("equal")
    ax.set_title(world.name)


def draw_trajectory(ax, trajectory, *, robot_radius: float = 0.2) -> None:
    """One episode (``evaluation.Trajectory``): obstacle tracks, robot path coloured by outcome, goal."""
    from matplotlib.patches import Circle

    colour = OUTCOME_COLOURS.get(trajectory.outcome, "tab:gray")
    for k in range(trajectory.obstacles.shape[1]):
        ax.plot(trajectory.obstacles[:, k, 0], trajectory.obstacles[:, k, 1], lw=0.8, color="tab:purple")
    ax.plot(trajectory.poses[:, 0], trajectory.poses[:, 1], lw=1.5, color=colour)
    ax.add_patch(Circle(trajectory.poses[-1, :2], robot_radius, fill=False, ec=colour))
    ax.plot(*trajectory.poses[0, :2], "o", ms=4, color="tab:blue")
    ax.plot(*trajectory.goal, "*", ms=10, color="tab:green")


def reached_summary(trajectories: Sequence, label: str = "run") -> str:
    """How many of ``trajectories`` (``label``s: runs, the demo's tour legs) reached their goal, for a title."""
    return f"{sum(t.outcome == 'reached' for t in trajectories)}/{len(trajectories)} {label}s reached their goal"


def save_png(world: World, trajectories: Sequence, path: Path, *, runs: bool = False,
             title: str | None = None, label: str = "run") -> Path:
    """The world with ``trajectories`` drawn over it, each start and goal labelled with its number (``label``:
    what a trajectory is, a run or a tour leg), and a legend of what the colours and markers mean; the title
    (default: the world and ``reached_summary``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=(7.5, 7.5))
    draw_world(ax, world, runs=runs)
    for t in trajectories:
        draw_trajectory(ax, t)
        ax.annotate(str(t.run), t.poses[0, :2], textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.annotate(str(t.run), t.goal, textcoords="offset points", xytext=(5, -9), fontsize=8, color="tab:green")
    handles = [Line2D([], [], color="black", lw=1.5, label="static map"),
               Line2D([], [], color="tab:purple", lw=0.8,
                      label="moving obstacles: tracks; dashed: patrol loops, dotted: random-walk areas")]
    if trajectories:
        outcomes = [t.outcome for t in trajectories]
        handles += [Line2D([], [], color=c, label=f"{o} ({outcomes.count(o)})")
                    for o, c in OUTCOME_COLOURS.items() if o and o in outcomes]
        handles += [Line2D([], [], ls="", marker="o", color="tab:blue", label=f"start ({label} number)"),
                    Line2D([], [], ls="", marker="*", ms=10, color="tab:green", label="goal"),
                    Line2D([], [], ls="", marker="o", ms=10, mfc="none", color="tab:gray", label="where it ended")]
        ax.set_title(title or f"{world.name} world: {reached_summary(trajectories, label)}")
    elif runs:
        handles += [Line2D([], [], ls="", marker="o", ms=3, color="tab:blue", label="fixed runs: start"),
                    Line2D([], [], ls="", marker="*", ms=6, color="tab:green", label="goal")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def save_gif(world: World, trajectory, path: Path, *, every: int = 5, robot_radius: float = 0.2) -> Path:
    """Animate one episode (every ``every``-th control step) with Pillow."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle
    from PIL import Image

    frames = []
    fig, ax = plt.subplots(figsize=(5, 5))
    for t in range(0, len(trajectory.poses), every):
        ax.clear()
        draw_world(ax, world)
        ax.plot(trajectory.poses[: t + 1, 0], trajectory.poses[: t + 1, 1], color="tab:blue")
        ax.add_patch(Circle(trajectory.poses[t, :2], robot_radius, color="tab:blue"))
        for k, m in enumerate(world.moving):
            ax.add_patch(Circle(trajectory.obstacles[t, k], m.radius, color="tab:purple"))
        ax.plot(*trajectory.goal, "*", ms=10, color="tab:green")
        fig.canvas.draw()
        frames.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())).convert("P"))
    plt.close(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(every * 100), loop=0)
    return path


def main(argv: list[str]) -> int:
    from iltd3_nav.evaluation import BASELINES, EvaluationError, make_controller, run_episodes

    parser = argparse.ArgumentParser(prog="iltd3 render", description=__doc__,
                                     formatter_class=HelpFormatter)
    parser.add_argument("--world", default="test", help="world name or YAML path (default: test)")
    who = parser.add_mutually_exclusive_group()
    who.add_argument("--controller", choices=BASELINES, help="drive runs with a built-in controller")
    who.add_argument("--model", type=Path, help="drive runs with an exported policy file")
    parser.add_argument("--runs", default="0",
                        help="run indices to draw, e.g. '0,3,7' or '0-9' (default: 0); a world with fixed runs is "
                             "driven whole, as `iltd3 evaluate` drives it, so each run is the episode it counts")
    parser.add_argument("--no-moving", action="store_true",
                        help="remove the world's moving obstacles (same runs), as `iltd3 evaluate --no-moving`")
    parser.add_argument("--safety", action="store_true",
                        help="with --model: drive through the navigator's safety layer, as `iltd3 evaluate --safety`")
    parser.add_argument("--failures", action="store_true",
                        help="draw only the runs that did not reach their goal (all are still listed)")
    parser.add_argument("--beams", type=int, default=1800, help="lidar beams (default: 1800)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    parser.add_argument("-o", "--output", type=Path, default=Path("out/render.png"),
                        help="PNG to write (default: out/render.png)")
    parser.add_argument("--gif", type=Path, help="also animate the first drawn run into this GIF")
    args = parser.parse_args(argv)
    if args.safety and args.model is None:
        parser.error("--safety needs --model")
    try:
        world = load_world(args.world)
        if args.no_moving:
            world = replace(world, moving=())
        if args.controller is None and args.model is None:
            print(save_png(world, [], args.output, runs=True))
            return 0
        indices = _parse_runs(args.runs, len(world.runs))
        controller = make_controller(baseline=args.controller, model=args.model, safety=args.safety)
        # the random walkers' placement and turns share one generator per evaluation batch: run K is the run
        # `iltd3 evaluate` counts only inside the same batch of runs
        driven = list(range(len(world.runs))) if world.runs else indices
        everything = run_episodes(controller, world, driven, beams=args.beams, seed=args.seed)
        trajectories = [everything[driven.index(i)] for i in indices]
    except (WorldError, ValueError, EvaluationError) as exc:
        print(f"iltd3 render: {exc}", file=sys.stderr)
        return 2
    drawn = [t for t in trajectories if t.outcome != "reached"] if args.failures else trajectories
    title = f"{getattr(controller, 'name', args.controller)} on {world.name}"
    title += " without its moving obstacles" if args.no_moving else ""
    title += (f": the {len(drawn)} of {len(trajectories)} runs that failed" if args.failures
              else f": {reached_summary(trajectories)}")
    print(save_png(world, drawn, args.output, title=title))
    for t, i in zip(trajectories, indices, strict=True):
        print(f"run {i}: {t.outcome} after {t.time_s:.1f} s, reward {t.reward:.1f}")
    if args.gif and drawn:
        print(save_gif(world, drawn[0], args.gif))
    return 0


def _parse_runs(text: str, available: int) -> list[int]:
    indices: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        if int(hi or lo) < int(lo):
            raise ValueError(f"--runs {part}: a range goes from low to high (e.g. {hi}-{lo})")
        indices += list(range(int(lo), int(hi or lo) + 1))
    if available and any(not 0 <= i < available for i in indices):
        raise ValueError(f"run indices must be in 0..{available - 1}")
    return indices
