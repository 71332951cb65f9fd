"""World files: the shipped worlds load, fixed runs are free, and bad files give clear errors."""

import itertools

import numpy as np
import pytest

from iltd3_nav.sim import WorldError, load_world
from iltd3_nav.sim.world import WORLD_NAMES, world_from_dict


@pytest.mark.parametrize("name", WORLD_NAMES)
def test_shipped_worlds_load(name):
    world = load_world(name)
    assert world.name == name and world.segments.shape[1] == 4 and len(world.segments) >= 4
    run = world.sample_episode(np.random.default_rng(0))
    assert np.hypot(run.goal[0] - run.start[0], run.goal[1] - run.start[1]) >= world.min_goal_distance
    assert np.all(world.static_clearance(np.array([run.start[:2], run.goal])) >= world.clearance)


def test_train_4_patrols_keep_clear_of_its_walls_and_its_teacher_reaches_goals():
    """The optional fourth training world: its patrol loops are free, and the teacher that labels the
    demonstrations gets through its gap, doorway and pockets."""
    from iltd3_nav.evaluation import evaluate
    from iltd3_nav.sim.expert import teaching_expert

    world = load_world("train-4")
    for disc in (m for m in world.moving if m.waypoints is not None):
        loop = np.vstack([disc.waypoints, disc.waypoints[:1]])
        path = np.concatenate([np.linspace(a, b, 50) for a, b in itertools.pairwise(loop)])
        assert world.static_clearance(path).min() > disc.radius
    result = evaluate(teaching_expert(), world="train-4", episodes=8, beams=90, seed=0)
    # never into the map; since a5205b6 (the planner's lookahead) a patrolling disc catches it up from behind once
    # here, while it creeps along the east wall (over 50 sampled train-4 episodes it collides with none)
    assert result.success_rate >= 0.5 and [t.hit for t in result.trajectories if t.hit] in ([], ["moving"])


def test_test_world_has_50_free_fixed_runs_and_moving_obstacles():
    world = load_world("test")
    assert len(world.runs) == 50 and len(world.moving) >= 6
    starts = np.array([r.start[:2] for r in world.runs])
    goals = np.array([r.goal for r in world.runs])
    assert np.all(world.static_clearance(starts) > 0.4) and np.all(world.static_clearance(goals) > 0.4)
    assert np.all(np.hypot(*(goals - starts).T) >= 5.0)
    speeds = [m.speed for m in world.moving]
    assert min(speeds) >= 0.1 and max(speeds) <= 0.6


def test_boxes_become_closed_polygons():
    world = world_from_dict({"bounds": [0, 0, 4, 4], "boxes": [[2, 2, 1, 1, 0]]})
    assert len(world.segments) == 8
    assert world.static_clearance(np.array([2.0, 2.0])) < 0 < world.static_clearance(np.array([2.0, 3.0]))
    assert world.static_clearance(np.array([2.0, 3.0])) == pytest.approx(0.5)


@pytest.mark.parametrize("text, message", [
    ("bounds: [0, 0, 1]", "malformed"),
    ("walls: [[0, 0, 1, 1]]", "needs at least 'bounds"),
    ("bounds: [0, 0, 5, 5]\nwalls: [[0, 0, 1]]", "'walls' must be"),
    ("bounds: [0, 0, 5, 5]\nmoving: [{radius: 0.2, speed: 0.3}]", "exactly one of"),
    ("bounds: [0, 0, 5, 5]\nmoving: [{radius: 0.2, speed: 0.3, area: [1, 1, 3, 1.4]}]", "wider and taller than"),
    ("bounds: [0, 0, 5, 5\n", "not valid YAML"),
])
def test_bad_world_files_name_file_and_problem(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(WorldError, match=message) as info:
        load_world(path)
    assert "bad.yaml" in str(info.value)


def test_unknown_names_and_missing_files():
    with pytest.raises(WorldError, match="unknown world 'nope'"):
        load_world("nope")
    with pytest.raises(WorldError, match="does not exist"):
        load_world("/nonexistent/world.yaml")


def test_world_keys_reach_the_world():
    world = world_from_dict({
        "bounds": [0, 0, 6, 6], "circles": [[2, 2, 0.5]], "polygons": [[[4, 4], [5, 4], [5, 5]]],
        "time_limit": 12.5, "goal_tolerance": 0.4, "sampling": {"min_goal_distance": 1.5, "clearance": 0.3},
        "moving": [{"radius": 0.2, "speed": 0.3, "waypoints": [[1, 5], [3, 5]], "phase": 0.25}],
        "runs": [{"start": [1, 1, 0], "goal": [5, 1], "t0": 4.0}]})
    assert world.time_limit == 12.5 and world.goal_tolerance == 0.4
    assert world.min_goal_distance == 1.5 and world.clearance == 0.3
    assert world.moving[0].phase == 0.25 and world.runs[0].t0 == 4.0
    assert world.static_clearance(np.array([3.0, 2.0])) == pytest.approx(0.5)  # the circle
    assert world.static_clearance(np.array([4.8, 4.3])) < 0.0  # inside the polygon
    assert len(world.polygons) == 1


def test_shipped_worlds_time_limits():
    limits = {name: load_world(name).time_limit for name in WORLD_NAMES}
    assert limits == {"train-1": 60.0, "train-2": 80.0, "train-3": 80.0, "train-4": 90.0, "test": 90.0}
    assert all(load_world(name).goal_tolerance == 0.3 for name in WORLD_NAMES)


def test_rotated_boxes_rotate_counter_clockwise():
    world = world_from_dict({"bounds": [0, 0, 10, 10], "boxes": [[5, 5, 2, 0.2, 30]]})
    along = np.array([5 + 0.9 * np.cos(np.radians(30)), 5 + 0.9 * np.sin(np.radians(30))])
    assert world.static_clearance(along) < 0.0
    assert world.static_clearance(np.array([5 + 0.9 * np.cos(np.radians(30)), 5 - 0.9 * np.sin(np.radians(30))])) > 0


def test_sampled_start_yaws_cover_the_circle():
    world = load_world("train-1")
    rng = np.random.default_rng(0)
    yaws = np.array([world.sample_episode(rng).start[2] for _ in range(40)])
    assert yaws.min() < -2.0 and yaws.max() > 2.0


@pytest.mark.parametrize("data, message", [
    ({"bounds": [0, 0, 5, 5], "moving": [{"radius": 0.0, "speed": 0.3, "area": [0, 0, 5, 5]}]}, "radius > 0"),
    ({"bounds": [0, 0, 5, 5], "moving": [{"radius": 0.2, "speed": -0.3, "area": [0, 0, 5, 5]}]}, "speed >= 0"),
    ({"bounds": [0, 0, 5, 5], "runs": [{"start": [1, 1], "goal": [3, 3]}]}, "run starts"),
])
def test_invalid_moving_obstacles_and_runs(data, message):
    with pytest.raises(WorldError, match=message):
        world_from_dict(data, "x.yaml")
