"""The commands' signal handling (``processes.init_rclpy_for_a_command`` and ``spin_once``), in a child process
so the signal handlers and the ROS context are its own."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import os, signal, sys, time
    import rclpy
    from iltd3_nav.processes import init_rclpy_for_a_command, spin_once

    init_rclpy_for_a_command()
    node = rclpy.create_node("signal_probe")
    steps = []

    def tick():
        os.kill(os.getpid(), signal.SIG{name})  # arrives while rclpy runs this callback
        steps.append("callback went on")

    node.create_timer(0.01, tick)
    try:
        while not steps:
            spin_once(node, timeout_sec=0.5)
    except KeyboardInterrupt:
        print("after the spin:", steps, flush=True)
    try:
        os.kill(os.getpid(), signal.SIG{name})
        time.sleep(5)
    except KeyboardInterrupt:
        print("outside a spin: at once", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
""")


@pytest.mark.ros
@pytest.mark.parametrize("name", ["INT", "TERM"])
def test_a_signal_during_a_spin_interrupts_after_it_and_at_once_elsewhere(ros_env, name):
    """Raised inside the spin the interrupt could land in code rclpy's C++ calls (a CI run's demo got pybind11's
    'Unable to convert call argument' traceback instead of its clean stop): it waits until the spin returns."""
    proc = subprocess.run([sys.executable, "-c", SCRIPT.format(name=name)], env=ros_env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.splitlines() == ["after the spin: ['callback went on']", "outside a spin: at once"]
