"""Export: one self-describing TorchScript file that reproduces the trained networks' decisions exactly."""

import json
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from iltd3_nav import export
from iltd3_nav.agents.checkpoint import save_checkpoint
from iltd3_nav.agents.config import ALGORITHMS
from iltd3_nav.export import FORMAT_VERSION, export_policy, export_random_policy, git_revision
from iltd3_nav.models import Actor, Critic, NetworkConfig
from iltd3_nav.perception import ObservationSpec
from iltd3_nav.recovery import RecoveryConfig
from iltd3_nav.runtime import NavigationPolicy
from iltd3_nav.sim.robot import ActionLimits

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


# ---------------------------------------------------------------- exporting a training checkpoint
CHECKPOINT_ENV = {"observation": ObservationSpec(max_range=4.0, goal_distance_scale=8.0).to_dict(),
                  "action_limits": ActionLimits(v_min=-0.1, v_max=0.3, w_max=0.8).to_dict(),
                  "control_period": 0.2, "train_worlds": ["train-4", "train-2"], "randomized": False, "recovery": None}
"""Settings unlike the defaults, so an exporter that writes a default instead of the checkpoint's is found out."""
QUIET_RULE = RecoveryConfig(stand_speed=0.0, stuck_time=30.0, recovery_time=0.7, side_range=2.0)
"""A rule that never fires within a short test (nothing is slower than 0 m/s), so decisions stay the networks'."""


def write_il_td3_checkpoint(path: Path, recovery: RecoveryConfig | None = None) -> dict:
    """What `iltd3 train --algo il-td3` saves, at toy sizes: the online networks (each of its own random weights)
    under ``networks``, the target actor only inside ``trainer``. Returns the networks by name."""
    torch.manual_seed(5)
    nets = {"il_actor": Actor(SMALL_FF), "actor": Actor(SMALL), "critic1": Critic(SMALL), "critic2": Critic(SMALL),
            "actor_target": Actor(SMALL)}
    configs = {"il_actor": SMALL_FF, "actor": SMALL, "critic1": SMALL, "critic2": SMALL}
    save_checkpoint(path, {
        "algorithm": "il-td3", "agent_config": {"bc_mode_width": 0.5}, "run": {"episodes": 7, "teacher": "dwa"},
        "networks": {name: {"config": configs[name].to_dict(), "state_dict": nets[name].state_dict()}
                     for name in configs},
        "env": {**CHECKPOINT_ENV, "recovery": None if recovery is None else recovery.to_dict()},
        "progress": {"episodes": 7, "env_steps": 700}, "seed": 11,
        "trainer": {"learner": {"actor": nets["actor"].state_dict(),
                                "actor_target": nets["actor_target"].state_dict()}},
    })
    return nets


def reference_q(actors: list[Actor], critic: Critic, observations: np.ndarray, history: int) -> np.ndarray:
    """The critic's score of each actor's proposal at each step, over training's windows (``reference_decisions``)."""
    obs = torch.as_tensor(observations, dtype=torch.float32)
    scores = []
    with torch.no_grad():
        for t in range(len(obs)):
            first = t - history + 1
            seq = obs[torch.arange(first, t + 1).clamp(min=0)].unsqueeze(0).expand(len(actors), -1, -1)
            valid = (torch.arange(first, t + 1) >= 0).unsqueeze(0).expand(len(actors), -1)
            proposals = torch.cat([actor(seq[:1], valid[:1]) for actor in actors])
            scores.append(critic(seq, valid, proposals).reshape(-1))
    return torch.stack(scores).numpy()


@pytest.mark.parametrize("recovery", [None, QUIET_RULE], ids=["no rule", "with its rule"])
def test_export_of_a_checkpoint_carries_its_settings_and_training_record(tmp_path, monkeypatch, capsys, recovery):
    monkeypatch.setattr(export, "git_revision", lambda: "0123abc-dirty")
    ckpt = tmp_path / "run" / "checkpoint.pt"
    write_il_td3_checkpoint(ckpt, recovery)
    assert export.main([str(ckpt.parent), "-o", str(tmp_path / "m.pt")]) == 0, capsys.readouterr().err
    policy = NavigationPolicy.load(tmp_path / "m.pt")
    meta = policy.metadata
    assert meta["algorithm"] == "il-td3" and meta["history"] == SMALL.history
    assert meta["proposers"] == ["il_actor", "actor"] and meta["selection"] == "highest Q1"
    assert meta["proposer_networks"] == [SMALL_FF.to_dict(), SMALL.to_dict()]
    assert meta["observation"] == CHECKPOINT_ENV["observation"]
    assert meta["action_limits"] == CHECKPOINT_ENV["action_limits"] and policy.limits == ActionLimits(-0.1, 0.3, 0.8)
    assert meta["control_period"] == 0.2 and meta["train_worlds"] == ["train-4", "train-2"]
    assert meta["git_revision"] == "0123abc-dirty"
    assert meta["training"] == {"episodes": 7, "env_steps": 700} and meta["seed"] == 11
    assert meta["run_config"] == {"episodes": 7, "teacher": "dwa"} and meta["agent_config"] == {"bc_mode_width": 0.5}
    if recovery is None:
        assert meta["format_version"] == 2 and meta["recovery"] is None and policy.recovery is None
    else:  # a format-2 runtime would drop the rule silently: the file says it needs format 3
        assert meta["format_version"] == FORMAT_VERSION == 3 and meta["recovery"] == recovery.to_dict()
        assert policy.recovery is not None


def test_export_of_a_checkpoint_decides_with_its_online_actors_in_order_and_critic_one(tmp_path):
    """IL first, TD3-LSTM second (the order ``last_q`` and ``--proposal`` name), the online actor rather than its
    target, and the critic Q1 rather than Q2."""
    nets = write_il_td3_checkpoint(tmp_path / "checkpoint.pt")
    assert export.main([str(tmp_path / "checkpoint.pt"), "-o", str(tmp_path / "m.pt")]) == 0
    policy = NavigationPolicy.load(tmp_path / "m.pt")
    obs, history = observations(30, seed=2), SMALL.history
    actors = [nets["il_actor"], nets["actor"]]
    decided, q = [], []
    for t, o in enumerate(obs):
        decided.append(policy.decide(o, 0.2 * t))  # its control period: one step per call
        q.append(policy.last_q)
    np.testing.assert_allclose(np.stack(q), reference_q(actors, nets["critic1"], obs, history), atol=1e-5)
    np.testing.assert_allclose(np.stack(decided), reference_decisions(actors, nets["critic1"], obs, history),
                               atol=1e-6)
    # the checkpoint's networks differ enough that each of these checks means something
    assert not np.allclose(reference_q(actors, nets["critic2"], obs, history), np.stack(q), atol=1e-3)
    assert not np.allclose(reference_decisions([nets["il_actor"], nets["actor_target"]], nets["critic1"], obs,
                                               history), np.stack(decided), atol=1e-3)


def test_export_says_in_one_line_what_a_checkpoint_lacks(tmp_path, capsys):
    ckpt = tmp_path / "checkpoint.pt"
    write_il_td3_checkpoint(ckpt)
    data = torch.load(ckpt, weights_only=False)
    del data["networks"]["critic1"]
    torch.save(data, ckpt)
    assert export.main([str(ckpt), "-o", str(tmp_path / "m.pt")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("iltd3 export: ") and "critic1" in err and err.count("\n") == 1, err
    assert not (tmp_path / "m.pt").exists()


def test_export_policy_records_the_settings_it_is_given(tmp_path, monkeypatch):
    monkeypatch.setattr(export, "git_revision", lambda: "feedbeef")
    actors, critic = il_td3_networks()
    spec, limits = ObservationSpec(max_range=3.0), ActionLimits(v_max=0.25, w_max=0.6)
    meta = NavigationPolicy.load(export_policy(
        tmp_path / "p.pt", algorithm="il-td3", actors=actors, critic=critic, network=SMALL, observation=spec,
        action_limits=limits, control_period=0.05, train_worlds=["train-3"], recovery=QUIET_RULE,
        extra={"note": "x"})).metadata
    assert meta["observation"] == spec.to_dict() and meta["action_limits"] == limits.to_dict()
    assert meta["control_period"] == 0.05 and meta["train_worlds"] == ["train-3"] and meta["history"] == 3
    assert meta["recovery"] == QUIET_RULE.to_dict() and meta["format_version"] == FORMAT_VERSION
    assert meta["git_revision"] == "feedbeef" and meta["note"] == "x"


@pytest.mark.parametrize("problem", ["history", "inputs", "algorithm"])
def test_export_refuses_networks_that_do_not_fit_together(tmp_path, problem):
    actors, critic = il_td3_networks()
    kwargs = {"algorithm": "il-td3", "actors": actors, "critic": critic, "network": SMALL}
    if problem == "history":  # a TD3-LSTM actor trained on 3 states, a policy told to keep 5
        kwargs["network"], message = NetworkConfig(hidden=(32, 32), lstm_hidden=16, history=5), "histories"
    elif problem == "inputs":
        kwargs["observation"], message = ObservationSpec(sectors=24), "networks take 38 inputs"
    else:
        kwargs["algorithm"], message = "sac", "sac"
    with pytest.raises(ValueError, match=message):
        export_policy(tmp_path / "p.pt", **kwargs)
    assert not (tmp_path / "p.pt").exists()
