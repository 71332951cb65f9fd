"""Export trained networks to one self-describing TorchScript file the robot loads without training code.

The file is ``torch.jit.save`` of a scripted ``StreamingPolicy`` with ``metadata.json`` inside it (format version,
algorithm, observation spec, history H, control period, action limits, yaw convention, training worlds, git
revision, network sizes, and for an exported run the settings it was trained with), and ``numpy_step.npz``: the
runtime's numpy decision step fused from the module and checked against it, so the robot runs it without torch.
``iltd3_nav.runtime.NavigationPolicy`` reads it back. For IL-TD3 the file holds both actors (IL first, TD3-LSTM
second) and the critic Q1 that picks between them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import warnings
from datetime import UTC, datetime
from pathlib import Path

import torch

from iltd3_nav.agents.config import check_algorithm
from iltd3_nav.models import Actor, Critic, NetworkConfig, StreamingPolicy
from iltd3_nav.perception import ObservationSpec
from iltd3_nav.recovery import RecoveryConfig
from iltd3_nav.runtime import (
    METADATA_FILE,
    NUMPY_STEP_FILE,
    is_exported_model,
    load_module,
    numpy_step_file,
    read_metadata,
)
from iltd3_nav.sim.robot import ActionLimits, RobotConfig

FORMAT_VERSION = 3
"""Written for a policy that carries a rotate-recovery rule (``recovery``), which a format-2 runtime would ignore;
files without one stay format 2, so older runtimes still load them."""
YAW_CONVENTION = "REP 103: x forward, y left, yaw counter-clockwise from +x (rad); goal angle in the robot frame"
CONTROL_PERIOD = RobotConfig().dt
"""Seconds between decisions in training (the simulator's dt); the runtime samples history at this period."""

PROPOSERS = {"il": ("il_actor",), "ddpg": ("actor",), "td3": ("actor",), "td3-lstm": ("actor",),
             "il-td3": ("il_actor", "actor")}
"""Which trained actors propose actions in the exported policy, in order; only il-td3 adds a selecting critic."""


OUTPUT_DIRS = ("results",)
"""Tracked folders that only commands write (``iltd3 reproduce`` fills ``results/``, its default ``--out``, while it
runs): changes there do not make the code dirty. Another tracked ``--out`` folder still does."""
PACKAGE_REPO = Path(__file__).resolve().parents[1]


def git_revision(repo: Path = PACKAGE_REPO) -> str:
    """HEAD of ``repo`` (this package's repository), with ``-dirty`` for uncommitted changes outside
    ``OUTPUT_DIRS``; ``unknown`` outside git."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                              check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                *(f":(exclude){folder}" for folder in OUTPUT_DIRS)], cwd=repo,
                               capture_output=True, text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def export_policy(
    path: str | Path,
    *,
    algorithm: str,
    actors: list[Actor],
    critic: Critic | None,
    network: NetworkConfig,
    observation: ObservationSpec | None = None,
    action_limits: ActionLimits | None = None,
    control_period: float = CONTROL_PERIOD,
    train_worlds: list[str] | None = None,
    recovery: RecoveryConfig | None = None,
    extra: dict | None = None,
) -> Path:
    """Script the decision step of ``actors`` (+ selecting ``critic``) and write it with its metadata.

    ``network`` is the recurrent networks' config: it sets H (each actor's own cell sets its width) and is recorded
    as metadata.
    ``recovery``: the rule the runtime applies after each decision (``iltd3_nav.recovery``), if it was trained with one.
    """
    observation = observation or ObservationSpec()
    action_limits = action_limits or ActionLimits()
    check_algorithm(algorithm)
    if network.obs_dim != observation.size:
        raise ValueError(f"networks take {network.obs_dim} inputs but the observation has {observation.size}")
    networks = [*actors, *([] if critic is None else [critic])]
    if not all(bool(torch.isfinite(p).all()) for net in networks for p in net.parameters()):
        raise ValueError("the networks have non-finite weights (did training diverge?): export an earlier checkpoint")
    histories = {a.config.history for a in actors if a.config.recurrent}
    if histories - {network.history}:
        raise ValueError(f"recurrent actors with histories {sorted(histories)}: the policy keeps one, "
                         f"H = {network.history}")
    module = StreamingPolicy([a.eval() for a in actors], None if critic is None else critic.eval(),
                             network.history)
    with warnings.catch_warnings():  # torch 2.13 flags TorchScript as deprecated; it is still the format
        warnings.simplefilter("ignore", DeprecationWarning)
        scripted = torch.jit.script(module)
    metadata = {
        "format_version": FORMAT_VERSION if recovery is not None else 2,
        "algorithm": algorithm,
        "observation": observation.to_dict(),
        "history": network.history,
        "network": network.to_dict(),
        "proposers": list(PROPOSERS[algorithm]),
        "proposer_networks": [a.config.to_dict() for a in actors],
        "selection": "highest Q1" if critic is not None else "single actor",
        "control_period": float(control_period),
        "action_limits": action_limits.to_dict(),
        "yaw_convention": YAW_CONVENTION,
        "train_worlds": list(train_worlds or []),
        "recovery": None if recovery is None else recovery.to_dict(),
        "git_revision": git_revision(),
        "exported_at": datetime.now(UTC).isoformat(timespec="seconds"),
        **(extra or {}),
    }
    return save_model(scripted, metadata, path)


def save_model(module: torch.jit.ScriptModule, metadata: dict, path: str | Path) -> Path:
    """Write the scripted module with its metadata and the numpy decision step fused from it; a module that step
    cannot run (a head with other layers than models.mlp's) is written without it: it runs with the torchscript
    engine only."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    extra = {METADATA_FILE: json.dumps(metadata, indent=2)}
    with contextlib.suppress(ValueError):
        extra[NUMPY_STEP_FILE] = numpy_step_file(module)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.save(module, str(path), _extra_files=extra)
    return path


def export_model_file(source: str | Path, out: str | Path) -> Path:
    """An exported model written again by this version (same module and metadata; files exported before the
    numpy step was stored gain it, so a robot runs them without torch)."""
    source = Path(source)
    return save_model(load_module(source), read_metadata(source), out)  # a ModelError is the ValueError main reports


def export_random_policy(path: str | Path, *, algorithm: str = "il-td3", history: int = 4, seed: int = 0,
                         recovery: RecoveryConfig | None = None) -> Path:
    """A real exported model of ``algorithm``'s architecture with untrained weights (for other parts' tests)."""
    from iltd3_nav.agents.config import network_configs

    torch.manual_seed(seed)
    configs = network_configs(algorithm, history=history)
    actors = [Actor(configs[name]) for name in PROPOSERS[algorithm]]
    critic = Critic(configs["critic"]) if algorithm == "il-td3" else None
    main_net = configs["actor"] if "actor" in configs else configs["il_actor"]
    return export_policy(path, algorithm=algorithm, actors=actors, critic=critic, network=main_net,
                         recovery=recovery, extra={"untrained": True, "seed": seed})


def export_checkpoint(checkpoint: str | Path, out: str | Path) -> Path:
    """Export a training checkpoint (``iltd3 train`` writes them) or a run folder's latest checkpoint."""
    from iltd3_nav.agents.checkpoint import load_checkpoint, resolve_checkpoint

    ckpt = load_checkpoint(resolve_checkpoint(checkpoint))
    algorithm = ckpt["algorithm"]
    nets = ckpt["networks"]
    actors = []
    for name in PROPOSERS[algorithm]:
        actor = Actor(NetworkConfig.from_dict(nets[name]["config"]))
        actor.load_state_dict(nets[name]["state_dict"])
        actors.append(actor)
    critic = None
    if algorithm == "il-td3":
        critic = Critic(NetworkConfig.from_dict(nets["critic1"]["config"]))
        critic.load_state_dict(nets["critic1"]["state_dict"])
    main_net = "actor" if "actor" in PROPOSERS[algorithm] else "il_actor"
    env = ckpt["env"]
    return export_policy(
        out, algorithm=algorithm, actors=actors, critic=critic,
        network=NetworkConfig.from_dict(nets[main_net]["config"]),
        observation=ObservationSpec.from_dict(env["observation"]),
        action_limits=ActionLimits.from_dict(env["action_limits"]),
        control_period=env["control_period"], train_worlds=env["train_worlds"],
        recovery=RecoveryConfig.from_dict(env["recovery"]) if env.get("recovery") else None,
        extra={"training": ckpt.get("progress", {}), "seed": ckpt.get("seed"),
               "run_config": ckpt.get("run", {}), "agent_config": ckpt.get("agent_config", {})},
    )


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="iltd3 export",
        description="Export a training run (its latest checkpoint) or a checkpoint file to one self-describing "
                    "TorchScript model the navigator loads (iltd3_nav.runtime) without any training code or torch. "
                    "Given an exported model, it writes it again in this version's layout (same weights and "
                    "metadata).")
    parser.add_argument("source", help="run folder written by `iltd3 train --out`, a checkpoint .pt file, or an "
                                       "exported model")
    parser.add_argument("-o", "--output", required=True, help="model file to write, e.g. models/my_policy.pt")
    parser.add_argument("--force", action="store_true", help="replace an existing output file (e.g. the shipped "
                                                             "models/iltd3.pt, which the demo and navigator load)")
    args = parser.parse_args(argv)
    if Path(args.output).exists() and not args.force:
        print(f"iltd3 export: {args.output} exists (use --force to replace it)", file=sys.stderr)
        return 1
    try:
        export = export_model_file if is_exported_model(args.source) else export_checkpoint
        path = export(args.source, args.output)
    except (FileNotFoundError, ValueError, KeyError) as error:
        print(f"iltd3 export: {error}", file=sys.stderr)
        return 1
    print(f"wrote {path}")
    return 0
