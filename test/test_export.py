"""Export: one self-describing TorchScript file that reproduces the trained networks' decisions exactly."""

import json
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from iltd3_nav.agents.config import ALGORITHMS
from iltd3_nav.export import FORMAT_VERSION, export_policy, export_random_policy, git_revision
from iltd3_nav.models import Actor, Critic, NetworkConfig
from iltd3_nav.runtime import NavigationPolicy

SMALL = NetworkConfig(hidden=(32, 32), lstm_hidden=16, history=3)
SMALL_FF = NetworkConfig(hidden=(32, 32))


def il_td3_networks(seed: int = 0) -> tuple[list[Actor], Critic]:
    torch.manual_seed(seed)
    return [Actor(SMALL_FF), Actor(SMALL)], Critic(SMALL)


def reference_decisions(actors: list[Actor], critic: Critic | None, observations: np.ndarray,
                        history: int) -> np.ndarray:
    """What training computes at each step of one episode: windows of the last H states, left-padded."""
    obs = torch.as_tensor(observations, dtype=torch.float32)
    decisions = []
    with torch.no_grad():
        for t in range(len(obs)):
            first = t - history + 1
            idx = torch.arange(first, t + 1).clamp(min=0)
            seq, valid = obs[idx].unsqueeze(0), (torch.arange(first, t + 1) >= 0).unsqueeze(0)
            proposals = torch.cat([actor(seq, valid) for actor in actors])
            if critic is None:
                decisions.append(proposals[0])
                continue
            q = critic(seq.expand(len(actors), -1, -1), valid.expand(len(actors), -1), proposals)
            decisions.append(proposals[int(q.argmax())])
    return torch.stack(decisions).numpy()


def observations(steps: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (steps, 38)).astype(np.float32)


def without_numpy_step(src: Path, dst: Path) -> Path:
    """A copy of an exported model as the exporter wrote it before it stored the numpy decision step."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if not item.filename.endswith("/extra/numpy_step.npz"):
                zout.writestr(item, zin.read(item))
    return dst


def test_export_load_gives_identical_actions(tmp_path):
    actors, critic = il_td3_networks()
    path = export_policy(tmp_path / "p.pt", algorithm="il-td3", actors=actors, critic=critic, network=SMALL)
    policy = NavigationPolicy.load(path)
    obs = observations(12)
    got = np.stack([policy.decide(o, 0.1 * t) for t, o in enumerate(obs)])
    np.testing.assert_allclose(got, reference_decisions(actors, critic, obs, SMALL.history), atol=1e-6)


def test_il_td3_executes_the_higher_q_proposal(tmp_path):
    actors, critic = il_td3_networks(seed=3)
    policy = NavigationPolicy.load(export_policy(tmp_path / "p.pt", algorithm="il-td3", actors=actors,
                                                 critic=critic, network=SMALL))
    chosen = set()
    for t, o in enumerate(observations(40, seed=1)):
        action = policy.decide(o, 0.1 * t)
        assert policy.last_q.shape == (2,)
        chosen.add(int(np.argmax(policy.last_q)))
        seq = torch.as_tensor(o)[None, None]
        proposal = actors[int(np.argmax(policy.last_q))](seq, torch.ones(1, 1, dtype=torch.bool))
        if t == 0:  # at the first step the window is just this state, so the proposal is easy to recompute
            np.testing.assert_allclose(action, proposal[0].detach().numpy(), atol=1e-6)
    assert chosen == {0, 1}, "random networks should pick each proposer at least once over 40 states"


@pytest.mark.parametrize("network", [0, 1, 2], ids=["il actor", "td3 actor", "critic"])
def test_export_refuses_networks_with_non_finite_weights(tmp_path, network):
    """A diverged training run is refused at export, not found out on the robot."""
    actors, critic = il_td3_networks()
    with torch.no_grad():
        next(iter([*actors, critic][network].parameters()))[0].fill_(float("nan"))
    with pytest.raises(ValueError, match="non-finite weights"):
        export_policy(tmp_path / "p.pt", algorithm="il-td3", actors=actors, critic=critic, network=SMALL)
    assert not (tmp_path / "p.pt").exists()


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_random_policy_of_every_algorithm_loads_with_its_metadata(tmp_path, algorithm):
    path = export_random_policy(tmp_path / f"{algorithm}.pt", algorithm=algorithm, history=4)
    policy = NavigationPolicy.load(path)
    meta = policy.metadata
    assert meta["format_version"] == 2 and meta["algorithm"] == algorithm and meta["recovery"] is None
    assert FORMAT_VERSION == 3, "written only for a policy with a recovery rule (test_runtime)"
    assert meta["history"] == (4 if algorithm in ("td3-lstm", "il-td3") else 1)
    assert meta["observation"] == {"sectors": 36, "max_range": 5.0, "goal_distance_scale": 10.0}
    assert meta["action_limits"] == {"v_min": 0.0, "v_max": 0.5, "w_max": 1.0}
    assert meta["control_period"] == 0.1 and "REP 103" in meta["yaw_convention"]
    assert {"train_worlds", "git_revision", "network", "proposers"} <= set(meta)
    assert len(policy.last_q) == 0
    policy.decide(np.zeros(38, np.float32), 0.0)
    assert len(policy.last_q) == (2 if algorithm == "il-td3" else 0)


def test_metadata_is_plain_json_inside_the_archive(tmp_path):
    path = export_random_policy(tmp_path / "p.pt")
    with zipfile.ZipFile(path) as archive:
        name = next(n for n in archive.namelist() if n.endswith("extra/metadata.json"))
        meta = json.loads(archive.read(name))
    assert meta["proposers"] == ["il_actor", "actor"] and meta["selection"] == "highest Q1"


def test_git_revision_is_dirty_for_code_changes_not_for_what_commands_write(tmp_path, monkeypatch):
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))  # even if the temp dir is inside a repo
    for variable in ("GIT_DIR", "GIT_WORK_TREE", "GIT_INDEX_FILE"):  # as a git hook running the tests sets them
        monkeypatch.delenv(variable, raising=False)

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True, text=True).stdout

    assert git_revision(tmp_path) == "unknown"
    git("init", "-q")
    (tmp_path / "results").mkdir()
    for name in ("code.py", "results/table2.md"):
        (tmp_path / name).write_text("committed\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false", "commit", "-q", "-m", "start")
    head = git("rev-parse", "HEAD").strip()
    (tmp_path / "results" / "table2.md").write_text("a reproduce run wrote this\n")
    assert git_revision(tmp_path) == head
    (tmp_path / "code.py").write_text("edited\n")
    assert git_revision(tmp_path) == head + "-dirty"


SHIPPED = Path(__file__).resolve().parents[1] / "models" / "iltd3.pt"
SHIPPED_RUNS = (0, 3)
"""Test-world runs the shipped policy reached alone (360 beams, seed 0) when it was committed; the 50-run
figure is the README's (``iltd3 evaluate --model models/iltd3.pt``)."""


@pytest.mark.parametrize("algorithm", ["il", "ddpg", "td3", "td3-lstm"])
def test_shipped_baselines_are_the_trained_policies_they_are_named_after(algorithm):
    policy = NavigationPolicy.load(SHIPPED.with_name(f"{algorithm}.pt"))
    meta = policy.metadata
    assert meta["algorithm"] == algorithm and "untrained" not in meta
    assert meta["history"] == (4 if algorithm == "td3-lstm" else 1)
    v, w = policy.act(np.full(360, 2.0), -np.pi, 2 * np.pi / 360, 0.1, 12.0, pose=(0.0, 0.0, 0.0),
                      goal=(3.0, 0.0), stamp=0.0)
    assert np.isfinite([v, w]).all()


def test_shipped_model_is_a_trained_il_td3_policy():
    policy = NavigationPolicy.load(SHIPPED)
    meta = policy.metadata
    assert meta["algorithm"] == "il-td3" and "untrained" not in meta
    assert meta["train_worlds"] == ["train-1", "train-2", "train-3"] and meta["history"] == 4
    assert meta["training"]["episodes"] > 0


@pytest.mark.slow
def test_shipped_model_reaches_goals_on_a_few_test_runs():
    from iltd3_nav.evaluation import PolicyController
    from iltd3_nav.sim.env import VecNavEnv

    controller = PolicyController(SHIPPED)
    outcomes = []
    for run in SHIPPED_RUNS:
        env = VecNavEnv("test", 1, 360, 0, autoreset=False, time_limit=40.0)
        obs, _ = env.reset(options={"runs": [run]})
        controller.reset(env)
        while env.outcome[0] == "":
            obs, *_ = env.step(controller.act(obs, env))
        outcomes.append(env.outcome[0])
    assert "reached" in outcomes, outcomes


def test_export_of_an_exported_model_adds_the_numpy_step_and_keeps_weights_and_metadata(tmp_path, capsys):
    """`iltd3 export OLD.pt -o NEW.pt` upgrades a file exported before the numpy step was stored in it: NEW decides
    bit for bit as OLD (whose step is fused from its module at load), and its metadata is OLD's."""
    from iltd3_nav.export import main as export_main
    from iltd3_nav.runtime import read_metadata

    old = without_numpy_step(export_random_policy(tmp_path / "model.pt", seed=4), tmp_path / "old.pt")
    assert export_main([str(old), "-o", str(tmp_path / "new.pt")]) == 0
    assert capsys.readouterr().out == f"wrote {tmp_path / 'new.pt'}\n"
    with zipfile.ZipFile(tmp_path / "new.pt") as archive:
        assert any(name.endswith("/extra/numpy_step.npz") for name in archive.namelist())
    assert read_metadata(tmp_path / "new.pt") == read_metadata(old)
    before, after = NavigationPolicy.load(old), NavigationPolicy.load(tmp_path / "new.pt")
    for t, obs in enumerate(observations(30, seed=6)):
        np.testing.assert_array_equal(after.decide(obs, 0.1 * t), before.decide(obs, 0.1 * t))
        np.testing.assert_array_equal(after.last_q, before.last_q)


def test_export_refuses_what_is_not_a_training_checkpoint_in_one_line(tmp_path, capsys):
    from iltd3_nav.export import main as export_main

    pickled_garbage = tmp_path / "garbage.pt"
    pickled_garbage.write_bytes(b"garbage\x80\x04\x95")  # unpickles partway, then fails
    assert export_main([str(pickled_garbage), "-o", str(tmp_path / "out.pt")]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"iltd3 export: {pickled_garbage}: not a readable checkpoint (UnpicklingError") \
        and err.count("\n") == 1, err


def test_export_never_replaces_a_file_without_force(tmp_path, capsys):
    """`-o models/iltd3.pt` copied from an example must not silently replace the shipped policy."""
    from iltd3_nav.export import main as export_main

    source = export_random_policy(tmp_path / "source.pt", seed=1)
    existing = tmp_path / "existing.pt"
    existing.write_bytes(b"keep me")
    assert export_main([str(source), "-o", str(existing)]) == 1
    assert capsys.readouterr().err == f"iltd3 export: {existing} exists (use --force to replace it)\n"
    assert existing.read_bytes() == b"keep me"
    assert export_main([str(source), "-o", str(existing), "--force"]) == 0
    assert NavigationPolicy.load(existing).metadata == NavigationPolicy.load(source).metadata
