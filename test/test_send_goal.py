"""``iltd3 goal`` against the installed navigator (and the sim node) over real DDS, and its argument checks."""

from __future__ import annotations

import subprocess

import pytest
from conftest import REPO, executable

from iltd3_nav.send_goal import parse_args


def goal(env: dict, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([*executable("iltd3"), "goal", *args], env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("argv, error", [([], "give X and Y, or --cancel"), (["1"], "give both X and Y"),
                                         (["1", "2", "--cancel"], "give X and Y, or --cancel"),
                                         (["nan", "2"], "X and Y must be finite")])
def test_arguments_are_checked_before_anything_runs(argv, error, capsys):
    with pytest.raises(SystemExit) as stop:
        parse_args(argv)
    assert stop.value.code == 2 and error in capsys.readouterr().err


@pytest.mark.ros
def test_a_goal_is_taken_only_when_the_status_names_it_and_a_cancel_clears_it(ros_env, launch, tmp_path):
    from iltd3_nav.export import export_random_policy

    model = export_random_policy(tmp_path / "random.pt")
    launch([*executable("navigator"), "--ros-args", "-p", f"model_path:={model}"])
    taken = goal(ros_env, "2", "1", "--timeout", "30")
    assert taken.returncode == 0, taken.stderr
    assert taken.stdout.startswith("goal (2, 1) in 'odom' taken: ")  # no odometry or scans here: stale-input
    refused = goal(ros_env, "2", "1", "--frame", "map")  # the position pursued, in a frame it refuses
    assert refused.returncode == 1
    assert refused.stderr == ("iltd3 goal: the navigator did not take the goal (2, 1) in 'map' within 3 s; its log "
                              "says why (a goal in another frame than its odom_frame is refused, unless "
                              "trust_goal_frame:=true)\n")
    again = goal(ros_env, "2", "1")  # the goal pursued: taken (the navigator keeps pursuing it)
    assert again.returncode == 0 and again.stdout.startswith("goal (2, 1) in 'odom' taken: "), again.stderr
    unreached = goal(ros_env, "2", "1", "--wait", "--wait-timeout", "1")
    assert unreached.returncode == 1 and "goal not reached within 1 s" in unreached.stderr
    cancelled = goal(ros_env, "--cancel")
    assert cancelled.returncode == 0 and cancelled.stdout == "cancelled: idle (no goal)\n", cancelled.stderr


@pytest.mark.ros
def test_a_navigator_on_sim_time_without_a_clock_still_reports_the_goal_taken(ros_env, launch, tmp_path):
    """Its timers wait for /clock and no scan comes: the status goes out when the goal is taken, not later."""
    from iltd3_nav.export import export_random_policy

    model = export_random_policy(tmp_path / "random.pt")
    launch([*executable("navigator"), "--ros-args", "-p", f"model_path:={model}", "-p", "use_sim_time:=true"])
    taken = goal(ros_env, "2", "1", "--timeout", "30")
    assert taken.returncode == 0 and taken.stdout.startswith("goal (2, 1) in 'odom' taken: "), taken.stderr


@pytest.mark.ros
def test_wait_follows_the_drive_until_the_goal_is_reached(ros_env, launch):
    """The shipped policy in the simulator, on a short leg in the test world's free north-middle."""
    launch([*executable("sim"), "--ros-args", "-p", "world:=test", "-p", "start:=[4.3, 8.4, 0.0]",
            "-p", "goal:=[5.8, 9.2]", "-p", "publish_goal:=false", "-p", "beams:=360"])
    launch([*executable("navigator"), "--ros-args", "-p", "use_sim_time:=true",
            "-p", f"model_path:={REPO / 'models' / 'iltd3.pt'}"])
    reached = goal(ros_env, "5.8", "9.2", "--wait", "--timeout", "30", "--wait-timeout", "60", timeout=120)
    assert reached.returncode == 0, reached.stdout + reached.stderr
    lines = reached.stdout.splitlines()
    assert lines[0].startswith("goal (5.8, 9.2) in 'odom' taken: ") and lines[-1].startswith("reached, ")


@pytest.mark.ros
def test_without_a_navigator_it_says_so(ros_env):
    lonely = goal(ros_env, "1", "1", "--timeout", "1")
    assert lonely.returncode == 1
    assert lonely.stderr == ("iltd3 goal: no navigator listens on /goal_pose (with its status) after 1 s: is it "
                             "running, on this ROS_DOMAIN_ID?\n")
