"""``iltd3_nav.nodes.common.run_node``: a stop signal never cuts a callback short."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
from conftest import REPO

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
