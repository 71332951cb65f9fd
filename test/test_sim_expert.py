"""The privileged expert, the DWA baseline and the two teachers drive real episodes."""

from dataclasses import replace

import numpy as np

from iltd3_nav.evaluation import Controller, run_episodes
from iltd3_nav.sim import Run, VecNavEnv
from iltd3_nav.sim.dwa import DWAController, teaching_dwa
from iltd3_nav.sim.expert import CostField, ExpertController, teaching_expert
from iltd3_nav.sim.world import load_world, world_from_dict

ROOM_SPEC = {"name": "room", "bounds": [0, 0, 8, 8], "time_limit": 40.0,
             "boxes": [[4, 4, 1.5, 1.5, 0]], "runs": [{"start": [1, 4, 0], "goal": [7, 4]}]}
ROOM = world_from_dict(ROOM_SPEC)


def test_cost_field_goes_around_obstacles():
    field = CostField(ROOM, radius=0.2)
    f = field.compute(np.array([[7.0, 4.0]]))[0]
    r, c = field.cell(np.array([1.0, 4.0]))
    # the straight line is blocked by the box: the geodesic is longer than 6 m but finite
    assert 6.0 < f[r, c] < 9.0
    r, c = field.cell(np.array([4.0, 4.0]))
    assert f[r, c] > 1e5  # inside the box


def test_expert_reaches_goals_in_the_test_world():
    expert = ExpertController()
    assert isinstance(expert, Controller)
    trajectories = run_episodes(expert, "test", [0, 6, 20], beams=360)
    assert [t.outcome for t in trajectories] == ["reached"] * 3
    assert all(t.min_clearance > 0 for t in trajectories)


def test_expert_reaches_every_test_goal_on_the_static_map():
    # Its lookahead once credited the way ahead through walls: a robot facing a corner of the 0.8 m gap, too close
    # to pass it, stood there (6 of these 50 runs timed out; 2 of the runs with the discs too)
    trajectories = run_episodes(ExpertController(), replace(load_world("test"), moving=()), list(range(50)), beams=8)
    assert [t.run for t in trajectories if t.outcome != "reached"] == []
    assert min(t.min_clearance for t in trajectories) > 0


def test_expert_meets_its_target_on_the_50_test_runs():
    # the issue's >= 90 %, as `iltd3 evaluate --baseline expert` measures it (float64: the same on any machine);
    # 88 % before its lookahead fix (runs 8 and 26 timed out), 94 % before its fallback took the command that
    # stays safe longest (run 30 drove into the map, squeezed by a disc)
    trajectories = run_episodes(ExpertController(), "test", list(range(50)), beams=8)
    assert [(t.run, t.outcome, t.hit) for t in trajectories if t.outcome != "reached"] == [
        (38, "collision", "static"), (47, "collision", "static")]


def test_expert_follows_goal_changes_under_autoreset():
    env = VecNavEnv("train-1", 2, beams=90, seed=0)
    obs, _ = env.reset()
    expert = ExpertController()
    expert.reset(env)
    finished = 0
    for _ in range(600):
        obs, *_, info = env.step(expert.act(obs, env))
        finished += int(np.sum(info["outcome"] == "reached"))
        assert not np.any(info["outcome"] == "collision")
    assert finished >= 3


def test_dwa_starts_each_autoreset_episode_afresh():
    """Training labels in autoresetting envs: a recovery under way must not carry into the next episode."""
    env = VecNavEnv(world_from_dict({**ROOM_SPEC, "time_limit": 1.0}), 2, beams=90, seed=0)
    obs, _ = env.reset()
    dwa = DWAController()
    dwa.reset(env)
    obs, *_ = env.step(dwa.act(obs, env))
    dwa.dwa._recovering[:] = 100  # both robots in a long recovery when their 1 s (10-step) episodes end
    left = []
    for _ in range(10):
        obs, *_ = env.step(dwa.act(obs, env))
        left.append(dwa.dwa._recovering.tolist())
    assert left[8] == [91, 91] and left[9] == [0, 0], "the episode that began at step 10 starts without it"


def test_dwa_avoids_the_box_using_only_the_scan():
    dwa = DWAController()
    env = VecNavEnv(ROOM, 1, beams=360, autoreset=False)
    obs, _ = env.reset(options={"runs": [Run((1.0, 4.3, 0.0), (7.0, 4.3))]})
    dwa.reset(env)
    while env.outcome[0] == "":
        obs, *_ = env.step(dwa.act(obs, env))
    assert env.outcome[0] == "reached"
    world = load_world("test")
    assert run_episodes(DWAController(), world, [0], beams=360)[0].outcome in ("reached", "timeout", "collision")


CROSSING = world_from_dict({"name": "crossing", "bounds": [0, 0, 8, 8], "time_limit": 40.0,
                           # a disc crosses the robot's straight path just as the robot gets there
                           "moving": [{"radius": 0.3, "speed": 0.5, "waypoints": [[4, 0.5], [4, 7.5]]}],
                           "runs": [{"start": [1, 4, 0], "goal": [7, 4]}]})


def test_the_dwa_teacher_foresees_a_crossing_disc_that_hits_plain_dwa():
    plain = run_episodes(DWAController(), CROSSING, [0], beams=360)[0]
    assert (plain.outcome, plain.hit) == ("collision", "moving")  # scan points are static to it
    taught = run_episodes(teaching_dwa(), CROSSING, [0], beams=360)[0]
    assert taught.outcome == "reached" and taught.min_clearance > 0.1
    blind = run_episodes(teaching_dwa(sees_discs=False), CROSSING, [0], beams=360)[0]
    assert (blind.outcome, blind.hit) == ("collision", "moving")  # the foresight, not the tuning, clears the disc
    static = run_episodes(teaching_dwa(), ROOM, [0], beams=360)[0]
    assert static.outcome == "reached" and static.min_clearance > 0.15  # its 0.2 m margin, not DWA's 0.1 m


def test_plain_dwa_drives_as_it_did_when_its_figures_were_measured():
    # the README's and Table 2's DWA figures: the DWA teacher's code paths must leave plain DWA untouched
    trajectories = run_episodes(DWAController(), "test", [0, 1, 2, 3], beams=360)
    assert [t.outcome for t in trajectories] == ["reached", "collision", "collision", "reached"]
    assert np.allclose([t.time_s for t in trajectories], [26.6, 33.5, 20.4, 33.4])
    assert np.allclose([t.path_length for t in trajectories], [7.42, 10.92, 8.22, 12.06], atol=1e-6)


def test_the_dwa_teacher_keeps_its_rules_in_a_world_without_discs():
    # backed against a wall, no arc is admissible: the teacher takes the widest-gap arc whether or not the world
    # has discs (here one patrols 7 m away), instead of plain DWA's stop-then-rotate
    room = {"name": "wall", "bounds": [0, 0, 16, 8], "time_limit": 20.0, "boxes": [[4, 4, 1.5, 1.5, 0]],
            "runs": [{"start": [0.3, 4, 2.5], "goal": [7, 4]}]}
    far_disc = dict(room, moving=[{"radius": 0.25, "speed": 0.3, "waypoints": [[14.5, 1], [14.5, 7]]}])
    actions = []
    for world in (room, far_disc):
        env = VecNavEnv(world_from_dict(world), 1, beams=360, autoreset=False)
        obs, _ = env.reset()
        teacher = teaching_dwa()
        teacher.reset(env)
        steps = []
        for _ in range(40):
            steps.append(teacher.act(obs, env))
            obs, *_ = env.step(steps[-1])
        actions.append(np.array(steps))
    assert np.array_equal(*actions)


def test_the_teachers_label_depends_on_the_state_alone():
    env = VecNavEnv("train-3", 4, beams=90, seed=1)
    env.reset(seed=1)
    obs, *_ = env.step(np.tile([-1.0, 0.0], (4, 1)))  # past an episode's first step, where DWA starts afresh
    previous = np.tile([0.5, -1.0], (4, 1))  # as if the robot had just turned hard right
    for controller, memoryless in ((teaching_expert(), True), (ExpertController(), False),
                                   (teaching_dwa(), True), (DWAController(), False)):
        controller.reset(env)
        first = controller.act(obs, env)
        if isinstance(controller, DWAController):
            controller.dwa.previous = previous.copy()
        else:
            controller.expert._previous = previous.copy()
        second = controller.act(obs, env)
        assert np.array_equal(first, second) == memoryless, controller.name


def test_the_teacher_keeps_wider_of_static_obstacles_than_the_expert():
    world = load_world("train-1")
    clearance = {}
    for name, controller in (("teacher", teaching_expert()), ("expert", ExpertController())):
        trajectories = run_episodes(controller, world, list(range(6)), beams=90, seed=3)
        assert sum(t.outcome == "reached" for t in trajectories) >= 5, name
        clearance[name] = min(t.min_clearance for t in trajectories)
    assert clearance["teacher"] > 0.15 > clearance["expert"]


GAPS = world_from_dict({"name": "gaps", "bounds": [0, 0, 8, 8], "time_limit": 60.0,
                        # a wall across the room with a 0.8 m gap (west) and a 1.2 m doorway (east)
                        "walls": [[0, 4, 2.0, 4], [2.8, 4, 5.8, 4], [7.0, 4, 8, 4]],
                        "runs": [{"start": [2.4, 2.5, 1.5708], "goal": [2.4, 5.5]}]})


def test_the_teachers_field_plans_only_where_it_keeps_its_margin():
    # Through the 0.8 m gap the robot (0.2 m) keeps 0.2 m from each side: fine for the expert's 0.06 m margin,
    # not for the teacher's 0.25 m. Planning through it anyway stalled the teacher in front of it.
    start = np.array([2.4, 2.5])
    lengths = {}
    for name, controller in (("teacher", teaching_expert()), ("expert", ExpertController())):
        controller.reset(VecNavEnv(GAPS, 1, beams=90, autoreset=False))
        field = controller.expert.field
        lengths[name] = field.compute(np.array([[2.4, 5.5]]))[0][field.cell(start)]
    assert lengths["expert"] < 3.5 < 6.0 < lengths["teacher"] < 12.0  # through the gap vs round by the doorway
    trajectory = run_episodes(teaching_expert(), GAPS, [0], beams=90)[0]
    assert trajectory.outcome == "reached"
    assert trajectory.poses[:, 0].max() > 5.8  # it went east, through the doorway


def test_without_its_recovery_the_dwa_teacher_stands_at_a_dead_end_and_the_policys_rule_turns():
    # a wall right between the robot and its goal: the teacher stops, and after standing a while its own
    # recovery turns it in place, which no single observation explains; with recovery=False every label is what
    # a fresh teacher would say, and the rule the policy carries (iltd3_nav.recovery) does the turning instead
    from iltd3_nav.recovery import RotateRecovery

    dead_end = world_from_dict({"name": "dead-end", "bounds": [0, 0, 8, 8], "time_limit": 20.0,
                                "walls": [[3, 1, 3, 7]], "runs": [{"start": [2.4, 4, 0.0], "goal": [5, 4]}]})
    for recovery in (True, False):
        env = VecNavEnv(dead_end, 1, beams=360, autoreset=False)
        obs, _ = env.reset()
        teacher, rule = teaching_dwa(recovery=recovery), RotateRecovery(1)
        teacher.reset(env)
        history_mattered, turned_in_place = 0, 0
        for _ in range(40):
            label = teacher.act(obs, env)
            fresh = teaching_dwa(recovery=recovery)
            fresh.reset(env)
            history_mattered += not np.array_equal(label, fresh.act(obs, env))
            executed = label if recovery else rule(label, obs, env.elapsed)[0]
            turned_in_place += int(executed[0, 0] == -1.0 and abs(executed[0, 1]) == 1.0)
            obs, *_ = env.step(executed)
        assert (history_mattered > 0) == recovery and turned_in_place >= 10
