"""Shared fixtures: the shared real-data folder, and isolated ROS 2 environments for DDS tests."""

from __future__ import annotations

import itertools
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"

# Each DDS test gets its own domain so tests that run at once never hear each other.
_domains = itertools.count(int(os.environ.get("ILTD3_TEST_DOMAIN_BASE", 100)) + os.getpid() % 50)


@pytest.fixture
def shared_data() -> Path:
    """``../shared/data`` (real robot bags, MCAP cases); skips when this clone has none beside it."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"{SHARED_DATA} not present (a user's clone has no ../shared); CI provides it")
    return SHARED_DATA


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Environment for this test's ROS processes: a fresh ROS_DOMAIN_ID (<= 232), loopback discovery only.

    Also set in this process, so in-process rclpy nodes use the same domain. Child processes must get the
    whole environment (see ROS2-NOTES: the wheels' bootstrap needs LD_LIBRARY_PATH to travel along).
    """
    pytest.importorskip("rclpy")
    domain = str(next(_domains) % 200 + 1)
    monkeypatch.setenv("ROS_DOMAIN_ID", domain)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return dict(os.environ)


@pytest.fixture
def ros_node(ros_env: dict[str, str]) -> Iterator:
    """In-process rclpy nodes (``ros_node("name")``) on this test's domain; destroyed and rclpy shut down after."""
    import rclpy

    rclpy.init()
    nodes = []

    def make(name: str):
        nodes.append(rclpy.create_node(name))
        return nodes[-1]

    yield make
    for node in nodes:
        node.destroy_node()
    rclpy.shutdown()


def executable(name: str) -> list[str]:
    """Command line for an installed executable, resolved the way ``ros2 run iltd3_nav NAME`` resolves it."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        path = Path(get_package_prefix("iltd3_nav")) / "lib" / "iltd3_nav" / name
    except PackageNotFoundError:
        pytest.skip("iltd3_nav is not in the ament index: run the tests through `make test`")
    if not path.exists():
        pytest.fail(f"{path} is missing: rebuild with `make build`")
    return [str(path)]


@pytest.fixture
def launch(ros_env: dict[str, str]) -> Iterator:
    """Start processes (``launch([cmd...])``) with this test's ROS env; all are stopped (SIGTERM, then kill) after.

    SIGTERM rather than SIGINT: children of a backgrounded job (``make test &``) ignore SIGINT.
    """
    procs: list[subprocess.Popen] = []

    def start(cmd: list[str], **kwargs) -> subprocess.Popen:
        proc = subprocess.Popen(cmd, env={**ros_env, **kwargs.pop("env", {})},
                                stdout=kwargs.pop("stdout", subprocess.PIPE),
                                stderr=kwargs.pop("stderr", subprocess.STDOUT), text=True, **kwargs)
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    deadline = time.monotonic() + 5.0
    for proc in procs:
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def wait_for(predicate, timeout: float = 10.0, spin=None, interval: float = 0.02) -> bool:
    """Poll ``predicate`` (calling ``spin()`` between polls) until true or ``timeout`` s pass; never a fixed sleep."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        if spin is not None:
            spin()
        else:
            time.sleep(interval)
    return bool(predicate())


