"""Evaluation harness and `iltd3 evaluate`: same runs for every controller, honest counts, clean CLI errors."""

import json

import numpy as np
import pytest
import yaml

from iltd3_nav import evaluation
from iltd3_nav.evaluation import EvalResult, PolicyController, SupervisedController, evaluate, make_controller
from iltd3_nav.reproduce import LABELS
from iltd3_nav.sim.world import world_from_dict

ROOM = {"name": "room", "bounds": [0, 0, 6, 6], "time_limit": 25.0,
        "boxes": [[3, 3, 1.0, 1.0, 0]],
        "runs": [{"start": [1, 1, 0], "goal": [5, 5]}, {"start": [5, 1, 3.14], "goal": [1, 5]}]}


class Standstill:
    def reset(self, env):
        self.resets = getattr(self, "resets", 0) + 1

    def act(self, obs, env):
        assert obs.shape == (env.num_envs, 38)
        return np.tile([-1.0, 0.0], (env.num_envs, 1))


@pytest.fixture
def room_file(tmp_path):
    path = tmp_path / "room.yaml"
    path.write_text(yaml.safe_dump(ROOM))
    return path


def test_standstill_times_out_on_every_run():
    controller = Standstill()
    result = evaluate(controller, world_from_dict(ROOM), episodes=3, beams=90)
    assert isinstance(result, EvalResult)
    assert result.summary() == {"success_rate": 0.0, "avg_time_s": None, "avg_reward": pytest.approx(
        result.avg_reward), "collisions": 0, "timeouts": 3, "episodes": 3}
    assert [t.run for t in result.trajectories] == [0, 1, 0]  # fixed runs in order, repeating
    assert all(len(t.poses) == 251 and np.allclose(t.poses[0], t.poses[-1]) for t in result.trajectories)


def test_expert_succeeds_and_times_are_reported():
    result = evaluate(make_controller("expert"), world_from_dict(ROOM), episodes=2, beams=90)
    assert result.success_rate == 1.0 and result.collisions == 0
    assert 10.0 < result.avg_time_s < 25.0
    assert all(t.outcome == "reached" and t.path_length > 5.0 for t in result.trajectories)


def test_policy_controller_drives_an_exported_model(tmp_path):
    export = pytest.importorskip("iltd3_nav.export")
    path = export.export_random_policy(tmp_path / "random.pt")
    world = world_from_dict({**ROOM, "time_limit": 2.0})
    result = evaluate(PolicyController(path), world, episodes=2, beams=360)
    assert result.episodes == 2 and result.success_rate == 0.0
    moved = [np.linalg.norm(t.poses[-1, :2] - t.poses[0, :2]) for t in result.trajectories]
    assert max(moved) > 0.0


def test_cli_json_prints_one_object(room_file, capsys):
    assert evaluation.main(["--baseline", "expert", "--world", str(room_file), "--episodes", "2",
                            "--beams", "90", "--json"]) == 0
    out = capsys.readouterr().out.strip()
    data = json.loads(out)
    assert set(data) == {"success_rate", "avg_time_s", "avg_reward", "collisions", "timeouts", "episodes"}
    assert data["episodes"] == 2 and data["success_rate"] == 1.0


def test_cli_text_summary_and_noise_flags(room_file, capsys):
    assert evaluation.main(["--baseline", "dwa", "--world", str(room_file), "--episodes", "1", "--beams", "90",
                            "--noise", "0.01", "--dropout", "0.1", "--dropout-value", "nan",
                            "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "success rate" in out and "collisions" in out and "timeouts" in out


@pytest.mark.parametrize("argv, message", [
    (["--model", "/nonexistent/model.pt"], "model.pt"),
    (["--baseline", "expert", "--world", "atlantis"], "unknown world"),
])
def test_cli_errors_are_messages_not_tracebacks(argv, message, capsys):
    assert evaluation.main([*argv, "--json"]) == 2
    assert message in capsys.readouterr().err


def test_cli_rejects_bad_numbers_and_safety_without_a_model(capsys):
    for argv in (["--baseline", "dwa", "--episodes", "0"], ["--baseline", "dwa", "--safety"]):
        with pytest.raises(SystemExit) as info:
            evaluation.main(argv)
        assert info.value.code == 2
    assert "--safety needs --model" in capsys.readouterr().err


class FullAhead:
    def reset(self, env):
        pass

    def act(self, obs, env):
        return np.tile([1.0, 0.0], (env.num_envs, 1))


CROSSED = {**ROOM, "time_limit": 20.0, "runs": [{"start": [1, 3, 0], "goal": [5, 5]}],
           # one disc patrols through the start; the box stands 1.5 m ahead of it
           "moving": [{"radius": 0.25, "speed": 0.5, "waypoints": [[1, 0.5], [1, 5.5]], "phase": 0.3}]}


def test_collisions_say_what_was_hit_and_whether_the_robot_stood():
    world = world_from_dict(CROSSED)
    rammed = evaluate(Standstill(), world, episodes=1, beams=90).trajectories[0]
    assert rammed.outcome == "collision" and rammed.hit == "moving" and rammed.speed_before < 0.01
    crashed = evaluate(FullAhead(), world_from_dict({**CROSSED, "moving": []}), episodes=1, beams=90).trajectories[0]
    assert crashed.outcome == "collision" and crashed.hit == "static" and crashed.speed_before > 0.4
    assert evaluate(Standstill(), world_from_dict(ROOM), episodes=1, beams=90).trajectories[0].hit == ""


def test_cli_no_moving_drops_the_discs(tmp_path, capsys):
    path = tmp_path / "crossed.yaml"
    path.write_text(yaml.safe_dump(CROSSED))
    assert evaluation.main(["--baseline", "dwa", "--world", str(path), "--episodes", "1", "--beams", "90",
                            "--no-moving", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "without its moving obstacles" in out and "0 with a moving disc" in out


def test_the_rule_controller_turns_a_standing_controller_in_place():
    env_world = world_from_dict(ROOM)
    ruled = evaluation.RuleController(Standstill(), "standstill-rule")
    (trajectory,) = evaluation.run_episodes(ruled, env_world, [0], beams=90)
    yaw = trajectory.poses[:, 2]
    turned = np.abs(np.diff(np.unwrap(yaw)))
    # standing 0.9 s, then 1.5 s in place at the full 1 rad/s, then standing again (the robot never moves off)
    assert np.all(turned[:9] == 0) and np.allclose(turned[9:24], 0.1) and np.all(turned[24:33] == 0)
    assert np.ptp(trajectory.poses[:, :2], axis=0).max() < 1e-9
    assert make_controller("dwa-teacher-rule").name == "dwa-teacher-rule"
    assert make_controller("dwa-teacher-bare").dwa_kwargs["recovery"] is False
    blind = make_controller("dwa-teacher-blind-rule")
    assert blind.name == "dwa-teacher-blind-rule" and not blind.inner.sees_discs


class FullAheadStep:
    """A decision step that always proposes full speed straight ahead."""

    def __init__(self, inner):
        self.inner = inner

    def initial_state(self):
        return self.inner.initial_state()

    def __call__(self, obs, state, step):
        _, state, q = self.inner(obs, state, step)
        return np.array([1.0, 0.0], np.float32), state, q


def test_behind_the_safety_layer_a_model_stops_short_of_the_box_and_its_rule_turns_it_away(tmp_path):
    export = pytest.importorskip("iltd3_nav.export")
    from iltd3_nav.recovery import RecoveryConfig

    path = export.export_random_policy(tmp_path / "ahead.pt", recovery=RecoveryConfig())
    world = world_from_dict({**CROSSED, "moving": [], "time_limit": 8.0})  # the box 1.5 m ahead of the start
    runs = {}
    for controller in (PolicyController(path), make_controller(model=path, safety=True)):
        controller.policy._decision = FullAheadStep(controller.policy._decision)
        (runs[type(controller)],) = evaluation.run_episodes(controller, world, [0], beams=360)
    assert runs[PolicyController].outcome == "collision"
    assert 0 < controller.held_decisions < controller.decisions == len(runs[SupervisedController].poses) - 1
    guarded = runs[SupervisedController]
    assert guarded.outcome == "timeout" and guarded.min_clearance > 0.0
    assert np.ptp(np.unwrap(guarded.poses[:, 2])) > 1.0, "held for 0.9 s, its rule turned it in place"
    unguarded = make_controller(model=path, safety=True, stop_distance=0.0)  # the navigator's e-stop switched off
    unguarded.policy._decision = FullAheadStep(unguarded.policy._decision)
    (run,) = evaluation.run_episodes(unguarded, world, [0], beams=360)
    assert run.outcome == "collision" and unguarded.held_decisions == 0


class FailingStep(FullAheadStep):
    def __call__(self, obs, state, step):
        raise FloatingPointError("boom")


def test_behind_the_safety_layer_a_fault_is_an_error_not_a_run(tmp_path):
    """The node would stop the robot and report it; in the simulator a fault is a bug, and must not be counted
    as a timeout of the run."""
    export = pytest.importorskip("iltd3_nav.export")
    controller = make_controller(model=export.export_random_policy(tmp_path / "m.pt"), safety=True)
    controller.policy._decision = FailingStep(controller.policy._decision)
    world = world_from_dict({**CROSSED, "moving": [], "time_limit": 2.0})
    with pytest.raises(RuntimeError, match="policy failed: FloatingPointError: boom"):
        evaluation.run_episodes(controller, world, [0], beams=360)


def test_cli_safety_says_how_often_the_e_stop_held(room_file, tmp_path, capsys):
    export = pytest.importorskip("iltd3_nav.export")
    path = export.export_random_policy(tmp_path / "random.pt")
    assert evaluation.main(["--model", str(path), "--safety", "--world", str(room_file), "--episodes", "1",
                            "--beams", "90", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "behind the safety layer on" in out and "the e-stop held" in out and "decisions (" in out
    with pytest.raises(SystemExit):
        evaluation.main(["--model", str(path), "--stop-distance", "0.5"])
    assert "add --safety" in capsys.readouterr().err
    assert evaluation.main(["--model", str(path), "--safety", "--stop-half-width", "-1", "--json"]) == 2
    assert "stop_half_width must be a number >= 0" in capsys.readouterr().err


def test_cli_proposal_drives_one_actor_of_an_il_td3_model(room_file, tmp_path, capsys):
    export = pytest.importorskip("iltd3_nav.export")
    path = export.export_random_policy(tmp_path / "random.pt")
    assert evaluation.main(["--model", str(path), "--proposal", "td3", "--safety", "--world", str(room_file),
                            "--episodes", "1", "--beams", "90", "--no-progress"]) == 0
    assert "(td3 proposal only) behind the safety layer on" in capsys.readouterr().out
    td3 = export.export_random_policy(tmp_path / "td3.pt", algorithm="td3")
    assert evaluation.main(["--model", str(td3), "--proposal", "il", "--json"]) == 2
    assert "choosing a proposal needs an il-td3 model" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        evaluation.main(["--baseline", "dwa", "--proposal", "il"])
    assert "--proposal needs an IL-TD3 --model" in capsys.readouterr().err
    # the names follow the exported order of an IL-TD3 model's proposers
    assert dict(zip(evaluation.PROPOSALS, export.PROPOSERS["il-td3"], strict=True)) == {"il": "il_actor",
                                                                                        "td3": "actor"}


# ---------------------------------------------------------------- counts, times and rewards of mixed outcomes
MIXED = {"name": "mixed", "bounds": [0, 0, 6, 6], "time_limit": 8.0,
         "runs": [{"start": [1, 3, 0], "goal": [4, 3]},  # straight ahead: full ahead reaches it
                  {"start": [1, 3, 3.14159], "goal": [5, 5]},  # the west wall 1 m ahead: a collision
                  {"start": [0.5, 0.5, 0.785], "goal": [1, 5]}]}  # across the empty room: out of time first


@pytest.fixture
def full_ahead_baseline(monkeypatch):
    monkeypatch.setitem(evaluation.BASELINES, "full-ahead", FullAhead)
    return "full-ahead"


def test_the_summary_counts_each_outcome_and_times_only_the_successful_runs():
    result = evaluate(FullAhead(), world_from_dict(MIXED), episodes=3, beams=90)
    reached, crashed, late = result.trajectories
    assert [t.outcome for t in result.trajectories] == ["reached", "collision", "timeout"]
    assert crashed.time_s < reached.time_s < late.time_s == pytest.approx(8.0)
    assert len({t.reward for t in result.trajectories}) == 3
    assert result.summary() == {"success_rate": pytest.approx(1 / 3), "avg_time_s": reached.time_s,
                                "avg_reward": pytest.approx(np.mean([t.reward for t in result.trajectories])),
                                "collisions": 1, "timeouts": 1, "episodes": 3}


def test_cli_json_and_text_report_what_evaluate_measured(tmp_path, full_ahead_baseline, capsys):
    path = tmp_path / "mixed.yaml"
    path.write_text(yaml.safe_dump(MIXED))
    expected = evaluate(FullAhead(), world_from_dict(MIXED), episodes=3, beams=90).summary()
    argv = ["--baseline", full_ahead_baseline, "--world", str(path), "--episodes", "3", "--beams", "90"]
    assert evaluation.main([*argv, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data == expected and data["success_rate"] == pytest.approx(1 / 3)  # a fraction, not a percentage
    assert evaluation.main([*argv, "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "success rate     33.3 %" in out and f"avg time (succ.) {expected['avg_time_s']:.1f} s" in out
    assert f"avg reward       {expected['avg_reward']:.1f}" in out
    assert "collisions       1 (1 with the static map, 0 with a moving disc, 0 of those while the robot stood)" in out
    assert "timeouts         1" in out


def test_cli_reports_a_standing_robot_rammed_by_a_disc_and_no_moving_removes_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(evaluation.BASELINES, "standstill", Standstill)
    path = tmp_path / "crossed.yaml"
    path.write_text(yaml.safe_dump(CROSSED))
    argv = ["--baseline", "standstill", "--world", str(path), "--episodes", "1", "--beams", "90"]
    assert evaluation.main([*argv, "--no-progress"]) == 0
    assert "collisions       1 (0 with the static map, 1 with a moving disc, 1 of those while the robot stood)" \
        in capsys.readouterr().out
    assert evaluation.main([*argv, "--no-moving", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["collisions"] == 0 and data["timeouts"] == 1


# ---------------------------------------------------------------- the simulator gets the conditions asked for
WALKER = {**ROOM, "time_limit": 0.5, "moving": [{"radius": 0.25, "speed": 0.4, "area": [3.5, 3.5, 5.5, 5.5]}]}


class FirstLook(Standstill):
    """Stands, and keeps what the env showed at the start of each batch: raw scans and the discs."""

    def __init__(self):
        self.seen = []

    def reset(self, env):
        self.seen.append((np.stack([env.scan(i).copy() for i in range(env.num_envs)]),
                          env.obstacle_positions.copy()))


def first_look(world, beams, seed, run=0, **randomisation):
    """The first scan and disc positions of a fixed run as the simulator gives them, driven by hand."""
    from iltd3_nav.sim.env import Randomization, VecNavEnv

    env = VecNavEnv(world, 1, beams, seed, randomization=Randomization(**randomisation), autoreset=False)
    env.reset(options={"runs": [run]})
    return env.scan(0).copy(), env.obstacle_positions[0].copy()


def test_cli_lidar_conditions_and_seed_reach_the_simulator(tmp_path, monkeypatch, capsys):
    recorder = FirstLook()
    monkeypatch.setitem(evaluation.BASELINES, "recorder", lambda: recorder)
    path = tmp_path / "walker.yaml"
    path.write_text(yaml.safe_dump(WALKER))
    assert evaluation.main(["--baseline", "recorder", "--world", str(path), "--episodes", "1", "--beams", "90",
                            "--noise", "0.05", "--dropout", "0.3", "--dropout-value", "nan", "--seed", "3",
                            "--json"]) == 0
    (scans, discs), = recorder.seen
    scan, expected_discs = first_look(world_from_dict(WALKER), 90, 3, noise_std=0.05, dropout=0.3,
                                      dropout_values=("nan",))
    assert scan.shape == (90,) and np.isnan(scan).any()
    np.testing.assert_array_equal(scans[0], scan)
    np.testing.assert_array_equal(discs[0], expected_discs)
    other_seed, _ = first_look(world_from_dict(WALKER), 90, 4, noise_std=0.05, dropout=0.3, dropout_values=("nan",))
    assert not np.array_equal(scan, other_seed, equal_nan=True), "the seed must matter for this check to mean much"


def test_every_batch_draws_its_own_randomness_and_starts_the_runs_asked_for():
    world = world_from_dict(WALKER)
    recorder = FirstLook()
    trajectories = evaluation.run_episodes(recorder, world, [1, 1], beams=90, seed=3, batch=1)
    (_, first), (_, second) = recorder.seen
    np.testing.assert_array_equal(first[0], first_look(world, 90, 3, run=1)[1])
    assert not np.allclose(first, second), "a second batch of the same run must not repeat the first's random walk"
    for t in trajectories:  # run 1, not the world's first run that a bare reset would start
        np.testing.assert_allclose(t.poses[0], ROOM["runs"][1]["start"])
        np.testing.assert_allclose(t.goal, ROOM["runs"][1]["goal"])


# ---------------------------------------------------------------- which controller a name or flag gives
def test_each_baseline_name_builds_the_controller_it_names():
    controllers = {name: make_controller(name) for name in evaluation.BASELINES}
    assert {name: c.name for name, c in controllers.items()} == {name: name for name in evaluation.BASELINES}
    assert set(evaluation.BASELINES) <= set(LABELS)  # `iltd3 reproduce --baselines` takes any of them
    assert type(controllers["expert"]).__name__ == "ExpertController" and controllers["expert"].expert_kwargs == {}
    assert not controllers["dwa"].foresight and controllers["dwa"].dwa_kwargs == {}
    assert controllers["dwa-teacher"].foresight and controllers["dwa-teacher"].dwa_kwargs["recovery"] is True
    assert controllers["teacher"].expert_kwargs.get("smooth") is False


@pytest.mark.parametrize("safety", [False, True], ids=["alone", "behind the safety layer"])
def test_proposal_executes_that_actor_of_an_il_td3_model(tmp_path, safety):
    export = pytest.importorskip("iltd3_nav.export")
    from iltd3_nav.runtime import NavigationPolicy

    path = export.export_random_policy(tmp_path / "random.pt", seed=2)
    obs = np.random.default_rng(0).uniform(-1, 1, (10, 38)).astype(np.float32)

    def decisions(policy):
        policy.reset()
        return np.stack([policy.decide(o, 0.1 * t) for t, o in enumerate(obs)])

    reference = [decisions(NavigationPolicy.load(path, proposal=i)) for i in range(2)]
    assert not np.allclose(*reference), "the two actors must propose differently for this check to mean much"
    for index, name in enumerate(evaluation.PROPOSALS):
        controller = make_controller(model=path, safety=safety, proposal=name)
        assert f"({name} proposal only)" in controller.name
        np.testing.assert_array_equal(decisions(controller.policy), reference[index])


def test_behind_the_safety_layer_the_goal_counts_where_the_world_says(tmp_path):
    """The supervisor takes the world's goal tolerance, as the node takes its parameter: with a tighter one than
    the navigator's default it must not stop the robot short of the goal."""
    export = pytest.importorskip("iltd3_nav.export")
    path = export.export_random_policy(tmp_path / "ahead.pt")
    world = world_from_dict({"name": "lane", "bounds": [0, 0, 6, 6], "time_limit": 8.0, "goal_tolerance": 0.1,
                             "runs": [{"start": [1, 3, 0], "goal": [3, 3]}]})
    controller = make_controller(model=path, safety=True)
    controller.policy._decision = FullAheadStep(controller.policy._decision)
    (run,) = evaluation.run_episodes(controller, world, [0], beams=90)
    assert run.outcome == "reached" and abs(run.poses[-1, 0] - 3.0) <= 0.1 + 0.05
