"""``iltd3_nav.nodes.common.run_node``: a stop signal never cuts a callback short; either executor
(``--executor``) spins timers, subscriptions and parameter services and stops cleanly."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from conftest import REPO, executable, wait_for

CHILD = textwrap.dedent("""
    import os, signal, sys, time
    from rclpy.node import Node
    from iltd3_nav.nodes.common import run_node

    class Busy(Node):
        def __init__(self):
            super().__init__("busy")
            self.finished = 0
            self.create_timer(0.05, self.work)

        def work(self):
            os.kill(os.getpid(), getattr(signal, sys.argv[1]))  # the stop arrives mid-callback
            time.sleep(0.3)  # e.g. a bag chunk being written
            self.finished += 1

    sys.exit(run_node([], "busy", Busy, stop=lambda node: print("finished callbacks:", node.finished)))
""")


@pytest.mark.ros
@pytest.mark.parametrize("stop", ["SIGINT", "SIGTERM"])
def test_a_stop_signal_lets_the_running_callback_finish(ros_env, stop):
    env = {**ros_env, "PYTHONPATH": os.pathsep.join([str(REPO), ros_env.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", CHILD, stop], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "finished callbacks: 1" in proc.stdout and "Traceback" not in proc.stderr


PROBE_CHILD = textwrap.dedent("""
    import sys
    from rclpy.duration import Duration
    from rclpy.node import Node
    from std_msgs.msg import String
    from iltd3_nav.nodes.common import run_node

    class Probe(Node):
        def __init__(self):
            super().__init__("executor_probe")
            self.declare_parameter("greeting", "hello")
            self.ticks = 0
            self.pub = self.create_publisher(String, "/probe/out", 10)
            self.create_subscription(String, "/probe/in", self.on_in, 10)
            self.create_timer(0.05, self.on_tick)

        def on_tick(self):
            self.ticks += 1

        def on_in(self, msg):
            greeting = self.get_parameter("greeting").value
            self.pub.publish(String(data=f"{greeting} {msg.data} {self.ticks}"))

        def stop(self):  # what the navigator does on SIGINT: one last message, delivered before shutdown
            self.pub.publish(String(data="bye"))
            self.pub.wait_for_all_acked(Duration(seconds=2.0))
            print(f"spun by {type(self.executor).__name__} ticks {self.ticks}", flush=True)

    sys.exit(run_node(sys.argv, "executor_probe", Probe, stop=Probe.stop))
""")


def probe_child(ros_env, executor: str) -> tuple[list[str], dict[str, str]]:
    """The probe's command line (with ``--executor`` unless ``executor`` is empty) and environment."""
    return ([sys.executable, "-c", PROBE_CHILD, *(["--executor", executor] if executor else [])],
            {**ros_env, "PYTHONPATH": os.pathsep.join([str(REPO), ros_env.get("PYTHONPATH", "")])})


@pytest.mark.ros
@pytest.mark.parametrize(("executor", "spun_by"), [
    ("events", "EventsExecutor"), ("single", "SingleThreadedExecutor"), ("", "EventsExecutor")])  # "": the default
def test_the_chosen_executor_spins_timers_subscriptions_and_parameter_services(ros_env, ros_node, executor, spun_by):
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from std_msgs.msg import String

    from iltd3_nav.nodes.common import DEFAULT_EXECUTOR, EXECUTORS

    assert EXECUTORS[executor or DEFAULT_EXECUTOR].__name__ == spun_by
    node = ros_node("executor_probe_test")
    replies: list[str] = []
    node.create_subscription(String, "/probe/out", lambda msg: replies.append(msg.data), 10)
    pub = node.create_publisher(String, "/probe/in", 10)

    def spin() -> None:
        rclpy.spin_once(node, timeout_sec=0.05)

    command, env = probe_child(ros_env, executor)
    proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: pub.get_subscription_count() and node.count_publishers("/probe/out"), 20, spin)

        def answered(prefix: str, min_ticks: int = 0) -> bool:  # asks again on every poll
            pub.publish(String(data=prefix.split()[1]))
            return any(r.startswith(prefix) and int(r.rsplit(" ", 1)[1]) >= min_ticks for r in replies)

        # The subscription answers, and the timer (20 Hz) has been ticking meanwhile.
        assert wait_for(lambda: answered("hello ping ", min_ticks=5), 10, spin), replies
        # Parameter services are served by the same executor, and the callbacks see the new value.
        client = AsyncParameterClient(node, "executor_probe")
        assert client.wait_for_services(timeout_sec=10)
        future = client.set_parameters([Parameter("greeting", value="hi")])
        assert wait_for(future.done, 10, spin) and future.result().results[0].successful
        future = client.get_parameters(["greeting"])
        assert wait_for(future.done, 10, spin) and future.result().values[0].string_value == "hi"
        assert wait_for(lambda: answered("hi again "), 10, spin), replies
        # SIGINT: the spin ends, stop() still publishes its last message, the process exits promptly.
        proc.send_signal(signal.SIGINT)
        start = time.monotonic()
        assert wait_for(lambda: proc.poll() is not None, 5, spin), "no exit within 5 s of SIGINT"
        exited_after = time.monotonic() - start
        assert wait_for(lambda: "bye" in replies, 2, spin)
        out, err = proc.communicate(timeout=5)
        assert proc.returncode == 0 and "Traceback" not in err, err[-2000:]
        assert f"spun by {spun_by} " in out, out
        assert exited_after < 3.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.mark.ros
def test_an_unknown_executor_refuses_to_start_with_one_line(ros_env):
    command, env = probe_child(ros_env, "multi")
    proc = subprocess.run(command, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "--executor 'multi', expected one of ('events', 'single')" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_stray_arguments_and_a_bad_executor_are_one_line_pointing_to_help(capsys):
    from iltd3_nav.nodes.common import check_cli

    assert check_cli(["navigator", "--foo"], "navigator", "summary") == 2
    assert capsys.readouterr().err == ("navigator: unexpected arguments ['--foo'] (parameters go after --ros-args; "
                                       "navigator --help lists them)\n")
    assert check_cli(["navigator", "--executor", "multi"], "navigator", "summary") == 2
    assert capsys.readouterr().err == ("navigator: cannot start: --executor 'multi', expected one of ('events', "
                                       "'single') (navigator --help lists the options)\n")


def test_parameters_a_node_does_not_have_are_named_in_one_warning(ros_node):
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from iltd3_nav.nodes.common import Param, read_parameters

    ros_node("init_only")  # the fixture owns rclpy.init / shutdown
    given = {"stop_distanse": 0.6, "stop_distance": 0.4, "qos_overrides./scan.subscription.reliability": "reliable",
             "use_sim_time": False, "colour": "red"}
    node = Node("typo_probe", parameter_overrides=[Parameter(k, value=v) for k, v in given.items()])
    lines: list[str] = []
    logger = node.get_logger()
    node.get_logger = lambda: type("Logger", (), {"warning": lambda self, text: lines.append(text),
                                                  "__getattr__": lambda self, name: getattr(logger, name)})()
    try:
        values = read_parameters(node, [Param("stop_distance", 0.3, "m"), Param("goal_tolerance", 0.3, "m")])
    finally:
        node.destroy_node()
    assert values == {"stop_distance": 0.4, "goal_tolerance": 0.3}
    assert len(lines) == 1, lines
    assert lines[0].startswith("ignored, not parameters of this node: colour, stop_distanse (did you mean "
                               "stop_distance?) (--help lists its parameters")
    assert "qos_overrides" not in lines[0] and "use_sim_time" not in lines[0]


@pytest.mark.parametrize(("sections", "node", "warned"), [
    ("navigator", "/navigator", False), ("/navigator", "/navigator", False), ("/**", "/robot1/navigator", False),
    ("/**/navigator", "/navigator", False), ("/*/navigator", "/robot1/navigator", False),
    ("robot1\nnavigator", "/robot1/navigator", False), ("/robot1\n/navigator", "/robot1/navigator", False),
    ("navigatr", "/navigator", True), ("navigator", "/robot1/navigator", True), ("/*/navigator", "/navigator", True),
    ("/robot1/navigator", "/robot2/navigator", True), ("robot1\nnavigator", "/navigator", True)])
def test_a_params_file_without_a_section_for_the_node_is_named(tmp_path, sections, node, warned):
    """rclpy applies nothing of such a file and says nothing: a robot would run on the defaults. Sections are
    node names (rcl's wildcards included) or namespace keys holding node keys (one key per line here)."""
    from iltd3_nav.nodes.common import params_file_warnings

    *namespaces, name = sections.split("\n")
    indent = "  " * len(namespaces)
    params = tmp_path / "robot.yaml"
    params.write_text("".join(f"{'  ' * depth}{key}:\n" for depth, key in enumerate(namespaces)) +
                      f"{indent}{name}:\n{indent}  ros__parameters:\n{indent}    stop_distance: 0.6\n")
    warnings = params_file_warnings(["navigator", "--ros-args", "-p", "x:=1", "--params-file", str(params)], node)
    assert bool(warnings) == warned, warnings
    assert params_file_warnings(["navigator", "--params-file", str(params)], node) == [], "not a ROS argument"
    if sections == "navigatr":
        assert warnings == [f"{params}: no section for this node (/navigator): its sections /navigatr are for other "
                            "nodes, so none of its parameters are used (navigatr: a typo for navigator?); the key "
                            "must be the node's full name (/navigator:, or a namespace key holding navigator:) or "
                            "/**:"]


@pytest.mark.ros
def test_the_navigator_warns_at_start_about_a_params_file_for_another_node(launch, tmp_path):
    params = tmp_path / "robot.yaml"
    params.write_text((REPO / "config" / "navigator.yaml").read_text().replace("navigator:", "navigatr:", 1))
    log = tmp_path / "navigator.log"
    launch([*executable("navigator"), "--ros-args", "--params-file", str(params)], stdout=log.open("w"))
    assert wait_for(lambda: "[WARN]" in log.read_text(), 30.0), log.read_text()  # after the start line
    assert "no section for this node (/navigator): its sections /**/navigatr" in log.read_text()


@pytest.mark.parametrize(("ros_args", "problem"), [
    (["--ros-args", "--help"], "unknown arguments after --ros-args: ['--help'] (this node's own flags"),
    (["--ros-args", "--params-file", "/nonexistent/params.yaml"], "Couldn't parse params file"),
    (["--ros-args", "-p", "stop_distance"], "Couldn't parse parameter override rule"),
])
def test_ros_arguments_rclpy_cannot_parse_refuse_with_one_line(ros_args, problem, capsys):
    from iltd3_nav.nodes.common import check_cli

    assert check_cli(["navigator", *ros_args], "navigator", "summary") == 2
    err = capsys.readouterr().err
    assert err.startswith("navigator: cannot start: ") and problem in err and err.count("\n") == 1, err


# --- the README's parameter tables against the nodes' PARAMETERS -----------------------------------------

README_TABLES = {"navigator": "### Parameters (`config/navigator.yaml`", "sim": "### The simulator as a ROS 2 robot",
                 "recorder": "### Recording teleop demonstrations"}


def readme_parameter_rows(heading: str) -> dict[str, str]:
    """{parameter name: default cell} of the parameter table under ``heading`` (topic rows left out)."""
    text = (REPO / "README.md").read_text()
    section = text[text.index(heading):]
    section = section[:section.index("\n### ", 1)]
    rows = {}
    for line in section.splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")] if line.startswith("| `") else []
        names = [name.strip().strip("`") for name in cells[0].split(",")] if cells else []
        if names and not names[0].startswith("/"):
            defaults = [d.strip().strip("`") for d in cells[1].split(",")]
            rows.update(zip(names, defaults if len(defaults) == len(names) else [cells[1]] * len(names),
                            strict=True))
    return rows


def documented(default: object, cell: str) -> bool:
    """Whether a README default cell states ``default``: a scalar, a list as ``[a, b]``, None as "unset"."""
    cell = cell.strip("`")
    if default is None:
        return cell == "unset"
    if isinstance(default, list):
        return [item.strip() for item in cell.strip("[]").split(",")] == [str(item) for item in default]
    if isinstance(default, bool):
        return cell.lower() == str(default).lower()
    if isinstance(default, int | float):
        return cell == "NaN" if math.isnan(default) else float(cell) == default
    if isinstance(default, str):
        return cell in (default, '""') if default == "" else cell == default
    raise TypeError(f"no README form for a default of type {type(default).__name__}")


@pytest.mark.parametrize("node", sorted(README_TABLES))
def test_readme_documents_every_parameter_with_its_default(node: str) -> None:
    import importlib

    parameters = importlib.import_module(f"iltd3_nav.nodes.{node}").PARAMETERS
    rows = readme_parameter_rows(README_TABLES[node])
    rows.pop("use_sim_time", None)  # rclpy's own, documented beside them
    assert set(rows) == {p.name for p in parameters}
    wrong = {p.name: (p.default, rows[p.name]) for p in parameters if not documented(p.default, rows[p.name])}
    assert not wrong, f"README defaults differ from the code: {wrong}"
