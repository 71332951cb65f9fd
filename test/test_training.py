"""`iltd3 train` end to end on the real simulator at toy sizes: logs, world switching, checkpoints, resume, export."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from iltd3_nav import training
from iltd3_nav.agents.checkpoint import load_checkpoint
from iltd3_nav.export import main as export_main
from iltd3_nav.runtime import NavigationPolicy
from iltd3_nav.training import RunConfig, build_parser, make_teacher
from iltd3_nav.training import main as train_main

pytest.importorskip("iltd3_nav.sim.expert")

TOY_WITHOUT_DEMOS = ["--num-envs", "2", "--beams", "72", "--no-randomize", "--bc-epochs", "2",
                     "--learning-starts", "40", "--batch-size", "16", "--hidden", "16", "16", "--lstm-hidden", "8",
                     "--history", "3", "--switch-every", "2", "--no-progress", "--no-tensorboard", "--seed", "1"]
TOY = [*TOY_WITHOUT_DEMOS, "--demo-steps", "30", "--dagger-rounds", "1"]


def rows(run):
    with (run / "episodes.csv").open() as f:
        return list(csv.DictReader(f))


def test_il_td3_trains_switches_worlds_resumes_and_exports(tmp_path, capsys):
    run = tmp_path / "run"
    assert train_main(["--algo", "il-td3", "--episodes", "3", "--out", str(run), *TOY]) == 0
    first = rows(run)
    assert len(first) >= 3
    assert [r["world"] for r in first[:2]] == ["train-1", "train-1"] and first[2]["world"] == "train-2"
    assert all(r["outcome"] in ("reached", "collision", "timeout") for r in first)
    assert all(np.isfinite(float(r["reward"])) and 0.0 <= float(r["il_fraction"]) <= 1.0 for r in first)
    demos = json.loads((run / "demonstrations.json").read_text())
    assert demos["pairs"] == 2 * 3 * 10 * 2  # (expert + 1 DAgger round) x 3 worlds x 10 steps x 2 envs
    assert [r["driver"] for r in demos["rounds"]] == ["teacher", "clone"]
    bc = list(csv.DictReader((run / "bc.csv").open()))
    assert [r["round"] for r in bc] == ["0", "0", "1", "1", "warm-start", "warm-start"]  # 2 BC epochs each
    assert train_main(["--algo", "il-td3", "--episodes", "3", "--out", str(run), *TOY]) == 2, "no silent overwrite"

    assert train_main(["--resume", "--episodes", "5", "--out", str(run), "--no-progress", "--no-tensorboard"]) == 0
    resumed = rows(run)
    assert len(resumed) >= 5 and resumed[4]["world"] == "train-3"
    assert int(resumed[-1]["env_steps"]) > int(first[-1]["env_steps"])
    assert train_main(["--resume", "--out", str(run), "--no-progress", "--no-tensorboard"]) == 0
    assert rows(run) == resumed, "without --episodes a resumed run keeps its own target (5), not the default 1000"
    assert "nothing to train: pass a larger --episodes" in capsys.readouterr().err

    model = tmp_path / "m.pt"
    assert export_main([str(run), "-o", str(model)]) == 0
    policy = NavigationPolicy.load(model)
    assert policy.metadata["algorithm"] == "il-td3" and policy.metadata["history"] == 3
    assert policy.metadata["train_worlds"] == ["train-1", "train-2", "train-3"]
    # what it was trained with, so a file on a robot says which recipe made it
    assert policy.metadata["run_config"]["teacher"] == "planner" and policy.metadata["run_config"]["episodes"] == 5
    assert policy.metadata["agent_config"]["bc_mode_width"] == 0.0
    policy.decide(np.zeros(38, np.float32), 0.0)
    assert policy.last_q.shape == (2,)


def test_a_resume_restores_the_torch_rng_and_does_not_replay_its_block(tmp_path, monkeypatch):
    """The checkpoint's torch RNG (target smoothing and exploration draws) is the one the resumed run continues
    with, a block resumed part-way draws other episodes than the ones it opened with, and episodes logged after the
    checkpoint by a run then stopped are not logged twice."""
    import torch

    seeds, make_env = [], training.make_env

    def recording_make_env(world, run, seed):
        seeds.append(seed)
        return make_env(world, run, seed)

    monkeypatch.setattr(training, "make_env", recording_make_env)
    run = tmp_path / "run"
    toy = [*TOY, "--switch-every", "10"]  # the last one wins: all six episodes in block 0
    assert train_main(["--algo", "ddpg", "--episodes", "3", "--out", str(run), *toy]) == 0
    saved = load_checkpoint(run / training.CHECKPOINT_NAME)
    orphan = int(rows(run)[-1]["episode"]) + 1
    with (run / "episodes.csv").open("a") as log:  # logged after the checkpoint by a run then killed
        log.write(f"{orphan},train-1,0.0,timeout,0,0,1,1,0.1,0.0,999,0,1.0\n")
    trainer = training.Trainer.resume(run, episodes=6, progress=False, tensorboard=False)
    assert torch.equal(torch.get_rng_state(), saved["trainer"]["torch_rng"])
    done = trainer.counters["episodes"]
    assert [int(r["episode"]) for r in rows(run)] == list(range(1, done + 1))  # the orphan row is gone
    trainer.train()
    assert seeds[0] == 1000 and seeds[-1] == [1000, done] and 0 < done < 10
    episodes = [int(r["episode"]) for r in rows(run)]
    assert episodes == list(range(1, len(episodes) + 1)) and len(episodes) >= 6  # each episode logged once


def test_worlds_sets_the_training_worlds_in_order(tmp_path):
    run = tmp_path / "run"
    assert train_main(["--algo", "il-td3", "--episodes", "3", "--worlds", "train-4", "train-2", "--out", str(run),
                       *TOY]) == 0
    assert [r["world"] for r in rows(run)[:3]] == ["train-4", "train-4", "train-2"]
    demos = json.loads((run / "demonstrations.json").read_text())
    assert demos["pairs"] == 2 * 2 * 15 * 2  # (expert + 1 DAgger round) x 2 worlds x 30 / 2 steps x 2 envs
    assert export_main([str(run), "-o", str(tmp_path / "m.pt")]) == 0
    assert NavigationPolicy.load(tmp_path / "m.pt").metadata["train_worlds"] == ["train-4", "train-2"]


@pytest.mark.parametrize("algorithm", ["il", "ddpg"])
def test_other_algorithms_train_and_export(tmp_path, algorithm):
    run = tmp_path / algorithm
    assert train_main(["--algo", algorithm, "--episodes", "2", "--out", str(run), *TOY]) == 0
    model = tmp_path / f"{algorithm}.pt"
    assert export_main([str(run), "-o", str(model)]) == 0
    assert NavigationPolicy.load(model).metadata["algorithm"] == algorithm


def test_the_teacher_flag_picks_who_labels_the_demonstrations(tmp_path, monkeypatch):
    assert make_teacher("planner").name == "teacher" and make_teacher("dwa").name == "dwa-teacher"
    blind = make_teacher("dwa-blind", own_recovery=False)
    assert blind.name == "dwa-teacher-blind-bare" and not blind.sees_discs and not blind.dwa_kwargs["recovery"]
    with pytest.raises(ValueError, match="unknown teacher 'human'"):
        make_teacher("human")
    labellers = []

    def recording_teacher(name, own_recovery=True):
        labellers.append(make_teacher(name, own_recovery))
        return labellers[-1]

    monkeypatch.setattr(training, "make_teacher", recording_teacher)
    run = tmp_path / "run"
    assert train_main(["--algo", "il", "--teacher", "dwa", "--out", str(run), *TOY]) == 0
    assert len(labellers) == 2 * 3 and {t.name for t in labellers} == {"dwa-teacher"}  # 2 rounds x 3 worlds
    assert load_checkpoint(run / "checkpoint.pt")["run"]["teacher"] == "dwa"
    assert RunConfig.from_dict({"seed": 3}).teacher == "planner"  # runs from before the flag resume as they were


def test_recovery_labels_without_the_teachers_own_and_exports_the_rule(tmp_path, monkeypatch):
    import yaml

    from iltd3_nav.recovery import RecoveryConfig

    built, fitted = [], []

    def recording_teacher(name, own_recovery=True):
        built.append(own_recovery)
        return make_teacher(name, own_recovery)

    def recording_bc(states, actions, *args, **kwargs):
        fitted.append(len(states))
        return train_bc(states, actions, *args, **kwargs)

    train_bc = training.train_bc
    monkeypatch.setattr(training, "make_teacher", recording_teacher)
    monkeypatch.setattr(training, "train_bc", recording_bc)
    # a wall between start and goal: the teacher, without its own recovery, stands there; the rule turns
    dead_end = tmp_path / "dead-end.yaml"
    dead_end.write_text(yaml.safe_dump({"name": "dead-end", "bounds": [0, 0, 8, 8], "time_limit": 20.0,
                                        "walls": [[3, 1, 3, 7]], "runs": [{"start": [2.4, 4, 0], "goal": [5, 4]}]}))
    run = tmp_path / "run"
    assert train_main(["--algo", "il-td3", "--recovery", "--teacher", "dwa", "--episodes", "2", "--out", str(run),
                       "--worlds", str(dead_end), *TOY]) == 0
    assert built == [False] * 2, "every labeller runs without a recovery of its own"
    rounds = json.loads((run / "demonstrations.json").read_text())["rounds"]
    assert [r["pairs"] + r["recovery_pairs"] for r in rounds] == [60, 120] and rounds[0]["recovery_pairs"] > 0
    assert fitted == [rounds[0]["pairs"], rounds[1]["pairs"], rounds[1]["pairs"]], "IL rounds, then the warm start"
    assert export_main([str(run), "-o", str(tmp_path / "m.pt")]) == 0
    metadata = NavigationPolicy.load(tmp_path / "m.pt").metadata
    assert metadata["recovery"] == RecoveryConfig().to_dict() and metadata["run_config"]["recovery"] is True
    assert RunConfig.from_dict({"seed": 3}).recovery is False
    with pytest.raises(SystemExit):
        train_main(["--algo", "il", "--recovery", "--bags", "x.npz", "--out", str(tmp_path / "bags")])


@pytest.mark.parametrize("flag", [["--dagger-rounds", "2"], ["--demo-steps", "100"], ["--teacher", "dwa"],
                                  ["--execute-noise", "0.1"]])
def test_simulator_demonstration_flags_are_refused_with_bags(tmp_path, capsys, flag):
    """They would be recorded in config.json and silently do nothing."""
    with pytest.raises(SystemExit):
        train_main(["--algo", "il", "--bags", "x.npz", *flag, "--out", str(tmp_path / "run")])
    assert f"{flag[0]}: the simulator's demonstrations, which --bags replaces" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


BAG_TOY = ["--bc-epochs", "3", "--hidden", "16", "16", "--no-progress", "--no-tensorboard"]
SHIPPED_BAG = Path(__file__).resolve().parents[1] / "bags" / "train-1-expert"


def il_from_bags(tmp_path: Path, bag: Path, *extra: str) -> tuple[dict, NavigationPolicy]:
    run = tmp_path / "run"
    assert train_main(["--algo", "il", "--bags", str(bag), "--out", str(run), *BAG_TOY, *extra]) == 0
    assert export_main([str(run), "-o", str(tmp_path / "il.pt")]) == 0
    return json.loads((run / "demonstrations.json").read_text()), NavigationPolicy.load(tmp_path / "il.pt")


def test_il_trains_from_the_shipped_demonstration_bag(tmp_path, capsys):
    demos, policy = il_from_bags(tmp_path, SHIPPED_BAG)
    assert f"(IL: {demos['pairs']} pairs cloned, " in capsys.readouterr().out
    checkpoint = tmp_path / "run" / "checkpoint.pt"
    written = checkpoint.stat().st_mtime_ns
    assert train_main(["--resume", "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    assert "is a finished IL run" in capsys.readouterr().err and checkpoint.stat().st_mtime_ns == written
    assert [r["driver"] for r in demos["rounds"]] == ["bags"], "no expert rounds when cloning bags"
    assert demos["pairs"] > 500 and demos["rounds"][0]["episodes"] == 6
    assert policy.metadata["algorithm"] == "il"
    v, w = policy.act(np.full(360, 3.0), -np.pi, 2 * np.pi / 360, 0.12, 10.0, pose=(0, 0, 0), goal=(2, 0), stamp=0)
    assert np.isfinite([v, w]).all()


def test_an_lstm_il_actor_clones_windows_of_bags_and_of_dagger_rounds(tmp_path):
    _, policy = il_from_bags(tmp_path / "bags", SHIPPED_BAG, "--il-lstm", "--history", "3", "--lstm-hidden", "8")
    assert (policy.metadata["history"], policy.metadata["network"]["lstm_hidden"]) == (3, 8)
    run = tmp_path / "sim"
    assert train_main(["--algo", "il-td3", "--il-lstm", "--episodes", "2", "--out", str(run), *TOY]) == 0
    assert [r["driver"] for r in json.loads((run / "demonstrations.json").read_text())["rounds"]] == [
        "teacher", "clone"]
    assert export_main([str(run), "-o", str(tmp_path / "m.pt")]) == 0
    il_actor = load_checkpoint(run / "checkpoint.pt")["networks"]["il_actor"]["config"]
    assert (il_actor["history"], il_actor["lstm_hidden"]) == (3, 8), "the IL actor reads the TD3 actor's window"
    assert train_main(["--resume", "--episodes", "3", "--out", str(run), "--no-progress", "--no-tensorboard"]) == 0
    assert len(rows(run)) >= 3, "a run with an LSTM IL actor resumes"
    metadata = NavigationPolicy.load(tmp_path / "m.pt").metadata
    assert metadata["proposers"] == ["il_actor", "actor"]
    assert [n["lstm_hidden"] for n in metadata["proposer_networks"]] == [8, 8], "the file says both are recurrent"


def test_bag_windows_stop_at_each_episode_start(tmp_path):
    from iltd3_nav.dataset import FORMAT_VERSION, Dataset
    from iltd3_nav.training import bag_demonstrations, env_metadata

    starts = np.array([1, 0, 0, 1, 0, 1, 0, 0, 0], bool)  # episodes of 3, 2 and 4 rows
    rows = len(starts)
    obs = np.repeat(np.arange(rows, dtype=np.float32)[:, None], 38, axis=1)
    meta = {"format_version": FORMAT_VERSION, **{k: env_metadata(RunConfig())[k]
                                                 for k in ("observation", "action_limits")}}
    dataset = Dataset(obs=obs, actions=np.zeros((rows, 2), np.float32), episode_starts=starts,
                      episode_ids=np.cumsum(starts) - 1, times=np.arange(rows) * 0.1, poses=np.zeros((rows, 3)),
                      goals=np.zeros((rows, 2)), commands=np.zeros((rows, 2)), metadata=meta)
    seq, valid, actions, summary = bag_demonstrations((str(dataset.save(tmp_path / "d.npz")),), 3, False)
    assert valid.sum(axis=1).tolist() == [1, 2, 3, 1, 2, 1, 2, 3, 3] and summary["episodes"] == 3
    assert actions.shape == (rows, 2)
    assert seq[8, :, 0].tolist() == [6, 7, 8] and seq[4, valid[4], 0].tolist() == [3, 4]


def test_il_td3_clones_bags_then_trains_td3_in_the_simulator(tmp_path):
    run = tmp_path / "run"
    assert train_main(["--algo", "il-td3", "--bags", str(SHIPPED_BAG), "--episodes", "2", "--out", str(run),
                       *TOY_WITHOUT_DEMOS]) == 0
    demos = json.loads((run / "demonstrations.json").read_text())
    assert [r["driver"] for r in demos["rounds"]] == ["bags"], "bags replace the expert and its DAgger rounds"
    assert len(rows(run)) >= 2  # the TD3 phase ran episodes in the simulator after cloning the bag
    assert export_main([str(run), "-o", str(tmp_path / "m.pt")]) == 0
    assert NavigationPolicy.load(tmp_path / "m.pt").metadata["algorithm"] == "il-td3"


def test_bags_normalised_with_other_limits_are_refused(tmp_path, capsys):
    from iltd3_nav.dataset import main as dataset_main

    assert dataset_main([str(SHIPPED_BAG), "-o", str(tmp_path / "slow.npz"), "--v-max", "0.22"]) == 0
    assert train_main(["--algo", "il", "--bags", str(tmp_path / "slow.npz"), "--out", str(tmp_path / "run"),
                       *BAG_TOY]) == 1
    assert "action_limits" in capsys.readouterr().err


def test_bags_sampled_per_scan_are_refused_for_windows_and_warned_about_otherwise(tmp_path, capsys):
    from iltd3_nav.dataset import main as dataset_main

    assert dataset_main([str(SHIPPED_BAG), "-o", str(tmp_path / "per_scan.npz")]) == 0  # no --period 0.1
    bags = ["--bags", str(tmp_path / "per_scan.npz")]
    assert train_main(["--algo", "il", *bags, "--il-lstm", "--history", "3", "--out", str(tmp_path / "lstm"),
                       *BAG_TOY]) == 1
    assert "pairs must be sampled at the control period 0.1 s" in capsys.readouterr().err
    assert train_main(["--algo", "il", *bags, "--out", str(tmp_path / "ff"), *BAG_TOY]) == 0
    assert "warning:" in capsys.readouterr().err


def test_il_trains_from_a_real_teleop_drive(tmp_path, shared_data):
    """The Neato keyboard-teleop bag (rosbag2 sqlite3, hindsight goal) trains IL and exports a loadable policy."""
    demos, policy = il_from_bags(tmp_path, shared_data / "real-bags/neato-lds-teleop/test-bag")
    assert policy.metadata["train_worlds"] is not None
    assert demos["pairs"] > 100 and demos["rounds"][0]["episodes"] >= 1
    losses = [float(line.split(",")[2]) for line in (tmp_path / "run/bc.csv").read_text().splitlines()[1:]]
    assert losses[-1] < losses[0]


def test_user_mistakes_get_messages_not_tracebacks(tmp_path, capsys):
    assert train_main(["--resume", "--out", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert export_main([str(tmp_path / "nothing"), "-o", str(tmp_path / "m.pt")]) == 1
    assert "no such checkpoint" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--algo", "ppo", "--out", "x"])
    assert train_main(["--worlds", "train-1", "train-9", "--out", str(tmp_path / "typo"), *TOY]) == 2
    assert "unknown world 'train-9'" in capsys.readouterr().err and not (tmp_path / "typo").exists()
    assert train_main(["--algo", "td3", "--il-lstm", "--out", str(tmp_path / "td3"), *TOY]) == 2
    assert "td3 has none" in capsys.readouterr().err
    for no_warm_start in (["--no-warm-start"], ["--bags", "x.npz"], ["--algo", "td3"]):
        with pytest.raises(SystemExit):
            train_main(["--critic-warmup", "100", *no_warm_start, "--out", str(tmp_path / "warmup")])
        assert "has no warm start" in capsys.readouterr().err
    assert train_main(["--critic-warmup", "100", "--worlds", "train-9", "--out", str(tmp_path / "warm")]) == 2
    assert "unknown world" in capsys.readouterr().err, "il-td3 from the simulator takes --critic-warmup"
    with pytest.raises(SystemExit):
        train_main(["--resume", "--lr", "1e-3", "--num-envs", "4", "--out", str(tmp_path / "nothing")])
    assert "drop --lr, --num-envs" in capsys.readouterr().err


@pytest.mark.slow
def test_reproduce_writes_the_table_figure_and_trajectories_at_a_toy_budget(tmp_path, capsys):
    from iltd3_nav.agents.checkpoint import load_checkpoint
    from iltd3_nav.reproduce import main as reproduce_main

    out = tmp_path / "results"
    argv = ["--algos", "il", "td3", "--seeds", "0", "1", "--episodes", "2", "--demo-steps", "15",
            "--dagger-rounds", "0", "--num-envs", "2", "--eval-episodes", "2", "--beams", "72",
            "--baselines", "dwa", "--runs", str(tmp_path / "runs"), "--out", str(out), "--no-progress",
            "--bc-mode-width", "0.3", "--safety", "--recovery", "--teacher", "dwa"]
    assert reproduce_main(argv) == 0
    table = json.loads((out / "table2.json").read_text())
    assert table["settings"]["safety"] is True and table["rows"][0]["safety_summary"]["success_rate"]["n"] == 2
    assert all(s["safety"]["episodes"] == 2 for row in table["rows"][:2] for s in row["per_seed"])
    assert "safety_summary" not in table["rows"][2], "the baselines have no navigator in front of them"
    assert [r["method"] for r in table["rows"]] == ["il", "td3", "dwa"]
    td3 = table["rows"][1]
    assert [s["seed"] for s in td3["per_seed"]] == [0, 1] and td3["summary"]["success_rate"]["n"] == 2
    assert all(s["episodes"] == 2 and s["trained_episodes"] >= 2 for s in td3["per_seed"])
    assert "trained_episodes" not in table["rows"][0]["per_seed"][0], "IL trains no RL episodes"
    assert table["settings"]["seeds"] == [0, 1] and table["settings"]["wall_clock_s"] > 0
    assert table["settings"]["bc_mode_width"] == 0.3 and table["settings"]["teacher"] == "dwa"
    assert table["settings"]["recovery"] is True
    checkpoint = load_checkpoint(tmp_path / "runs" / "il-s0" / "checkpoint.pt")
    assert checkpoint["agent_config"]["bc_mode_width"] == 0.3 and checkpoint["agent_config"]["algorithm"] == "il"
    assert checkpoint["run"]["teacher"] == "dwa" and checkpoint["run"]["recovery"] is True
    md = (out / "table2.md").read_text()
    assert "| TD3 | 2 |" in md and "DWA" in md and "iltd3 reproduce --algos il td3" in md
    assert "Success behind the safety layer (%) |" in md and md.splitlines()[4].endswith("| - |"), "DWA's row"
    for name in ("reward_curves.png", "trajectories_il.png", "trajectories_td3.png", "trajectories_dwa.png"):
        assert (out / name).stat().st_size > 1000
    # A second call reuses the finished runs instead of training again.
    before = (tmp_path / "runs" / "td3-s0" / "episodes.csv").read_text()
    assert reproduce_main(argv) == 0
    assert (tmp_path / "runs" / "td3-s0" / "episodes.csv").read_text() == before
    # ... but refuses runs trained with other settings rather than report them as these.
    assert reproduce_main([*argv[:-2], "--teacher", "planner"]) == 1
    err = capsys.readouterr().err
    assert "il-s0/checkpoint.pt was trained with other settings: teacher 'dwa' (asked: 'planner')" in err
    assert "bc_mode_width" not in err
    td3_only = [*argv[:-2], "--teacher", "planner"]
    td3_only[1:3] = ["td3"]
    assert reproduce_main(td3_only) == 0, "td3 runs never used the teacher: reused"
    assert (tmp_path / "runs" / "td3-s0" / "episodes.csv").read_text() == before
    fewer = [*td3_only]
    fewer[fewer.index("--episodes") + 1] = "1"
    assert reproduce_main(fewer) == 1
    assert "episodes trained (asked: 1)" in capsys.readouterr().err


def test_missing_tensorboard_is_one_clear_line_before_any_work(tmp_path, monkeypatch, capsys):
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "tensorboard" else
                        find_spec(name, *a))
    with pytest.raises(SystemExit) as stop:
        train_main(["--algo", "il", "--out", str(tmp_path / "run")])
    assert stop.value.code == 2
    assert "pip install tensorboard); or pass --no-tensorboard" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("flags", [["--episodes", "0"], ["--episodes", "-1"], ["--demo-steps", "0"],
                                   ["--dagger-rounds", "-1"], ["--bc-epochs", "0"]])
def test_budgets_that_train_nothing_are_refused_before_any_work(tmp_path, capsys, flags):
    with pytest.raises(SystemExit) as stop:
        train_main(["--algo", "il-td3", "--out", str(tmp_path / "run"), *flags])
    assert stop.value.code == 2
    assert f"{flags[0]} must be >= " in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_finished_run_that_ended_a_few_episodes_past_its_target_is_reused():
    """Its last vector step may end several episodes at once: 9 trained for a target of 8 is the run asked for
    by the same command, while a run trained past what is asked (a target of 8, asked 5) is refused."""
    from iltd3_nav.agents.config import AgentConfig
    from iltd3_nav.reproduce import check_reusable

    run, agent = RunConfig(algorithm="td3", episodes=8), AgentConfig(algorithm="td3")
    stored = {"run": run.to_dict(), "agent_config": agent.to_dict(), "progress": {"episodes": 9}}
    check_reusable(Path("c.pt"), stored, run, agent)
    fewer = RunConfig(algorithm="td3", episodes=5)
    with pytest.raises(ValueError, match=r"9 episodes trained \(asked: 5\)"):
        check_reusable(Path("c.pt"), stored, fewer, agent)
    capped = {**stored, "run": {**run.to_dict(), "episodes": 20}, "progress": {"episodes": 6}}
    check_reusable(Path("c.pt"), capped, RunConfig(algorithm="td3", episodes=8), agent)  # resumed to 8


# ---------------------------------------------------------------------------------------------------------------
# The actor-critic loop on a scripted env (no simulator): exact logs, schedule, checkpoints, caps, resume. Fast.

class ScriptedEnv:
    """Env k of 3 ends each episode after 3 + k steps with outcome ("reached", "collision", "timeout")[k] and
    reward k + 1 a step: in a fresh env the three end at vector steps 3, 4, 5, one episode each, in that order."""

    OUTCOMES = ("reached", "collision", "timeout")

    def __init__(self, world, num_envs):
        assert num_envs == 3
        self.world, self.num_envs, self.dt = world, num_envs, 0.1
        self.steps = np.zeros(num_envs, np.int64)
        self.ret = np.zeros(num_envs)

    @property
    def elapsed(self):
        return self.steps * self.dt

    def reset(self, seed=None):
        self.steps[:], self.ret[:] = 0, 0.0
        return np.zeros((3, 38), np.float32), {}

    def step(self, action):
        assert action.shape == (3, 2) and np.all(np.abs(action) <= 1.0)
        self.steps += 1
        reward = np.arange(1.0, 4.0)
        self.ret += reward
        done = self.steps >= 3 + np.arange(3)
        info = {"outcome": np.where(done, np.array(self.OUTCOMES), ""),
                "episode": {"r": self.ret.copy(), "l": self.steps.copy()}}
        self.steps[done], self.ret[done] = 0, 0.0
        return (np.zeros((3, 38), np.float32), reward.astype(np.float32), done & (np.arange(3) < 2),
                done & (np.arange(3) == 2), info)


@pytest.fixture
def scripted(monkeypatch):
    """Trainer pieces on the scripted env: returns (make a Trainer, the seeds envs were made with, the episode
    counts each checkpoint was written at)."""
    from iltd3_nav.agents.config import AgentConfig

    seeds, checkpoints = [], []
    save = training.Trainer.checkpoint

    def recording_checkpoint(self):
        checkpoints.append(self.counters["episodes"])
        return save(self)

    def scripted_env(world, run, seed):
        seeds.append(seed)
        return ScriptedEnv(world, run.num_envs)

    monkeypatch.setattr(training, "make_env", scripted_env)
    monkeypatch.setattr(training.Trainer, "checkpoint", recording_checkpoint)

    def make(out, agent=None, **run):
        config = RunConfig(**{"algorithm": "td3", "episodes": 9, "seed": 2, "num_envs": 3, "worlds": ("a", "b"),
                              "switch_every": 3, "checkpoint_every": 100, **run})
        agent = AgentConfig(**{"algorithm": config.algorithm, "hidden": (8,), "lstm_hidden": 4, "history": 2,
                               "learning_starts": 10**6, "buffer_size": 500, "batch_size": 8, **(agent or {})})
        out.mkdir(parents=True, exist_ok=True)
        return training.Trainer(config, agent, out, progress=False, tensorboard=False)

    return make, seeds, checkpoints


def test_the_episode_log_has_each_episodes_own_world_outcome_columns_length_and_steps(tmp_path, scripted):
    make, seeds, _ = scripted
    make(tmp_path).train()
    expected = []
    for n in range(1, 10):
        block, k = divmod(n - 1, 3)  # a fresh env per block: its three envs end one episode each, in order
        outcome = ScriptedEnv.OUTCOMES[k]
        expected.append({"episode": str(n), "world": "ab"[block % 2], "outcome": outcome,
                         "success": str(int(outcome == "reached")), "collision": str(int(outcome == "collision")),
                         "timeout": str(int(outcome == "timeout")), "length": str(3 + k),
                         "time_s": str(round((3 + k) * 0.1, 2)), "reward": str(float((3 + k) * (k + 1))),
                         "env_steps": str(15 * block + 3 * (3 + k))})
    assert [{key: r[key] for key in expected[0]} for r in rows(tmp_path)] == expected
    assert seeds == [2000, 2001, 2002], "each world block has its own seed (run seed * 1000 + block)"


def test_checkpoints_are_written_every_checkpoint_every_episodes_and_at_the_end(tmp_path, scripted):
    make, _, checkpoints = scripted
    make(tmp_path, checkpoint_every=2).train()
    assert checkpoints == [2, 4, 6, 8, 9]


def test_max_minutes_stops_the_run_with_a_checkpoint_and_a_resume_without_it_goes_on(tmp_path, scripted):
    make, _, checkpoints = scripted
    trainer = make(tmp_path, max_minutes=1e-9)
    trainer.train()
    assert trainer.counters["episodes"] == 0 and checkpoints == [0]
    resumed = training.Trainer.resume(tmp_path, episodes=None, progress=False, tensorboard=False, max_minutes=0.0)
    assert resumed.run.max_minutes == 0.0
    resumed.train()
    assert resumed.counters["episodes"] == 9 and [int(r["episode"]) for r in rows(tmp_path)] == list(range(1, 10))


def test_the_cap_bounds_this_invocations_time_not_the_runs_total(tmp_path, scripted):
    """A resumed run that already trained an hour still gets its --max-minutes of new training."""
    make, _, _ = scripted
    trainer = make(tmp_path, max_minutes=1.0)
    trainer.counters["wall_s"] = 3600.0
    trainer.train()
    assert trainer.counters["episodes"] == 9


def test_a_resume_restores_counters_and_the_numpy_rng(tmp_path, scripted):
    make, seeds, _ = scripted
    trainer = make(tmp_path, episodes=6)
    trainer.train()
    saved = load_checkpoint(tmp_path / training.CHECKPOINT_NAME)
    resumed = training.Trainer.resume(tmp_path, episodes=9, progress=False, tensorboard=False)
    assert resumed.rng.bit_generator.state == trainer.rng.bit_generator.state == saved["trainer"]["rng"]
    assert resumed.counters["episodes"] == 6 and resumed.counters["env_steps"] == 30
    assert resumed.run.episodes == 9 and resumed.run.checkpoint_every == 100
    resumed.train()
    assert [r["world"] for r in rows(tmp_path)] == list("aaabbbaaa") and seeds == [2000, 2001, 2002]


def test_the_rule_judges_the_proposals_before_the_noise_at_the_envs_clock_and_forgets_finished_episodes(
        tmp_path, scripted, monkeypatch):
    from iltd3_nav.agents.td3 import ActorCritic
    from iltd3_nav.recovery import RotateRecovery

    make, _, _ = scripted
    explored, judged, resets = [], [], []
    explore = ActorCritic.explore

    def recording_explore(self, seq, valid, rng):
        explored.append(explore(self, seq, valid, rng))
        return explored[-1]

    class RecordingRule(RotateRecovery):
        def __call__(self, proposals, obs, stamp, executed=None, held=None):
            judged.append((proposals.copy(), np.array(stamp, float), executed.copy()))
            return super().__call__(proposals, obs, stamp, executed, held)

        def reset(self, envs=None):
            resets.append(np.array(envs).copy())
            super().reset(envs)

    monkeypatch.setattr(ActorCritic, "explore", recording_explore)
    monkeypatch.setattr(training, "make_recovery", lambda run: RecordingRule(run.num_envs))
    # learning from the first step, but never a batch to learn from: explore's noisy actions throughout
    make(tmp_path, {"learning_starts": 0, "batch_size": 10**4}, episodes=3, recovery=True).train()
    assert len(judged) == len(explored) == len(resets) == 5
    for k, ((proposals, stamps, executed), (action, _, proposal)) in enumerate(zip(judged, explored, strict=True)):
        assert np.array_equal(proposals, proposal) and np.array_equal(executed, action)
        assert not np.array_equal(proposal, action), "noise was added to what is executed"
        assert np.allclose(stamps, 0.1 * (k % np.array([3, 4, 5]))), "each env's time in its episode"
    assert [r.tolist() for r in resets] == [[False] * 3] * 2 + [[True, False, False], [False, True, False],
                                                                  [False, False, True]]


def test_resume_refuses_every_setting_but_the_budget(tmp_path, capsys):
    """Only --episodes, --max-minutes, --no-progress and --no-tensorboard may go with --resume: any other flag
    would silently start another experiment in the same folder."""
    allowed = {"resume", "out", "episodes", "max_minutes", "progress", "tensorboard", "help"}
    checked = 0
    for action in build_parser()._actions:
        if action.dest in allowed or not action.option_strings:
            continue
        value = [] if action.nargs == 0 else [str(next(iter(action.choices))) if action.choices else "1"]
        with pytest.raises(SystemExit):
            train_main(["--resume", "--out", str(tmp_path / "nothing"), action.option_strings[0], *value])
        assert f"drop --{action.dest.replace('_', '-')}" in capsys.readouterr().err, action.dest
        checked += 1
    assert checked > 30
    assert not (tmp_path / "nothing").exists()


# ---------------------------------------------------------------------------------------------------------------
# iltd3 reproduce without training or simulating: the statistics, the table and what main writes. Fast.

def test_summarize_gives_mean_sample_std_min_max_over_seeds_and_skips_undefined():
    from iltd3_nav.reproduce import METRICS, summarize

    results = [{**dict.fromkeys(METRICS, None), "success_rate": v, "avg_time_s": t}
               for v, t in ((0.2, None), (0.4, 10.0), (0.9, 14.0))]
    s = summarize(results)
    assert s["success_rate"] == pytest.approx({"mean": 0.5, "std": np.sqrt(0.13), "min": 0.2, "max": 0.9, "n": 3})
    assert s["avg_time_s"] == pytest.approx({"mean": 12.0, "std": np.sqrt(8.0), "min": 10.0, "max": 14.0, "n": 2})
    assert s["avg_reward"] is None and s["collisions"] is None
    assert summarize(results[1:2])["avg_time_s"] == {"mean": 10.0, "std": 0.0, "min": 10.0, "max": 10.0, "n": 1}


def test_the_markdown_table_labels_each_row_and_scales_success_to_percent():
    from iltd3_nav.reproduce import markdown_table, summarize

    def result(seed, success, time_s, reward, collisions, timeouts):
        return {"seed": seed, "success_rate": success, "avg_time_s": time_s, "avg_reward": reward,
                "collisions": collisions, "timeouts": timeouts, "trained_episodes": 10}

    td3 = [result(0, 0.5, 20.0, 100.0, 3, 2), result(1, 0.7, 22.0, 140.0, 1, 2)]
    td3[1]["trained_episodes"] = 7  # stopped by --max-minutes
    dwa = [result(0, 0.9, 30.0, 50.0, 0, 1)]
    rows_ = [{"method": "td3", "per_seed": td3, "summary": summarize(td3), "safety_summary": summarize(td3)},
             {"method": "dwa", "per_seed": dwa, "summary": summarize(dwa)}]
    settings = {"eval_episodes": 10, "beams": 72, "command": "iltd3 reproduce x", "wall_clock_s": 120.0,
                "machine": "m", "git_revision": "abc", "episodes": 10, "max_minutes_per_run": 5.0, "safety": True}
    lines = markdown_table(rows_, settings).splitlines()
    assert lines[2] == "| TD3 | 2 | 60.0 ± 14.1 | 21.0 ± 1.4 | 120 ± 28 | 2.0 ± 1.4 | 2.0 ± 0.0 | 60.0 ± 14.1 |"
    assert lines[3] == "| DWA (classical) | 1 | 90.0 | 30.0 | 50 | 0.0 | 1.0 | - |"
    assert "10 test runs each (72 beams)" in lines[5] and "2.0 min on m; git abc" in lines[5]
    assert lines[6] == "Stopped before 10 RL episodes by `--max-minutes 5` (episodes trained): TD3 seed 1 (7)."


def test_reproduce_trains_each_seed_of_each_method_and_writes_one_row_each(tmp_path, monkeypatch, capsys):
    import iltd3_nav.evaluation
    import iltd3_nav.sim.render
    from iltd3_nav import reproduce
    from iltd3_nav.reproduce import LABELS, METRICS, TABLE_BASELINES

    trained, pngs = [], []

    def fake_train_run(algorithm, seed, run_dir, run, agent, progress):
        trained.append((algorithm, seed, run_dir.name, run.episodes, agent.bc_mode_width))
        return Path(f"{algorithm}-{seed}.pt"), 4

    def fake_evaluate(controller, args):  # success = seed / 10 for learned models, 0.5 for baselines
        kind, name = controller
        success = int(Path(name).stem.split("-")[-1]) / 10 if kind == "policy" else 0.5
        return {**dict.fromkeys(METRICS, 1.0), "success_rate": success, "episodes": args.eval_episodes}, []

    monkeypatch.setattr(reproduce, "train_run", fake_train_run)
    monkeypatch.setattr(reproduce, "evaluate_controller", fake_evaluate)
    monkeypatch.setattr(reproduce, "reward_curves", lambda root, algos, seeds, path: pngs.append(path.name))
    monkeypatch.setattr(iltd3_nav.evaluation, "PolicyController", lambda model: ("policy", str(model)))
    monkeypatch.setattr(iltd3_nav.evaluation, "make_controller", lambda name=None, **kw: ("baseline", name))
    monkeypatch.setattr(iltd3_nav.sim.render, "save_png", lambda world, trajectories, path: pngs.append(path.name))
    out = tmp_path / "results"
    assert reproduce.main(["--algos", "il", "td3", "--seeds", "3", "5", "--episodes", "4", "--bc-mode-width", "0.2",
                           "--runs", str(tmp_path / "runs"), "--out", str(out), "--no-progress"]) == 0
    assert trained == [("il", 3, "il-s3", 4, 0.2), ("il", 5, "il-s5", 4, 0.2), ("td3", 3, "td3-s3", 4, 0.2),
                       ("td3", 5, "td3-s5", 4, 0.2)]
    table = json.loads((out / "table2.json").read_text())
    assert [r["method"] for r in table["rows"]] == ["il", "td3", *TABLE_BASELINES]
    assert TABLE_BASELINES == ("dwa", "expert", "teacher", "dwa-teacher")
    for row in table["rows"][:2]:
        assert [s["seed"] for s in row["per_seed"]] == [3, 5] and [s["success_rate"] for s in row["per_seed"]] == [
            0.3, 0.5]
        assert row["summary"]["success_rate"] == pytest.approx(
            {"mean": 0.4, "std": np.sqrt(0.02), "min": 0.3, "max": 0.5, "n": 2})
    assert "trained_episodes" not in table["rows"][0]["per_seed"][0]
    assert table["rows"][1]["per_seed"][0]["trained_episodes"] == 4
    assert all(r["summary"]["success_rate"]["n"] == 1 for r in table["rows"][2:])
    assert {"seeds", "episodes", "eval_episodes", "beams", "command", "wall_clock_s", "git_revision",
            "bc_mode_width"} <= set(table["settings"]) and table["settings"]["seeds"] == [3, 5]
    md = (out / "table2.md").read_text()
    assert all(f"| {LABELS[m]} | " in md for m in ("il", "td3", *TABLE_BASELINES))
    assert "| IL | 2 | 40.0 ± 14.1 |" in md
    assert pngs == ["trajectories_il.png", "trajectories_td3.png",
                    *(f"trajectories_{b}.png" for b in TABLE_BASELINES), "reward_curves.png"]


def test_train_run_trains_the_asked_algorithm_and_seed(tmp_path, monkeypatch):
    from iltd3_nav import reproduce
    from iltd3_nav.agents.config import AgentConfig

    made = []

    class FakeTrainer:
        def __init__(self, run, agent, out, progress, tensorboard):
            made.append((run, agent, out))
            self.run, self.counters = run, {"episodes": 0, "il_done": False}

        def train(self):
            self.counters["episodes"] = self.run.episodes + 1

    monkeypatch.setattr(reproduce, "Trainer", FakeTrainer)
    monkeypatch.setattr(reproduce, "export_checkpoint", lambda run_dir, model: model)
    model, episodes = reproduce.train_run("td3", 7, tmp_path / "td3-s7", RunConfig(episodes=4, seed=0),
                                          AgentConfig(algorithm="il-td3"), False)
    (run, agent, out), = made
    assert (run.algorithm, run.seed, run.episodes, agent.algorithm) == ("td3", 7, 4, "td3")
    assert out == tmp_path / "td3-s7" and model == tmp_path / "td3-s7" / "model.pt" and episodes == 5


def test_a_run_is_reused_only_for_the_same_experiment():
    from iltd3_nav.agents.config import AgentConfig
    from iltd3_nav.reproduce import check_reusable

    def stored(run, agent, episodes=None):
        return {"run": run.to_dict(), "agent_config": agent.to_dict(),
                "progress": {"episodes": run.episodes if episodes is None else episodes}}

    for algorithm in ("il", "td3"):
        run, agent = RunConfig(algorithm=algorithm, episodes=8), AgentConfig(algorithm=algorithm)
        had = stored(run, agent)
        for same in (RunConfig(algorithm=algorithm, episodes=8, max_minutes=3.0, checkpoint_every=5),
                     RunConfig(algorithm=algorithm, episodes=12)):
            check_reusable(Path("c.pt"), had, same, agent)  # a budget, not another experiment
        with pytest.raises(ValueError, match=r"seed 0 \(asked: 1\)"):
            check_reusable(Path("c.pt"), had, RunConfig(algorithm=algorithm, episodes=8, seed=1), agent)
        with pytest.raises(ValueError, match=r"lr 0\.0005 \(asked: 0\.001\)"):
            check_reusable(Path("c.pt"), had, run, AgentConfig(algorithm=algorithm, lr=1e-3))
        other_teacher = RunConfig(algorithm=algorithm, episodes=8, teacher="dwa")
        if algorithm == "il":
            with pytest.raises(ValueError, match=r"teacher 'planner' \(asked: 'dwa'\)"):
                check_reusable(Path("c.pt"), had, other_teacher, agent)
        else:
            check_reusable(Path("c.pt"), had, other_teacher, agent)  # td3 never used a teacher
