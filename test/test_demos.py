"""iltd3 demos end to end: sim node + recorder + expert over DDS -> a bag the dataset turns into episodes."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import executable

from iltd3_nav.dataset import extract_bag
from iltd3_nav.sim.robot import ActionLimits

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_expert_demos_record_a_bag_with_goal_episodes(tmp_path: Path, ros_env: dict) -> None:
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "demo"
    run = subprocess.run([*executable("iltd3"), "demos", "--world", "train-1", "--episodes", "2", "--beams", "360",
                          "--speed-up", "3", "--seed", "1", "-o", str(bag)], env=ros_env, capture_output=True,
                         text=True, timeout=240)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "recorded 2 episodes" in run.stdout
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["ros_distro"] == "jazzy"
    with AnyReader([bag]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        outcomes = [json.loads(reader.deserialize(raw, c.msgtype).data)
                    for c, _, raw in reader.messages([c for c in reader.connections if c.topic == "/sim/outcome"])]
    assert types["/cmd_vel"] == "geometry_msgs/msg/TwistStamped" and types["/scan"] == "sensor_msgs/msg/LaserScan"
    assert len(outcomes) == 2

    data, report = extract_bag(bag)
    assert report.clock[str(bag)] == "header stamps"
    assert data.num_episodes == 2 and len(data) > 50
    assert np.abs(data.actions).max() <= 1.0 and np.isfinite(data.obs).all()
    v, w = data.commands.T
    limits = ActionLimits()
    assert v.min() >= limits.v_min and v.max() <= limits.v_max and np.abs(w).max() <= limits.w_max
    for e in range(2):  # each episode drives towards its own goal: the goal distance shrinks
        distance = data.obs[data.episode_ids == e, 36]
        assert distance[-1] < distance[0]
    again = subprocess.run([*executable("iltd3"), "demos", "--episodes", "1", "-o", str(bag)], env=ros_env,
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 1 and "already exists" in again.stderr
