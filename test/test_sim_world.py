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
    assert result.success_rate >= 0.5 and result.collisions == 0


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
