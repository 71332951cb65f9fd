"""Per-call latency of ``NavigationPolicy.act`` (raw scan -> (v, w)) on one core, per algorithm and engine.

Prints median / p90 / p99 microseconds for: the whole ``act`` (perception + decision), the decision alone
(``decide`` on a ready observation), each with the TorchScript module and with the numpy decision step the
runtime uses (in alternating blocks, so both see the same machine load; the ratio is TorchScript / numpy), and, as
the baseline in the same run, re-running the whole H-step window through the TorchScript actor and critic at
every decision (what the streaming state avoids).

``--against DIR`` adds a before/after comparison of code, not engines: the model's numpy ``act()`` with this
checkout's ``iltd3_nav`` and with the one in DIR (another checkout, e.g. ``git worktree add /tmp/base HEAD~3``),
each in a worker process of its own, both pinned to one CPU (Linux), in alternating blocks, so both see the same machine
load (on a noisy machine two separate runs differ by more than most changes do).

    python bench/policy_latency.py [--model models/iltd3.pt] [--calls 3000] [--beams 1800] [--against DIR]
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from iltd3_nav.agents.config import ALGORITHMS
from iltd3_nav.export import export_random_policy
from iltd3_nav.runtime import NavigationPolicy

ENGINES = ("torchscript", "numpy")
"""Timed side by side: the exported module itself (the reference) and the runtime's numpy decision step."""


BLOCK = 50
"""Calls in a row per callable before the next one takes over: each runs warm, as in a loop of its own, while
alternating blocks share the machine's load (other jobs on a shared machine swing it by tens of per cent)."""


def timings(calls: list[Callable[[int], object]], count: int) -> list[np.ndarray]:
    """Microseconds per call of each callable, in alternating blocks of ``BLOCK`` calls after a warm-up."""
    for call in calls:
        for i in range(min(200, count)):
            call(i)
    out = np.empty((len(calls), count))
    for start in range(0, count, BLOCK):
        for k, call in enumerate(calls):
            for i in range(start, min(start + BLOCK, count)):
                t0 = time.perf_counter()
                call(i)
                out[k, i] = time.perf_counter() - t0
    return list(out * 1e6)


def stats(us: np.ndarray) -> str:
    return f"{np.median(us):6.1f} / {np.percentile(us, 90):6.1f} / {np.percentile(us, 99):6.1f}"


def row(name: str, by_engine: list[np.ndarray], baseline: float | None = None) -> str:
    torchscript, numpy_ = (float(np.median(us)) for us in by_engine)
    versus = f"  numpy {baseline / numpy_:5.2f}x faster than the window re-run" if baseline else ""
    engines = "   ".join(f"{engine} {stats(us)}" for engine, us in zip(ENGINES, by_engine, strict=True))
    return f"  {name:<36} {engines}   ratio {torchscript / numpy_:4.2f}x{versus}"


def window_rerun(history: int) -> Callable[[int], None]:
    """Baseline: the training-mode networks, scripted, re-run over the H-step window every decision."""
    from iltd3_nav.agents.config import network_configs
    from iltd3_nav.models import Actor, Critic

    configs = network_configs("il-td3", history=history)
    il, actor, critic = Actor(configs["il_actor"]), Actor(configs["actor"]), Critic(configs["critic"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        il, actor, critic = (torch.jit.script(m.eval()) for m in (il, actor, critic))
    seq = torch.rand(1, history, 38)
    valid = torch.ones(1, history, dtype=torch.bool)

    def decide(_: int) -> None:
        with torch.inference_mode():
            proposals = torch.cat([il(seq[:, -1:], valid[:, -1:]), actor(seq, valid)])
            q = critic(seq.expand(2, -1, -1), valid.expand(2, -1), proposals)
            proposals[int(q.argmax())].numpy()

    return decide


def test_scans(beams: int) -> np.ndarray:
    """The scans every timing uses: 64 random ones, every 50th beam without a return (inf)."""
    ranges = np.random.default_rng(0).uniform(0.2, 12.0, (64, beams)).astype(np.float32)
    ranges[:, ::50] = np.inf
    return ranges


def act_call(policy: NavigationPolicy, ranges: np.ndarray, lidar_x_offset: float,
             period: float = 0.1) -> Callable[[int], tuple[float, float]]:
    """The timed call: ``act()`` on test scan ``i`` at ``i * period`` s, the robot turning, the goal fixed."""
    increment = 2 * math.pi / ranges.shape[-1]
    return lambda i: policy.act(ranges[i % 64], -math.pi, increment, 0.1, 12.0, pose=(0.0, 0.0, 0.1 * i),
                                goal=(3.0, 4.0), stamp=i * period, lidar_x_offset=lidar_x_offset)


def worker(model: Path, beams: int, lidar_x_offset: float, cpu: int | None) -> int:
    """``--worker``: time blocks of 10 Hz ``act()`` calls on request (stdin: "start count"; stdout: the
    microseconds per call), with whichever ``iltd3_nav`` this process imports (its folder is the first line),
    on ``cpu`` if given."""
    import iltd3_nav

    if cpu is not None:
        os.sched_setaffinity(0, {cpu})

    torch.set_num_threads(1)
    call = act_call(NavigationPolicy.load(model), test_scans(beams), lidar_x_offset)
    print(Path(iltd3_nav.__file__).resolve().parent, flush=True)
    for line in sys.stdin:
        start, count = (int(x) for x in line.split())
        out = []
        for i in range(start, start + count):
            t0 = time.perf_counter()
            call(i)
            out.append((time.perf_counter() - t0) * 1e6)
        print(" ".join(f"{us:.2f}" for us in out), flush=True)
    return 0


def compare_trees(model: Path, against: Path, args: argparse.Namespace) -> None:
    """The model's act() with this checkout's code and with ``against``'s, alternating blocks across two workers
    pinned to one CPU where the OS allows it (Linux): on two cores each worker would run on its own, with whatever
    else that core runs (one-run ratios swung 0.8-1.3x unpinned; pinned, three runs agreed to 0.01x)."""
    cpu = max(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    command = [sys.executable, __file__, "--worker", str(model), "--beams", str(args.beams),
               "--lidar-x-offset", str(args.lidar_x_offset), *(["--cpu", str(cpu)] if cpu is not None else [])]
    trees = {"this checkout": os.environ.get("PYTHONPATH", ""),
             str(against): os.pathsep.join(filter(None, [str(against), os.environ.get("PYTHONPATH", "")]))}
    workers = {name: subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                      env={**os.environ, "PYTHONPATH": path}) for name, path in trees.items()}

    def block(name: str, start: int, count: int) -> list[float]:
        workers[name].stdin.write(f"{start} {count}\n")
        workers[name].stdin.flush()
        return [float(x) for x in workers[name].stdout.readline().split()]

    try:
        packages = {name: proc.stdout.readline().strip() for name, proc in workers.items()}
        for name in workers:
            block(name, 0, 200)  # warm-up
        us: dict[str, list[float]] = {name: [] for name in workers}
        for start in range(0, args.calls, BLOCK):
            for name in workers:
                us[name] += block(name, start, min(BLOCK, args.calls - start))
    finally:
        for proc in workers.values():
            proc.stdin.close()
            proc.wait()
    print(f"act() of {model}, 10 Hz scans, numpy engine, {args.calls} calls per tree in alternating blocks of "
          f"{BLOCK} (two worker processes, {'unpinned' if cpu is None else f'on CPU {cpu}'}), median / p90 / p99 us:")
    for name, values in us.items():
        print(f"  {name:<36} {stats(np.array(values))}   (iltd3_nav from {packages[name]})")
    this, other = (float(np.median(values)) for values in us.values())
    print(f"  ratio {against} / this checkout (median): {other / this:4.2f}x")


def main() -> int:
    try:  # an --against worker runs this file with an older iltd3_nav, which may not have it
        from iltd3_nav.cli import HelpFormatter
    except ImportError:
        HelpFormatter = argparse.RawDescriptionHelpFormatter  # noqa: N806
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--model", type=Path, help="also time this exported model")
    parser.add_argument("--calls", type=int, default=3000, help="timed act() calls per row")
    parser.add_argument("--beams", type=int, default=1800, help="beams per test scan (over 360 deg)")
    parser.add_argument("--lidar-x-offset", type=float, default=0.0,
                        help="m the lidar sits ahead of the base centre (non-zero: the per-scan binning path)")
    parser.add_argument("--against", type=Path,
                        help="another checkout's root: compare act() with its iltd3_nav (of --model, else il-td3)")
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--cpu", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        return worker(args.worker, args.beams, args.lidar_x_offset, args.cpu)
    if args.against and not (args.against / "iltd3_nav" / "runtime.py").is_file():
        parser.error(f"--against {args.against}: no iltd3_nav/runtime.py there")
    torch.set_num_threads(1)
    ranges = test_scans(args.beams)
    obs = np.random.default_rng(1).uniform(-1, 1, (64, 38)).astype(np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        models = {a: export_random_policy(Path(tmp) / f"{a}.pt", algorithm=a) for a in ALGORITHMS}
        if args.model:
            models[f"model {args.model}"] = args.model
        baseline = float(np.median(timings([window_rerun(4)], args.calls)[0]))
        print(f"act() latency, {args.beams}-beam scans, lidar_x_offset {args.lidar_x_offset:g} m, {args.calls} "
              "calls, 1 torch thread, median / p90 / p99 us, "
              f"ratio = TorchScript / numpy median (baseline: il-td3 H=4 window re-run, decision only: median "
              f"{baseline:.1f} us)")
        for name, path in models.items():
            policies = [NavigationPolicy.load(path, engine=engine) for engine in ENGINES]
            print(f"{name} (H={policies[0].history}):")
            for label, period in (("act, 10 Hz scans (every call steps)", 0.1), ("act, 40 Hz scans", 0.025)):
                for policy in policies:
                    policy.reset()
                us = timings([act_call(policy, ranges, args.lidar_x_offset, period) for policy in policies],
                             args.calls)
                print(row(label, us))
            for policy in policies:
                policy.reset()
            us = timings([lambda i, policy=policy: policy.decide(obs[i % 64], i * 0.1) for policy in policies],
                         args.calls)
            print(row("decide only (no perception)", us, baseline if name == "il-td3" else None))
        if args.against:
            compare_trees(args.model or models["il-td3"], args.against, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
