"""Run an exported policy on a robot: raw scan + pose + goal -> (v, w) in SI units. ROS-free, no training code.

``NavigationPolicy`` owns the observation history and samples it at the model's control period whatever the
scan rate. Steps are opened at period boundaries (t0, t0 + T, t0 + 2T, ...): the scan that opens a step is the
history entry for that step, as in training, where the simulator observed every T seconds. Every ``act`` still
decides from the freshest scan: between boundaries it stands in for the open step's entry (tentatively, not
committed). A lidar slower than 1/T holds its last scan across the boundaries it skipped. A stamp that jumps
back by more than one period (a replayed bag, a reset sim clock) restarts the history.

The decision step runs in numpy (``NumpyStep``): the TorchScript module stays the file format and the reference
(``engine="torchscript"``), but its interpreter costs about 5 us per op, about 100 us per IL-TD3 decision, which
is the whole ``act`` budget. The exporter stores the numpy step's fused weights in the file (``NUMPY_STEP_FILE``),
so running a model needs numpy alone: torch only for the reference engine and for files exported before that.
"""

from __future__ import annotations

import copy
import io
import itertools
import json
import math
import warnings
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Literal, NamedTuple, Protocol

import numpy as np

from iltd3_nav.perception import (
    AboveMaxMeaning,
    ObservationSpec,
    ZeroMeaning,
    abstract_scan,
    goal_features,
    normalize_observation,
)
from iltd3_nav.recovery import RecoveryConfig, RotateRecovery
from iltd3_nav.sim.robot import ActionLimits

if TYPE_CHECKING:
    import torch

FORMAT_VERSIONS = (2, 3)
"""Exported-model format versions this runtime can run (3 added the optional ``recovery``)."""
METADATA_FILE = "metadata.json"
NUMPY_STEP_FILE = "numpy_step.npz"
"""The numpy decision step's fused arrays and layout (``fuse``), beside the metadata; older runtimes ignore it."""
NUMPY_STEP_LAYOUT = 1
"""Version of that layout; a file with another one is fused from its module at load (which needs torch)."""
STEP_BOUNDARY_TOLERANCE = 0.1
"""A scan up to this fraction of a period early still opens the next step (stamps jitter)."""


class ModelError(ValueError):
    """A model file that cannot be used: missing, corrupt, not an exported policy, or an unknown format."""


EXPORT_HINT = "`iltd3 export RUN_OR_CHECKPOINT -o model.pt` writes the file the navigator and evaluate load"


class ModelFile(NamedTuple):
    """What ``_read`` takes out of a model file without torch."""

    metadata: dict
    numpy_step: tuple[dict[str, np.ndarray], dict] | None  # ``fuse``'s arrays and layout, if stored in this layout


def _members(archive: zipfile.ZipFile) -> dict[str, str]:
    """The archive's extra files (``torch.jit.save``'s ``_extra_files``: ``ROOT/extra/NAME``) by name."""
    return {parts[2]: name for name in archive.namelist()
            if len(parts := name.split("/")) == 3 and parts[1] == "extra"}


def is_exported_model(path: str | Path) -> bool:
    """Whether ``path`` is a file ``iltd3 export`` wrote (a TorchScript archive with the metadata in it)."""
    try:
        with zipfile.ZipFile(path) as archive:
            return METADATA_FILE in _members(archive) and any(n.endswith("/constants.pkl") for n in archive.namelist())
    except (OSError, zipfile.BadZipFile):
        return False


def _read(path: Path) -> ModelFile:
    if path.is_dir():
        hint = " (a training run: export it first)" if (path / "checkpoint.pt").is_file() else ""
        raise ModelError(f"{path}: is a folder, not a model file{hint}; {EXPORT_HINT}")
    if not path.is_file():
        raise ModelError(f"{path}: no such model file")
    if not zipfile.is_zipfile(path):
        raise ModelError(f"{path}: not an exported model (not a TorchScript archive; corrupt or wrong file?)")
    try:
        with zipfile.ZipFile(path) as archive:  # torch.save and torch.jit.save both write zips: data.pkl, and
            names = archive.namelist()          # constants (code) only in the latter
            # torch does not check the members' CRCs, so a flipped bit in the weights would load and drive (~1 ms)
            damaged = archive.testzip()
            extra = {name: archive.read(member) for name, member in _members(archive).items()
                     if name in (METADATA_FILE, NUMPY_STEP_FILE)}
    except (zipfile.BadZipFile, NotImplementedError, zlib.error, EOFError, OSError) as error:
        raise ModelError(f"{path}: corrupt model file ({type(error).__name__}: {error})") from error
    if damaged is not None:
        raise ModelError(f"{path}: corrupt model file (checksum mismatch in {damaged}); copy or export it again")
    if any(n.endswith("/data.pkl") for n in names) and not any(n.endswith("/constants.pkl") for n in names):
        raise ModelError(f"{path}: a torch.save file (a training checkpoint?), not an exported model; {EXPORT_HINT}")
    if not extra.get(METADATA_FILE):
        raise ModelError(f"{path}: has no {METADATA_FILE}; not a model written by `iltd3 export`")
    try:
        metadata = json.loads(extra[METADATA_FILE])
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ModelError(f"{path}: {METADATA_FILE} is not valid JSON ({error})") from error
    version = metadata.get("format_version") if isinstance(metadata, dict) else None
    if version not in FORMAT_VERSIONS:
        raise ModelError(f"{path}: model format version {version!r} is not supported by this runtime "
                         f"(supported: {', '.join(map(str, FORMAT_VERSIONS))}); re-export it or update iltd3_nav")
    for key in ("observation", "history", "control_period", "action_limits", "algorithm"):
        if key not in metadata:
            raise ModelError(f"{path}: metadata lacks {key!r}")
    return ModelFile(metadata, None if NUMPY_STEP_FILE not in extra else _numpy_step(extra[NUMPY_STEP_FILE], path))


def read_metadata(path: str | Path) -> dict:
    """An exported model's metadata, checked as ``NavigationPolicy.load`` checks it (``ModelError`` if unusable)."""
    return _read(Path(path)).metadata


def _numpy_step(data: bytes, path: Path) -> tuple[dict[str, np.ndarray], dict] | None:
    """The stored numpy step's arrays and layout; None for a layout this runtime does not know."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as stored:
            arrays = {name: stored[name] for name in stored.files}
        layout = json.loads(str(arrays.pop("layout")))
    except (ValueError, OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as error:
        raise ModelError(f"{path}: its {NUMPY_STEP_FILE} is unreadable ({error})") from error
    return (arrays, layout) if isinstance(layout, dict) and layout.get("version") == NUMPY_STEP_LAYOUT else None


def load_module(path: Path, needed_for: str = "this file (exported without a numpy decision step)"
                ) -> torch.jit.ScriptModule:
    """The file's TorchScript module: the reference engine, and the source of a numpy step the file lacks."""
    try:
        import torch
    except ImportError as error:
        raise ModelError(f"{path}: {needed_for} needs torch, which is not installed; install torch, or re-export "
                         f"the file where it is (`iltd3 export {path} -o NEW.pt` stores the numpy step)") from error
    try:
        with warnings.catch_warnings():  # torch 2.13 flags TorchScript as deprecated; it is still the format
            warnings.simplefilter("ignore", DeprecationWarning)
            return torch.jit.load(str(path), map_location="cpu")
    except (RuntimeError, ValueError, zipfile.BadZipFile) as error:
        raise ModelError(f"{path}: corrupt or unreadable TorchScript archive ({error})") from error


def numpy_step_file(module: torch.jit.ScriptModule) -> bytes:
    """``NUMPY_STEP_FILE``'s content for an exported module, checked against the module (the exporter's side)."""
    arrays, layout = fuse(module)
    NumpyStep(arrays, layout).check(TorchScriptStep(module))
    buffer = io.BytesIO()
    np.savez(buffer, layout=np.array(json.dumps(layout)), **arrays)
    return buffer.getvalue()


Engine = Literal["numpy", "torchscript"]
ENGINE_TOLERANCE = 1e-3
"""Relative and absolute difference from the TorchScript module the numpy step may show on the load-time probe:
far above float32 rounding (~1e-6 relative), far below what a different computation gives."""


class DecisionStep(Protocol):
    """``StreamingPolicy.forward`` on numpy arrays: (obs, state, step) -> (action, advanced state, Q values)."""

    history: int

    def initial_state(self) -> np.ndarray: ...

    def __call__(self, obs: np.ndarray, state: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ...


class TorchScriptStep:
    """The exported module itself behind the numpy interface: the reference the numpy step is checked against."""

    def __init__(self, module: torch.jit.ScriptModule) -> None:
        self._module = module
        self.history = int(module.history)

    def initial_state(self) -> np.ndarray:
        return self._module.initial_state().numpy()

    def __call__(self, obs: np.ndarray, state: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import torch

        with torch.inference_mode():
            action, state, q = self._module(torch.from_numpy(obs), torch.from_numpy(state), step)
        return action.numpy(), state.numpy(), q.numpy()


class Layer(NamedTuple):
    """One linear layer of an exported head in numpy: ``x @ weight + bias``, then a ReLU if ``relu``."""

    weight: np.ndarray  # (in, out), or (n, in, out) for a batch of heads
    bias: np.ndarray
    relu: bool


def _layers(head: torch.jit.ScriptModule) -> list[Layer]:
    """The Linear/ReLU chain of an exported head (``models.mlp``); anything else is refused, never guessed."""
    layers: list[Layer] = []
    for child in head.children():
        kind = child.original_name
        if kind == "Linear":
            layers.append(Layer(child.weight.detach().numpy().T.copy(), child.bias.detach().numpy().copy(), False))
        elif kind == "ReLU" and layers and not layers[-1].relu:
            layers[-1] = layers[-1]._replace(relu=True)
        else:
            raise ValueError(f"exported head has a {kind} layer the numpy decision step does not implement; "
                             "load the model with engine='torchscript'")
    if not layers:
        raise ValueError("exported head has no layers")
    return layers


def _stack(heads: list[list[Layer]]) -> list[Layer]:
    """Heads of one shape as a batch: weights (n, in, out), biases (n, 1, out); one matmul per layer for all."""
    return [Layer(np.stack([layer.weight for layer in same]), np.stack([layer.bias for layer in same])[:, None],
                  same[0].relu) for same in zip(*heads, strict=True)]


ZERO = np.float32(0.0)
"""ReLU's floor as a float32 scalar: numpy resolves a Python 0.0 against the array's dtype on every call."""


def _apply(z: np.ndarray, relu: bool, layers: list[Layer]) -> np.ndarray:
    """Finish a head whose first layer's pre-activation ``z`` the caller computed (fused with the others)."""
    if relu:
        np.maximum(z, ZERO, out=z)
    for weight, bias, after in layers:
        z = z @ weight
        z += bias
        if after:
            np.maximum(z, ZERO, out=z)
    return z


def _gate_major(cell: torch.jit.ScriptModule) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An LSTM cell's weights as (obs, 4W) input weights, (4, W, W) recurrent weights and the (4W,) bias, gates
    in the order i, f, o, g with the sigmoid gates' rows halved (sigmoid(z) = 0.5 + 0.5 tanh(z / 2); halving is
    exact in binary), so one tanh serves all four gates and each gate's slice is contiguous."""
    w = int(cell.hidden_size)
    order = np.r_[0:2 * w, 3 * w:4 * w, 2 * w:3 * w]  # PyTorch's i, f, g, o -> i, f, o, g
    scale = np.r_[np.full(3 * w, 0.5, np.float32), np.ones(w, np.float32)]
    w_ih, w_hh = (weight.detach().numpy()[order] * scale[:, None] for weight in (cell.weight_ih, cell.weight_hh))
    bias = (cell.bias_ih + cell.bias_hh).detach().numpy()[order] * scale
    return w_ih.T, np.ascontiguousarray(w_hh.reshape(4, w, w).transpose(0, 2, 1)), bias


def fuse(module: torch.jit.ScriptModule) -> tuple[dict[str, np.ndarray], dict]:
    """``NumpyStep``'s fused arrays and layout for an exported module: what the exporter stores in the file
    (``NUMPY_STEP_FILE``) and what a file exported before that is fused into at load. Every term that reads only
    the observation (the LSTM's input gates, the obs columns of every head's first layer, all their biases) is one
    matrix, the terms that read the LSTM summary another, actor heads of one shape run as one batch (``_stack``),
    and the cell's gates come out gate by gate (``_gate_major``). Raises ValueError for a layer it cannot fuse."""
    heads = [_layers(head) for head in module.heads.children()]
    critic = None if module.critic_head is None else _layers(module.critic_head)
    if critic is None:
        heads = heads[:1]  # without a critic the first proposal is the action; the others are never used
    networks = [*heads, *([critic] if critic is not None else [])]
    # Each network's slice of the fused LSTM state (width 0: feed-forward). The module lists every network,
    # the actors dropped above included, so the zips below stop at the networks kept.
    parts = [slice(offset, offset + width) for offset, width in zip(module.offsets, module.widths, strict=False)]
    obs_dim = networks[0][0].weight.shape[0] - (parts[0].stop - parts[0].start)
    width = int(module.width)
    arrays: dict[str, np.ndarray] = {}
    obs_terms, biases = [], []  # u = obs @ obs_terms + biases: the LSTM gates, then every first layer
    if module.cell is not None:
        w_ih, arrays["w_hh"], bias = _gate_major(module.cell)
        obs_terms.append(w_ih)
        biases.append(bias)
    gates = sum(len(bias) for bias in biases)
    summary_terms, columns, start = [], [], 0  # columns: each network's first layer in u[gates:]
    for network, part in zip(networks, parts, strict=False):
        weight, bias, _ = network[0]
        part_width, out = part.stop - part.start, weight.shape[1]
        summary_terms.append(np.zeros((width, out), np.float32))
        summary_terms[-1][part] = weight[:part_width]
        obs_terms.append(weight[part_width:part_width + obs_dim])
        biases.append(bias)
        columns.append((start, start + out))
        start += out
    arrays["obs_weight"] = np.ascontiguousarray(np.concatenate(obs_terms, axis=1), dtype=np.float32)
    arrays["obs_bias"] = np.concatenate(biases).astype(np.float32)
    # The summary reaches only the recurrent networks' columns (a feed-forward head's terms are all zero).
    recurrent = [k for k, part in enumerate(parts[:len(networks)]) if part.stop > part.start]
    summary = (columns[recurrent[0]][0], columns[recurrent[-1]][1]) if recurrent else (0, 0)
    arrays["summary_weight"] = np.concatenate(summary_terms, axis=1)[:, slice(*summary)].copy()

    def shape(k: int) -> tuple:
        """What heads must share to run as one batch (their first layers' inputs are already fused)."""
        return heads[k][0].weight.shape[1], heads[k][0].relu, [(x.weight.shape, x.relu) for x in heads[k][1:]]

    groups = []  # runs of actor heads of one shape: first-layer columns, its ReLU, the rest's ReLUs, proposals
    for _shape, run in itertools.groupby(range(len(heads)), key=shape):
        members = list(run)
        rest = _stack([heads[k][1:] for k in members])
        for k, layer in enumerate(rest):
            arrays[f"group{len(groups)}.{k}.weight"], arrays[f"group{len(groups)}.{k}.bias"] = layer.weight, layer.bias
        groups.append({"columns": [columns[members[0]][0], columns[members[-1]][1]], "relu": heads[members[0]][0].relu,
                       "layers": [layer.relu for layer in rest], "rows": [members[0], members[-1] + 1]})
    layout = {"version": NUMPY_STEP_LAYOUT, "history": int(module.history), "width": width, "gates": int(gates),
              "proposals": [len(heads), int(heads[0][-1].weight.shape[1])], "summary_columns": [int(summary[0]),
              int(summary[1])], "groups": groups, "critic": None}
    if critic is not None:
        for k, layer in enumerate(critic[1:]):
            arrays[f"critic.{k}.weight"], arrays[f"critic.{k}.bias"] = layer.weight, layer.bias
        layout["critic"] = {"columns": list(columns[-1]), "relu": critic[0].relu,
                            "layers": [layer.relu for layer in critic[1:]]}
        arrays["action_weight"] = np.ascontiguousarray(critic[0].weight[parts[-1].stop - parts[-1].start + obs_dim:])
    return arrays, json.loads(json.dumps(layout))  # plain ints and bools, as a file gives them back


class NumpyStep:
    """``StreamingPolicy.forward`` in float32 numpy, from the fused arrays and layout of ``fuse``.

    Why: TorchScript pays ~5 us per op, ~100 us per IL-TD3 decision; numpy pays ~0.5 us per call, so the step
    is as few calls as possible (``fuse``). The exporter stores the fused arrays in the file, so a robot needs no
    torch to run it; for a file exported before that, ``from_module`` fuses them at load and checks the result.
    Same semantics as the module: restart slot ``step % H``, advance all H slots, decide from slot
    ``max(0, step - H + 1) % H``, execute the highest-Q proposal with a tie going to the first (``argmax``, like
    ``torch.argmax``), or always proposal ``proposal`` (an ablation of the selection; Q is computed all the same).
    """

    def __init__(self, arrays: Mapping[str, np.ndarray], layout: dict, proposal: int | None = None) -> None:
        self.history, self._width, self._gates = layout["history"], layout["width"], layout["gates"]
        self._proposals = tuple(layout["proposals"])
        self.proposal = proposal  # checked against the model by ``NavigationPolicy`` (``_check_proposal``)
        self._obs_weight, self._obs_bias = arrays["obs_weight"], arrays["obs_bias"]
        self._w_hh: np.ndarray | None = arrays.get("w_hh")
        self._summary_columns = slice(*layout["summary_columns"])
        self._summary_weight = arrays["summary_weight"]

        def chain(prefix: str, relus: list[bool]) -> list[Layer]:
            return [Layer(arrays[f"{prefix}.{k}.weight"], arrays[f"{prefix}.{k}.bias"], relu)
                    for k, relu in enumerate(relus)]

        self._groups = [(slice(*group["columns"]), group["relu"], chain(f"group{g}", group["layers"]),
                         slice(*group["rows"])) for g, group in enumerate(layout["groups"])]
        critic = layout["critic"]
        self._critic = None if critic is None else (slice(*critic["columns"]), critic["relu"],
                                                    chain("critic", critic["layers"]))
        self._action_weight = arrays.get("action_weight")

    @classmethod
    def from_module(cls, module: torch.jit.ScriptModule, proposal: int | None = None) -> NumpyStep:
        """Fused from the module and checked against it; raises ValueError for a module it does not reproduce."""
        step = cls(*fuse(module), proposal)
        step.check(TorchScriptStep(module))
        return step

    def check(self, reference: TorchScriptStep) -> None:
        """Refuse a module this class does not reproduce (a newer ``StreamingPolicy``?) rather than diverge from
        it on the robot: both run H + 1 random observations, so every slot restarts and the decided-from slot
        moves. The action is compared where Q decides clearly (float32 rounding may break a near tie either way)."""
        ours, theirs = self.initial_state(), reference.initial_state()
        obs_dim = self._obs_weight.shape[0]
        observations = np.random.default_rng(0).uniform(-1, 1, (self.history + 1, obs_dim)).astype(np.float32)
        for step, obs in enumerate(observations):
            (action, ours, q), (expected, theirs, expected_q) = self(obs, ours, step), reference(obs, theirs, step)
            best = np.sort(expected_q)[-2:]
            compared = [(ours, theirs), (q, expected_q)]
            clear = len(best) < 2 or best[1] - best[0] > ENGINE_TOLERANCE * (1.0 + abs(best[1]))
            # the action is the module's only where the module executes the same proposal
            if clear and (self.proposal is None or self.proposal == int(np.argmax(expected_q))):
                compared.append((action, expected))
            if any(a.shape != b.shape or not np.allclose(a, b, rtol=ENGINE_TOLERANCE, atol=ENGINE_TOLERANCE,
                                                          equal_nan=True)  # NaN weights: for the caller to refuse
                   for a, b in compared):
                raise ValueError("the numpy decision step does not reproduce this model's TorchScript module; "
                                 "load the model with engine='torchscript'")

    def initial_state(self) -> np.ndarray:
        return np.zeros((2, self.history, self._width), np.float32)

    def __call__(self, obs: np.ndarray, state: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u = obs @ self._obs_weight
        u += self._obs_bias
        z = u[self._gates:]  # every head's first-layer pre-activation, summary terms still to add
        if self._w_hh is not None:
            history, w = self.history, self._width
            restart = step % history
            gates = np.matmul(state[0], self._w_hh)  # (4, H, W): i, f, o, g
            gates[:, restart] = 0.0  # the restarted slot starts from a zero state
            gates += u[:self._gates].reshape(4, 1, w)
            np.tanh(gates, out=gates)
            sigmoid = gates[:3]
            sigmoid *= 0.5
            sigmoid += 0.5
            i, f, o, g = gates
            old_c, state = state[1], np.empty_like(state)
            h, c = state
            np.multiply(f, old_c, out=c)
            c[restart] = 0.0
            c += i * g
            np.tanh(c, out=h)
            h *= o
            z[self._summary_columns] += h[max(0, step - history + 1) % history] @ self._summary_weight
        actions = np.empty(self._proposals, np.float32)
        for columns, relu, layers, rows in self._groups:
            batch = z[columns].reshape(rows.stop - rows.start, 1, -1)
            np.tanh(_apply(batch, relu, layers).reshape(-1, actions.shape[1]), out=actions[rows])
        if self._critic is None:
            return actions[0], state, np.empty(0, np.float32)
        columns, relu, layers = self._critic
        # (P, 1, n) for P proposals rather than (P, n): numpy runs a stack of vector-matrix products (BLAS gemv),
        # about half the time of one P-row matrix product on OpenBLAS's small-matrix path (and rounds differently
        # in the last float32 digits)
        q = _apply((z[columns] + actions @ self._action_weight)[:, None], relu, layers)[:, 0, 0]
        return actions[int(q.argmax()) if self.proposal is None else self.proposal], state, q


ENGINES: tuple[Engine, ...] = ("numpy", "torchscript")


def _decision_step(path: Path, model: ModelFile, engine: Engine, proposal: int | None) -> DecisionStep:
    """The file's stored numpy step, or one fused from its module (checked), or the module itself."""
    if engine == "numpy" and model.numpy_step is not None:
        return NumpyStep(*model.numpy_step, proposal)
    if engine == "torchscript":
        return TorchScriptStep(load_module(path, "engine='torchscript'"))
    return NumpyStep.from_module(load_module(path), proposal)


class ProposalError(ValueError):
    """A fixed proposal the caller asked for that the engine or the model's proposals do not allow: the caller's
    mistake, so ``NavigationPolicy.load`` passes it on rather than blaming the file."""


def _check_proposal(proposal: int | None, engine: Engine, metadata: dict, path: Path | None) -> None:
    """Refuse a fixed ``proposal`` this model cannot execute (``NavigationPolicy``'s ``proposal``)."""
    if proposal is None:
        return
    if engine != "numpy":
        raise ProposalError("choosing a proposal needs engine='numpy'")
    if metadata.get("selection") != "highest Q1":
        raise ModelError(f"{path}: its {metadata['algorithm']} policy executes its one proposal; choosing a "
                         "proposal needs an il-td3 model")
    count = len(metadata.get("proposer_networks", []))
    if isinstance(proposal, bool) or not isinstance(proposal, int) or not 0 <= proposal < count:
        raise ProposalError(f"proposal {proposal!r}: {path} has proposals 0-{count - 1}")


class NavigationPolicy:
    """A loaded policy with its history; one instance per robot (``reset()`` between goals).

    ``engine`` runs the decision step: ``numpy`` (``NumpyStep``, the fast path the robot uses) or
    ``torchscript`` (the exported module itself: the reference, and the way to run a model from a newer
    exporter whose module the numpy step refuses).
    """

    def __init__(self, decision: DecisionStep, metadata: dict, path: Path | None = None,
                 engine: Engine = "numpy") -> None:
        self.engine = engine
        self._decision = decision
        self.metadata = metadata
        self.path = path
        self.spec = ObservationSpec.from_dict(metadata["observation"])
        self.limits = ActionLimits.from_dict(metadata["action_limits"])
        self.period = float(metadata["control_period"])
        self.history = int(metadata["history"])
        name = path or "model"
        if not (math.isfinite(self.period) and self.period > 0.0):
            raise ModelError(f"{name}: control_period {metadata['control_period']!r} is not a positive number of "
                             "seconds; the history cannot be sampled")
        if self.history != metadata["history"] or self.history != decision.history or self.history < 1:
            raise ModelError(f"{name}: history {metadata['history']!r} in the metadata does not match the "
                             f"network's H = {decision.history}")
        self.last_q: np.ndarray = np.empty(0)
        """Q values of the proposals at the last decision (IL-TD3: [IL, TD3-LSTM]); empty without a critic."""
        recovery = metadata.get("recovery")
        self.recovery = (RotateRecovery(1, RecoveryConfig.from_dict(recovery), self.limits, self.spec)
                         if recovery else None)
        """The rotate-recovery rule the model was trained with, applied after every decision (None: none)."""
        self.recovering = False
        """Whether the rule chose the last action (turning in place) rather than the networks."""
        self.reset()

    @classmethod
    def load(cls, path: str | Path, engine: Engine = "numpy", proposal: int | None = None) -> NavigationPolicy:
        """Load an exported model; raises ``ModelError`` naming the file and the problem. ``proposal``: an
        IL-TD3 model executes that proposal (0: the IL actor's, 1: the TD3-LSTM actor's, the order of
        ``last_q``) instead of the critic's choice, to measure what the selection is worth (numpy engine; not for
        a robot)."""
        if engine not in ENGINES:
            raise ValueError(f"unknown engine {engine!r}; expected one of {', '.join(ENGINES)}")
        path = Path(path)
        model = _read(path)
        metadata = model.metadata
        _check_proposal(proposal, engine, metadata, path)
        try:
            policy = cls(_decision_step(path, model, engine, proposal), metadata, path, engine)
            built_for = metadata.get("network", {}).get("obs_dim")
            if built_for is not None and built_for != policy.spec.size:
                raise ModelError(f"{path}: model does not match its metadata: the network was built for {built_for} "
                                 f"inputs, the observation it describes has {policy.spec.size} "
                                 f"({policy.spec.sectors} sectors + goal distance and angle)")
            policy.decide(np.zeros(policy.spec.size, dtype=np.float32), 0.0)
        except (ModelError, ProposalError):
            raise
        except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, IndexError) as error:
            raise ModelError(f"{path}: model does not run with its metadata ({error})") from error
        policy.reset()
        return policy

    def copy(self) -> NavigationPolicy:
        """A policy for another robot: the same decision step (both engines' steps never write to their weights
        or to the states passed in), its own history and rule, without reading the file again."""
        other = copy.copy(self)
        other.recovery = copy.deepcopy(self.recovery)  # the rule keeps its timers in place: each robot needs its own
        other.reset()
        return other

    def reset(self) -> None:
        """Forget the history (new goal, new episode). Every per-robot attribute is rebound here, never changed in
        place, which is what lets ``copy`` share the rest."""
        self._base = self._decision.initial_state()  # LSTM states before the open step
        self._committed: np.ndarray | None = None  # states after the open step with its opening scan
        self._step = -1  # index of the open step; -1: nothing seen yet
        self._opened_at = 0.0
        self._last_obs: np.ndarray | None = None
        self.last_q = np.empty(0)
        self.recovering = False
        if self.recovery is not None:
            self.recovery.reset()

    @property
    def last_observation(self) -> np.ndarray | None:
        """The normalised observation of the last decision (a new array each decision); None since ``reset``."""
        return self._last_obs

    def _crossed(self, stamp: float) -> int:
        """How many period boundaries ``stamp`` crosses (0: still inside the open step); restarts if needed."""
        if self._step < 0 or stamp < self._opened_at - self.period:
            self.reset()
            self._step, self._opened_at = 0, stamp
            return 1
        return max(0, math.floor((stamp - self._opened_at) / self.period + STEP_BOUNDARY_TOLERANCE))

    def decide(self, obs: np.ndarray, stamp: float, held: bool = False) -> np.ndarray:
        """Normalised action in [-1, 1]^2 for a normalised observation (spec.size,) taken at ``stamp`` (s);
        ``held``: as in ``act``."""
        if not math.isfinite(stamp):  # it would become the step grid's origin and fail every later call
            raise ValueError(f"stamp must be a finite time in seconds, got {stamp}")
        x = np.array(obs, dtype=np.float32)  # a copy: it may be held as the last scan over skipped boundaries
        crossed = self._crossed(stamp)
        if crossed and self._committed is not None:
            # Close the open step with its opening scan, hold the last scan over skipped boundaries
            # (only the last H matter: every slot restarts within H steps), then open the new step.
            base, last = self._committed, self._last_obs
            for step in range(max(self._step + 1, self._step + crossed - self.history), self._step + crossed):
                _, base, _ = self._decision(last, base, step)
            self._base = base
            self._step += crossed
            self._opened_at = stamp if crossed > self.history else self._opened_at + crossed * self.period
        action, state, q = self._decision(x, self._base, self._step)
        if crossed:
            self._committed = state
        self._last_obs = x
        self.last_q = q
        if self.recovery is not None:  # timed on the step grid, as in training: stamp jitter moves nothing
            executed, chosen = self.recovery(action[None], x[None], self._opened_at,
                                             held=np.array([held]) if held else None)
            action, self.recovering = executed[0], bool(chosen[0])
        return action

    def act(
        self,
        ranges: np.ndarray,
        angle_min: float,
        angle_increment: float,
        range_min: float,
        range_max: float,
        pose: tuple[float, float, float],
        goal: tuple[float, float],
        stamp: float,
        *,
        yaw_offset: float = 0.0,
        lidar_x_offset: float = 0.0,
        zero_means: ZeroMeaning = "invalid",
        above_max_means: AboveMaxMeaning = "no_return",
        held: bool = False,
    ) -> tuple[float, float]:
        """(v, w) in m/s and rad/s for one raw scan; ``pose`` = (x, y, yaw) and ``goal`` = (x, y) in one frame.
        ``yaw_offset`` / ``lidar_x_offset``: the lidar's mounting (``perception.abstract_scan``). ``held``: a
        safety layer stopped the last command's motion (the navigator's e-stop); the model's rotate recovery
        counts that as standing (``iltd3_nav.recovery``); a model without one ignores it."""
        sectors = abstract_scan(ranges, angle_min, angle_increment, range_min, range_max,
                                sectors=self.spec.sectors, max_range=self.spec.max_range, yaw_offset=yaw_offset,
                                lidar_x_offset=lidar_x_offset, zero_means=zero_means,
                                above_max_means=above_max_means)
        distance, angle = goal_features(pose[0], pose[1], pose[2], goal[0], goal[1])
        action = self.decide(normalize_observation(sectors, distance, angle, self.spec), float(stamp), held)
        v, w = self.limits.to_si(action)
        return float(v), float(w)
