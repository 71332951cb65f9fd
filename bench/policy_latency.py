"""Per-call latency of ``NavigationPolicy.act`` (raw scan -> (v, w)) on one core, per algorithm.

Prints median / p90 / p99 microseconds for: the whole ``act`` (perception + decision), the decision alone
(``decide`` on a ready observation), and, as the baseline in the same run, re-running the whole H-step window
through the TorchScript actor and critic at every decision (what the streaming state avoids).

    python bench/policy_latency.py [--model models/iltd3.pt] [--calls 3000] [--beams 1800]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from iltd3_nav.export import ALGORITHMS, export_random_policy
from iltd3_nav.runtime import NavigationPolicy


def timings(call, calls: int) -> np.ndarray:
    for i in range(min(200, calls)):
        call(i)
    out = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        call(i)
        out[i] = time.perf_counter() - t0
    return out * 1e6


def row(name: str, us: np.ndarray, baseline: float | None = None) -> str:
    median = float(np.median(us))
    ratio = f"  {baseline / median:5.2f}x faster than the window re-run" if baseline else ""
    return (f"  {name:<34} median {median:7.1f} us  p90 {np.percentile(us, 90):7.1f}  "
            f"p99 {np.percentile(us, 99):7.1f}{ratio}")


def window_rerun(policy_path: Path, history: int):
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
        baseline = float(np.median(timings(window_rerun(models["il-td3"], 4), args.calls)))
        print(f"act() latency, {args.beams}-beam scans, {args.calls} calls, 1 torch thread "
              f"(baseline: il-td3 H=4 window re-run, decision only: median {baseline:.1f} us)")
        for name, path in models.items():
            policy = NavigationPolicy.load(path)
            print(f"{name} (H={policy.history}):")
            for label, period in (("act, 10 Hz scans (every call steps)", 0.1), ("act, 40 Hz scans", 0.025)):
                policy.reset()
                us = timings(lambda i, p=period, policy=policy: policy.act(
                    ranges[i % 64], -math.pi, increment, 0.1, 12.0, pose=(0.0, 0.0, 0.1 * i), goal=(3.0, 4.0),
                    stamp=i * p), args.calls)
                print(row(label, us))
            policy.reset()
            us = timings(lambda i, policy=policy: policy.decide(obs[i % 64], i * 0.1), args.calls)
            print(row("decide only (no perception)", us, baseline if name == "il-td3" else None))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
