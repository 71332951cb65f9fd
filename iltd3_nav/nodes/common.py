"""What every iltd3_nav node shares: its parameter table, ``--help``, and a start-spin-stop that never hangs.

Each node declares its parameters once as a ``PARAMETERS`` table of ``Param``; the same table declares them,
prints ``--help`` and is checked against ``config/*.yaml`` in the tests.

The executor that spins a node is not a node parameter (it is chosen before the node exists, and is the same
for every node) but the command-line flag ``--executor`` (before ``--ros-args``), listed in every node's
``--help``:
  events  ``rclpy.experimental.EventsExecutor`` (the default): waits and dispatches in C++; a quarter less of
          the navigator's CPU per scan than ``single``, and a lower scan -> cmd_vel p99
          (bench/navigator_latency.py compares both)
  single  ``rclpy.executors.SingleThreadedExecutor``, rclpy's stock Python executor
e.g. ``ros2 run iltd3_nav navigator --executor single``, or ``arguments=["--executor", "single"]`` in a launch
file. Any other value refuses to start with one line, like a bad parameter.
"""

from __future__ import annotations

import difflib
import re
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import rclpy
import yaml
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

SPIN_TIMEOUT = 0.1
"""s of wall time the executor waits at most, so SIGINT/SIGTERM are seen even with a paused /clock."""
DRAIN_TIMEOUT = 1.0
"""s a stopping node with a ``drain`` count (``run_node``) spends at most taking what DDS already delivered."""

EXECUTOR_FLAG = "--executor"
EXECUTORS: dict[str, Callable[[], Executor]] = {"events": EventsExecutor, "single": SingleThreadedExecutor}
DEFAULT_EXECUTOR = "events"


@dataclass(frozen=True)
class Param:
    name: str
    default: str | bool | int | float | list | None
    help: str


def time_msg(nanoseconds: int) -> Time:
    """builtin_interfaces/Time of an integer nanosecond count, exactly (no float seconds in between)."""
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


class StartupError(Exception):
    """A bad parameter, model or world: the node logs this one line and exits with status 1."""


class ConfiguredNode(Node):
    """A node whose ``_setup`` may refuse to start: it is destroyed before that ``StartupError`` propagates."""

    def __init__(self, name: str, **node_kwargs) -> None:
        super().__init__(name, **node_kwargs)
        try:
            self._setup()
        except StartupError:
            self.destroy_node()
            raise

    def _setup(self) -> None:
        raise NotImplementedError


def read_parameters(
    node: Node,
    params: Sequence[Param],
    choices: Mapping[str, Sequence] | None = None,
    prepare: Callable[[Param, object], object] = lambda p, value: value,
) -> dict[str, object]:
    """Declare ``params`` and read them back in their default's type; raises ``StartupError`` (one line).

    Declared with dynamic typing so a wrong type reaches this check instead of a traceback; integers pass for
    floats (``speed_up:=4``). ``prepare`` lets a node convert or validate a value first (parameters whose
    default is None are left to it entirely).
    """
    for p in params:
        node.declare_parameter(p.name, p.default, ParameterDescriptor(description=p.help, dynamic_typing=True))
    warn_unknown_parameters(node, [p.name for p in params])
    values = {}
    for p in params:
        value = prepare(p, node.get_parameter(p.name).value)
        if isinstance(p.default, float) and isinstance(value, int | float) and not isinstance(value, bool):
            value = float(value)
        elif p.default is not None and value is None:  # rclpy reads an empty list (topics:=[]) as unset
            raise StartupError(f"cannot start: parameter {p.name} is empty or unset")
        elif p.default is not None and type(value) is not type(p.default):
            kind = type(p.default).__name__
            article = "an" if kind[0] in "aeiou" else "a"
            raise StartupError(f"cannot start: parameter {p.name}={value!r} must be {article} {kind}")
        values[p.name] = value
    for name, allowed in (choices or {}).items():
        if values[name] not in allowed:
            raise StartupError(f"cannot start: parameter {name}={values[name]!r}, expected one of {allowed}")
    return values


def resolve_topic(node: Node, parameter: str, name: str) -> str:
    """The topic ``name`` (the value of ``parameter``) as rcl resolves it: namespace, ``~``, remaps. A name rcl
    refuses is a ``StartupError`` naming the parameter, where ``create_subscription`` would raise a traceback."""
    try:
        return node.resolve_topic_name(name)
    except RuntimeError as error:  # rclpy's RCLError: "failed to resolve name: <reason>, at <source file>"
        reason = str(error).removeprefix("failed to resolve name: ").split(", at /")[0]
        raise StartupError(f"cannot start: parameter {parameter}={name!r} is not a topic name: {reason}") from None


def warn_unknown_parameters(node: Node, known: Sequence[str]) -> None:
    """One warning naming every parameter given to this node that it does not have, with the closest name it
    does: rclpy drops them silently, and ``stop_distanse: 0.6`` in a params file must not pass unnoticed."""
    # rclpy keeps the overrides addressed to this node (command line, params files) in this attribute since Foxy
    given = getattr(node, "_parameter_overrides", {})
    unknown = sorted(name for name in given if not node.has_parameter(name) and not name.startswith("qos_overrides."))
    if not unknown:
        return
    hints = []
    for name in unknown:
        close = difflib.get_close_matches(name, known, n=1)
        hints.append(f"{name} (did you mean {close[0]}?)" if close else name)
    node.get_logger().warning(f"ignored, not parameters of this node: {', '.join(hints)} (--help lists its "
                              "parameters; an entry under /** in a shared params file may be meant for another node)")


def params_file_warnings(argv: Sequence[str], node_name: str) -> list[str]:
    """A warning for each ``--params-file`` (after ``--ros-args``) with no section for this node (``node_name``,
    fully qualified): rclpy applies none of such a file's parameters and says nothing, so ``navigatr:`` for
    ``navigator:`` would leave a robot on the defaults."""
    files = [argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg == "--params-file" and _is_ros_argument(argv, i)]
    warnings = []
    for file in files:
        try:
            sections = _node_sections(yaml.safe_load(Path(file).read_text()))
        except (OSError, yaml.YAMLError):  # rcl refuses such a file before this runs
            continue
        if sections and not any(_section_matches(section, node_name) for section in sections):
            name = node_name.rsplit("/", 1)[-1]
            close = difflib.get_close_matches(name, [section.rsplit("/", 1)[-1] for section in sections], n=1)
            hint = f" ({close[0]}: a typo for {name}?)" if close and close[0] != name else ""
            warnings.append(f"{file}: no section for this node ({node_name}): its sections {', '.join(sections)} "
                            f"are for other nodes, so none of its parameters are used{hint}; the key must be "
                            f"the node's full name ({node_name}:, or a namespace key holding {name}:) or /**:")
    return warnings


def _is_ros_argument(argv: Sequence[str], index: int) -> bool:
    """Whether ``argv[index]`` is inside a ``--ros-args`` ... [``--``] block."""
    inside = False
    for arg in argv[:index]:
        inside = arg == "--ros-args" or (inside and arg != "--")
    return inside


def _node_sections(tree: object, prefix: str = "") -> list[str]:
    """The node names a params file gives parameters to: each path of keys down to a ``ros__parameters``
    mapping, joined with "/" as rcl joins a namespace key and the node key under it."""
    if not isinstance(tree, dict):
        return []
    sections = []
    for key, value in tree.items():
        path = f"{prefix}/{str(key).strip('/')}"
        if isinstance(value, dict):
            sections += [path] if "ros__parameters" in value else _node_sections(value, path)
    return sections


def _section_matches(section: str, node_name: str) -> bool:
    """rcl's match of a section against a node's full name: ``*`` one name token, ``/**`` any number of them."""
    regex = re.escape(section).replace(r"/\*\*", "(/[^/]+)*").replace(r"\*", "[^/]+")
    return re.fullmatch(regex, node_name) is not None


def ros_args_problem(error: Exception) -> str:
    """rclpy's complaint about the command line's ROS arguments, as one line."""
    if type(error).__name__ == "UnknownROSArgsError":
        return (f"unknown arguments after --ros-args: {error} (this node's own flags, --help and {EXECUTOR_FLAG}, "
                "go before --ros-args)")
    return str(error).split(", at ")[0].removeprefix("failed to initialize rcl: ")


def usage(executable: str, summary: str, params: Sequence[Param] = (), follows_clock: bool = True) -> str:
    lines = [f"usage: ros2 run iltd3_nav {executable} [{EXECUTOR_FLAG} {{{','.join(EXECUTORS)}}}] "
             "[--ros-args [-p NAME:=VALUE ...] [--params-file FILE]]", "", summary]
    if params:
        width = max(len(p.name) for p in params)
        lines += ["", "parameters:"]
        lines += [f"  {p.name:<{width}}  {p.help} (default {p.default!r})" for p in params]
        if follows_clock:  # not for the node that publishes /clock
            lines += [f"  {'use_sim_time':<{width}}  declared by rclpy: follow /clock (simulators, bag replay) "
                      "(default False)"]
    lines += ["", "options:",
              f"  {EXECUTOR_FLAG} NAME  executor spinning the node: events (rclpy.experimental.EventsExecutor) | "
              f"single (SingleThreadedExecutor) (default {DEFAULT_EXECUTOR!r})"]
    return "\n".join(lines)


def split_cli(argv: list[str]) -> tuple[str, list[str]]:
    """(the ``--executor`` value or ``DEFAULT_EXECUTOR``, the other non-ROS arguments) of a node's command line."""
    extra = remove_ros_args(argv)[1:]
    for i, arg in enumerate(extra):
        if arg == EXECUTOR_FLAG:
            return (extra[i + 1] if i + 1 < len(extra) else ""), extra[:i] + extra[i + 2:]
        if arg.startswith(EXECUTOR_FLAG + "="):
            return arg.split("=", 1)[1], extra[:i] + extra[i + 1:]
    return DEFAULT_EXECUTOR, extra


def executor_choice(argv: list[str]) -> str:
    """The executor ``run_node`` spins with; raises ``StartupError`` (one line) for a name not in ``EXECUTORS``."""
    choice, _ = split_cli(argv)
    if choice not in EXECUTORS:
        raise StartupError(f"cannot start: {EXECUTOR_FLAG} {choice!r}, expected one of {tuple(EXECUTORS)}")
    return choice


def check_cli(argv: list[str], executable: str, summary: str, params: Sequence[Param] = (),
              follows_clock: bool = True) -> int | None:
    """Handle ``--help``, stray arguments and ROS arguments rclpy cannot parse (an unknown one, a params file
    that does not open or parse) before ROS starts: an exit status, or None to go on."""
    try:
        _, extra = split_cli(argv)
    except RuntimeError as error:  # rclpy's UnknownROSArgsError, RCLInvalidROSArgsError
        print(f"{executable}: cannot start: {ros_args_problem(error)}", file=sys.stderr)
        return 2
    if any(a in ("-h", "--help") for a in extra):
        print(usage(executable, summary, params, follows_clock))
        return 0
    try:
        executor_choice(argv)
    except StartupError as error:
        print(f"{executable}: {error} ({executable} --help lists the options)", file=sys.stderr)
        return 2
    if extra:
        print(f"{executable}: unexpected arguments {extra} (parameters go after --ros-args; {executable} --help "
              "lists them)", file=sys.stderr)
        return 2
    return None


def run_node(
    argv: list[str],
    name: str,
    make_node: Callable[[], Node],
    *,
    keep_going: Callable[[Node], bool] = lambda node: True,
    stop: Callable[[Node], None] = lambda node: None,
    status: Callable[[Node], int] = lambda node: 0,
    drain: Callable[[Node], int] | None = None,
) -> int:
    """Init rclpy, build the node, spin until SIGINT/SIGTERM (or ``keep_going`` turns false), clean up.

    Our own signal handling: both signals end the spin with the ROS context still valid, so ``stop`` can
    still publish (the navigator's last zero command) before shutdown. They only set a flag that the spin loop
    reads between callbacks (it wakes every ``SPIN_TIMEOUT``): an exception raised by the signal inside a
    callback would leave whatever it was doing half done (a bag chunk half written, rclpy's executor mid-task).
    The executor is ``argv``'s ``--executor`` (module docstring); both kinds run every callback in this thread.
    A ``StartupError`` from ``make_node`` (or a bad ``--executor``) is logged as one fatal line, status 1;
    otherwise the exit status is ``status(node)``. ``drain`` (how many messages the node has handled so far)
    makes a stop signal first take what DDS already delivered (``_drain``).
    """
    stopping: list[int] = []
    # Installed whatever the signals inherited, as rclpy's own handlers are: a job started in the background
    # (`cmd &` from a script) starts with SIGINT ignored, and Python then installs no KeyboardInterrupt handler.
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda number, frame: stopping.append(number))
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    try:
        choice = executor_choice(argv)
        node = make_node()
    except StartupError as error:
        rclpy.logging.get_logger(name).fatal(str(error))
        rclpy.try_shutdown()
        return 1
    for warning in params_file_warnings(argv, node.get_fully_qualified_name()):
        node.get_logger().warning(warning)
    executor = EXECUTORS[choice]()
    executor.add_node(node)
    try:
        while rclpy.ok() and keep_going(node) and not stopping:
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)
        if stopping and drain is not None:
            _drain(executor, node, drain)
    except ExternalShutdownException:
        pass
    finally:
        stop(node)
        executor.shutdown(timeout_sec=0)
        node.destroy_node()
        rclpy.try_shutdown()
    return status(node)


def _drain(executor: Executor, node: Node, handled: Callable[[Node], int]) -> None:
    """Spin without waiting until three passes in a row handle nothing new (or ``DRAIN_TIMEOUT``): a publisher
    that saw its messages acknowledged and then stopped the node (a script ending a recording) finds them all
    in the bag, though DDS acknowledges a message on arrival, before the node has taken it."""
    deadline = time.monotonic() + DRAIN_TIMEOUT
    idle = 0
    while idle < 3 and rclpy.ok() and time.monotonic() < deadline:
        before = handled(node)
        executor.spin_once(timeout_sec=0)
        idle = 0 if handled(node) != before else idle + 1
