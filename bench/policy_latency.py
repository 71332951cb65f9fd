"""Per-call latency of ``NavigationPolicy.act`` (raw scan -> (v, w)) on one core, per algorithm and engine.

Prints median / p90 / p99 microseconds for: the whole ``act`` (perception + decision), the decision alone
(``decide`` on a ready observation), each with the TorchScript module and with the numpy decision step the
runtime uses (in alternating blocks, so both see the same machine load; the ratio is TorchScript / numpy), and, as
the baseline in the same run, re-running the whole H-step window through the TorchScript actor and critic at
every decision (what the streaming state avoids).

    python bench/policy_latency.py [--model models/iltd3.pt] [--calls 3000] [--beams 1800]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from iltd3_nav.export import ALGORITHMS, export_random_policy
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, help="also time this exported model")
    parser.add_argument("--calls", type=int, default=3000)
    parser.add_argument("--beams", type=int, default=1800)
    parser.add_argument("--lidar-x-offset", type=float, default=0.0,
                        help="m the lidar sits ahead of the base centre (non-zero: the per-scan binning path)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    ranges = rng.uniform(0.2, 12.0, (64, args.beams)).astype(np.float32)
    ranges[:, ::50] = np.inf
    increment = 2 * math.pi / args.beams
    obs = rng.uniform(-1, 1, (64, 38)).astype(np.float32)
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
                us = timings([lambda i, p=period, policy=policy: policy.act(
                    ranges[i % 64], -math.pi, increment, 0.1, 12.0, pose=(0.0, 0.0, 0.1 * i), goal=(3.0, 4.0),
                    stamp=i * p, lidar_x_offset=args.lidar_x_offset) for policy in policies], args.calls)
                print(row(label, us))
            for policy in policies:
                policy.reset()
            us = timings([lambda i, policy=policy: policy.decide(obs[i % 64], i * 0.1) for policy in policies],
                         args.calls)
            print(row("decide only (no perception)", us, baseline if name == "il-td3" else None))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
