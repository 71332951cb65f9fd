"""Training checkpoints: everything ``iltd3 train --resume`` and ``iltd3 export`` need, in one torch file.

Layout: ``format``/``version``, ``algorithm``, ``agent_config``, ``run`` (the run's settings, ``RunConfig``),
``networks`` ({name: {config, state_dict}} for ``il_actor``, ``actor``, ``critic1``, ``critic2`` as the algorithm
has them), ``env`` (observation spec, action limits, control period, training worlds, whether they were
randomised, the recovery rule or None), ``progress`` (counters), ``seed``, and for resuming ``trainer``
(agent optimisers and targets, replay buffer, RNG states). Checkpoints are our own files and hold numpy
arrays, so they load with ``weights_only=False``; never load one from an untrusted source.
"""

from __future__ import annotations

import pickle
import warnings
from pathlib import Path

import torch

CHECKPOINT_FORMAT = "iltd3-checkpoint"
CHECKPOINT_VERSION = 1
CHECKPOINT_NAME = "checkpoint.pt"
"""File name of a run folder's latest checkpoint."""


def resolve_checkpoint(source: str | Path) -> Path:
    """A checkpoint file, or the latest checkpoint of a run folder; FileNotFoundError names what is missing."""
    path = Path(source)
    if path.is_dir():
        path = path / CHECKPOINT_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint (give a run folder written by `iltd3 train` "
                                f"or its {CHECKPOINT_NAME})")
    return path


def save_checkpoint(path: str | Path, checkpoint: dict) -> Path:
    """Write atomically (temp file + rename) so an interrupted save never leaves a broken checkpoint."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save({"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **checkpoint}, tmp)
    tmp.replace(path)
    return path


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint; ValueError naming the file when it is not one (or of an unknown version)."""
    path = Path(path)
    try:
        with warnings.catch_warnings():  # an exported model loads as a TorchScript zip: refused below, in words
            warnings.simplefilter("ignore", UserWarning)
            data = torch.load(path, map_location="cpu", weights_only=False)
    except (RuntimeError, OSError, EOFError, ValueError, pickle.UnpicklingError) as error:
        raise ValueError(f"{path}: not a readable checkpoint ({type(error).__name__}: {error})") from error
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an iltd3 training checkpoint (an exported model? those are already "
                         "what the navigator loads)")
    if data.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: checkpoint version {data.get('version')!r} is not supported")
    return data
