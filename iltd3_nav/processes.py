"""The package's nodes as child processes (the demo, ``iltd3 demos``, the benchmarks), and their CPU time.

Nodes are found the way ``ros2 run iltd3_nav NAME`` finds them, so what runs is what a user runs, and stopped
with SIGTERM: children of a backgrounded shell job ignore SIGINT, and a recorder that only gets the SIGKILL
would leave a bag without its index. Importing this module needs no ROS.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rclpy.node import Node


def init_rclpy_for_a_command() -> None:
    """``rclpy.init`` for a command that spins its own node (demo, demos, replay): Ctrl-C and SIGTERM raise
    KeyboardInterrupt in the main thread, so the command's ``finally`` stops its children with the ROS context
    still valid. rclpy's own handlers shut the context down under a running spin instead, which surfaces as
    ExternalShutdownException or as whatever error the call it interrupted then hits. Spin with ``spin_once``."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    _held_signals.clear()  # one held by an earlier command in this process (tests) is not this one's
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _interrupt)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)


_spinning = False
_held_signals: list[int] = []


def _interrupt(signum: int, frame: object) -> None:
    if _spinning:
        _held_signals.append(signum)
    else:
        raise KeyboardInterrupt


def spin_once(node: Node, timeout_sec: float) -> None:
    """``rclpy.spin_once``, with a signal's KeyboardInterrupt held until it returns. Raised inside the spin, it
    could land in Python code that rclpy's C++ calls while taking a message, where pybind11 turns it into
    "RuntimeError: Unable to convert call argument", a traceback instead of a clean stop (a CI run hit it)."""
    import rclpy

    global _spinning
    _spinning = True
    try:
        rclpy.spin_once(node, timeout_sec=timeout_sec)
    except Exception as error:
        if _held_signals:  # the stop asked for wins over what the spin then ran into
            _held_signals.clear()
            raise KeyboardInterrupt from error
        raise
    finally:
        _spinning = False
    if _held_signals:
        _held_signals.clear()
        raise KeyboardInterrupt


class NotInstalledError(RuntimeError):
    """The package is not in the ament index, or its executable is missing; the message says what to run."""


def installed_node(name: str) -> Path:
    """The installed executable of node ``name`` (``lib/iltd3_nav/NAME`` under the package's ament prefix)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    except ImportError:
        raise NotInstalledError("ament_index_python is missing: `make build` and `source env.sh` first") from None
    try:
        path = Path(get_package_prefix("iltd3_nav")) / "lib" / "iltd3_nav" / name
    except (PackageNotFoundError, OSError):  # OSError: AMENT_PREFIX_PATH unset
        raise NotInstalledError("iltd3_nav is not in the ament index: `make build` and `source env.sh` (or "
                               "`source install/setup.bash`) first") from None
    if not path.exists():
        raise NotInstalledError(f"{path} is missing: rebuild with `make build`")
    return path


def node_command(name: str) -> list[str]:
    """The command line of node ``name``: the installed executable, else this source tree's module."""
    try:
        return [str(installed_node(name))]
    except NotInstalledError:
        return [sys.executable, "-m", f"iltd3_nav.nodes.{name}"]


def stop_processes(procs: Iterable[subprocess.Popen], grace: float = 10.0) -> None:
    """SIGTERM each process in turn and wait up to ``grace`` s for it, then SIGKILL it."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def cpu_seconds(pid: int) -> float:
    """CPU time (utime + stime, s) a process has used so far (Linux /proc): the benchmarks' CPU per message."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
